"""``replay://PATH`` — recorded frames played back as a camera.

Two kinds of PATH: a ``frame-N.{color,depth,pose}`` RGB-D directory (7-Scenes,
tsdf-fusion; read through :mod:`.rgbd_dataset`) and one of our recordings (read through
``drivers.recording.RecordingReader``, imported only when needed). A directory keeps its
own image size and intrinsics (7-Scenes is a 640x480 Kinect v1); frames carry the
dataset's ground-truth ``T_world_camera`` (or a simulated recording's truth); a
recording's odometry pose for the last frame is in ``ReplayCamera.last_odometry``.

``realtime=True`` paces frames by their device timestamps; by default frames come as
fast as they are read (what reconstruction wants).
"""

from __future__ import annotations

import dataclasses
import importlib
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .camera import (
    FREENECT2_TICK,
    Camera,
    CameraCalibration,
    CameraModel,
    EndOfStream,
    KinectFrame,
    calibration_T_depth_color,
    field_getter,
)
from .errors import DeviceNotFoundError, DriverError
from .rgbd_dataset import FrameDirectory

__all__ = ["ReplayCamera"]


def _is_frame_directory(p: Path) -> bool:
    return p.is_dir() and any(p.glob("frame-*.depth.png"))


def _calibration_from(obj: Any, source: str) -> CameraCalibration | None:
    """Best effort: a CameraCalibration, or anything with depth/color intrinsics attributes."""
    if obj is None:
        return None
    if isinstance(obj, CameraCalibration):
        return obj

    def model(m: Any) -> CameraModel | None:
        if m is None:
            return None
        get = field_getter(m)
        try:
            return CameraModel(
                width=int(get("width")),
                height=int(get("height")),
                fx=float(get("fx")),
                fy=float(get("fy")),
                cx=float(get("cx")),
                cy=float(get("cy")),
                **{k: float(get(k, 0.0) or 0.0) for k in ("k1", "k2", "p1", "p2", "k3")},
            )
        except (TypeError, ValueError):
            return None

    get = field_getter(obj)
    depth = model(get("depth"))
    if depth is None:
        return None
    T = calibration_T_depth_color(get)
    return CameraCalibration(
        depth=depth,
        color=model(get("color")),
        T_depth_color=None if T is None else np.asarray(T, dtype=float).reshape(4, 4),
        source=str(get("source", "") or source),
    )


class ReplayCamera(Camera):
    """Plays a dataset directory or a recording back through the camera interface."""

    def __init__(
        self,
        address: str,
        *,
        rest: str,
        query: dict[str, str] | None = None,
        realtime: bool = False,
        stride: int = 1,
        limit: int | None = None,
        frame_rate: float = 30.0,
    ) -> None:
        self.address = address
        self.path = Path(rest).expanduser()
        self.realtime = realtime
        self.stride = stride
        self.limit = limit
        self.frame_rate = frame_rate
        self._source: FrameDirectory | Any = None
        self._frames: Iterator[KinectFrame] | None = None
        self._calibration: CameraCalibration | None = None
        self._started = False
        self._t0: tuple[float, float] | None = None  # (first device time, host monotonic at start)
        #: (T_odom_base, 6x6 covariance) recorded with the last frame read from a recording
        self.last_odometry: tuple[np.ndarray | None, np.ndarray | None] = (None, None)

    def open(self) -> None:
        if self._source is not None:
            return
        if not self.path.exists():
            raise DeviceNotFoundError(
                f"{self.address}: no such file or directory; expected a frame-N RGB-D directory or a recording"
            )
        if _is_frame_directory(self.path):
            d = FrameDirectory(self.path, frame_rate=self.frame_rate, stride=self.stride, limit=self.limit)
            self._source = d
            self._calibration = CameraCalibration(
                depth=d.intrinsics,  # a distortion-free CameraModel
                color=d.intrinsics,
                T_depth_color=np.eye(4),
                source=f"{self.path}/camera-intrinsics.txt (color treated as registered to depth)",
            )
            self._frames = self._directory_frames(d)
            return
        try:
            recording = importlib.import_module(f"{__package__}.recording")
        except ImportError:
            raise DriverError(
                f"{self.address}: not a frame-N directory, and this build cannot read recordings"
                " (drivers.recording is missing)"
            ) from None
        reader = recording.RecordingReader(self.path)
        self._source = reader
        cal = getattr(reader, "calibration", None)
        self._calibration = _calibration_from(cal() if callable(cal) else cal, str(self.path))
        self._frames = self._recording_frames(reader)

    def _directory_frames(self, d: FrameDirectory) -> Iterator[KinectFrame]:
        for f in d:
            yield KinectFrame(
                depth=f.depth,
                ir=None,
                color=f.color,
                device_timestamp=round(f.timestamp / FREENECT2_TICK),
                sequence=f.index,
                host_time_ns=time.monotonic_ns(),
                timestamp_unit=FREENECT2_TICK,
                T_world_camera=f.T_world_camera,
            )

    def _recording_frames(self, reader: Any) -> Iterator[KinectFrame]:
        # frames() gives (frame, odometry T_odom_base, covariance): the odometry is NOT the
        # truth, so it stays out of T_world_base; it is kept in last_odometry instead.
        for count, (frame, pose, cov) in enumerate(reader.frames(every=max(1, self.stride))):
            if self.limit is not None and count >= self.limit:
                return
            self.last_odometry = (pose, cov)
            yield dataclasses.replace(frame, host_time_ns=time.monotonic_ns())

    def start(self) -> None:
        self.open()
        self._started = True

    def stop(self) -> None:
        self._started = False

    def close(self) -> None:
        self._started = False
        close = getattr(self._source, "close", None)
        if callable(close):
            close()
        self._source = None
        self._frames = None

    def read(self, timeout: float | None = 2.0) -> KinectFrame:
        if self._frames is None or not self._started:
            raise DriverError(f"{self.address}: camera is not started (use `with open_camera(...)` or call start())")
        try:
            frame = next(self._frames)
        except StopIteration:
            raise EndOfStream(f"{self.address}: end of the recorded frames") from None
        if self.realtime:
            now = time.monotonic()
            if self._t0 is None:
                self._t0 = (frame.device_time, now)
            due = self._t0[1] + (frame.device_time - self._t0[0])
            if due > now:
                time.sleep(due - now)
            frame = dataclasses.replace(frame, host_time_ns=time.monotonic_ns())
        return frame

    def __len__(self) -> int:
        return len(self._source) if isinstance(self._source, FrameDirectory) else 0

    @property
    def calibration(self) -> CameraCalibration:
        if self._calibration is None:
            if self._source is None:
                raise DriverError(f"{self.address}: calibration is known once the camera is open")
            raise DriverError(f"{self.address}: the recording stores no camera calibration")
        return self._calibration
