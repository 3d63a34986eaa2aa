"""Serial link bench against the board twins: command -> ACK round trip and telemetry delivered vs sent.

For each scenario a :class:`Simulation` (host board twin on a paced 1 Mbaud pty) is started
in real time and driven through :class:`drivers.host_board.HostBoard` for ``--duration``
seconds of simulated driving (tracks back and forth): MOTOR_TARGETS are sent with
:meth:`SerialLink.command` at ``--cmd-rate`` and timed write -> ACK. The board side is
instrumented at the pty (every frame it writes, its sequence number, and whether an
injected fault touched it), so frames sent, delivered, lost and counted lost are compared
frame by frame.

Scenarios: telemetry at 100 Hz; at the highest rate the line allows (1000 Hz, the board's
parameter limit; a TELEMETRY frame is 63 bytes = 0.63 ms of line time); and 100 Hz with
injected byte drops and bit flips on the board -> PC direction.

    .venv/bin/python bench/robot_link.py --duration 20
    .venv/bin/python bench/robot_link.py --duration 600 --only 100hz   # the 10-minute run

Under load (``--load N``): the twin runs in a process of its own (this script with
``--serve-twin``, tapped at the board's end of the pty), as a real board is separate hardware;
N processes burn a core each and a reconstruction (``recon.pipeline.reconstruct`` on the
shared 7-Scenes frames, or a synthetic corridor) loops in this process, competing for the GIL;
the link drives the twin at ``--cmd-rate`` with heartbeats from the Python thread, the native
one, or both in turn (``--heartbeat``). Printed per run: heartbeat gaps at the board (p50, p99,
max, over 50 ms), watchdog stops, feed starvations, command->ACK p50/p99/max split into the
board's turnaround and the return leg, and how late a 1 ms sleep wakes in this process.
``--twin-priority 5`` runs the twin SCHED_FIFO, so the load takes none of its CPU (a board's
CPU is its own); without it, the twin's own stalls show up as gaps and slow ACKs.

    .venv/bin/python bench/robot_link.py --load 2 --duration 600 --twin-priority 5
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from tunnelbot.drivers.host_board import HostBoard
from tunnelbot.drivers.realtime import CONTROL_PRIORITY, priority_problem, run_realtime
from tunnelbot.firmware_protocol import codec, framing
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks.faults import Fault
from tunnelbot.hil_mocks.sim_config import SimConfig
from tunnelbot.hil_mocks.simulation import Simulation
from tunnelbot.hil_mocks.world_config import default_world_config
from tunnelbot.robot.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def unwrapper():
    last = [None]

    def unwrap(seq: int) -> int:
        if last[0] is None:
            last[0] = seq
        else:
            d = (seq - last[0]) & 0xFFFF
            last[0] += d if d < 0x8000 else d - 0x10000
        return last[0]

    return unwrap


class BoardTap:
    """Wraps the twin's pty hooks: every frame the board writes (seq, message id, hit by a fault), and
    when each PC heartbeat reached the board's end of the pty (to tell a late PC from a twin at fault);
    also when each PC command arrived and when the board wrote its ACK (where an ACK's time goes)."""

    def __init__(self, sim: Simulation) -> None:
        self.inner = sim.port.tx_hook
        self.inner_rx = sim.port.rx_hook
        self.frames: list[tuple[int, int, bool]] = []  # (unwrapped seq, msg id, damaged)
        self.heartbeats: list[float] = []  # time.monotonic() a PC HEARTBEAT was read from the pty
        self.commands: dict[int, float] = {}  # PC seq -> time.monotonic() its MOTOR_TARGETS was read
        self.acks: dict[int, float] = {}  # acked PC seq -> time.monotonic() the board wrote the ACK
        self.watchdog_stops: list[float] = []  # time.monotonic() the board wrote each FAULT watchdog_stop
        self.rx_decoder = codec.FrameDecoder()
        self.unwrap = unwrapper()
        self.lock = threading.Lock()
        sim.port.tx_hook = self
        sim.port.rx_hook = self.rx

    def rx(self, data: bytes) -> bytes:
        now = time.monotonic()
        for d in self.rx_decoder.feed(data):  # the PC's bytes before any injected fault
            if isinstance(d.msg, m.Heartbeat):
                self.heartbeats.append(now)
            elif isinstance(d.msg, m.MotorTargets):
                self.commands[d.seq] = now
        return self.inner_rx(data) if self.inner_rx is not None else data

    def largest_heartbeat_gap(self) -> float:
        return max((b - a for a, b in itertools.pairwise(self.heartbeats)), default=0.0)

    def late_heartbeats(self, limit: float) -> int:
        """Gaps longer than ``limit`` between heartbeats reaching the board (the PC or the machine was late)."""
        return sum(1 for a, b in itertools.pairwise(self.heartbeats) if b - a > limit)

    def __call__(self, data: bytes) -> tuple[bytes, float]:
        out, extra = self.inner(data) if self.inner is not None else (data, 0.0)
        now = time.monotonic()
        try:
            body = framing.cobs_decode(data.strip(b"\x00"))  # the clean frame, before the fault
            seq, mid = body[1] | body[2] << 8, body[3]
        except Exception:
            return out, extra
        if mid == m.Ack.MSG_ID:
            self.acks[codec.decode_payload(m.Ack, body[5:-4]).acked_seq] = now
        elif mid == m.Fault.MSG_ID and codec.decode_payload(m.Fault, body[5:-4]).code == m.FaultCode.WATCHDOG_STOP:
            self.watchdog_stops.append(now)
        with self.lock:
            self.frames.append((self.unwrap(seq), mid, out != data))
        return out, extra


def bench_board(address: str, **link) -> HostBoard:
    """The host board driver as the shipped config builds it (``link``: SerialLink options)."""
    cfg = load_config()
    geo = cfg.geometry
    return HostBoard(
        address,
        metres_per_tick=geo.metres_per_tick,
        radians_per_flipper_tick=geo.radians_per_flipper_tick,
        inverted=tuple(mo.inverted for mo in cfg.motors),
        heartbeat_period=cfg.limits.heartbeat_period,
        **link,
    )


def drive_back_and_forth(board: HostBoard, duration: float, cmd_rate: float, elapsed) -> tuple[int, int]:
    """MOTOR_TARGETS at ``cmd_rate``, each waiting for its ACK, tracks back and forth (+-1.9 m),
    until ``elapsed()`` (s, on the caller's clock) reaches ``duration``; returns (sent, failed)."""
    period = 1.0 / cmd_rate
    nxt = time.monotonic()
    cmds = failures = 0
    while (t := elapsed()) < duration:
        v = 0.4 * math.sin(2 * math.pi * t / 30.0)
        try:
            board.set_tracks(round(v, 3), round(v, 3), wait=True)
            cmds += 1
        except Exception:
            failures += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    return cmds, failures


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def run_scenario(name: str, *, telemetry_rate: float, duration: float, cmd_rate: float, fault_p: float,
                 steps_per_tick: int) -> dict:  # fmt: skip
    faults = []
    if fault_p > 0:
        faults = [Fault(kind="serial_drop", probability=fault_p), Fault(kind="serial_flip", probability=fault_p)]
    sim = twin_sim(steps_per_tick, telemetry_rate=telemetry_rate, faults=faults)
    sim.start()
    tap = BoardTap(sim)
    rx_unwrap = unwrapper()
    received: list[tuple[int, int]] = []  # (unwrapped seq, msg id)
    tel: list[tuple[int, int]] = []  # (board_time_us, host_rx_ns)
    board = bench_board(sim.serial_port, ack_timeout=0.1, retries=2)
    wd_stops: list[int] = []  # FAULT watchdog_stop frames the PC received (spurious: the PC kept beating)

    def on_frame(msg, seq, rx) -> None:
        received.append((rx_unwrap(seq), msg.MSG_ID))
        if isinstance(msg, m.Fault) and msg.code == m.FaultCode.WATCHDOG_STOP:
            wd_stops.append(msg.board_time)

    board.link.add_frame_listener(on_frame)
    board.add_telemetry_callback(lambda s: tel.append((s.board_time_us, s.host_time_ns)))
    try:
        with board:
            t0 = sim.time
            wall0 = time.monotonic()
            cmds, failures = drive_back_and_forth(board, duration, cmd_rate, lambda: sim.time - t0)
            wall = time.monotonic() - wall0
            board.stop_motors(wait=True)
            time.sleep(0.3)
            stats = board.link.stats()
            lat = board.link.ack_latencies()
    finally:
        sim.stop()
    # frame-by-frame accounting, between the first and the last frame the PC received
    rx_seqs = {s for s, _ in received}
    lo, hi = min(rx_seqs), max(rx_seqs)
    sent = [(s, mid, dmg) for s, mid, dmg in tap.frames if lo <= s <= hi]
    lost = [(s, mid, dmg) for s, mid, dmg in sent if s not in rx_seqs]
    damaged = [f for f in sent if f[2]]
    tel_id = m.Telemetry.MSG_ID
    tel_sent = sum(1 for _, mid, _ in sent if mid == tel_id)
    tel_rx = sum(1 for s, mid in received if mid == tel_id and lo <= s <= hi)
    bt = [b for b, _ in tel]
    reordered = sum(1 for a, b in itertools.pairwise(bt) if b <= a)
    ack_frame = len(codec.encode_frame(m.Ack(acked_id=0x10, acked_seq=0), 0))
    cmd_frame = len(codec.encode_frame(board._targets_msg(), 0))
    line = ack_frame * 10 / sim.config.baudrate
    return {
        "scenario": name,
        "telemetry_hz": telemetry_rate,
        "sim_s": duration,
        "wall_s": wall,
        "commands": cmds,
        "cmd_failures": failures,
        "ack_median_ms": statistics.median(lat) * 1e3,
        "ack_p99_ms": percentile(lat, 0.99) * 1e3,
        "line_ms": line * 1e3,
        "line_both_ms": (ack_frame + cmd_frame) * 10 / sim.config.baudrate * 1e3,
        "tel_sent": tel_sent,
        "tel_delivered": tel_rx,
        "tel_reordered": reordered,
        "frames_sent": len(sent),
        "frames_lost": len(lost),
        "fault_hit": len(damaged),
        "lost_not_hit": sum(1 for f in lost if not f[2]),
        "hit_not_lost": sum(1 for f in damaged if f[0] in rx_seqs),
        "counted_lost": stats.lost_frames,
        "crc_errors": stats.crc_errors,
        "dropped": stats.dropped,
        "retries": stats.retries,
        "timeouts": stats.timeouts,
        "overruns": sim.overruns,
        "slipped_s": sim.slipped,
        "max_lag_ms": sim.max_lag * 1e3,
        "watchdog_stops": len(wd_stops),
        "late_heartbeats": tap.late_heartbeats(sim.config.watchdog_timeout),
        "largest_hb_gap_ms": tap.largest_heartbeat_gap() * 1e3,
    }


def run_driver_only(*, duration: float, cmd_rate: float) -> dict:
    """Baseline: an ACK-only responder on a raw pty (select + codec, no pacing, no twin tick)."""
    import os
    import pty
    import select

    master, slave = pty.openpty()
    import tty

    tty.setraw(slave)
    path = os.ttyname(slave)
    stop = threading.Event()

    def responder() -> None:
        dec = codec.FrameDecoder()
        seq = 0
        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.05)
            if not r:
                continue
            try:
                data = os.read(master, 4096)
            except OSError:
                return
            for d in dec.feed(data):
                out = None
                if d.msg.NAME == "HELLO":
                    out = m.Hello(board_kind=m.BoardKind.SIMULATOR, board_id=0, firmware_version="bench", uptime=1.0)
                elif d.msg.NAME == "MOTOR_TARGETS":
                    out = m.Ack(acked_id=d.msg.MSG_ID, acked_seq=d.seq)
                if out is not None:
                    os.write(master, codec.encode_frame(out, seq))
                    seq = (seq + 1) & 0xFFFF

    th = threading.Thread(target=responder, daemon=True)
    th.start()
    cfg = load_config()
    geo = cfg.geometry
    board = HostBoard(path, metres_per_tick=geo.metres_per_tick, radians_per_flipper_tick=geo.radians_per_flipper_tick)
    try:
        with board:
            n = int(duration * cmd_rate)
            for _ in range(n):
                board.set_tracks(0.1, 0.1, wait=True)
                time.sleep(1.0 / cmd_rate)
            lat = board.link.ack_latencies()
    finally:
        stop.set()
        th.join(1)
        os.close(slave)
        os.close(master)
    return {"scenario": "driver-only (raw pty, instant ACK)", "commands": len(lat),
            "ack_median_ms": statistics.median(lat) * 1e3, "ack_p99_ms": percentile(lat, 0.99) * 1e3}  # fmt: skip


