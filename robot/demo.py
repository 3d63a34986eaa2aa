"""The whole mission on the twins: generated roadway → drive and scan → reconstruct → report.

``run_demo(out_dir)`` (``tunnelbot demo``) does what a survey crew does, with every device
simulated and nothing else changed:

1. generates a roadway (:func:`demo_world`): props in rows, two debris piles of known
   volume, a featureless stretch (smooth walls, no props: ICP cannot see motion along the
   axis there) and an obstacle on the centreline near the far end;
2. starts the twins (:class:`Twins`) in two child processes: the boards (host board on a
   pty, three slaves on a CAN bus, motors, vehicle physics, ground truth) and the
   simulated Kinect (ray-cast renderer behind a ``sim://`` socket) that looks through the
   vehicle's true pose, shared between the two processes in memory. Separate processes
   keep the 1 kHz physics real-time while a frame renders (one process would share one
   interpreter lock between them);
3. drives the route along the world's centreline with the safety supervisor in the loop,
   stop-and-scan every ``scan_spacing`` metres (:class:`~robot.capture.Capture`), and
   records a rosbag2/MCAP recording with the twins' ground truth; the obstacle stops the
   robot and ends the route there (reported), after a last scan of the obstacle;
4. reconstructs it with the wheel-odometry prior (``tunnelbot reconstruct --prior
   odometry``) and writes the report (``tunnelbot report``);
5. writes ``demo.json``: the mission (route, stops, safety events), trajectory accuracy
   (ATE of the reconstruction and of the raw odometry against ground truth) and debris
   volumes against the world's truth.

Why stop-and-scan: the simulated Kinect renders about one colour frame per second on a
2-core machine (ray casting 512x424 depth + 480x270 colour), far below the real sensor's
30 Hz. Stopping for each scan keeps the recording honest — every frame is exposed at a
standstill, so its pose does not depend on how late the renderer delivered it — and
keeps the default demo within a few minutes. The odometry is anchored at the twins' true
start pose, so the map, the trajectory and the world's truth share one frame.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..typed_yaml import from_mapping
from .errors import RobotError
from .robot_options import make_writable_dir

__all__ = ["DemoError", "DemoResult", "Twins", "demo_world", "run_demo"]

log = logging.getLogger(__name__)


class DemoError(RobotError):
    """The demo could not run (twins did not start, output directory unusable, ...)."""


# ---------------------------------------------------------------------------------- the world


def demo_world(length: float = 24.0, seed: int = 1) -> dict:
    """A roadway of ``length`` m as plain data (``WorldConfig`` keys): props, debris, featureless span, obstacle.

    Layout by fractions of the length so any ``length`` >= 8 m has every feature: a gentle
    left curve, debris piles at 28 % (left) and 72 % (right), the featureless span from
    42 % to 60 %, and a timber chock on the centreline at 90 %.
    """
    if not 8.0 <= length <= 500.0:
        raise DemoError(f"--length: expected a roadway of 8 to 500 m, found {length:g} m")
    L = float(length)
    rng = np.random.default_rng(seed)
    return {
        "seed": int(seed),
        "length": L,
        "curvature": round(float(rng.uniform(0.015, 0.03)), 4),
        "curve_start": round(0.15 * L, 2),
        "curve_length": round(0.2 * L, 2),
        "slope": 0.02,
        "cross_slope": 0.01,
        "section": "arch",
        "width": 4.0,
        "height": 3.0,
        "wall_roughness": 0.05,
        "support_kind": "props",
        "support_spacing": 1.5,
        "support_start": 1.5,
        "featureless_start": round(0.42 * L, 2),
        "featureless_length": round(0.18 * L, 2),
        "station_spacing": 0.25,  # truth sections close to wherever the measured ones fall
        "debris": [
            {"s": round(0.28 * L, 2), "offset": 0.95, "length": 1.4, "width": 1.0, "height": 0.35, "roughness": 0.25},
            {"s": round(0.72 * L, 2), "offset": -0.95, "length": 1.2, "width": 0.9, "height": 0.30, "roughness": 0.2},
        ],
        "obstacles": [
            {"s": round(0.90 * L, 2), "offset": 0.0, "kind": "box", "length": 0.5, "width": 0.8, "height": 0.4}
        ],
    }


# ---------------------------------------------------------------------------------- the twins

#: Flipper arms raised 20 degrees while driving the roadway: level (0 rad) arms drag over floor bumps and debris,
#: and an arm held against the floor stalls its motor, which the slave board reports as an encoder fault.
FLIPPERS_RAISED = (0.35, 0.35, 0.35, 0.35)

_POSE_SLOTS = 19  # 16 (T_world_base row-major) + sim time + host ns + valid flag


def _world(world_map: dict):
    from ..hil_mocks.world import TunnelWorld
    from ..hil_mocks.world_config import WorldConfig

    return TunnelWorld(from_mapping(WorldConfig, world_map, source="demo world"))


def _parent_gone(ppid: int) -> bool:
    return os.getppid() != ppid


def _physics_main(world_map, seed, gt_path, pose, conn, stop, ppid) -> None:
    """Child process: the boards, CAN bus, motors and vehicle; publishes the true pose for the Kinect."""
    from ..hil_mocks.sim_config import SimConfig
    from ..hil_mocks.simulation import Simulation

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s twins: %(message)s")
    sim = None
    try:
        world = _world(world_map)
        sim = Simulation(SimConfig(), world=world, seed=seed, realtime=True, ground_truth_path=gt_path)
        sim.start()

        def publish() -> None:
            tr = sim.truth()
            if "x" not in tr:
                return
            from ..hil_mocks.groundtruth import matrix_from_quat

            T = np.eye(4)
            T[:3, :3] = matrix_from_quat(tr["qx"], tr["qy"], tr["qz"], tr["qw"])
            T[:3, 3] = (tr["x"], tr["y"], tr["z"])
            with pose.get_lock():
                pose[:16] = T.ravel().tolist()
                pose[16] = float(tr.get("t", sim.time))
                pose[17] = float(tr.get("host_time_ns", 0))
                pose[18] = 1.0

        publish()
        T0 = sim.vehicle.T_world_base
        conn.send(
            {
                "ok": True,
                "serial_port": sim.serial_port,
                "can_channel": sim.can_channel,
                "T_world_base": np.asarray(T0).tolist(),
                "centreline": world.route(0.25).tolist(),
                "truth": world.truth(),
                "tilt_bias": list(sim.vehicle.tilt_bias),  # (pitch, roll) rad the twin's tilt sensor reads high
            }
        )
        while not stop.wait(0.004):
            if _parent_gone(ppid) or not sim.running:
                break
            publish()
        if sim.error is not None:
            log.error("simulation stopped: %s", sim.error)
    except BaseException as err:  # reported to the parent as one line
        with contextlib.suppress(Exception):
            conn.send({"ok": False, "error": f"{type(err).__name__}: {err}"})
    finally:
        if sim is not None:
            sim.stop()


def _kinect_main(world_map, seed, T_base_kinect, color, color_scale, pose, conn, stop, ppid) -> None:
    """Child process: the simulated Kinect v2 rendering at the pose the physics process publishes."""
    from ..hil_mocks.kinect_server import KinectServer
    from ..hil_mocks.kinect_sim import KinectSim

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s kinect twin: %(message)s")
    with contextlib.suppress(OSError):
        # rendering is the only twin without a deadline (a real Kinect has its own hardware): on a
        # 2-core machine it must not starve the 1 kHz physics or the PC's 50 Hz heartbeat
        os.nice(10)
    server = None
    try:
        world = _world(world_map)
        renderer = KinectSim(world, T_base_kinect=np.asarray(T_base_kinect), seed=seed, color=color,
                             color_scale=color_scale)  # fmt: skip

        def pose_source() -> tuple[np.ndarray, float]:
            with pose.get_lock():
                vals = list(pose)
            if vals[18] != 1.0:
                raise RuntimeError("no pose from the physics twin yet")
            return np.asarray(vals[:16]).reshape(4, 4), vals[16]

        server = KinectServer(renderer, pose_source, pacing="wall", rate=30.0, listen="127.0.0.1:0")
        server.start()
        conn.send({"ok": True, "address": server.address})
        while not stop.wait(0.2):
            if _parent_gone(ppid):
                break
    except BaseException as err:
        with contextlib.suppress(Exception):
            conn.send({"ok": False, "error": f"{type(err).__name__}: {err}"})
    finally:
        if server is not None:
            server.stop()


class GroundTruthTail:
    """Reads new samples of a growing ``tunnelbot-groundtruth/1`` file: (host ns, T_world_base)."""

    def __init__(self, path: str | Path, every: int = 1) -> None:
        self.path = Path(path)
        self.every = max(1, int(every))
        self._offset = 0
        self._buf = b""
        self._cols: dict[str, int] | None = None
        self._n = 0

    def poll(self) -> list[tuple[int, np.ndarray]]:
        from ..hil_mocks.groundtruth import matrix_from_quat

        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            return []
        self._offset += len(data)
        self._buf += data
        lines = self._buf.split(b"\n")
        self._buf = lines.pop()
        out = []
        for raw in lines:
            line = raw.decode("utf-8", "replace").strip()
            if not line or line.startswith("#"):
                continue
            parts = line.split(",")
            if self._cols is None:
                self._cols = {name: i for i, name in enumerate(parts)}
                continue
            self._n += 1
            if self._n % self.every:
                continue
            c = self._cols
            try:
                t_ns = int(parts[c["host_time_ns"]])
                q = [float(parts[c[k]]) for k in ("qx", "qy", "qz", "qw")]
                T = np.eye(4)
                T[:3, :3] = matrix_from_quat(*q)
                T[:3, 3] = [float(parts[c[k]]) for k in ("x", "y", "z")]
            except (KeyError, ValueError, IndexError):
                continue
            if t_ns > 0:
                out.append((t_ns, T))
        return out


@dataclass
class Twins:
    """The twins of the whole robot in two child processes; a context manager.

    ``serial_port`` / ``can_channel`` / ``kinect_address`` are what a user would pass to
    ``tunnelbot scan``; ``T_world_base0`` is the vehicle's true start pose, ``centreline``
    the world's centre (N, 3) and ``truth`` the world truth (debris volumes, sections...).
    The children are started with ``multiprocessing``'s ``spawn`` (a clean interpreter, no
    forked threads), so a script using this needs the ``if __name__ == "__main__":`` guard.
    """

    world_map: dict
    seed: int = 1
    workdir: Path | None = None
    color: bool = True
    color_scale: float = 0.25
    start_timeout: float = 90.0
    serial_port: str = ""
    can_channel: str = ""
    kinect_address: str = ""
    T_world_base0: np.ndarray | None = None
    centreline: np.ndarray | None = None
    truth: dict = field(default_factory=dict)
    ground_truth_path: Path | None = None
    _procs: list = field(default_factory=list)
    _stop: Any = None

    def start(self) -> Twins:
        from .config import load_config

        ctx = mp.get_context("spawn")
        workdir = Path(self.workdir) if self.workdir is not None else Path.cwd()
        self.ground_truth_path = workdir / "groundtruth.gt.csv"
        pose = ctx.Array("d", _POSE_SLOTS, lock=True)
        self._stop = ctx.Event()
        T_bk = load_config().sensors.kinect.matrix().tolist()
        ppid = os.getpid()
        a_parent, a_child = ctx.Pipe(duplex=False)
        b_parent, b_child = ctx.Pipe(duplex=False)
        phys = ctx.Process(target=_physics_main, name="tunnelbot-twins-boards", daemon=True,
                           args=(self.world_map, self.seed, str(self.ground_truth_path), pose, b_child, self._stop,
                                 ppid))  # fmt: skip
        kin = ctx.Process(target=_kinect_main, name="tunnelbot-twins-kinect", daemon=True,
                          args=(self.world_map, self.seed, T_bk, self.color, self.color_scale, pose, a_child,
                                self._stop, ppid))  # fmt: skip
        self._procs = [phys, kin]
        for p in self._procs:
            p.start()
        try:
            boards = self._wait(b_parent, phys, "boards")
            kinect = self._wait(a_parent, kin, "Kinect")
        except BaseException:
            self.stop()
            raise
        self.serial_port = boards["serial_port"]
        self.can_channel = boards["can_channel"]
        self.T_world_base0 = np.asarray(boards["T_world_base"], dtype=float)
        self.centreline = np.asarray(boards["centreline"], dtype=float)
        self.truth = boards["truth"]
        self.tilt_bias = tuple(boards["tilt_bias"])
        self.kinect_address = kinect["address"]
        return self

    def _wait(self, conn, proc, what: str) -> dict:
        deadline = time.monotonic() + self.start_timeout
        while time.monotonic() < deadline:
            if conn.poll(0.1):
                msg = conn.recv()
                if not msg.get("ok"):
                    raise DemoError(f"twins: the simulated {what} did not start: {msg.get('error')}")
                return msg
            if not proc.is_alive():
                raise DemoError(f"twins: the simulated {what} process exited with code {proc.exitcode}")
        raise DemoError(f"twins: the simulated {what} did not start within {self.start_timeout:g} s")

    def stop(self) -> None:
        if self._stop is not None:
            self._stop.set()
        for p in self._procs:
            p.join(timeout=10.0)
            if p.is_alive():
                p.terminate()
                p.join(timeout=5.0)
        self._procs = []

    def __enter__(self) -> Twins:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def route(
        self,
        *,
        speed: float | None = 0.5,
        scan_spacing: float = 1.0,
        end_margin: float = 1.0,
        look_back_every: float | None = None,
    ):
        """The route along the centreline from abreast of the start pose, anchored at the true start pose."""
        from .route import route_from_centreline

        T = self.T_world_base0
        yaw = math.atan2(T[1, 0], T[0, 0])
        return route_from_centreline(
            self.centreline,
            start_xy_yaw=(float(T[0, 3]), float(T[1, 3]), yaw),
            start_z=float(T[2, 3]),
            spacing=0.5,
            end_margin=end_margin,
            name="demo roadway centreline",
            speed=speed,
            capture="stop-and-scan",
            scan_spacing=scan_spacing,
            flippers=FLIPPERS_RAISED,
            look_back_every=look_back_every,
        )


# ---------------------------------------------------------------------------------- the mission


def recon_config(frames_per_scan: int, look_back: bool = False) -> str:
    """The reconstruction settings of the demo (``tunnelbot reconstruct --config``). Depth is
    fused out to the Kinect's 4.5 m, because the walls and roof of a 4 m wide roadway come into
    the forward view only from about 3.5 m ahead; a surface is kept where one stop's frames saw
    it, since stop-and-scan sees much of the roadway from a single stop (open3d's default of 3
    observations drops it)."""
    keep = min(2, max(1, int(frames_per_scan)))
    return f"""\
