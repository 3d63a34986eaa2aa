"""``tunnelbot replay REC [--frames-out DIR] [--every N]``: what is in a recording, and its frames as PNGs.

The summary says how long the recording is, how many frames, which topics with how many
messages, whether odometry and ground truth are present, and — for a recording that was
not closed cleanly (killed capture, power loss, full disk) — what was recovered. Opening
such a recording rebuilds its index in place (docs/recording.md). Every chunk is checked
against its CRC: a damaged one is listed with the frames it held, and every other frame is
read and exported.

Exit status: 0 when everything recorded was read; 1 when a chunk was damaged or a listed
file is missing (recorded data was lost) — the summary and the export of everything else
are still complete, but a script must not take the recording for whole; 2 on bad input.

``--frames-out DIR`` writes the frames in the ``frame-N`` layout that ``replay://DIR`` and
``tunnelbot reconstruct DIR`` read: ``frame-000000.depth.png`` (16-bit, millimetres,
0 = invalid), ``frame-000000.color.jpg`` (or ``.png``), ``frame-000000.ir.png`` (16-bit
IR amplitude), ``frame-000000.pose.txt`` (true ``T_world_camera`` when the twins
recorded one), plus ``camera-intrinsics.txt`` and ``odometry.tum`` (the odometry pose of
each frame's depth camera, TUM ``t x y z qx qy qz qw``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from .arguments import integer
from .errors import RobotError

if TYPE_CHECKING:
    from ..drivers.recording import RecordingReader


class ReplayError(RobotError):
    """A replay argument or output location is wrong."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``replay`` command."""
    p = sub.add_parser(
        "replay",
        help="summarise a recording (recovering it if it was not closed) and export its frames as PNGs",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("recording", metavar="REC", help="recording directory written by `tunnelbot scan`/`demo`")
    p.add_argument("--frames-out", metavar="DIR", help="write the frames as PNG/JPEG files into DIR (created)")
    p.add_argument(
        "--every", metavar="N", type=integer(1, 10**9), default=1, help="export every N-th frame (default 1)"
    )
    p.add_argument(
        "--color-format", choices=("jpg", "png"), default="jpg", help="color file format for --frames-out (jpg)"
    )
    p.add_argument("--no-color", action="store_true", help="do not export color")
    p.add_argument("--no-ir", action="store_true", help="do not export IR")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_replay)


def _fmt_duration(s: float) -> str:
    m, sec = divmod(s, 60.0)
    return f"{int(m)} min {sec:.1f} s" if m >= 1 else f"{sec:.2f} s"


def _print_summary(s: dict, out) -> None:
    w = out.write
    w(f"recording {s['path']}\n")
    state = "closed cleanly" if s["closed_cleanly"] else "NOT closed cleanly (recovered)"
    w(f"  state      {state}\n")
    if s["recovered"]:
        prefix = "now" if s["recovered_now"] else "earlier"
        w(f"  recovery   ({prefix}) {s['recovered']['describe']}\n")
    files = s["files"]
    w(f"  size       {s['bytes'] / 1e6:.1f} MB in {len(files)} file(s), {s['messages']} messages\n")
    w(f"  duration   {_fmt_duration(s['duration_s'])}\n")
    rate = f", {s['frame_rate_hz']:.1f} Hz" if s["frame_rate_hz"] else ""
    w(f"  frames     {s['frames']} over {_fmt_duration(s['frame_span_s'])}{rate}\n")
    damage = s["damaged_chunks"]
    if damage or s["missing_files"]:
        n = s["damaged_frames"]
        lost = f"{n} of {s['frames_recorded']} frames lost" if n else "no frames lost"
        w(f"  DAMAGED    {len(damage)} chunk(s) failed their checks, {lost}; every other frame is intact\n")
        for d in damage:
            w(f"    {d['describe']}\n")
        for name in s["missing_files"]:
            w(f"    {name} is listed in metadata.yaml but missing: its messages are lost\n")
    for note in s["notes"]:
        w(f"  note       {note}\n")
    w(f"  odometry   {'yes' if s['odometry'] else 'no'} ({s['frame_poses']} frame poses)\n")
    w(f"  truth      {'yes' if s['truth'] else 'no'}\n")
    w(f"  config     {'yes' if s['config'] else 'no'}; calibration {'yes' if s['calibration'] else 'no'}\n")
    w(f"  events     {s['events']}\n")
    w("  topics\n")
    width = max((len(t) for t in s["topics"]), default=10)
    for topic, d in s["topics"].items():
        w(f"    {topic:<{width}}  {d['count']:>7}  {d['type']}\n")


