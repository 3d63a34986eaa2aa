"""``tunnelbot scan --robot ADDR --kinect ADDR --route FILE --out REC``: drive a route and record scans.

Drives the waypoints of the route file (see ``robot/route.py``) with the safety supervisor
in the loop and records every Kinect frame with its odometry pose, the raw telemetry,
safety and link events, link health, the robot configuration and calibration into a
rosbag2/MCAP recording (``tunnelbot replay REC`` summarises it, ``tunnelbot reconstruct
REC`` maps it). Progress — distance, frames, disk, link health, safety — is shown on
stderr. The same command runs against the twins with the addresses ``tunnelbot sim``
prints.

Exit status: 0 when the route was completed or ended at an obstacle (a safety stop that
is part of the job: reported, with a last scan of the obstacle); 1 when another stop
(link lost, tilt, e-stop) or the route timeout ended it; 2 on an error, with the
recording so far closed cleanly (a full disk stops the capture before it fills).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .arguments import integer, number
from .errors import RobotError
from .robot_options import add_robot_options, config_from_args


class ScanError(RobotError):
    """A scan argument is wrong."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``scan`` command."""
    p = sub.add_parser(
        "scan",
        help="drive a route (YAML waypoints) and record Kinect scans with odometry into a rosbag2/MCAP recording",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    add_robot_options(p)
    p.add_argument("--kinect", metavar="ADDR", help="camera address (default: devices.kinect of the config)")
    p.add_argument("--route", metavar="FILE", required=True, help="route YAML: waypoints in metres, odometry frame")
    p.add_argument("--out", metavar="REC", required=True, help="recording directory to create (must not exist)")
    p.add_argument("--capture", choices=("continuous", "stop-and-scan"), help="override the route's capture mode")
    p.add_argument(
        "--spacing",
        metavar="M",
        type=number(0, 100, lo_open=True, unit="m"),
        help="override the route's stop-and-scan spacing",
    )
    p.add_argument(
        "--speed", metavar="M/S", type=number(0, 10, lo_open=True, unit="m/s"), help="override the route's cruise speed"
    )
    p.add_argument("--stride", metavar="N", type=integer(1, 100_000), help="continuous: record every N-th frame")
    p.add_argument(
        "--frames-per-scan", metavar="N", type=integer(1, 100), default=1, help="stop-and-scan frames per stop (1)"
    )
    p.add_argument(
        "--latency",
        metavar="S",
        type=number(0, 5, unit="s"),
        default=0.0,
        help="continuous: Kinect latency to subtract",
    )
    p.add_argument("--frame-clock", choices=("receive", "device"), default="receive",
                   help="continuous: stamp frames by receive time or by mapped device time (receive)")  # fmt: skip
    p.add_argument("--color", choices=("jpeg", "raw", "none"), default="jpeg",
                   help="color storage: jpeg (default, keeps up at 30 Hz), raw (exact bgr8), none")  # fmt: skip
    p.add_argument("--no-ir", action="store_true", help="do not record the IR image")
    p.add_argument(
        "--max-mb",
        metavar="MB",
        type=number(0, 1e9, lo_open=True, unit="MB"),
        help="stop cleanly before the recording passes MB",
    )
    p.add_argument("--reserve-mb", metavar="MB", type=number(0, 1e9, unit="MB"), default=256.0,
                   help="stop cleanly before free disk space drops below MB (default 256)")  # fmt: skip
    p.add_argument("--split-mb", metavar="MB", type=number(0, 1e9, lo_open=True, unit="MB"),
                   help="split into files REC_0.mcap, REC_1.mcap... of up to MB (ros2 bag --max-bag-size)")  # fmt: skip
    p.add_argument("--split-s", metavar="S", type=number(0, 1e7, lo_open=True, unit="s"),
                   help="split into files of up to S seconds (ros2 bag --max-bag-duration)")  # fmt: skip
    p.add_argument(
        "--frame-timeout",
        metavar="S",
        type=number(0, 3600, lo_open=True, unit="s"),
        default=10.0,
        help="camera silence that ends (10 s)",
    )
    p.add_argument(
        "--clear-faults",
        metavar="N",
        type=integer(0, 1000),
        default=0,
        help="clear up to N board-fault-only stops and drive on",
    )
    p.add_argument(
        "--world-truth", metavar="FILE", help="twins only: the world's truth JSON (debris volumes, sections) to record"
    )
    p.set_defaults(func=_scan)


def _progress_printer(quiet: bool):
    from .capture import format_progress

    tty = sys.stderr.isatty()
    last = [0.0]

    def show(p) -> None:
        if quiet:
            return
        line = format_progress(p)
        if tty:
            sys.stderr.write("\r\x1b[2K" + line)
            sys.stderr.flush()
            return
        now = time.monotonic()
        if now - last[0] >= 2.0 or p.phase in ("done", "aborted"):
            last[0] = now
            print(line, file=sys.stderr, flush=True)

    def end() -> None:
        if tty and not quiet:
            sys.stderr.write("\n")

    return show, end


def _world_truth(path: str) -> dict:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise ScanError(f"--world-truth {path}: cannot read it ({err.strerror or err})") from None
    except ValueError as err:
        raise ScanError(f"--world-truth {path}: expected JSON, found {err}") from None
    if not isinstance(data, dict) or not str(data.get("format", "")).startswith("tunnelbot-world-truth/"):
        raise ScanError(f"--world-truth {path}: expected a world truth object (format tunnelbot-world-truth/1)")
    return data


def _scan(args: argparse.Namespace) -> int:
    from ..drivers.camera import open_camera
    from ..drivers.recording import MIB, check_recording_path
    from .capture import Capture, CaptureOptions, describe_link, open_writer
    from .robot import Robot
    from .route import load_route

    route = load_route(args.route)
    route = route.with_options(capture=args.capture, scan_spacing=args.spacing, speed=args.speed, stride=args.stride)
    options = CaptureOptions.from_route(
        route,
        frames_per_scan=args.frames_per_scan,
        latency=args.latency,
        frame_clock=args.frame_clock,
        frame_timeout=args.frame_timeout,
        fault_retries=args.clear_faults,
    )
    config = config_from_args(args)
    if args.max_mb is not None and not args.max_mb > 0:
        raise ScanError(f"--max-mb: expected a positive size in MB, found {args.max_mb:g}")
    if not args.reserve_mb >= 0:
        raise ScanError(f"--reserve-mb: expected a size in MB >= 0, found {args.reserve_mb:g}")
    reserve = int(args.reserve_mb * MIB)
    max_bytes = None if args.max_mb is None else int(args.max_mb * MIB)
    world_truth = _world_truth(args.world_truth) if args.world_truth else None
    out = check_recording_path(args.out, reserve_bytes=reserve)  # before any device is touched
    camera = open_camera(args.kinect or config.devices.kinect)
    robot = Robot(config, config.devices.host_serial, handshake_timeout=args.timeout)
    show, end = _progress_printer(args.quiet)
    try:
        camera.open()  # first: it does not move anything
        camera.start()
        robot.start()
        robot.wait_for_telemetry()
        writer = open_writer(
            out,
            config=config,
            camera=camera,
            route=route,
            options=options,
            color=args.color,
            ir=not args.no_ir,
            max_bytes=max_bytes,
            reserve_bytes=reserve,
            world_truth=world_truth,
            split_bytes=None if args.split_mb is None else max(1, int(args.split_mb * MIB)),
            split_seconds=args.split_s,
        )
        with writer:
            result = Capture(robot, camera, writer, route, options, on_progress=show).run()
    finally:
        end()
        robot.close()
        camera.close()
    if not args.quiet:
        state = "completed" if result.completed else f"ended early ({result.ended_by})"
        print(
            f"{out}: {result.frames} frames"
            + (f" at {result.stations} stops" if result.mode == "stop-and-scan" else "")
            + (f" ({result.look_backs} looking back)" if result.look_backs else "")
            + f", {result.distance_m:.1f} m driven of a {result.route_length_m:.1f} m route, {state};"
            f" {result.bytes / 1e6:.1f} MB in {result.duration_s:.0f} s"
        )
        if not result.completed:
            print(f"  {result.end_message}")
        if result.frames_without_pose:
            print(f"  {result.frames_without_pose} frame(s) recorded without an odometry pose (telemetry late)")
        if (link := describe_link(result.link)) is not None:
            print(f"  {link}")
    return 0 if result.completed or result.ended_by == "obstacle" else 1
