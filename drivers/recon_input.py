"""Open an input — a recording, a frame-N directory — into recon's plain data (``recon.frames.ReconInput``).

A driver's job: the command line, the demo, the benches and a cluster task all open inputs
here and call the same ``recon.pipeline.reconstruct_input``. recon imports nothing of ours, so
the arrow points from here to it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..recon.errors import InputDataError
from ..recon.frames import ReconInput, RGBDFrame, Sensor
from ..recon.levelling import LevelStation
from ..recon.pointcloud import CameraIntrinsics, ray_table
from ..recon.trajectory import Trajectory, read_tum_with_covariance

__all__ = ["open_frame_directory", "open_recon_input", "open_recording"]


def open_frame_directory(
    path: Path, stride: int = 1, limit: int | None = None, odometry_file: str | None = None, frame_rate: float = 30.0
) -> ReconInput:
    """A frame-N directory (and a user's own odometry of its camera, a TUM file) as recon's plain data."""

    from .rgbd_dataset import FrameDirectory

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

    return ReconInput(name=str(path), sensor=Sensor(intr, T_base_camera), frames=frames, count=len(ds),
                      odometry=odometry, odometry_covariances=covariances, ground_truth=ground_truth,
                      odometry_gravity=False)  # fmt: skip


def open_recording(path: Path, stride: int = 1, limit: int | None = None) -> ReconInput:
    """A recording as recon's plain data: raw depth to register, undistorted depth and registered colour
    to fuse, the wheel odometry, the levelling spins the robot applied, the twins' truth if any."""
    from ..recon.kinect_geometry import DepthCamera, Registration, camera_from, undistort_normalized
    from .recording import RecordingReader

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
    return ReconInput(name=str(path), sensor=sensor, frames=frames, count=min(n, limit or n), odometry=odometry,
                      ground_truth=ground_truth, truth=world_truth, levelling=levelling, damage=reader.damage_report,
                      extras={"steering_efficiency": _steering_efficiency(reader.config_yaml())})  # fmt: skip


def _steering_efficiency(config_yaml: str | None) -> float | None:
    """``geometry.steering_efficiency`` of a recorded robot config (None when absent or unreadable:
    the hint then says by how much to change it, not to what)."""
    import yaml

    try:
        v = (yaml.safe_load(config_yaml or "") or {}).get("geometry", {}).get("steering_efficiency")
    except (yaml.YAMLError, AttributeError):
        return None
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def open_recon_input(
    path: str, stride: int = 1, limit: int | None = None, *, odometry: str | None = None, frame_rate: float = 30.0
) -> ReconInput:
    """A directory of frames (with the user's own odometry, a TUM file) or a recording, as plain
    reconstruction inputs."""
    p = Path(path)
    if not p.exists():
        raise InputDataError(f"{p}: expected a frame-N.* directory or a recording, found no such path")
    from .recording import is_recording

    if is_recording(p):
        if odometry is not None:
            raise InputDataError(f"--odometry {odometry}: a recording carries its own odometry; --odometry is for"
                                 " frame-N directories")  # fmt: skip
        return open_recording(p, stride, limit)
    if p.is_dir() and any(p.glob("frame-*.depth.png")):
        return open_frame_directory(p, stride, limit, odometry, frame_rate)
    raise InputDataError(f"{p}: expected frame-N.depth.png files or a recording (metadata.yaml + .mcap), found neither")
