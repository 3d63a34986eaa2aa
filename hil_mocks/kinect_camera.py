"""The Kinect v2's cameras as geometry: intrinsics with lens distortion, the shipped calibration, mounts.

Why apart from the renderer: which ray each pixel sees (the distortion inverted once per
intrinsics, shared by every renderer in the process) and the checks on a mount are the
sensor's geometry; :mod:`.kinect_sim` decides what those rays hit and how it looks.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import SimError

__all__ = [
    "DEFAULT_COLOR_INTRINSICS",
    "DEFAULT_DEPTH_INTRINSICS",
    "DEFAULT_T_DEPTH_COLOR",
    "Intrinsics",
    "check_T",
    "default_T_base_kinect",
    "ray_table",
    "rotate",
]


@dataclass(frozen=True, kw_only=True)
class Intrinsics:
    """Pinhole + Brown–Conrady distortion (OpenCV order k1 k2 p1 p2 k3); pixel centres at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    @classmethod
    def coerce(cls, obj: Any, where: str) -> Intrinsics:
        """From an Intrinsics, a mapping, or any object with these attributes (e.g. the robot config's)."""
        if isinstance(obj, Intrinsics):
            return obj
        out = {}
        for name in ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"):
            alt = {"width": "w", "height": "h"}.get(name)
            if isinstance(obj, Mapping):
                val = obj.get(name, obj.get(alt) if alt else None)
            else:
                val = getattr(obj, name, getattr(obj, alt, None) if alt else None)
            if val is None:
                if name in ("width", "height", "fx", "fy", "cx", "cy"):
                    raise SimError(f"kinect sim: {where} intrinsics lack {name!r}")
                val = 0.0
            out[name] = int(val) if name in ("width", "height") else float(val)
        return cls(**out)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> tuple[float, float, float, float, float]:
        return (self.k1, self.k2, self.p1, self.p2, self.k3)

    def scaled(self, s: float) -> Intrinsics:
        """The same camera sampled at ``s`` times the resolution."""
        return Intrinsics(width=round(self.width * s), height=round(self.height * s), fx=self.fx * s, fy=self.fy * s,
                          cx=(self.cx + 0.5) * s - 0.5, cy=(self.cy + 0.5) * s - 0.5, k1=self.k1, k2=self.k2,
                          p1=self.p1, p2=self.p2, k3=self.k3)  # fmt: skip

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised undistorted → normalised distorted coordinates."""
        r2 = x * x + y * y
        rad = 1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * rad + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
        yd = y * rad + self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
        return xd, yd

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Undistorted normalised (x, y) of every pixel, row-major (h*w,), and a validity mask.

        Inverts :meth:`distort` by fixed-point iteration (as OpenCV's undistortPoints) and
        keeps pixels whose re-distortion lands within 1e-3 px.
        """
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        xd = ((u - self.cx) / self.fx).ravel()
        yd = ((v - self.cy) / self.fy).ravel()
        x, y = xd.copy(), yd.copy()
        with np.errstate(all="ignore"):
            for _ in range(50):
                r2 = x * x + y * y
                rad = 1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
                dx = 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
                dy = self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
                xn = (xd - dx) / rad
                yn = (yd - dy) / rad
                step = np.nanmax(np.abs(xn - x) + np.abs(yn - y), initial=0.0)
                x, y = xn, yn
                if step < 1e-13:  # converged everywhere (non-converging pixels are rejected below)
                    break
        xr, yr = self.distort(x, y)
        err = np.hypot((xr - xd) * self.fx, (yr - yd) * self.fy)
        ok = np.isfinite(err) & (err < 1e-3)
        return x, y, ok


#: Depth camera of the shipped robot config (primary source, Table 1).
DEFAULT_DEPTH_INTRINSICS = Intrinsics(width=512, height=424, fx=364.785, fy=365.491, cx=257.812, cy=207.425,
                                      k1=-0.0410451, k2=0.271151, p1=0.0, p2=0.0, k3=-0.0874618)  # fmt: skip
#: Color camera of the shipped robot config (typical Kinect v2 values).
DEFAULT_COLOR_INTRINSICS = Intrinsics(width=1920, height=1080, fx=1081.37, fy=1081.37, cx=959.5, cy=539.5)


def _default_T_depth_color() -> np.ndarray:
    R = np.array([[0.99999980, -0.00035939, -0.00051254],
                  [0.00035967, 0.99999978, 0.00054950],
                  [0.00051235, -0.00054968, 0.99999972]])  # fmt: skip
    U, _, Vt = np.linalg.svd(R)
    T = np.eye(4)
    T[:3, :3] = U @ Vt
    T[:3, 3] = [0.02504, 0.00179, 0.00229]
    return T


#: Color-to-depth extrinsics of the shipped robot config (p_depth = R p_color + t).
DEFAULT_T_DEPTH_COLOR = _default_T_depth_color()


@functools.lru_cache(maxsize=8)
def ray_table(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel of ``intr`` (row-major): undistorted normalised x, y, the unit ray (N, 3) and validity; float32.

    The distortion inversion is the expensive part and is constant per intrinsics, so it is
    done once per process and shared by every renderer (arrays are read-only).
    """
    x, y, ok = intr.pixel_rays()
    x = np.where(ok, x, 0.0)
    y = np.where(ok, y, 0.0)
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
    d = np.column_stack([x * inv, y * inv, inv]).astype(np.float32)
    out = (x.astype(np.float32), y.astype(np.float32), d, ok)
    for a in out:
        a.setflags(write=False)
    return out


def rotate(d: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Directions (N, 3) float32 rotated by T's rotation.

    Not ``d @ R.T``: a transposed 3x3 sends numpy to multithreaded BLAS, which on a loaded
    2-core machine costs ~50x more than this single pass.
    """
    import cv2

    return cv2.transform(np.ascontiguousarray(d).reshape(-1, 1, 3), T[:3, :3].astype(np.float32)).reshape(-1, 3)


def check_T(T: Any, name: str) -> np.ndarray:
    a = np.asarray(T, dtype=float)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise SimError(f"kinect sim: {name} must be a finite 4x4 transform, got shape {a.shape}")
    if not np.allclose(a[:3, :3] @ a[:3, :3].T, np.eye(3), atol=1e-4) or not np.allclose(a[3], [0, 0, 0, 1]):
        raise SimError(f"kinect sim: {name} is not a rigid transform (rotation not orthonormal)")
    return a


def default_T_base_kinect() -> np.ndarray:
    """A level mount looking ahead: xyz (0.30, 0, 0.45), rpy (-pi/2, 0, -pi/2). The shipped config
    pitches it up 12° (roll -1.3614); :class:`~.simulation.Simulation` passes that mount in."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = [0.30, 0.0, 0.45]
    return T