# tunnelbot reconstruct --config: keys of recon.pipeline.ReconConfig
prior: odometry
fusion:
  depth_max: 4.5   # m: walls and roof of the roadway come into the forward view at 3.5-4.5 m
  weight_threshold: {keep:.1f}   # frames of one stop ({frames_per_scan} per scan); open3d's 3 drops what one stop saw
""" + (
        """registration:
  map_store_points: 480000   # keep what the forward frames saw behind the robot: the look-backs register to it
"""
        if look_back
        else ""
    )


@dataclass
class DemoResult:
    out: Path
    summary: dict
    timings: dict


def _match_debris(found: list[dict], truth: list[dict], radius: float = 0.8) -> list[dict]:
    """Pair measured floor objects with true debris piles by horizontal distance of their centres."""
    rows = []
    used: set[int] = set()
    for t in truth:
        c = t["centre"]
        best, bd = None, radius
        for i, o in enumerate(found):
            if i in used:
                continue
            oc = o.get("centre") or [math.nan, math.nan]
            d = math.hypot(oc[0] - c[0], oc[1] - c[1])
            if d < bd:
                best, bd = i, d
        row = {"s_m": t.get("s"), "true_volume_m3": t["volume_m3"], "measured_volume_m3": None, "error_percent": None}
        if best is not None:
            used.add(best)
            o = found[best]
            v = float(o["volume_m3"])
            row.update(measured_volume_m3=v, error_percent=100.0 * (v / t["volume_m3"] - 1.0), offset_m=bd)
            row.update(sigma_m3=o.get("volume_sigma_m3"), unseen_fraction=o.get("unseen_fraction"))
            row.update(filled_volume_m3=o.get("filled_volume_m3"))
            row.update(map_s_m=o.get("s"))  # along the map's axis, the report's s (0 where the robot started)
        rows.append(row)
    return rows


def _section_errors(sections: list[dict], truth: dict) -> dict:
    """Measured cross-section areas against the world's truth at the same stations."""
    from ..recon.report import truth_section

    rows = []
    for sec in sections:
        t = truth_section(truth, sec["centre"])
        if t is not None and t.get("area_m2"):
            rows.append((t["s"], 100.0 * (sec["area_m2"] / t["area_m2"] - 1.0), sec.get("coverage")))  # world s
    if not rows:
        return {"stations": 0, "median_abs_error_percent": None, "worst_error_percent": None, "worst_at_s_m": None}
    err = np.array([r[1] for r in rows])
    k = int(np.argmax(np.abs(err)))
    return {
        "stations": len(rows),
        "median_abs_error_percent": float(np.median(np.abs(err))),
        "worst_error_percent": float(err[k]),
        "worst_at_s_m": float(rows[k][0]),
        "per_station": [{"s_m": s, "area_error_percent": e, "coverage": c} for s, e, c in rows],
    }


