"""The whole mission on the twins: generated roadway → drive and scan → reconstruct → report.

``run_demo(out_dir)`` (``tunnelbot demo``) does what a survey crew does, with every device
simulated and nothing else changed:

1. generates a roadway (:func:`robot.demo_twins.demo_world`): props in rows, two debris
   piles of known volume, a featureless stretch (smooth walls, no props: ICP cannot see
   motion along the axis there) and an obstacle on the centreline near the far end;
2. starts the twins (:class:`robot.demo_twins.Twins`) in two child processes: the boards
   (host board on a pty, three slaves on a CAN bus, motors, vehicle physics, ground truth)
   and the simulated Kinect that looks through the vehicle's true pose;
3. drives the route along the world's centreline with the safety supervisor in the loop,
   stop-and-scan every ``scan_spacing`` metres (:class:`~robot.capture.Capture`), and
   records a rosbag2/MCAP recording with the twins' ground truth; the obstacle stops the
   robot and ends the route there (reported), after a last scan of the obstacle;
4. reconstructs it with the wheel-odometry prior (``tunnelbot reconstruct --prior
   odometry``) and writes the report (``tunnelbot report``);
5. writes ``demo.json`` (:mod:`robot.demo_summary`): the mission (route, stops, safety
   events), trajectory accuracy (ATE of the reconstruction and of the raw odometry against
   ground truth) and debris volumes against the world's truth.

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
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..typed_yaml import from_mapping
from .demo_summary import summarise
from .demo_twins import GroundTruthTail, Twins, demo_world
from .errors import DemoError
from .robot_options import make_writable_dir

__all__ = ["DemoResult", "recon_config", "run_demo"]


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
    summary = summarise(out, result, twins.truth, timings, twins.tilt_bias)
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
