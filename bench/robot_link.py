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
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
import threading
import time

from tunnelbot.drivers.host_board import HostBoard
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks.faults import Fault
from tunnelbot.hil_mocks.simulation import SimConfig, Simulation
from tunnelbot.hil_mocks.world import default_world_config
from tunnelbot.robot.config import load_config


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
    when each PC heartbeat reached the board's end of the pty (to tell a late PC from a twin at fault)."""

    def __init__(self, sim: Simulation) -> None:
        self.inner = sim.port.tx_hook
        self.inner_rx = sim.port.rx_hook
        self.frames: list[tuple[int, int, bool]] = []  # (unwrapped seq, msg id, damaged)
        self.heartbeats: list[float] = []  # time.monotonic() a PC HEARTBEAT was read from the pty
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
        return self.inner_rx(data) if self.inner_rx is not None else data

    def largest_heartbeat_gap(self) -> float:
        return max((b - a for a, b in itertools.pairwise(self.heartbeats)), default=0.0)

    def late_heartbeats(self, limit: float) -> int:
        """Gaps longer than ``limit`` between heartbeats reaching the board (the PC or the machine was late)."""
        return sum(1 for a, b in itertools.pairwise(self.heartbeats) if b - a > limit)

    def __call__(self, data: bytes) -> tuple[bytes, float]:
        out, extra = self.inner(data) if self.inner is not None else (data, 0.0)
        try:
            body = codec._cobs_decode(data.strip(b"\x00"))  # the clean frame, before the fault
            seq, mid = body[1] | body[2] << 8, body[3]
        except Exception:
            return out, extra
        with self.lock:
            self.frames.append((self.unwrap(seq), mid, out != data))
        return out, extra


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def run_scenario(name: str, *, telemetry_rate: float, duration: float, cmd_rate: float, fault_p: float,
                 steps_per_tick: int) -> dict:  # fmt: skip
    cfg = load_config()
    geo = cfg.geometry
    faults = []
    if fault_p > 0:
        faults = [Fault(kind="serial_drop", probability=fault_p), Fault(kind="serial_flip", probability=fault_p)]
    sim = Simulation(
        SimConfig(start_s=20.0, telemetry_rate=telemetry_rate, steps_per_tick=steps_per_tick),
        world=default_world_config(support_kind="none", width=8.0, length=60.0),
        seed=5,
        realtime=True,
        faults=faults,
    )
    sim.start()
    tap = BoardTap(sim)
    rx_unwrap = unwrapper()
    received: list[tuple[int, int]] = []  # (unwrapped seq, msg id)
    tel: list[tuple[int, int]] = []  # (board_time_us, host_rx_ns)
    board = HostBoard(
        sim.serial_port,
        metres_per_tick=geo.metres_per_tick,
        radians_per_flipper_tick=geo.radians_per_flipper_tick,
        inverted=tuple(mo.inverted for mo in cfg.motors),
        heartbeat_period=cfg.limits.heartbeat_period,
        ack_timeout=0.1,
        retries=2,
    )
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
            period = 1.0 / cmd_rate
            nxt = time.monotonic()
            wall0 = time.monotonic()
            cmds = failures = 0
            while sim.time - t0 < duration:
                t = sim.time - t0
                v = 0.4 * math.sin(2 * math.pi * t / 30.0)  # back and forth, +-1.9 m
                try:
                    board.set_tracks(round(v, 3), round(v, 3), wait=True)
                    cmds += 1
                except Exception:
                    failures += 1
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))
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
        cfg = load_config()
        geo = cfg.geometry
        tel: list[int] = []
        board = HostBoard(
            info["serial"],
            metres_per_tick=geo.metres_per_tick,
            radians_per_flipper_tick=geo.radians_per_flipper_tick,
            inverted=tuple(mo.inverted for mo in cfg.motors),
            heartbeat_period=cfg.limits.heartbeat_period,
        )
        board.add_telemetry_callback(lambda s: tel.append(s.board_time_us))
        failures = 0
        with board:
            period = 1.0 / cmd_rate
            t0 = nxt = time.monotonic()
            while time.monotonic() - t0 < duration:
                v = 0.4 * math.sin(2 * math.pi * (time.monotonic() - t0) / 30.0)
                try:
                    board.set_tracks(round(v, 3), round(v, 3), wait=True)
                except Exception:
                    failures += 1
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))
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
    args = ap.parse_args(argv)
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
