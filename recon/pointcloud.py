"""Depth images to point clouds with normals, and voxel downsampling.

Rays come from a per-pixel table so a real lens model plugs in: the Kinect calibration
(undistortion) computes the table once and every frame is one multiply. Normals come from
the organised pixel grid (central differences of neighbouring points), which costs a few
milliseconds per frame where a k-d-tree normal estimate costs tens.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import InputDataError

__all__ = [
    "CameraIntrinsics",
    "Cloud",
    "CloudConfig",
    "depth_to_cloud",
    "depth_to_points",
    "fill_pinholes",
    "ray_table",
    "voxel_downsample",
]

Undistort = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, kw_only=True)
class CameraIntrinsics:
    """Pinhole depth-camera parameters (pixels) and image size."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def ray_table(intr: CameraIntrinsics, undistort: Undistort | None = None) -> np.ndarray:
    """(H, W, 3) float32 rays with z = 1, so ``depth_m * ray`` is the point in the optical frame.

    ``undistort(u, v) -> (x, y)`` maps pixel coordinates to undistorted normalised image
    coordinates (the KINECT calibration provides one); without it the pinhole model is used.
    """
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    if undistort is None:
        x, y = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    else:
        x, y = undistort(u, v)
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if x.shape != u.shape or y.shape != u.shape:
            raise InputDataError(f"undistort: expected two ({intr.height}, {intr.width}) arrays, found {x.shape}")
    return np.stack([x, y, np.ones_like(x)], -1).astype(np.float32)


@dataclass(frozen=True, kw_only=True)
class CloudConfig:
    """How a depth image becomes the cloud registration uses."""

    pixel_stride: int = field(
        default=2, metadata={"ge": 1, "le": 16, "doc": "every n-th pixel row/column for map clouds (with normals)"}
    )
    source_stride: int = field(
        default=4, metadata={"ge": 1, "le": 16, "doc": "every n-th pixel row/column for registration sources"}
    )
    min_depth: float = field(default=0.3, metadata={"unit": "m", "ge": 0.0})
    max_depth: float = field(default=4.5, metadata={"unit": "m", "gt": 0.0})
    normal_window: int = field(
        default=2, metadata={"ge": 1, "le": 8, "doc": "grid cells either side for the normal's differences"}
    )
    max_incidence: float = field(
        default=1.3,
        metadata={"unit": "rad", "gt": 0.0, "le": 1.5708, "doc": "map points seen more obliquely are dropped"},
    )
    max_edge_ratio: float = field(
        default=0.05, metadata={"gt": 0.0, "le": 1.0, "doc": "neighbour depth jump / depth that marks an edge"}
    )
    fill_pinholes: bool = field(
        default=True, metadata={"doc": "fill single invalid pixels from agreeing neighbours (a sensor's hole grid)"}
    )


@dataclass(frozen=True)
class Cloud:
    """Points with unit normals (float64), in one named frame."""

    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3)

    def __len__(self) -> int:
        return len(self.points)

    def transformed(self, T: np.ndarray) -> Cloud:
        R, t = T[:3, :3], T[:3, 3]
        return Cloud(self.points @ R.T + t, self.normals @ R.T)

    def subset(self, idx: np.ndarray) -> Cloud:
        return Cloud(self.points[idx], self.normals[idx])


def fill_pinholes(depth_mm: np.ndarray, max_edge_ratio: float = 0.05, passes: int = 2) -> np.ndarray:
    """``depth_mm`` with each invalid pixel between two valid, agreeing neighbours (left and right, or
    above and below, within ``max_edge_ratio`` of their depth) set to their mean; ``passes`` times,
    so a hole where a row and a column of holes cross is filled from the pixels filled around it.

    Why: some sensors leave a regular grid of one-pixel holes (a structured-light pattern's
    gaps, rows or columns the readout skips). The strided sampling of the clouds, and the
    neighbour differences the normals are taken from, then land on holes: a frame with plenty
    of depth yields no points at all. A hole between agreeing neighbours is a surface the sensor
    saw around it; a hole at an edge, or wider than one pixel, is left alone.
    """
    d = np.asarray(depth_mm, dtype=np.float32)
    if d.ndim != 2 or min(d.shape) < 3:
        return d
    out = d
    for _ in range(passes):
        hole = ~(out[1:-1, 1:-1] > 0)
        if not hole.any():
            break
        fill = np.zeros_like(hole)
        value = np.zeros(hole.shape, np.float32)
        for a, b in ((out[1:-1, :-2], out[1:-1, 2:]), (out[:-2, 1:-1], out[2:, 1:-1])):
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            ok = hole & ~fill & (lo > 0) & (hi - lo <= max_edge_ratio * lo)
            value[ok] = 0.5 * (a[ok] + b[ok])
            fill |= ok
        if not fill.any():
            break
        out = out.copy()
        out[1:-1, 1:-1][fill] = value[fill]
    return out


