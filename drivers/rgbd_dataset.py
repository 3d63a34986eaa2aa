"""Readers for RGB-D datasets on disk in the common ``frame-N.{color,depth,pose}`` layout.

The 7-Scenes / tsdf-fusion layout (``frame-000000.color.jpg``, ``frame-000000.depth.png``
16-bit millimetres with 65535 invalid, ``frame-000000.pose.txt`` camera-to-world 4x4,
``camera-intrinsics.txt`` 3x3) is what ``replay://PATH`` and ``tunnelbot reconstruct DIR``
read. Frames come out as plain arrays in the project's units: depth float32 millimetres
with 0 = invalid (as libfreenect2 delivers it), color uint8 BGR as OpenCV reads it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .camera import CameraModel
from .errors import DriverError

__all__ = ["DatasetFrame", "FrameDirectory"]

_FRAME_RE = re.compile(r"^frame-(\d+)\.depth\.png$")


@dataclass(frozen=True)
class DatasetFrame:
    """One frame of a dataset: arrays plus the reference pose when the dataset has one."""

    index: int
    timestamp: float  # s: timestamps.txt, else the frame number over the frame rate
    depth: np.ndarray  # (H, W) float32 millimetres, 0 = invalid
    color: np.ndarray | None  # (H, W, 3) uint8 BGR
    T_world_camera: np.ndarray | None  # 4x4 float64 ground-truth pose


class FrameDirectory:
    """A directory of ``frame-N.*`` files, e.g. ``../shared/data/7scenes-kitchen-a``.

    Timestamps: a ``timestamps.txt`` in the directory (lines ``N t``: frame number, time in s)
    when there is one, else the frame number over ``frame_rate`` (the 7-Scenes Kinect ran at
    30 Hz), so a directory thinned to every other frame, or with frames missing, keeps its
    timing. ``stride`` reads every n-th frame.
    """

    def __init__(self, path: str | Path, *, frame_rate: float = 30.0, stride: int = 1, limit: int | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DriverError(f"{self.path}: expected a directory of frame-N.depth.png files, found no such directory")
        indices = sorted(int(m.group(1)) for p in self.path.iterdir() if (m := _FRAME_RE.match(p.name)))
        if not indices:
            raise DriverError(f"{self.path}: expected frame-N.depth.png files, found none")
        self.indices = indices[:: max(1, stride)]
        if limit is not None:
            self.indices = self.indices[:limit]
        if not (math.isfinite(frame_rate) and frame_rate > 0):
            raise DriverError(f"{self.path}: frame rate: expected a positive number of Hz, found {frame_rate}")
        self.frame_rate = frame_rate
        self.times = self._read_timestamps(indices)
        self.intrinsics = self._read_intrinsics()

    def _read_timestamps(self, indices: list[int]) -> dict[int, float]:
        """Frame number -> time (s): from ``timestamps.txt``, else number / frame rate."""
        f = self.path / "timestamps.txt"
        if not f.exists():
            return {i: i / self.frame_rate for i in indices}
        out: dict[int, float] = {}
        try:
            lines = f.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as err:
            raise DriverError(f"{f}: expected lines 'N t' (frame number, time in s), found {err}") from None
        for n, line in enumerate(lines, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.split()
            try:
                if len(parts) != 2:
                    raise ValueError
                i, ti = int(parts[0]), float(parts[1])
            except ValueError:
                raise DriverError(
                    f"{f}: line {n}: expected 'N t' (frame number, time in s), found {s[:40]!r}"
                ) from None
            if not math.isfinite(ti):
                raise DriverError(f"{f}: line {n}: expected a finite time in s, found {parts[1]!r}")
            out[i] = ti
        missing = [i for i in indices if i not in out]
        if missing:
            raise DriverError(f"{f}: expected a time for every frame, found none for frame-{missing[0]:06d}"
                              f" ({len(missing)} frame(s) without one)")  # fmt: skip
        ts = [out[i] for i in indices]
        bad = next((k for k in range(1, len(ts)) if ts[k] <= ts[k - 1]), None)
        if bad is not None:
            raise DriverError(f"{f}: expected times increasing with the frame number, found frame-{indices[bad]:06d}"
                              f" at {ts[bad]:.6f} s after {ts[bad - 1]:.6f} s")  # fmt: skip
        return out

    def _read_intrinsics(self) -> CameraModel:
        f = self.path / "camera-intrinsics.txt"
        first = self._depth_file(self.indices[0])
        depth = cv2.imread(str(first), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise DriverError(f"{first}: expected a 16-bit depth PNG, found an unreadable file")
        h, w = depth.shape[:2]
        if not f.exists():
            raise DriverError(f"{f}: expected the 3x3 camera matrix, found no such file")
        try:
            K = np.loadtxt(f).reshape(3, 3)
        except ValueError as err:
            raise DriverError(f"{f}: expected a 3x3 camera matrix, found {err}") from None
        return CameraModel(
            width=w, height=h, fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2])
        )

    def _depth_file(self, i: int) -> Path:
        return self.path / f"frame-{i:06d}.depth.png"

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def has_poses(self) -> bool:
        return (self.path / f"frame-{self.indices[0]:06d}.pose.txt").exists()

    def read(self, i: int) -> DatasetFrame:
        """Frame number ``i`` (the dataset's own index)."""
        depth_file = self._depth_file(i)
        raw = cv2.imread(str(depth_file), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            raise DriverError(f"{depth_file}: expected a 16-bit single-channel depth PNG, found an unreadable file")
        if raw.shape != (self.intrinsics.height, self.intrinsics.width):
            raise DriverError(
                f"{depth_file}: expected {self.intrinsics.width}x{self.intrinsics.height} like the first frame,"
                f" found {raw.shape[1]}x{raw.shape[0]}"
            )
        depth = raw.astype(np.float32)
        depth[raw == 65535] = 0.0
        color_file = self.path / f"frame-{i:06d}.color.jpg"
        if not color_file.exists():
            color_file = self.path / f"frame-{i:06d}.color.png"
        color = cv2.imread(str(color_file), cv2.IMREAD_COLOR) if color_file.exists() else None
        pose_file = self.path / f"frame-{i:06d}.pose.txt"
        pose = None
        if pose_file.exists():
            try:
                pose = np.loadtxt(pose_file).reshape(4, 4)
            except ValueError as err:
                raise DriverError(f"{pose_file}: expected a 4x4 matrix, found {err}") from None
        return DatasetFrame(i, self.times.get(i, i / self.frame_rate), depth, color, pose)

    def __iter__(self) -> Iterator[DatasetFrame]:
        for i in self.indices:
            yield self.read(i)