def _tqdm(it, what: str):
    from tqdm import tqdm

    return tqdm(it, desc=what, unit="frame", file=sys.stderr, dynamic_ncols=True)


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise DemoError(f"--out {out}: exists and is not a directory")
    if (out / "recording").exists():
        raise DemoError(f"--out {out}: already holds a demo run (recording/); choose another directory or remove it")
    make_writable_dir(out, DemoError)


def run_demo(
    out: str | Path = "tunnelbot-demo",
    *,
    length: float = 24.0,
    seed: int = 1,
    speed: float = 0.5,
    scan_spacing: float = 0.5,
    frames_per_scan: int = 2,
    look_back: float | None = None,
    color_scale: float = 0.25,
    quiet: bool = False,
    progress: Callable[[str], None] | None = None,
    stream=sys.stderr,
) -> DemoResult:
    """Run the whole mission into ``out`` (see the module docstring); returns the summary."""
    from ..drivers.camera import open_camera
    from ..drivers.recon_input import open_recording
    from ..recon.pipeline import ReconConfig, reconstruct_input, write_outputs
    from ..recon.report import build_report
    from .capture import Capture, CaptureOptions, format_progress, open_writer
    from .commands_reconstruct import summary_lines
    from .config import load_config
    from .robot import Robot
    from .route import dump_route

    out = Path(out)
    world_map = demo_world(length, seed)  # bad input fails before anything is written
    _check_out(out)
    t_start = time.monotonic()
    timings: dict[str, float] = {}

    def say(text: str) -> None:
        if progress is not None:
            progress(text)
        elif not quiet:
            print(text, file=stream, flush=True)

    (out / "world.yaml").write_text(
        "# tunnelbot world file of this demo run (load with hil_mocks.world_config.load_world)\n"
        + yaml.safe_dump(world_map, sort_keys=False),
        encoding="utf-8",
    )
    config = load_config()
    rec = out / "recording"
    say(f"demo: {length:g} m roadway (seed {seed}): starting the twins (boards + CAN + simulated Kinect)")
    with Twins(world_map, seed=seed, workdir=out, color_scale=color_scale) as twins:
        timings["twins_start_s"] = time.monotonic() - t_start
        route = twins.route(speed=speed, scan_spacing=scan_spacing, look_back_every=look_back)
        dump_route(route, out / "route.yaml")
        say(
            f"demo: twins up (serial {twins.serial_port}, CAN {twins.can_channel}, Kinect {twins.kinect_address});"
            f" route {route.length:.1f} m, stop-and-scan every {scan_spacing:g} m at {speed:g} m/s"
            + (f", looking back every {look_back:g} m" if look_back else "")
        )
        # the twins' slave boards flag a flipper arm pressed by a floor bump as an encoder fault: the demo
        # clears up to three such faults (each an event in the recording and in demo.json) and drives on
        options = CaptureOptions.from_route(route, frames_per_scan=frames_per_scan, fault_retries=3)
        last = [0.0]

        def on_progress(p) -> None:
            now = time.monotonic()
            if now - last[0] >= 2.0 or p.phase == "done":
                last[0] = now
                say("scan: " + format_progress(p))

        t0 = time.monotonic()
        camera = open_camera(twins.kinect_address)
        robot = Robot(config, twins.serial_port)
        try:
            robot.start()
            camera.open()
            camera.start()
            truth = GroundTruthTail(twins.ground_truth_path, every=2)
            info = {"demo": {"length": length, "seed": seed}}
            writer = open_writer(
                rec, config=config, camera=camera, route=route, options=options, world_truth=twins.truth, info=info
            )
            with writer:
                cap = Capture(robot, camera, writer, route, options, truth_source=truth.poll, on_progress=on_progress)
                result = cap.run()
        finally:
            robot.close()
            camera.close()
        timings["capture_s"] = time.monotonic() - t0
    say(
        f"demo: captured {result.frames} frames at {result.stations} stops"
        + (f" ({result.look_backs} looking back)" if result.look_backs else "")
        + f", {result.distance_m:.1f} m driven"
        f" in {result.duration_s:.0f} s; {result.end_message}"
    )
    t0 = time.monotonic()
    say("demo: reconstructing with the wheel-odometry prior")
    recon_text = recon_config(frames_per_scan, bool(look_back))
    (out / "reconstruct.yaml").write_text(recon_text, encoding="utf-8")  # tunnelbot reconstruct --config redoes it
    recon_cfg = from_mapping(ReconConfig, yaml.safe_load(recon_text), source=str(out / "reconstruct.yaml"))
    inp = open_recording(rec)
    res, samples = reconstruct_input(inp, recon_cfg, progress=None if quiet else _tqdm)
    write_outputs(out, res, odometry=res.odometry, ground_truth=res.ground_truth, samples=samples, truth=inp.truth)
    if not quiet:
        for line in summary_lines(out, res.metrics, inp.extras.get("steering_efficiency")):
            print(line, file=stream)
    timings["reconstruct_s"] = time.monotonic() - t0
    _color_samples(rec, out / "samples")  # the report's figures want the colour of the sampled frames
    t0 = time.monotonic()
    say("demo: measuring and writing the report")
    report = build_report(out)
    if not quiet:
        print(f"report: {report}", file=stream)
    timings["report_s"] = time.monotonic() - t0
    timings["total_s"] = time.monotonic() - t_start
    summary = _summarise(out, result, twins.truth, timings, twins.tilt_bias)
    (out / "demo.json").write_text(json.dumps(summary, indent=1, default=float), encoding="utf-8")
    return DemoResult(out=out, summary=summary, timings=timings)


