"""The reconstruction's input: frames and the sensor in the project's units, and the depth filter hook.

Plain data, so that any reader (a recording, a frame-N directory, a user's own code) feeds the
pipeline: depth in millimetres (0 invalid), colour registered to it or None, timestamps in s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .depth_filter import DepthFilterConfig, DepthPreprocessor
from .errors import InputDataError
from .pointcloud import CameraIntrinsics, ray_table

__all__ = ["Preprocess", "RGBDFrame", "ReconInput", "Sensor", "depth_preprocess"]


Preprocess = Callable[[np.ndarray, "np.ndarray | None"], np.ndarray]
"""``preprocess(depth_mm, color) -> depth_mm``: depth filters plug in here, before the cloud."""


class _MillimetreFilter:
    """:class:`~.depth_filter.DepthPreprocessor` (metres) as a :data:`Preprocess` (millimetres), timed.

    ``use_color``: guide the MRF by the frame's colour. Only fusion frames carry colour
    registered to their depth (a recording's are registered for fusion; a frame directory's,
    such as 7-Scenes', need not be), so registration filters on depth alone.
    """

    def __init__(self, config: DepthFilterConfig, intrinsics: CameraIntrinsics, *, use_color: bool):
        i = intrinsics
        self.chain = DepthPreprocessor(i.fx, i.fy, i.cx, i.cy, config)
        self.use_color = use_color
        self.ms: list[float] = []

    def __call__(self, depth_mm: np.ndarray, color: np.ndarray | None) -> np.ndarray:
        t0 = time.perf_counter()
        if not self.use_color or (color is not None and color.shape[:2] != depth_mm.shape):
            color = None  # the MRF then weighs depth jumps alone
        out = self.chain(np.asarray(depth_mm, dtype=np.float32) * np.float32(0.001), color) * np.float32(1000.0)
        self.ms.append((time.perf_counter() - t0) * 1e3)
        return out


def depth_preprocess(config: DepthFilterConfig, intrinsics: CameraIntrinsics, stage: str) -> Preprocess | None:
    """The configured depth filter chain as a :data:`Preprocess` for ``stage`` ("registration" or
    "fusion"), or None when the config does not filter that stage."""
    if stage not in ("registration", "fusion"):
        raise ValueError(f"depth_preprocess: stage must be 'registration' or 'fusion', got {stage!r}")
    return _MillimetreFilter(config, intrinsics, use_color=stage == "fusion") if getattr(config, stage) else None


@dataclass(frozen=True)
class RGBDFrame:
    """One input frame in the project's units."""

    timestamp: float  # s
    depth: np.ndarray  # (H, W) float32 mm, 0 invalid
    color: np.ndarray | None = None  # (H, W, 3) uint8 BGR registered to depth, or None
    index: int = 0


@dataclass(frozen=True)
class Sensor:
    """The depth camera: intrinsics, where it sits on the body, and (optionally) undistorted rays."""

    intrinsics: CameraIntrinsics
    T_base_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    rays: np.ndarray | None = None  # (H, W, 3) z = 1 rays; pinhole when None

    def ray_table(self) -> np.ndarray:
        if self.rays is None:
            return ray_table(self.intrinsics)
        if self.rays.shape != (self.intrinsics.height, self.intrinsics.width, 3):
            raise InputDataError(
                f"ray table: expected ({self.intrinsics.height}, {self.intrinsics.width}, 3), found {self.rays.shape}"
            )
        return self.rays.astype(np.float32)


@dataclass
class ReconInput:
    """An input opened into plain data: what :func:`~.pipeline.reconstruct_input` needs from a reader.

    A recording, a frame-N directory or a user's own code makes one (``drivers.recon_input``
    opens the first two). ``frames(fusion=False)`` yields the frames to register;
    ``frames(fusion=True)`` those to fuse (a recording's undistorted depth with its colour
    registered to it). ``ground_truth()`` is read after the frames (a recording carries it beside
    them).
    """

    name: str
    sensor: Sensor
    frames: Callable[..., Iterable[RGBDFrame]]
    count: int
    odometry: Any = None  # Trajectory of T_odom_base, or None
    odometry_covariances: np.ndarray | None = None  # (N, 6, 6) cumulative pose covariances
    ground_truth: Callable[[], Any] = lambda: None  # () -> Trajectory | None
    truth: dict | None = None  # the world's truth (twins), written to truth.json
    levelling: list = field(default_factory=list)  # recon.levelling.LevelStation the robot applied
    odometry_gravity: bool = True  # the odometry's roll and pitch are a tilt sensor's (a dataset's: no)
    damage: Callable[[], dict] | None = None  # a recording's damaged chunks found while reading it
    extras: dict = field(default_factory=dict)  # what the reader knows that recon does not use (a robot config)
