"""``tunnelbot reconstruct INPUT --out DIR``: registered trajectory, pose graph, TSDF map and metrics.

INPUT is a directory of ``frame-N.{depth,color,pose}`` files (its poses are taken as
ground truth, e.g. ../shared/data/7scenes-kitchen-a) or a recording made by capture
(wheel odometry for ``--prior odometry``, twins' truth for ATE/RPE). The output directory
layout is the one the report reads: map.ply, mesh.ply, trajectory*.tum, metrics.json,
samples/.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..recon.errors import InputDataError, ReconError
from ..typed_yaml import load_yaml
from .arguments import integer, number
from .robot_options import make_writable_dir

if TYPE_CHECKING:  # the reconstruction (numpy, scipy, open3d) loads when the command runs, not with the parser
    import numpy as np

    from ..recon.pipeline import RGBDFrame, Sensor
    from ..recon.trajectory import Trajectory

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


@dataclass
class _Source:
    """An input opened into plain recon data."""

    name: str
    sensor: Sensor
    frames: Callable[..., Iterable[RGBDFrame]]  # frames(fusion=False); fusion=True: undistorted depth, registered color
    count: int
    odometry: Trajectory | None
    odometry_covariances: np.ndarray | None
    ground_truth: Callable[[], Trajectory | None]
    truth: dict | None
    steering_efficiency: float | None = None  # the robot config's, when the input recorded it
    levelling: list = field(default_factory=list)  # recon.levelling.LevelStation of each levelling the robot applied
    odometry_gravity: bool = True  # the odometry's roll and pitch are a tilt sensor's (a user's TUM file: no)
    damage: Callable[[], dict] | None = None  # a recording's damaged chunks found while reading it


def _open_directory(
    path: Path, stride: int, limit: int | None, odometry_file: str | None = None, frame_rate: float = 30.0
) -> _Source:
    import numpy as np

    from ..drivers.rgbd_dataset import FrameDirectory
    from ..recon.pipeline import RGBDFrame, Sensor
    from ..recon.pointcloud import CameraIntrinsics
    from ..recon.trajectory import Trajectory, read_tum_with_covariance

    ds = FrameDirectory(path, stride=stride, limit=limit, frame_rate=frame_rate)
    odometry = covariances = None
    if odometry_file is not None:
        odometry, covariances = read_tum_with_covariance(odometry_file)
        times = np.array([ds.times[i] for i in ds.indices])
        slack = 0.5 / frame_rate
        t0, t1 = odometry.times[0], odometry.times[-1]
        if len(odometry) < 2 or times[0] < t0 - slack or times[-1] > t1 + slack:
            raise InputDataError(
                f"{odometry_file}: expected odometry over every frame, found {t0:.3f}-{t1:.3f} s where the frames"
                f" span {times[0]:.3f}-{times[-1]:.3f} s (frame number / {frame_rate:g} Hz, or the directory's"
                " timestamps.txt)"
            )
    T_base_camera = np.eye(4)
    if (extr := path / "T_base_camera.txt").exists():
        try:
            T_base_camera = np.loadtxt(extr).reshape(4, 4)
        except ValueError as err:
            raise InputDataError(f"{extr}: expected a 4x4 matrix (body from camera), found {err}") from None
    i = ds.intrinsics
    intr = CameraIntrinsics(width=i.width, height=i.height, fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy)
    truth: dict[int, tuple[float, np.ndarray]] = {}
    has_poses = ds.has_poses

    def frames(fusion: bool = False) -> Iterator[RGBDFrame]:  # the dataset's depth has no distortion to undo
        for f in ds:
            if has_poses:
                if f.T_world_camera is None:
                    raise InputDataError(
                        f"{path}: frame-{f.index:06d}.pose.txt missing (the first frame has a pose file)"
                    )
                truth[f.index] = (f.timestamp, f.T_world_camera)
            yield RGBDFrame(f.timestamp, f.depth, f.color, f.index)

    def ground_truth() -> Trajectory | None:
        if not truth:
            return None
        ks = sorted(truth)
        return Trajectory.from_lists([truth[k][0] for k in ks], [truth[k][1] for k in ks])

    return _Source(str(path), Sensor(intr, T_base_camera), frames, len(ds), odometry, covariances, ground_truth, None,
                   odometry_gravity=False)  # fmt: skip


def _open_recording(path: Path, stride: int, limit: int | None) -> _Source:
    import numpy as np

    from ..drivers.recording import RecordingReader
    from ..recon.kinect_geometry import DepthCamera, Registration, camera_from, undistort_normalized
    from ..recon.levelling import LevelStation
    from ..recon.pipeline import RGBDFrame, Sensor
    from ..recon.pointcloud import CameraIntrinsics, ray_table
    from ..recon.trajectory import Trajectory

    reader = RecordingReader(path)
    ci = reader.camera_info()
    if not ci.get("depth"):
        raise InputDataError(f"{path}: expected depth camera intrinsics in the recording, found none")
    d = ci["depth"]
    intr = CameraIntrinsics(
        width=int(d["width"]), height=int(d["height"]), fx=d["fx"], fy=d["fy"], cx=d["cx"], cy=d["cy"]
    )
    cam = camera_from(d, DepthCamera)

    def undistort(u, v):
        return undistort_normalized((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, cam)

    T_bk = reader.T_base_kinect
    sensor = Sensor(intr, np.eye(4) if T_bk is None else T_bk, ray_table(intr, undistort))
    odo = reader.odometry()
    odometry = Trajectory.from_lists(odo.t, odo.T) if len(odo) >= 2 else None
    truth_poses: dict[int, tuple[float, np.ndarray]] = {}

    registration = None
    if ci.get("color") and ci.get("T_depth_color") is not None:
        registration = Registration.from_calibration(ci)

    def frames(fusion: bool = False) -> Iterator[RGBDFrame]:
        """Raw frames for registration (the ray table undoes the lens); for fusion, which uses the
        pinhole model, the undistorted depth and the color registered onto it (libfreenect2's way)."""
        for k, (kf, _pose, _cov) in enumerate(reader.frames(every=stride, ir=False, color=fusion)):
            if limit is not None and k >= limit:
                return
            if kf.depth.shape != (intr.height, intr.width):
                raise InputDataError(
                    f"{path}: frame {kf.sequence}: expected {intr.width}x{intr.height} depth like the recorded"
                    f" intrinsics, found {kf.depth.shape[1]}x{kf.depth.shape[0]}"
                )
            if kf.T_world_base is not None:
                truth_poses[kf.sequence] = (kf.host_time, np.asarray(kf.T_world_base, dtype=float))
            depth, color = kf.depth, None
            if fusion and registration is not None:
                reg = registration.apply(kf.depth, kf.color)
                depth, color = reg.undistorted, reg.registered
            yield RGBDFrame(kf.host_time, depth, color, kf.sequence)

    def ground_truth() -> Trajectory | None:
        if not truth_poses:
            return None
        ks = sorted(truth_poses)
        return Trajectory.from_lists([truth_poses[k][0] for k in ks], [truth_poses[k][1] for k in ks])

    n = len(reader) // max(1, stride)
    world = reader.truth()
    world_truth = world.get("world") if world else None
    levelling = [LevelStation.from_dict(e) for e in reader.events() if e.get("kind") == "levelling"]
    return _Source(str(path), sensor, frames, min(n, limit or n), odometry, None, ground_truth, world_truth,
                   _steering_efficiency(reader.config_yaml()), levelling, damage=reader.damage_report)  # fmt: skip


def _steering_efficiency(config_yaml: str | None) -> float | None:
    """``geometry.steering_efficiency`` of a recorded robot config (None when absent or unreadable:
    the hint then says by how much to change it, not to what)."""
    import yaml

    try:
        v = (yaml.safe_load(config_yaml or "") or {}).get("geometry", {}).get("steering_efficiency")
    except (yaml.YAMLError, AttributeError):
        return None
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def open_input(
    path: str, stride: int = 1, limit: int | None = None, *, odometry: str | None = None, frame_rate: float = 30.0
) -> _Source:
    """A directory of frames (with the user's own odometry, a TUM file) or a recording, as plain
    reconstruction inputs."""
    p = Path(path)
    if not p.exists():
        raise InputDataError(f"{p}: expected a frame-N.* directory or a recording, found no such path")
    try:
        from ..drivers.recording import is_recording
    except ImportError:  # the recording module is optional in a partial install
        is_recording = None
    if is_recording is not None and is_recording(p):
        if odometry is not None:
            raise InputDataError(f"--odometry {odometry}: a recording carries its own odometry; --odometry is for"
                                 " frame-N directories")  # fmt: skip
        return _open_recording(p, stride, limit)
    if p.is_dir() and any(p.glob("frame-*.depth.png")):
        return _open_directory(p, stride, limit, odometry, frame_rate)
    raise InputDataError(f"{p}: expected frame-N.depth.png files or a recording (metadata.yaml + .mcap), found neither")


def _run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..recon.depth_filter import describe_depth_filter
    from ..recon.levelling import describe_levelling
    from ..recon.metrics import describe_survey
    from ..recon.pipeline import (
        ReconConfig,
        depth_preprocess,
        fuse_frames,
        reconstruct,
        truth_metrics,
        write_outputs,
    )
    from ..recon.pivots import describe_pivot_turn, steering_suggestion
    from ..recon.tilt_bias import describe_tilt_bias, tilt_mount_suggestion
    from .hints import word

    if args.stride < 1:
        raise InputDataError(f"--stride: expected an integer >= 1, found {args.stride}")
    if args.max_frames is not None and args.max_frames < 1:
        raise InputDataError(f"--max-frames: expected an integer >= 1, found {args.max_frames}")
    config = load_yaml(ReconConfig, args.config) if args.config else ReconConfig()
    if args.prior:
        config = replace(config, prior=args.prior)
    out = Path(args.out)
    # every input is read and checked before the output directory is made: nothing is written half
    src = open_input(args.input, args.stride, args.max_frames, odometry=args.odometry, frame_rate=args.frame_rate)
    make_writable_dir(out, ReconError)
    if config.prior == "odometry" and src.odometry is None:
        raise InputDataError(
            f"{src.name}: --prior odometry needs wheel odometry, but this input has none"
            " (use --prior constant-velocity or --prior none)"
        )
    n_samples = config.samples
    pick = set(np.linspace(0, max(0, src.count - 1), n_samples).astype(int).tolist()) if n_samples else set()
    samples: list[RGBDFrame] = []

    def first_pass() -> Iterable[RGBDFrame]:
        for k, f in enumerate(src.frames()):
            if k in pick:
                samples.append(f)
            yield f

    def progress(it: Iterable) -> Iterable:
        if args.quiet:
            return it
        from tqdm import tqdm

        return tqdm(it, total=src.count, desc="registering", unit="frame", file=sys.stderr, dynamic_ncols=True)

    result = reconstruct(
        first_pass,
        src.sensor,
        config,
        odometry=src.odometry,
        odometry_covariances=src.odometry_covariances,
        ground_truth=None,
        fuse=False,
        progress=progress,
        source=src.name,
        levelling=src.levelling,
        odometry_gravity=src.odometry_gravity,
    )
    gt = src.ground_truth()
    if gt is not None:
        result.metrics.update(truth_metrics(result.before, result.after, gt, result.odometry))
        if "ground_truth_not_compared" in result.metrics:
            why = result.metrics["ground_truth_not_compared"]
            log.warning("%s: not compared with the ground truth: %s", src.name, why)
        if "odometry_not_compared" in result.metrics:
            log.info("odometry not comparable with the ground truth: %s", result.metrics["odometry_not_compared"])
    if not args.no_fusion:
        used = result.config or config  # scene lengths scaled to the input (recon.scale)
        preprocess = depth_preprocess(used.depth_filter, src.sensor.intrinsics, "fusion")
        it = src.frames(fusion=True)
        if not args.quiet:
            from tqdm import tqdm

            it = tqdm(it, total=src.count, desc="fusing", unit="frame", file=sys.stderr, dynamic_ncols=True)
        result.fusion = fuse_frames(it, result.after, src.sensor, used, preprocess, source=src.name)
        result.metrics["depth_filter"]["fusion"] = preprocess is not None  # fused here, not by reconstruct()
    damage = src.damage() if src.damage is not None else None
    if damage and (damage["damaged_chunks"] or damage["missing_files"]):
        result.metrics["recording_damage"] = damage  # the reader warned once per chunk as it found them
        log.warning(
            "%s: reconstructed without %d frame(s) lost in %d damaged chunk(s)%s (listed in metrics.json)",
            src.name,
            damage["damaged_frames"],
            len(damage["damaged_chunks"]),
            f" and {len(damage['missing_files'])} missing file(s)" if damage["missing_files"] else "",
        )
    write_outputs(out, result, odometry=result.odometry, ground_truth=gt, samples=samples, truth=src.truth)
    if not args.no_report:
        from ..recon.report import build_report

        build_report(out)
    if not args.quiet:
        m = result.metrics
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
        print(line)
        # where each belongs in the robot's config, so the live odometry does not carry it
        for s in (tilt_mount_suggestion(m.get("tilt_bias")), steering_suggestion(m.get("pivot_turn"))):
            if s is not None:
                print(f"{out}: {word(s, steering_efficiency=src.steering_efficiency)}")
    if result.metrics.get("frames_outside_odometry"):
        log.warning(
            "%s: %d frame(s) outside the odometry's time span were left out (no prior to register them with)",
            src.name,
            result.metrics["frames_outside_odometry"],
        )
    return 0
