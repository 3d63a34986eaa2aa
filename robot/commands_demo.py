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

from .arguments import integer, number


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` command."""
    p = sub.add_parser(
        "demo",
        help="the whole mission on the twins: drive + scan a generated roadway, reconstruct, report",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("--out", metavar="DIR", default="tunnelbot-demo", help="output directory (default ./tunnelbot-demo)")
    p.add_argument(
        "--length", metavar="M", type=number(8, 500, unit="m"), default=24.0, help="roadway length in m (default 24)"
    )
    p.add_argument("--seed", metavar="N", type=integer(0, 2**32 - 1), default=1, help="world and twin seed (default 1)")
    p.add_argument(
        "--speed", metavar="M/S", type=number(0.05, 0.8, unit="m/s"), default=0.5, help="cruise speed (default 0.5 m/s)"
    )
    p.add_argument(
        "--spacing",
        metavar="M",
        type=number(0.3, 10, unit="m"),
        default=0.5,
        help="stop-and-scan spacing (default 0.5 m)",
    )
    p.add_argument(
        "--frames-per-scan", metavar="N", type=integer(1, 10), default=2, help="frames recorded per stop (default 2)"
    )
    p.add_argument(
        "--look-back",
        metavar="M",
        type=number(0, 1000, unit="m"),
        default=0.0,
        help="also pivot and scan behind every M m (from 6 m in), to see the far sides of debris piles"
        " (default 0: never; see the README for what it does to the volumes)",
    )
    p.add_argument(
        "--color-scale",
        metavar="F",
        type=number(0.05, 1.0),
        default=0.25,
        help="simulated colour camera render scale, 0.05-1 (default 0.25: 480x270 upsampled to 1080p)",
    )
    p.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo
    from .demo_summary import format_summary
    from .errors import DemoError

    if 0 < args.look_back < 0.5:
        raise DemoError(f"--look-back: expected 0 (never) or 0.5 to 1000 m between looks, found {args.look_back:g}")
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