def depth_to_cloud(
    depth_mm: np.ndarray,
    rays: np.ndarray,
    config: CloudConfig = CloudConfig(),
    T_base_camera: np.ndarray | None = None,
) -> Cloud:
    """Points and normals of a depth image (millimetres, 0 = invalid), in the body frame when given.

    Normals are the cross product of the horizontal and vertical neighbour differences on
    the strided grid, oriented towards the camera; pixels at depth edges are dropped.
    """
    if depth_mm.shape != rays.shape[:2]:
        raise InputDataError(
            f"depth image: expected {rays.shape[1]}x{rays.shape[0]} like the intrinsics,"
            f" found {depth_mm.shape[1] if depth_mm.ndim > 1 else '?'}x{depth_mm.shape[0]}"
        )
    s = config.pixel_stride
    z = depth_mm[::s, ::s].astype(np.float32) * np.float32(1e-3)
    valid = (z > config.min_depth) & (z < config.max_depth) & np.isfinite(z)
    z = np.where(valid, z, np.float32(0.0))
    V = rays[::s, ::s] * z[..., None]
    w = config.normal_window  # a wider baseline: normal noise falls as 1/w (Kinect depth noise is mm-level)
    c = (slice(w, -w), slice(w, -w))
    dx = V[w:-w, 2 * w :] - V[w:-w, : -2 * w]
    dy = V[2 * w :, w:-w] - V[: -2 * w, w:-w]
    zc = z[c]
    ok = valid[c] & valid[w:-w, 2 * w :] & valid[w:-w, : -2 * w] & valid[2 * w :, w:-w] & valid[: -2 * w, w:-w]
    lim = config.max_edge_ratio * zc * 2.0 * w
    ok &= (np.abs(dx[..., 2]) < lim) & (np.abs(dy[..., 2]) < lim)
    P = V[c][ok].astype(np.float64)
    N = np.cross(dx[ok], dy[ok]).astype(np.float64)
    norm = np.linalg.norm(N, axis=1)
    good = norm > 1e-12
    P, N = P[good], N[good] / norm[good, None]
    cos_i = np.einsum("ij,ij->i", N, P) / np.maximum(np.linalg.norm(P, axis=1), 1e-9)
    N[cos_i > 0] *= -1
    # grazing views (a far floor) carry time-of-flight noise of centimetres along the ray: keep them out of the map
    keep = np.abs(cos_i) > np.cos(config.max_incidence)
    P, N = P[keep], N[keep]
    cloud = Cloud(P, N)
    return cloud.transformed(T_base_camera) if T_base_camera is not None else cloud


def depth_to_points(
    depth: np.ndarray,
    rays: np.ndarray,
    config: CloudConfig = CloudConfig(),
    T_base_camera: np.ndarray | None = None,
    *,
    stride: int | None = None,
    scale: float = 1e-3,
) -> np.ndarray:
    """Points only (no normals) on a strided grid, in the body frame when given: the cheap path
    for registration sources, and the project's one back-projection of a depth image.

    Point-to-plane ICP needs normals on the map side only, so a frame that does not become
    a keyframe never pays for them. ``scale`` is metres per depth unit: 1e-3 for the sensors'
    millimetres, 1.0 for a depth map in metres. Depths not strictly between the config's
    ``min_depth`` and ``max_depth`` (0 and NaN among them) are left out.
    """
    if depth.shape != rays.shape[:2]:
        raise InputDataError(
            f"depth image: expected {rays.shape[1]}x{rays.shape[0]} like the intrinsics,"
            f" found {depth.shape[1] if depth.ndim > 1 else '?'}x{depth.shape[0]}"
        )
    s = stride or config.pixel_stride
    z = depth[::s, ::s].astype(np.float32) * np.float32(scale)
    valid = (z > config.min_depth) & (z < config.max_depth)
    P = (rays[::s, ::s][valid] * z[valid][:, None]).astype(np.float64)
    if T_base_camera is not None:
        P = P @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]
    return P


def voxel_downsample(points: np.ndarray, voxel: float, *, return_index: bool = False):
    """One point per occupied voxel (the first one met); the index form keeps normals aligned."""
    if len(points) == 0:
        idx = np.zeros(0, dtype=np.int64)
        return (points, idx) if return_index else points
    k = np.floor(points / voxel).astype(np.int64)
    k -= k.min(0)
    dims = k.max(0) + 1
    key = (k[:, 0] * dims[1] + k[:, 1]) * dims[2] + k[:, 2]
    _, idx = np.unique(key, return_index=True)
    return (points[idx], idx) if return_index else points[idx]
