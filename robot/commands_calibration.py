"""``tunnelbot calibration import-kinect2 DIR [--config FILE] [--out FILE]``."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``calibration`` command group."""
    p = sub.add_parser("calibration", help="import camera calibrations into the robot configuration")
    csub = p.add_subparsers(dest="calibration_command", metavar="ACTION")
    csub.required = True
    imp = csub.add_parser(
        "import-kinect2",
        help="read an iai_kinect2 calibration directory (calib_color/ir/pose/depth.yaml) into kinect_calibration",
        description=(
            "Reads the OpenCV YAML files kinect2_calibration writes (one directory per sensor serial), converts"
            " calib_pose's IR->color extrinsics into the config's color->depth R_depth_color/t_depth_color and"
            " depthShift (mm) into depth_shift (m), validates the result and writes the whole config."
        ),
    )
    imp.add_argument("directory", metavar="DIR", help="e.g. kinect2_bridge/data/196605135147")
    imp.add_argument("--config", metavar="FILE", help="config to start from (default: the shipped one)")
    imp.add_argument("--out", metavar="FILE", help="write the new config here (default: standard output)")
    imp.set_defaults(func=_import_kinect2)


def _import_kinect2(args: argparse.Namespace) -> int:
    import numpy as np

    from .calibration_import import CalibrationImportError, import_kinect2

    cfg, text, cal = import_kinect2(args.directory, args.config)
    if args.out:
        out = Path(args.out)
        if out.is_dir():
            raise CalibrationImportError(f"--out {out}: is a directory; give a file name")
        try:
            # write beside the target and rename: a failure never leaves half a config
            fd, tmp = tempfile.mkstemp(dir=out.parent if str(out.parent) else ".", prefix=f".{out.name}.")
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            os.replace(tmp, out)
        except OSError as err:
            raise CalibrationImportError(f"--out {out}: cannot write ({err.strerror})") from None
    else:
        sys.stdout.write(text)
    if not args.quiet:
        k = cfg.kinect_calibration
        t = np.asarray(k.t_depth_color)
        print(
            f"imported {cal.directory}: depth fx {k.depth.fx:.2f} cx {k.depth.cx:.2f}, color fx {k.color.fx:.2f},"
            f" baseline {np.linalg.norm(t) * 1000:.1f} mm, depth_shift {k.depth_shift * 1000:+.2f} mm"
            + (f" -> {args.out}" if args.out else ""),
            file=sys.stderr,
        )
    return 0
