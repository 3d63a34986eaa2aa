"""The roadway's axis on the floor, and each map point's place along and across it.

A smoothed centreline polyline: from the robot path when given (carried on over the map
seen past its ends), otherwise from the centroids of the map cut along its principal
horizontal direction. :func:`frame_coords` gives every point its arc length, lateral offset
and height above the floor: what sections and clearance are measured in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .floor import MeasurementError, Plane, map_points

__all__ = ["Centerline", "centerline", "frame_coords"]


@dataclass(frozen=True, kw_only=True)
class Centerline:
    """A polyline on the floor: arc length ``s`` (K,), positions (K, 3), unit tangents (K, 3) along the floor."""

    s: np.ndarray
    xyz: np.ndarray
    tangent: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and unit tangent at arc length ``s`` (linear interpolation)."""
        p = np.array([np.interp(s, self.s, self.xyz[:, k]) for k in range(3)])
        t = np.array([np.interp(s, self.s, self.tangent[:, k]) for k in range(3)])
        return p, t / np.linalg.norm(t)


def _resample(poly: np.ndarray, floor: Plane, step: float, smooth: float) -> Centerline:
    n = floor.normal
    q = poly - np.outer(floor.height(poly), n)  # onto the floor plane
    seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    q = q[keep]
    if len(q) < 2:
        raise MeasurementError("centerline: the path/map spans less than 2 distinct points along the floor")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
    if s[-1] < step:
        raise MeasurementError(f"centerline: the path/map is {s[-1]:.2f} m long, shorter than one step ({step} m)")
    ss = np.arange(0.0, s[-1] + 1e-9, step)
    xyz = np.column_stack([np.interp(ss, s, q[:, k]) for k in range(3)])
    if smooth > 0 and len(ss) > 3:
        # pad by point reflection about the ends so smoothing does not pull the ends inward
        k = min(len(xyz) - 1, int(np.ceil(3 * smooth / step)))
        pad = np.vstack([2 * xyz[0] - xyz[k:0:-1], xyz, 2 * xyz[-1] - xyz[-2 : -k - 2 : -1]])
        xyz = ndimage.gaussian_filter1d(pad, smooth / step, axis=0, mode="nearest")[k : k + len(xyz)]
    t = np.gradient(xyz, axis=0)
    t -= np.outer(t @ n, n)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    s2 = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    return Centerline(s=s2, xyz=xyz, tangent=t)


def _extend(line: Centerline, points: np.ndarray, step: float, most: float = 4.0, reach: float = 3.0) -> Centerline:
    """The path's axis carried straight on past either end over the map seen from there (the
    camera looks up to ~4.5 m ahead of the last stop): up to ``most`` m, counting only points
    within ``reach`` m of the carried-on line, so another leg of the roadway does not pull it."""
    ends = []
    for xyz, t in ((line.xyz[0], -line.tangent[0]), (line.xyz[-1], line.tangent[-1])):
        d = points - xyz
        along = d @ t
        side = np.linalg.norm(d - np.outer(along, t), axis=1)
        ahead = along[(along > 0) & (side < reach)]
        n = int(np.ceil(min(float(ahead.max()) if len(ahead) else 0.0, most) / step))
        ends.append(xyz + np.outer(np.arange(1, n + 1) * step, t))
    if not len(ends[0]) and not len(ends[1]):
        return line
    xyz = np.vstack([ends[0][::-1], line.xyz, ends[1]])
    tangent = np.vstack(
        [np.repeat(line.tangent[:1], len(ends[0]), 0), line.tangent, np.repeat(line.tangent[-1:], len(ends[1]), 0)]
    )
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    return Centerline(s=s, xyz=xyz, tangent=tangent)


def centerline(
    points: np.ndarray, floor: Plane, *, path: np.ndarray | None = None, step: float = 0.25, smooth: float = 1.0
) -> Centerline:
    """The tunnel axis on the floor. With ``path`` (the robot's positions, (M, 3)) it is the smoothed
    path, carried straight on over the map seen past its ends; otherwise the map is cut every
    ``step`` along its principal horizontal direction and the cut centroids (midway between the
    walls of a closed section) are joined. Without a path, a
    tunnel that turns more than ~60° over its length is not followed well."""
    p = map_points(points)
    if path is not None:
        # a stop-and-scan run has one pose per stop: two are enough to lay the axis along
        return _extend(_resample(map_points(path, "path", minimum=2), floor, step, smooth), p, step)
    e1, e2 = floor.basis()
    uv = np.column_stack([p @ e1, p @ e2])
    c = uv.mean(axis=0)
    _, _, vt = np.linalg.svd(uv[:: max(1, len(uv) // 100_000)] - c, full_matrices=False)
    a = vt[0] if vt[0][np.argmax(np.abs(vt[0]))] > 0 else -vt[0]  # SVD's sign is arbitrary: along +e1 or +e2
    t = (uv - c) @ a
    lo, hi = np.quantile(t, [0.001, 0.999])
    edges = np.arange(lo, hi + step, step)
    idx = np.digitize(t, edges) - 1
    inr = (idx >= 0) & (idx < len(edges) - 1)
    idx, uvr = idx[inr], uv[inr]
    nb = len(edges) - 1
    cnt = np.bincount(idx, minlength=nb)
    cu = np.bincount(idx, weights=uvr[:, 0], minlength=nb)
    cv = np.bincount(idx, weights=uvr[:, 1], minlength=nb)
    ok = cnt > 20
    cu, cv = cu[ok] / cnt[ok], cv[ok] / cnt[ok]
    poly = np.outer(cu, e1) + np.outer(cv, e2) - floor.offset * floor.normal
    return _resample(poly, floor, step, smooth)


def frame_coords(p: np.ndarray, floor: Plane, line: Centerline) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length s, lateral offset lat (left +) and height h above the floor plane of each point."""
    n = floor.normal
    h = floor.height(p)
    q = p - np.outer(h, n)
    # nearest polyline vertex (the polyline is dense: step ≤ 0.25 m) by a KD-tree
    from scipy.spatial import cKDTree

    _, k = cKDTree(line.xyz).query(q)
    rel = q - line.xyz[k]
    t = line.tangent[k]
    s = line.s[k] + np.sum(rel * t, axis=1)
    left = np.cross(n, t)
    lat = np.sum(rel * left, axis=1)
    return s, lat, h
