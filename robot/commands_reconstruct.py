"""``tunnelbot reconstruct INPUT --out DIR``: registered trajectory, pose graph, TSDF map and metrics.

INPUT is a directory of ``frame-N.{depth,color,pose}`` files (its poses are taken as
ground truth, e.g. a 7-Scenes sequence; ``--odometry FILE.tum`` adds your own odometry) or a
recording made by capture (its wheel odometry is the prior, its twins' truth the reference).
The input is opened by ``drivers.recon_input`` and reconstructed by the library call
``recon.pipeline.reconstruct_input``; this module only parses the options and words the
summary. The output directory layout is the one the report reads: map.ply, mesh.ply,
trajectory*.tum, metrics.json, samples/.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

from ..recon.errors import InputDataError, ReconError
from ..typed_yaml import load_yaml
from .arguments import integer, number
from .robot_options import make_writable_dir

log = logging.getLogger(__name__)

PRIORS = ("auto", "odometry", "constant-velocity", "none")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reconstruct`` command."""
    p = sub.add_parser(
        "reconstruct",
        help="register RGB-D frames (seeded by odometry), optimise, fuse a TSDF map; write PLY/TUM/metrics",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("input", metavar="INPUT", help="frame-N.* directory or recording")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument(
        "--prior",
        choices=PRIORS,
        default=None,
        help="motion prior (default auto: the input's wheel odometry when it has one, else constant velocity)",
    )
    p.add_argument("--config", metavar="FILE", help="reconstruction YAML (keys of ReconConfig)")
    p.add_argument("--stride", type=integer(1, 100_000), default=1, metavar="N", help="use every N-th frame")
    p.add_argument("--max-frames", type=integer(1, 10**9), default=None, metavar="N", help="stop after N frames")
    p.add_argument(
        "--odometry",
        metavar="FILE.tum",
        help="frame-N directory: your own odometry of the camera (TUM 't x y z qx qy qz qw', optionally + 6"
        " variances or a 6x6 covariance per line), matched to the frames by time",
    )
    p.add_argument(
        "--frame-rate",
        type=number(0, 10_000, lo_open=True, unit="Hz"),
        default=30.0,
        metavar="HZ",
        help="frame-N directory without timestamps.txt: frame N is at N / HZ s (default 30)",
    )
    p.add_argument("--no-fusion", action="store_true", help="trajectory and metrics only (no TSDF map/mesh)")
    p.add_argument("--no-report", action="store_true", help="skip the report (tunnelbot report DIR writes it later)")
    p.set_defaults(func=_run)


def summary_lines(out: Path, m: dict, steering_efficiency: float | None = None) -> list[str]:
    """What ``reconstruct`` prints: one summary line, then where each suggestion belongs in the robot's config."""
    from ..recon.depth_filter import describe_depth_filter
    from ..recon.levelling import describe_levelling
    from ..recon.metrics import describe_survey
    from ..recon.pivots import describe_pivot_turn, steering_suggestion
    from ..recon.tilt_bias import describe_tilt_bias, tilt_mount_suggestion
    from .hints import word

    line = f"{out}: {m['frames']} frames, prior {m['prior']}, {m['distance_travelled_m']:.2f} m"
    if (sc := m.get("scale")) and sc.get("scene_range_m"):
        line += f", scene {sc['scene_range_m']:.2f} m deep (lengths x{sc['factor']:.2f})"
    if (survey := describe_survey(m.get("survey"))) is not None:
        line += f", tied at the start: {survey}"
        odo = describe_survey((m.get("odometry") or {}).get("survey"))
        if odo is not None:
            line += f" (wheel odometry alone: {odo.split(';')[0]})"
    if "ate_rmse_m" in m:
        line += f", aligned ATE {m['ate_rmse_m'] * 100:.2f} cm, RPE {m['rpe_trans_m'] * 1000:.1f} mm"
    t = m["timing"]
    line += f", registration {t['registration_median_ms']:.1f} ms/frame (median)"
    line += f", {m['degenerate_frames']} degenerate, {m['loop_closures']} loop closures"
    dfd = describe_depth_filter(m.get("depth_filter"))
    if dfd is not None:
        line += f", depth filter {dfd}"
    if (lv := describe_levelling(m.get("levelling"))) is not None:
        line += f", {lv}"
    tb = describe_tilt_bias(m.get("tilt_bias"))
    if tb is not None and m["tilt_bias"]["status"] == "removed":
        line += f", tilt bias {tb[1]} {tb[0]}"
    pt = describe_pivot_turn(m.get("pivot_turn"))
    if pt is not None:
        line += f", pivots turned {pt}"
    out_lines = [line]
    # where each belongs in the robot's config, so the live odometry does not carry it
    for s in (tilt_mount_suggestion(m.get("tilt_bias")), steering_suggestion(m.get("pivot_turn"))):
        if s is not None:
            out_lines.append(f"{out}: {word(s, steering_efficiency=steering_efficiency)}")
    return out_lines


def _run(args: argparse.Namespace) -> int:
    from ..drivers.recon_input import open_recon_input
    from ..recon.pipeline import ReconConfig, reconstruct_input, write_outputs

    config = load_yaml(ReconConfig, args.config) if args.config else ReconConfig()
    if args.prior:
        config = replace(config, prior=args.prior)
    out = Path(args.out)
    # every input is read and checked before the output directory is made: nothing is written half
    src = open_recon_input(args.input, args.stride, args.max_frames, odometry=args.odometry,
                           frame_rate=args.frame_rate)  # fmt: skip
    if config.prior == "odometry" and src.odometry is None:
        raise InputDataError(
            f"{src.name}: --prior odometry needs wheel odometry, but this input has none"
            " (use --prior constant-velocity or --prior none)"
        )
    make_writable_dir(out, ReconError)

    def progress(it: Iterable, what: str) -> Iterable:
        if args.quiet:
            return it
        from tqdm import tqdm

        return tqdm(it, total=src.count, desc=what, unit="frame", file=sys.stderr, dynamic_ncols=True)

    result, samples = reconstruct_input(src, config, fuse=not args.no_fusion, progress=progress)
    write_outputs(out, result, odometry=result.odometry, ground_truth=result.ground_truth, samples=samples,
                  truth=src.truth)  # fmt: skip
    if not args.no_report:
        from ..recon.report import build_report

        build_report(out)
    if not args.quiet:
        for line in summary_lines(out, result.metrics, src.extras.get("steering_efficiency")):
            print(line)
    return 0