def _color_samples(rec: Path, samples: Path) -> None:
    """The colour images of the frames the reconstruction sampled (it keeps depth-sized colour only)."""
    import cv2

    from ..drivers.recording import RecordingReader

    want = set()
    for p in samples.glob("frame-*.depth.png"):
        with contextlib.suppress(ValueError):
            want.add(int(p.name.split(".")[0].split("-")[1]))
    if not want:
        return
    with RecordingReader(rec) as r:
        for frame, _pose, _cov in r.frames(ir=False):
            if frame.sequence in want and frame.color is not None:
                cv2.imwrite(str(samples / f"frame-{frame.sequence:06d}.color.jpg"), frame.color)


def _summarise(out: Path, result, truth: dict, timings: dict, tilt_bias: tuple[float, float] | None = None) -> dict:
    metrics = json.loads((out / "metrics.json").read_text())
    meas_path = out / "measurements.json"
    meas = json.loads(meas_path.read_text()) if meas_path.exists() else {}
    found = meas.get("floor_objects") or []
    debris = _match_debris(found, truth.get("debris", []))
    sections = _section_errors(meas.get("sections") or [], truth)
    odo = metrics.get("odometry") or {}
    return {
        "mission": {
            "route_length_m": result.route_length_m,
            "progress_m": result.progress_m,
            "distance_driven_m": result.distance_m,
            "completed": result.completed,
            "ended_by": result.ended_by,
            "end_message": result.end_message,
            "frames": result.frames,
            "stops": result.stations,
            "look_backs": result.look_backs,
            "safety_events": result.safety_events,
            "board_faults_cleared": result.faults_cleared,
            "link": result.link,
            "recording_bytes": result.bytes,
        },
        "accuracy": {
            "ate_rmse_m": metrics.get("ate_rmse_m"),
            "ate_max_m": metrics.get("ate_max_m"),
            "rpe_trans_m": metrics.get("rpe_trans_m"),
            "odometry_ate_rmse_m": odo.get("ate_rmse_m"),
            "survey": metrics.get("survey"),
            "levelling": metrics.get("levelling"),
            "odometry_survey": odo.get("survey"),
            "degenerate_frames": metrics.get("degenerate_frames"),
            "distance_m": metrics.get("distance_travelled_m"),
            "tilt_bias": metrics.get("tilt_bias"),
            "tilt_bias_true_rad": None if tilt_bias is None else list(tilt_bias),
            "pivot_turn": metrics.get("pivot_turn"),
            "pivot_turn_true": _true_pivot_turn(out),
        },
        "debris": debris,
        "sections": sections,
        "timings_s": timings,
        "files": sorted(p.name for p in out.iterdir()),
    }


