"""``tunnelbot report RECON_DIR``: the inspection report (HTML + figures) of a reconstruction."""

from __future__ import annotations

import argparse

from .arguments import number, vector3


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``report`` command."""
    p = sub.add_parser(
        "report",
        help="measure a reconstruction (sections, debris volumes, clearance) and write report.html with figures",
    )
    p.add_argument("recon_dir", metavar="RECON_DIR", help="a reconstruction output directory (map.ply, trajectory.tum)")
    p.add_argument("--out", metavar="DIR", help="write report.html and figures/ here (default: RECON_DIR)")
    p.add_argument(
        "--spacing",
        type=number(0, 1000, lo_open=True, unit="m"),
        default=1.0,
        help="cross-section spacing along the axis, m (default 1)",
    )
    p.add_argument(
        "--up",
        type=vector3(),
        default=(0.0, 0.0, 1.0),
        help="the map's up direction as x,y,z (default 0,0,1: REP-103 world)",
    )
    p.add_argument(
        "--corridor",
        type=number(0, 100, lo_open=True, unit="m"),
        default=1.0,
        help="driving corridor width for clearance, m (default 1)",
    )
    p.set_defaults(func=_report)


def _report(args: argparse.Namespace) -> int:
    from ..recon.measure import MeasureConfig
    from ..recon.report import build_report

    cfg = MeasureConfig(up=args.up, section_spacing=args.spacing, corridor_width=args.corridor)
    path = build_report(args.recon_dir, out_dir=args.out, config=cfg)
    if not args.quiet:
        print(f"report: {path}")
    return 0
