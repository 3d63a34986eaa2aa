"""The floor of a map: the plane every measurement stands on, and the input checks they share.

Input is the reconstructed map as plain numpy points (N, 3) in a world frame whose ``up``
direction is known (REP-103 worlds: +z). The floor is a RANSAC plane with its normal near
``up`` and (almost) nothing below it, so a flat roof cannot win.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputDataError, ReconError

__all__ = ["MeasurementError", "Plane", "canonical_order", "fit_floor", "map_points"]


class MeasurementError(ReconError):
    """The map does not contain what a measurement needs (no floor, too few points, ...)."""


def map_points(points: np.ndarray, name: str = "points", minimum: int = 10) -> np.ndarray:
    """``points`` as finite float64 (N, 3) rows: every measurement checks its input the same way."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputDataError(f"{name}: expected an (N, 3) array of map points in metres, got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < minimum:
        raise MeasurementError(f"{name}: expected at least {minimum} finite points, got {len(p)}")
    return p


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise InputDataError(f"up: expected a non-zero 3-vector, got {v.tolist()}")
    return v / n


@dataclass(frozen=True, kw_only=True)
class Plane:
    """n·p + offset = 0 with unit ``normal`` pointing up: :meth:`height` is the signed height above it."""

    normal: np.ndarray
    offset: float

    def height(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p) @ self.normal + self.offset

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Two orthonormal in-plane directions (e1, e2) with e1 × e2 = normal."""
        n = self.normal
        a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = a - (a @ n) * n
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(n, e1)

    def to_dict(self) -> dict:
        return {"normal": [float(x) for x in self.normal], "offset": float(self.offset)}


def _plane_from(p: np.ndarray, up: np.ndarray) -> Plane:
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[-1]
    if n @ up < 0:
        n = -n
    return Plane(normal=n, offset=float(-n @ c))


def canonical_order(p: np.ndarray) -> np.ndarray:
    """``p`` in lexicographic order (z, then y, then x: ``np.lexsort``'s), as given when it already is
    (``measure_tunnel`` orders the map once and hands it on; a sort of 10^6 points costs 0.2 s)."""
    if len(p) > 1:
        dx, dy, dz = np.diff(p, axis=0).T
        if not np.all((dz > 0) | ((dz == 0) & ((dy > 0) | ((dy == 0) & (dx >= 0))))):
            return p[np.lexsort(p.T)]
    return p


def fit_floor(
    points: np.ndarray,
    up=(0.0, 0.0, 1.0),
    *,
    max_tilt: float = np.deg2rad(35.0),
    threshold: float = 0.03,
    iterations: int = 300,
    max_below: float = 0.03,
    min_support: float = 0.05,
    seed: int = 0,
) -> Plane:
    """The floor plane: RANSAC over planes tilted < ``max_tilt`` from ``up`` that leave at most
    ``max_below`` of the points under them (so a flat roof cannot win), refined by least squares.

    The points are put in a canonical order first: RANSAC samples by index, and the same map
    written in another order (open3d's TSDF extraction order varies run to run) must give the
    same plane, or every height above it, and each debris volume, moves by ~1 %."""
    p = canonical_order(map_points(points))
    up = _unit(up)
    rng = np.random.default_rng(seed)
    sub = p if len(p) <= 30_000 else p[rng.choice(len(p), 30_000, replace=False)]  # scoring sample
    h = sub @ up
    low = sub[h <= np.quantile(h, 0.35)]
    best, best_score, tri_of_best = None, -1, None
    cos_tilt = np.cos(max_tilt)
    for _ in range(iterations):
        tri = low[rng.choice(len(low), 3, replace=False)]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        nn = np.linalg.norm(n)
        if nn < 1e-9:
            continue
        n /= nn
        if n @ up < 0:
            n = -n
        if n @ up < cos_tilt:
            continue
        d = sub @ n - n @ tri[0]
        if np.mean(d < -threshold) > max_below:
            continue
        score = int(np.count_nonzero(np.abs(d) < threshold))
        if score > best_score:
            best, best_score, tri_of_best = (n, d), score, tri[0]
    if best is not None and best_score < min_support * len(sub):
        best = None
    if best is None:
        raise MeasurementError(
            f"floor: found no plane within {np.rad2deg(max_tilt):.0f}° of up={up.tolist()} with "
            f"{min_support:.0%} of the points on it and < {max_below:.0%} below it; is `up` right for this map?"
        )
    n, _ = best
    d = p @ n - n @ tri_of_best
    inl = p[np.abs(d) < threshold]
    plane = _plane_from(inl, up)
    r = plane.height(inl)
    return _plane_from(inl[np.abs(r) < threshold * 0.66], up)