def _true_pivot_turn(out: Path) -> dict | None:
    """The pivots' true turn per odometry turn: the twin's ground truth at the frames in place of
    the registered poses (what ``metrics["pivot_turn"]`` estimates). Over every pivot between two
    frames: the estimate leaves out those with a frame the geometry did not pin down."""
    from ..recon.pivots import pivot_turn_ratio
    from ..recon.trajectory import read_tum

    if not ((out / "odometry.tum").is_file() and (out / "groundtruth.tum").is_file()):
        return None
    turn = pivot_turn_ratio(read_tum(out / "odometry.tum"), read_tum(out / "groundtruth.tum"))
    return None if turn is None else turn.as_dict()


def _stop_counts(events: list[str]) -> str:
    counts: dict[str, int] = {}
    for e in events:
        parts = e.split()
        if len(parts) > 1 and parts[0] == "STOP":
            key = parts[1].rstrip(":")
            counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{k} x{n}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1])) or "none"


def _survey_lines(a: dict) -> list[str]:
    """The trajectory tied at the start station, as a surveyor reads it, and the wheels' beside it."""
    from ..recon.metrics import describe_survey

    out = []
    if (s := describe_survey(a.get("survey"))) is not None:
        out.append(f"  trajectory  tied at the start station: {s}")
    if (s := describe_survey(a.get("odometry_survey"))) is not None:
        out.append(f"  wheels      alone: {s}")
    return out