def run_process_twin(*, duration: float, cmd_rate: float) -> dict:
    """The twins in their own process (``tunnelbot sim``), as a real board would be: no GIL shared with the PC.

    The board side is not tapped here: only latency, delivery order and the link's own counts.
    """
    import subprocess

    proc = subprocess.Popen(
        [sys.executable, "-m", "tunnelbot.robot.cli", "sim", "--seed", "5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    info = {}
    try:
        for line in proc.stdout:
            line = line.strip()
            if line == "ready":
                break
            key, _, value = line.partition("=")
            info[key] = value
        tel: list[int] = []
        board = bench_board(info["serial"])
        board.add_telemetry_callback(lambda s: tel.append(s.board_time_us))
        with board:
            t0 = time.monotonic()
            _, failures = drive_back_and_forth(board, duration, cmd_rate, lambda: time.monotonic() - t0)
            board.stop_motors(wait=True)
            time.sleep(0.2)
            stats = board.link.stats()
            lat = board.link.ack_latencies()
    finally:
        proc.terminate()
        proc.wait(10)
    return {
        "scenario": "100hz, twin in its own process",
        "commands": len(lat),
        "ack_median_ms": statistics.median(lat) * 1e3,
        "ack_p99_ms": percentile(lat, 0.99) * 1e3,
        "tel_delivered": len(tel),
        "reordered": sum(1 for a, b in itertools.pairwise(tel) if b <= a),
        "counted_lost": stats.lost_frames,
        "failures": failures,
        "retries": stats.retries,
    }


# -- under load: the twin in a process of its own, the PC busy -----------------------------------
def twin_sim(steps_per_tick: int = 5, *, telemetry_rate: float = 100.0, faults: list | None = None) -> Simulation:
    """The twins every scenario drives: an open roadway, the robot 20 m in, real time."""
    return Simulation(
        SimConfig(start_s=20.0, telemetry_rate=telemetry_rate, steps_per_tick=steps_per_tick),
        world=default_world_config(support_kind="none", width=8.0, length=60.0),
        seed=5,
        realtime=True,
        faults=faults or [],
    )


def serve_twin(steps_per_tick: int, priority: int) -> int:
    """``--serve-twin``: run the twins with a BoardTap, print ``serial=...`` and ``ready``, and on
    EOF on stdin print what the board saw (one JSON line) and stop. Stands in for a real board:
    separate hardware, so nothing the PC does can stall it through a shared interpreter (and with
    ``priority`` > 0, SCHED_FIFO, the PC's load takes none of its CPU, as it takes none of a real
    board's: the twin needs about a third of a core)."""
    if priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # its threads inherit it
    sim = twin_sim(steps_per_tick)
    sim.start()
    tap = BoardTap(sim)
    print(f"serial={sim.serial_port}", flush=True)
    print("ready", flush=True)
    try:
        sys.stdin.read()  # until the bench closes our stdin (or dies)
    finally:
        sim.stop()
    print(json.dumps({
        "heartbeats": tap.heartbeats, "commands": tap.commands, "acks": tap.acks,
        "watchdog_stops": tap.watchdog_stops, "overruns": sim.overruns, "slipped": sim.slipped,
        "max_lag": sim.max_lag,
    }), flush=True)  # fmt: skip
    return 0


def start_twin_process(steps_per_tick: int, priority: int) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--serve-twin",
            "--steps-per-tick",
            str(steps_per_tick),
            "--twin-priority",
            str(priority),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    serial_path = ""
    for line in proc.stdout:
        line = line.strip()
        if line == "ready":
            return proc, serial_path
        if line.startswith("serial="):
            serial_path = line.partition("=")[2]
    proc.kill()
    raise RuntimeError("the twin process did not get ready")


def stop_twin_process(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate(timeout=60)  # closes its stdin: it reports and exits
    return json.loads(out.strip().splitlines()[-1])


def recon_data(limit: int = 30):
    """Frames and sensor for the in-process reconstruction: 7-Scenes kitchen frames when the shared
    data is there, else a synthetic corridor (the load is what matters, not the map)."""
    import numpy as np
    from tunnelbot.recon.pipeline import RGBDFrame, Sensor
    from tunnelbot.recon.pointcloud import CameraIntrinsics

    # ../shared beside a clone, or beside the worktrees' folder
    path = next((p for p in (q / "shared" / "data" / "7scenes-kitchen-a" for q in ROOT.parents) if p.is_dir()), None)
    if path is not None:
        from tunnelbot.drivers.rgbd_dataset import FrameDirectory

        ds = FrameDirectory(path, limit=limit)
        i = ds.intrinsics
        sensor = Sensor(CameraIntrinsics(width=i.width, height=i.height, fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy))
        frames = [RGBDFrame(f.timestamp, f.depth, f.color, f.index) for f in map(ds.read, ds.indices)]
        return frames, sensor, f"7-Scenes kitchen, {len(frames)} frames"
    w, h, f = 320, 240, 290.0
    u, v = np.meshgrid(np.arange(w) + 0.5 - w / 2, np.arange(h) + 0.5 - h / 2)
    x, y = u / f, v / f
    frames = []
    for k in range(limit):
        z0 = 0.05 * k
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.minimum(np.where(np.abs(x) > 1e-6, 1.5 / np.abs(x), np.inf),
                           np.where(np.abs(y) > 1e-6, 1.2 / np.abs(y), np.inf))  # fmt: skip
            t = t * (1 + 0.05 * np.sin(3 * (z0 + t)) * np.cos(5 * x))  # ribs along the walls
        depth = np.where(t < 6.0, t * 1000.0, 0.0).astype(np.float32)
        frames.append(RGBDFrame(0.1 * k, depth, None, k))
    sensor = Sensor(CameraIntrinsics(width=w, height=h, fx=f, fy=f, cx=w / 2, cy=h / 2))
    return frames, sensor, f"synthetic corridor, {len(frames)} frames"


def recon_loop(stop: threading.Event, counted: list[int]) -> str:
    """Reconstruct the bench's frames over and over until ``stop``; counts frames read into
    ``counted[0]``; returns what went wrong ('' when stopped)."""
    from tunnelbot.recon.pipeline import ReconConfig, reconstruct

    frames, sensor, desc = recon_data()
    cfg = ReconConfig()  # the defaults: fusion.runs_in auto puts the TSDF volume in a worker process here

    def feed():
        for f in frames:
            if stop.is_set():
                return
            counted[0] += 1
            yield f

    while not stop.is_set():
        try:
            reconstruct(feed, sensor, cfg, fuse=True, source="bench-load")
        except Exception as err:  # stopped mid-run: no frames left for a pass
            if not stop.is_set():
                return f"{desc}: {type(err).__name__}: {err}"
    return ""


def serve_recon(nice: int) -> int:
    """``--serve-recon``: the load's reconstruction in a process of its own, until EOF on stdin."""
    os.nice(nice)
    stop = threading.Event()
    counted = [0]

    def wait_eof() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=wait_eof, daemon=True).start()
    error = recon_loop(stop, counted)
    stop.wait()
    print(json.dumps({"frames": counted[0], "error": error}), flush=True)
    return 0


class Load:
    """N processes burning a core each, plus a reconstruction looping in this process (``recon``
    "thread": the GIL's competitor), in a process of its own ("process") or not at all ("none"),
    plus a probe thread that measures how late a 1 ms sleep wakes here (GIL wait + scheduling)."""

    def __init__(self, workers: int, recon: str, nice: int = 0) -> None:
        self.workers = workers
        self.recon = recon
        self.nice = nice  # of the load: a robot computer would run batch work below its control
        self.stop = threading.Event()
        self.procs: list[subprocess.Popen] = []
        self.recon_proc: subprocess.Popen | None = None
        self.threads: list[threading.Thread] = []
        self.recon_frames = [0]
        self.recon_error = ""
        self.probe: list[float] = []

    def __enter__(self) -> Load:
        if self.recon == "thread":
            # A robot program starts its mapping before it drives: imports, numba's kernels loaded from
            # their cache and open3d's first calls take seconds of the GIL once, so one short pass here.
            from tunnelbot.recon.pipeline import ReconConfig, reconstruct

            frames, sensor, _ = recon_data()
            reconstruct(lambda: iter(frames[:6]), sensor, ReconConfig(), fuse=True, source="bench-warm-up")
        for _ in range(self.workers):
            burn = f"import os; os.nice({self.nice})\nwhile True: pass"
            self.procs.append(subprocess.Popen([sys.executable, "-c", burn]))
        if self.recon == "thread":
            self.threads.append(threading.Thread(target=self._reconstruct, daemon=True))
        elif self.recon == "process":
            self.recon_proc = subprocess.Popen(
                [sys.executable, __file__, "--serve-recon", "--load-nice", str(self.nice)],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
        self.threads.append(threading.Thread(target=self._probe, daemon=True))
        for t in self.threads:
            t.start()
        return self

    def _reconstruct(self) -> None:
        if self.nice:  # this thread only (Linux threads are tasks of their own)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
        self.recon_error = recon_loop(self.stop, self.recon_frames)

    def _probe(self) -> None:
        while not self.stop.is_set():
            t0 = time.perf_counter()
            time.sleep(0.001)
            self.probe.append(time.perf_counter() - t0 - 0.001)

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.wait(10)
        if self.recon_proc is not None:
            out, _ = self.recon_proc.communicate(timeout=300)
            res = json.loads(out.strip().splitlines()[-1]) if out.strip() else {"frames": 0, "error": "no report"}
            self.recon_frames[0], self.recon_error = res["frames"], res["error"]
        for t in self.threads:
            t.join(300)


def cpu_busy() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs from /proc/stat."""
    with open("/proc/stat") as f:
        vals = [int(x) for x in f.readline().split()[1:]]
    idle = vals[3] + vals[4]
    return sum(vals) - idle, sum(vals)


def run_load(*, heartbeat: str, workers: int, recon: str, duration: float, cmd_rate: float,
             steps_per_tick: int, feed_timeout: float, priority: int, twin_priority: int,
             load_nice: int, pc_nice: int, pc_priority: int = 0) -> dict:  # fmt: skip
    """One run: the twin in its own process, the load on, commands at ``cmd_rate`` waiting for
    their ACK, heartbeats from the ``heartbeat`` thread ("native" or "python")."""
    proc, serial_path = start_twin_process(steps_per_tick, twin_priority)
    ack_rx: dict[int, int] = {}  # acked seq -> host_rx_ns (the PC reader's stamp)
    wd_pc: list[int] = []  # host_rx_ns of each FAULT watchdog_stop the PC received

    def on_frame(msg, seq, rx) -> None:
        if msg.NAME == "ACK":
            ack_rx[msg.acked_seq] = rx
        elif msg.NAME == "FAULT" and msg.code == m.FaultCode.WATCHDOG_STOP:
            wd_pc.append(rx)

    board = bench_board(
        serial_path,
        ack_timeout=0.1,
        retries=2,
        native_heartbeat=heartbeat == "native",
        feed_timeout=feed_timeout,
        heartbeat_priority=priority,
    )
    board.link.add_frame_listener(on_frame)
    try:
        with Load(workers, recon, load_nice) as load, board:
            if pc_nice:  # the link's reader and this command loop (a robot's control loop) above the rest
                for tid in (board.link._reader.native_id, threading.get_native_id()):
                    os.setpriority(os.PRIO_PROCESS, tid, pc_nice)
            # this command loop SCHED_FIFO too, as the robot's control loop runs (the reader does)
            loop_fifo = run_realtime(pc_priority, "the bench's command loop")
            time.sleep(2.0 if workers or recon != "none" else 0.2)  # the load settles (the reconstruction's imports)
            busy0 = cpu_busy()
            base = board.link.stats()  # counts from here: the settling above is not measured
            t0 = time.monotonic()
            cmds, failures = drive_back_and_forth(board, duration, cmd_rate, lambda: time.monotonic() - t0)
            busy1 = cpu_busy()
            wall = time.monotonic() - t0
            board.stop_motors(wait=True)
            time.sleep(0.2)
            stats = board.link.stats()
            diag = board.link.heartbeat_diagnostics()
            lat = board.link.ack_latencies()
            t_end = time.monotonic()
        probe = list(load.probe)
    finally:
        board.close()
        twin = stop_twin_process(proc)
    hb = [t for t in twin["heartbeats"] if t0 <= t <= t_end]
    gaps = [b - a for a, b in itertools.pairwise(twin["heartbeats"]) if t0 <= a <= t_end]  # the last may end later
    acks = {int(k): v for k, v in twin["acks"].items()}
    turn = [acks[int(k)] - v for k, v in twin["commands"].items() if int(k) in acks and t0 <= v <= t_end]
    back = [ack_rx[k] * 1e-9 - v for k, v in acks.items() if k in ack_rx and t0 <= v <= t_end]
    return {
        "heartbeat": stats.heartbeat_thread + (" (FIFO)" if stats.heartbeat_realtime else ""),
        "twin": f"FIFO {twin_priority}" if twin_priority else "normal",
        "load": f"{workers} proc"
        + {"thread": " + recon here", "process": " + recon process", "none": ""}[recon]
        + (f" (nice {load_nice})" if load_nice else "")
        + (f", link+loop nice {pc_nice}" if pc_nice else "")
        + (f", loop FIFO {pc_priority}" if loop_fifo else ""),
        "recon_frames": load.recon_frames[0],
        "recon_error": load.recon_error,
        "wall_s": wall,
        "cpu_busy": (busy1[0] - busy0[0]) / max(1, busy1[1] - busy0[1]),
        "commands": cmds,
        "failures": failures,
        "beats": len(hb),
        "gap_p50": percentile(gaps, 0.5),
        "gap_p99": percentile(gaps, 0.99),
        "gap_max": max(gaps),
        "gaps_over_50": sum(g > 0.05 for g in gaps),
        "wd_stops": sum(t0 <= t <= t_end for t in twin["watchdog_stops"]),
        "wd_stops_pc": sum(t0 <= t * 1e-9 <= t_end + 0.5 for t in wd_pc),
        "starved": stats.heartbeats_starved - base.heartbeats_starved,
        "pc_gap_max": stats.heartbeat_gap_max or 0.0,
        "pc_wake_late": diag.get("wake_late_max"),
        "pc_fed_gap": diag.get("fed_gap_max"),
        "pc_lock_wait": diag.get("lock_wait_max"),
        "ack_p50": percentile(lat, 0.5),
        "ack_p99": percentile(lat, 0.99),
        "ack_max": max(lat),
        "turn_p99": percentile(turn, 0.99),
        "back_p99": percentile(back, 0.99),
        "probe_p99": percentile(probe, 0.99),
        "probe_max": max(probe),
        "retries": stats.retries - base.retries,
        "timeouts": stats.timeouts - base.timeouts,
        "twin_slips": twin["overruns"],
        "twin_max_lag": twin["max_lag"],
    }


def print_load_table(rows: list[dict], *, cmd_rate: float, duration: float) -> None:
    print(f"\nrobot link under load: host twin in its own process (paced 1 Mbaud pty); {cmd_rate:g} commands/s "
          f"each waiting for its ACK; 20 ms heartbeats against the board's 100 ms watchdog; {duration:g} s a run; "
          f"gaps measured at the board's end of the line\n")  # fmt: skip
    head = ("heartbeats", "load", "twin sched", "CPU busy", "beats at board", "gap p50 ms", "gap p99 ms",
            "gap max ms", "gaps>50ms", "wd stops", "starved", "ACK p50 ms", "ACK p99 ms", "ACK max ms",
            "board turn p99", "return p99", "GIL+sched p99/max ms", "cmds", "fail", "twin slips")  # fmt: skip
    print(" | ".join(head))
    print("|".join("-" * (len(h) + 2) for h in head))
    for r in rows:
        print(" | ".join(str(x) for x in (
            r["heartbeat"], r["load"], r["twin"], f"{100 * r['cpu_busy']:.0f} %", r["beats"],
            f"{r['gap_p50'] * 1e3:.1f}", f"{r['gap_p99'] * 1e3:.1f}", f"{r['gap_max'] * 1e3:.1f}", r["gaps_over_50"],
            r["wd_stops"], r["starved"],
            f"{r['ack_p50'] * 1e3:.2f}", f"{r['ack_p99'] * 1e3:.2f}", f"{r['ack_max'] * 1e3:.1f}",
            f"{r['turn_p99'] * 1e3:.2f}", f"{r['back_p99'] * 1e3:.2f}",
            f"{r['probe_p99'] * 1e3:.1f}/{r['probe_max'] * 1e3:.0f}", r["commands"], r["failures"],
            r["twin_slips"])))  # fmt: skip
    print()
    for r in rows:
        print(f"{r['heartbeat']}, {r['load']}: watchdog stops {r['wd_stops']} (FAULTs the PC received: "
              f"{r['wd_stops_pc']}), PC-side heartbeat gap max {r['pc_gap_max'] * 1e3:.1f} ms"
              + (f", {r['pc_fed_gap'] * 1e3:.1f} ms while fed (native thread woke at worst "
                 f"{r['pc_wake_late'] * 1e3:.1f} ms late, waited at worst {r['pc_lock_wait'] * 1e3:.2f} ms for the "
                 "write lock)" if r["pc_wake_late"] is not None else "")
              + f", retries {r['retries']}, "
              f"timeouts {r['timeouts']}, twin largest lag caught up {r['twin_max_lag'] * 1e3:.1f} ms; "
              f"reconstruction: {r['recon_frames']} frames read in {r['wall_s']:.0f} s"
              f"{' (' + r['recon_error'] + ')' if r['recon_error'] else ''}")  # fmt: skip
    print(
        "\nboard turn: the twin's command read -> ACK write; return: ACK write -> the PC reader's stamp (line, "
        "pty, the reader's wake-up and its GIL); GIL+sched: how late a 1 ms sleep in this process wakes"
    )


SCENARIOS = {
    "100hz": dict(telemetry_rate=100.0, fault_p=0.0),
    "max": dict(telemetry_rate=1000.0, fault_p=0.0),
    "faults": dict(telemetry_rate=100.0, fault_p=2e-4),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of driving per scenario")
    ap.add_argument("--cmd-rate", type=float, default=100.0, help="MOTOR_TARGETS per second (each waits its ACK)")
    ap.add_argument("--steps-per-tick", type=int, default=5, help="twin physics steps per I/O tick (1 ms each)")
    ap.add_argument("--only", choices=sorted(SCENARIOS), action="append", help="run only these scenarios")
    ap.add_argument("--load", type=int, metavar="N", help="instead: N busy processes plus a reconstruction in this "
                    "process, the twin in a process of its own; heartbeats from --heartbeat")  # fmt: skip
    ap.add_argument("--heartbeat", choices=("native", "python", "both"), default="both",
                    help="with --load: which heartbeat thread (both: one run each, side by side)")  # fmt: skip
    ap.add_argument("--recon", choices=("thread", "process", "none"), default="thread",
                    help="with --load N>0: the reconstruction in this process (thread, the default), in a process "
                    "of its own, or none")  # fmt: skip
    ap.add_argument("--feed-timeout", type=float, default=1.0, help="with --load: the link's feed timeout (s)")
    ap.add_argument("--switch-interval", type=float, help="sys.setswitchinterval for this process (s; default 0.005)")
    ap.add_argument("--heartbeat-priority", type=int, default=10, metavar="P",
                    help="with --load: SCHED_FIFO priority of the native thread (0: normal scheduling)")  # fmt: skip
    ap.add_argument("--twin-priority", type=int, default=0, metavar="P",
                    help="with --load: run the twin's process SCHED_FIFO at P (the load then takes none of its "
                    "CPU, as with a board on hardware of its own); 0: normal scheduling")  # fmt: skip
    ap.add_argument("--serve-twin", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--serve-recon", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--pc-nice", type=int, default=0, metavar="N",
                    help="with --load: nice value of the link's reader thread and of the command loop (negative: "
                    "above the load; needs CAP_SYS_NICE)")  # fmt: skip
    ap.add_argument("--pc-priority", type=int, default=CONTROL_PRIORITY, metavar="P",
                    help="with --load: run the command loop SCHED_FIFO at P, as the robot's control loop runs "
                    "(drivers/realtime.py; the link's reader thread already does); 0: normal scheduling")  # fmt: skip
    ap.add_argument("--load-nice", type=int, default=0, metavar="N",
                    help="with --load: run the busy processes and the reconstruction at nice N (0: the same "
                    "priority as the link; a robot computer would run batch work lower)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.serve_twin:
        return serve_twin(args.steps_per_tick, args.twin_priority)
    if args.serve_recon:
        return serve_recon(args.load_nice)
    for name, v, lo in (("--duration", args.duration, 0.0), ("--cmd-rate", args.cmd_rate, 0.0),
                        ("--feed-timeout", args.feed_timeout, 0.0)):  # fmt: skip
        if not (math.isfinite(v) and v > lo):
            print(f"robot_link: {name} {v!r}: expected a positive finite number", file=sys.stderr)
            return 2
    if problem := priority_problem("--pc-priority", args.pc_priority):
        print(f"robot_link: {problem}", file=sys.stderr)
        return 2
    if args.load is not None and args.load < 0:
        print(f"robot_link: --load {args.load}: expected 0 or more busy processes", file=sys.stderr)
        return 2
    if args.switch_interval is not None:
        if not (math.isfinite(args.switch_interval) and args.switch_interval > 0):
            print(f"robot_link: --switch-interval {args.switch_interval!r}: expected a positive number of seconds",
                  file=sys.stderr)  # fmt: skip
            return 2
        sys.setswitchinterval(args.switch_interval)
    if args.load is not None:
        rows = []
        for hb in ("python", "native") if args.heartbeat == "both" else (args.heartbeat,):
            print(f"running {hb} heartbeats, load {args.load} ({args.duration:g} s)...", file=sys.stderr, flush=True)
            rows.append(run_load(heartbeat=hb, workers=args.load, recon=args.recon if args.load > 0 else "none",
                                 duration=args.duration, cmd_rate=args.cmd_rate, steps_per_tick=args.steps_per_tick,
                                 feed_timeout=args.feed_timeout, priority=args.heartbeat_priority,
                                 twin_priority=args.twin_priority, load_nice=args.load_nice,
                                 pc_nice=args.pc_nice, pc_priority=args.pc_priority))  # fmt: skip
        print_load_table(rows, cmd_rate=args.cmd_rate, duration=args.duration)
        return 0
    rows = []
    for name in args.only or list(SCENARIOS):
        kw = SCENARIOS[name]
        print(f"running {name} ({args.duration:g} s)...", file=sys.stderr, flush=True)
        rows.append(run_scenario(name, duration=args.duration, cmd_rate=args.cmd_rate,
                                 steps_per_tick=args.steps_per_tick, **kw))  # fmt: skip
    print(f"\nrobot link bench: twins on a paced 1 Mbaud pty, twin I/O tick {args.steps_per_tick} ms, "
          f"{args.cmd_rate:g} commands/s each waiting for its ACK\n")  # fmt: skip
    head = ("scenario", "telem Hz", "sim s", "cmds", "ACK med ms", "ACK p99 ms", "line ms", "med-line", "p99-line",
            "telem sent", "delivered", "reordered", "frames sent", "lost", "fault-hit", "counted lost",
            "crc err", "wd stops", "hb gaps>wd", "slips")  # fmt: skip
    print(" | ".join(head))
    print("|".join("-" * (len(h) + 2) for h in head))
    for r in rows:
        print(" | ".join(str(x) for x in (
            r["scenario"], f"{r['telemetry_hz']:g}", f"{r['sim_s']:g}", r["commands"],
            f"{r['ack_median_ms']:.2f}", f"{r['ack_p99_ms']:.2f}", f"{r['line_ms']:.2f}",
            f"{r['ack_median_ms'] - r['line_ms']:.2f}", f"{r['ack_p99_ms'] - r['line_ms']:.2f}",
            r["tel_sent"], r["tel_delivered"], r["tel_reordered"], r["frames_sent"], r["frames_lost"],
            r["fault_hit"], r["counted_lost"], r["crc_errors"], r["watchdog_stops"], r["late_heartbeats"],
            r["overruns"])))  # fmt: skip
    proc = run_process_twin(duration=args.duration, cmd_rate=args.cmd_rate)
    print(f"{proc['scenario']}: {proc['commands']} commands, ACK median {proc['ack_median_ms']:.2f} ms, "
          f"p99 {proc['ack_p99_ms']:.2f} ms; telemetry delivered {proc['tel_delivered']}, reordered "
          f"{proc['reordered']}, link counted lost {proc['counted_lost']}, retries {proc['retries']}, "
          f"command failures {proc['failures']}")  # fmt: skip
    base = run_driver_only(duration=min(args.duration, 10.0), cmd_rate=args.cmd_rate)
    print(f"{base['scenario']}: {base['commands']} commands, ACK median {base['ack_median_ms']:.3f} ms, "
          f"p99 {base['ack_p99_ms']:.3f} ms (the driver's own share of the round trip)")  # fmt: skip
    print()
    for r in rows:
        ok = r["frames_lost"] == r["counted_lost"]  # every lost frame counted by the link
        print(f"{r['scenario']}: {r['frames_lost']} frames lost, {r['counted_lost']} counted by the link "
              f"({r['fault_hit']} hit by a fault, {r['lost_not_hit']} lost without a fault, "
              f"{r['hit_not_lost']} hit but delivered); retries {r['retries']}, timeouts {r['timeouts']}, "
              f"command failures {r['cmd_failures']}, watchdog stops {r['watchdog_stops']} (PC heartbeat gaps over "
              f"the timeout at the board: {r['late_heartbeats']}, largest {r['largest_hb_gap_ms']:.0f} ms), twin clock "
              f"slipped {r['overruns']}x ({r['slipped_s'] * 1e3:.0f} ms; largest lag caught up "
              f"{r['max_lag_ms']:.1f} ms), "
              f"wall {r['wall_s']:.1f} s"
              f" -> {'every lost frame counted' if ok else 'MISMATCH'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
