"""``tunnelbot demo [--out DIR] [--length M] [--seed N]``: the whole mission on the simulated robot.

Generates a roadway (props, debris piles, a featureless stretch, an obstacle on the
route), starts the twins (boards, CAN bus, simulated Kinect), drives the route with the
safety supervisor on, stop-and-scanning into a rosbag2/MCAP recording, reconstructs it
with the wheel-odometry prior, and writes the map, trajectories, report and metrics
(ATE against ground truth, debris volumes against truth) into DIR.
"""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` command."""
    p = sub.add_parser(
        "demo",
        help="the whole mission on the twins: drive + scan a generated roadway, reconstruct, report",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("--out", metavar="DIR", default="tunnelbot-demo", help="output directory (default ./tunnelbot-demo)")
    p.add_argument("--length", metavar="M", type=float, default=24.0, help="roadway length in m (default 24)")
    p.add_argument("--seed", metavar="N", type=int, default=1, help="world and twin seed (default 1)")
    p.add_argument("--speed", metavar="M/S", type=float, default=0.5, help="cruise speed (default 0.5 m/s)")
    p.add_argument("--spacing", metavar="M", type=float, default=0.5, help="stop-and-scan spacing (default 0.5 m)")
    p.add_argument("--frames-per-scan", metavar="N", type=int, default=2, help="frames recorded per stop (default 2)")
    p.add_argument(
        "--look-back",
        metavar="M",
        type=float,
        default=0.0,
        help="also pivot and scan behind every M m (from 6 m in), to see the far sides of debris piles"
        " (default 0: never; see the README for what it does to the volumes)",
    )
    p.add_argument(
        "--color-scale",
        metavar="F",
        type=float,
        default=0.25,
        help="simulated colour camera render scale, 0.05-1 (default 0.25: 480x270 upsampled to 1080p)",
    )
    p.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    from .demo import DemoError, format_summary, run_demo

    if args.seed < 0:
        raise DemoError(f"--seed: expected a whole number >= 0, found {args.seed}")
    if not 0.05 <= args.speed <= 0.8:
        raise DemoError(f"--speed: expected 0.05 to 0.8 m/s (the robot's limit), found {args.speed:g}")
    if not 0.3 <= args.spacing <= 10:
        raise DemoError(f"--spacing: expected 0.3 to 10 m between scans, found {args.spacing:g}")
    if not 1 <= args.frames_per_scan <= 10:
        raise DemoError(f"--frames-per-scan: expected 1 to 10, found {args.frames_per_scan}")
    if args.look_back != 0 and not 0.5 <= args.look_back <= 1000:
        raise DemoError(f"--look-back: expected 0 (never) or 0.5 to 1000 m between looks, found {args.look_back:g}")
    if not 0.05 <= args.color_scale <= 1.0:
        raise DemoError(f"--color-scale: expected 0.05 to 1, found {args.color_scale:g}")
    res = run_demo(
        args.out,
        length=args.length,
        seed=args.seed,
        speed=args.speed,
        scan_spacing=args.spacing,
        frames_per_scan=args.frames_per_scan,
        look_back=args.look_back or None,
        color_scale=args.color_scale,
        quiet=args.quiet,
    )
    if not args.quiet:
        print(format_summary(res.summary, res.out), file=sys.stdout)
    return 0