def format_summary(summary: dict, out: Path) -> str:
    """The demo's final summary as text."""
    from .capture import describe_link

    m, a, t = summary["mission"], summary["accuracy"], summary["timings_s"]

    def cm(x) -> str:
        return "-" if x is None else f"{100 * x:.1f} cm"

    lines = [
        f"demo finished in {t['total_s']:.0f} s (twins {t['twins_start_s']:.0f} s, capture {t['capture_s']:.0f} s,"
        f" reconstruction {t['reconstruct_s']:.0f} s, report {t['report_s']:.0f} s)",
        f"  mission     {m['distance_driven_m']:.1f} m driven of a {m['route_length_m']:.1f} m route,"
        f" {m['frames']} frames at {m['stops']} stops"
        + (f" ({m['look_backs']} looking back)" if m.get("look_backs") else "")
        + f"; {m['end_message']}",
        f"  safety      stops: {_stop_counts(m['safety_events'])}; {m['board_faults_cleared']} board fault(s) cleared",
        *([f"  link        {link}"] if (link := describe_link(m.get("link"))) else []),
        *_survey_lines(a),
        f"  aligned     ATE {cm(a['ate_rmse_m'])} RMSE (max {cm(a['ate_max_m'])}) over {a['distance_m'] or 0:.1f} m"
        f" after a fitted 6-DoF alignment; wheel odometry alone {cm(a['odometry_ate_rmse_m'])};"
        f" {a['degenerate_frames']} degenerate frame(s)",
    ]
    from ..recon.levelling import describe_levelling
    from ..recon.pivots import describe_pivot_turn
    from ..recon.tilt_bias import describe_tilt_bias

    tb, tb_true = describe_tilt_bias(a.get("tilt_bias")), a.get("tilt_bias_true_rad")
    if (lv := describe_levelling(a.get("levelling"))) is not None:
        true = "" if tb_true is None else f"; the twin's: {1e3 * tb_true[0]:+.1f}, {1e3 * tb_true[1]:+.1f} mrad"
        lines.append(f"  levelling   {lv}{true}")
    if tb is not None:
        true = "" if tb_true is None else f"; the twin's: {1e3 * tb_true[0]:+.1f}, {1e3 * tb_true[1]:+.1f} mrad"
        lines.append(f"  tilt        sensor bias {tb[0]}: {tb[1]}{true}")
    if (pt := describe_pivot_turn(a.get("pivot_turn"))) is not None:
        tt = a.get("pivot_turn_true")
        lines.append(f"  pivots      turned {pt}" + ("" if not tt else f"; the twin's: {tt['ratio']:.4f}"))
    for i, d in enumerate(summary["debris"]):
        if d["measured_volume_m3"] is None:
            lines.append(
                f"  debris {i + 1}    true {d['true_volume_m3']:.3f} m³ at world s={d['s_m']:.1f} m: not found"
            )
        else:
            lines.append(
                f"  debris {i + 1}    measured {d['measured_volume_m3']:.3f} m³, true {d['true_volume_m3']:.3f} m³"
                f" ({d['error_percent']:+.1f} %) at world s={d['s_m']:.1f} m"
                + (f" (report s={d['map_s_m']:.1f} m)" if d.get("map_s_m") is not None else "")
                + (
                    f", {100 * d['unseen_fraction']:.0f} % of its area unseen"
                    f" ({100 * d['filled_volume_m3'] / d['measured_volume_m3']:.0f} % of the volume filled in)"
                    if d.get("unseen_fraction") and d.get("filled_volume_m3") is not None and d["measured_volume_m3"]
                    else ""
                )
            )
    sec = summary.get("sections") or {}
    if sec.get("stations"):
        lines.append(
            f"  sections    {sec['stations']} stations against the truth: area error median"
            f" {sec['median_abs_error_percent']:.1f} %, worst {sec['worst_error_percent']:+.1f} %"
            f" at world s={sec['worst_at_s_m']:.1f} m"
        )
    lines.append(f"  report      {out / 'report.html'}")
    return "\n".join(lines)