def _export(reader: RecordingReader, out_dir: Path, every: int, color_fmt: str, color: bool, ir: bool) -> int:
    import cv2
    import numpy as np
    from scipy.spatial.transform import Rotation

    cal = reader.camera_info()
    T_base_kinect = reader.T_base_kinect
    depth_model = cal.get("depth")
    if depth_model:
        K = np.array(
            [[depth_model["fx"], 0.0, depth_model["cx"]], [0.0, depth_model["fy"], depth_model["cy"]], [0, 0, 1.0]]
        )
        np.savetxt(out_dir / "camera-intrinsics.txt", K, fmt="%.6f")
    odo_lines = []
    n = 0
    for i, (frame, pose, _cov) in enumerate(reader.frames(every=every, color=color, ir=ir)):
        stem = out_dir / f"frame-{i:06d}"
        mm = np.clip(np.rint(frame.depth), 0, 65535).astype(np.uint16)
        if not cv2.imwrite(f"{stem}.depth.png", mm):
            raise ReplayError(f"{out_dir}: could not write {stem.name}.depth.png (disk full or not writable?)")
        if frame.color is not None and color:
            cv2.imwrite(f"{stem}.color.{color_fmt}", frame.color)
        if frame.ir is not None and ir:
            cv2.imwrite(f"{stem}.ir.png", np.clip(np.rint(frame.ir), 0, 65535).astype(np.uint16))
        T_wc = frame.T_world_camera
        if T_wc is None and frame.T_world_base is not None and T_base_kinect is not None:
            T_wc = frame.T_world_base @ T_base_kinect
        if T_wc is not None:
            np.savetxt(f"{stem}.pose.txt", T_wc, fmt="%.9f")
        if pose is not None:
            T = pose @ T_base_kinect if T_base_kinect is not None else pose
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            odo_lines.append(" ".join(f"{v:.9f}" for v in (frame.host_time, *T[:3, 3], *q)))
        n += 1
    if odo_lines:
        (out_dir / "odometry.tum").write_text(
            "# t x y z qx qy qz qw (odometry T_odom_camera)\n" + "\n".join(odo_lines) + "\n"
        )
    return n


def _replay(args: argparse.Namespace) -> int:
    from ..drivers.recording import RecordingReader

    if args.every < 1:
        raise ReplayError(f"--every: expected a whole number >= 1, found {args.every}")
    out_dir = None
    if args.frames_out:
        out_dir = Path(args.frames_out)
        if out_dir.exists() and not out_dir.is_dir():
            raise ReplayError(f"--frames-out {out_dir}: exists and is not a directory")
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ReplayError(f"--frames-out {out_dir}: cannot create the directory ({err.strerror})") from None
        if any(out_dir.glob("frame-*.depth.png")):
            raise ReplayError(f"--frames-out {out_dir}: already holds frame-N files; expected an empty directory")
    with RecordingReader(args.recording) as reader:
        s = reader.summary()
        if args.json:
            json.dump(s, sys.stdout, indent=1, default=str)
            sys.stdout.write("\n")
        elif not args.quiet:
            _print_summary(s, sys.stdout)
        if out_dir is not None:
            n = _export(reader, out_dir, args.every, args.color_format, not args.no_color, not args.no_ir)
            if not args.quiet and not args.json:
                print(f"wrote {n} frames to {out_dir}")
    return 1 if s["damaged_chunks"] or s["missing_files"] else 0  # recorded data was lost: say so to scripts too
