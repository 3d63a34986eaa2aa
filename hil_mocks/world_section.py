"""The roadway's cross-section as plane geometry: the nominal profile and polygon helpers.

Why apart: the profile is a function of the configuration alone (width, roof rise, cross
slope), shared by the wall mesh, the steel arches and the true cross-sections; the polygon
helpers turn a sampled section into the areas and widths the truth reports.
"""

from __future__ import annotations

import math

import numpy as np

from .world_config import WorldConfig

__all__ = [
    "BELOW",
    "clip_above",
    "crossings",
    "grid_triangles",
    "profile_samples",
    "roof_height",
    "section_profile",
    "shoelace",
]

BELOW = 0.15  # m, walls reach this far below the floor so floor and wall always meet


def section_profile(cfg: WorldConfig, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nominal section sampled at n points: (u, d, h, nd, nh) from the left wall foot to the right."""
    a = cfg.width / 2
    b = cfg.rise
    hw = cfg.height - b
    lo = -BELOW - abs(math.tan(cfg.cross_slope)) * a
    wall = hw - lo
    if b > 0:  # half-ellipse perimeter (Ramanujan) for the parameterisation
        h_ = ((a - b) / (a + b)) ** 2
        roof = math.pi * (a + b) * (1 + 3 * h_ / (10 + math.sqrt(4 - 3 * h_))) / 2
    else:
        roof = 2 * a
    total = 2 * wall + roof
    u = np.linspace(0.0, total, n)
    d = np.empty(n)
    h = np.empty(n)
    nd = np.empty(n)
    nh = np.empty(n)
    left = u <= wall
    d[left], h[left], nd[left], nh[left] = a, lo + u[left], 1.0, 0.0
    right = u >= wall + roof
    d[right], h[right], nd[right], nh[right] = -a, hw + wall + roof - u[right], -1.0, 0.0
    mid = ~left & ~right
    f = (u[mid] - wall) / roof
    if b > 0:
        # uniform in the ellipse angle is close enough to uniform in arc length for meshing
        th = math.pi * f
        d[mid], h[mid] = a * np.cos(th), hw + b * np.sin(th)
        gn = np.column_stack([np.cos(th) / a, np.sin(th) / b])
        gn /= np.linalg.norm(gn, axis=1, keepdims=True)
        nd[mid], nh[mid] = gn[:, 0], gn[:, 1]
    else:
        d[mid], h[mid], nd[mid], nh[mid] = a - 2 * a * f, hw, 0.0, 1.0
    if b == 0:  # rectangular corners: average the normals so the displacement is continuous
        for i in (int(np.searchsorted(u, wall)), int(np.searchsorted(u, wall + roof))):
            i = min(i, n - 1)
            nd[i], nh[i] = nd[i] / math.sqrt(2), 1 / math.sqrt(2)
    return u, d, h, nd, nh


def roof_height(cfg: WorldConfig, d: float) -> float:
    """Height of the nominal roof above the floor line at lateral offset ``d``."""
    hw = cfg.height - cfg.rise
    if cfg.rise == 0:
        return cfg.height
    a = cfg.width / 2
    return hw + cfg.rise * math.sqrt(max(0.0, 1 - (d / a) ** 2))


def grid_triangles(rows: int, cols: int) -> np.ndarray:
    """Two triangles per cell of a rows x cols vertex grid (row-major), oriented (row+1) x (col+1)."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).ravel()
    b = a + cols
    return np.vstack([np.column_stack([a, b, a + 1]), np.column_stack([a + 1, b, b + 1])])


def shoelace(p: np.ndarray) -> float:
    """Signed area of a closed polygon (counter-clockwise positive)."""
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def clip_above(poly: np.ndarray, slope: float) -> np.ndarray:
    """Sutherland–Hodgman: keep the part of the closed polygon with h >= slope * d."""
    out = []
    n = len(poly)
    f = poly[:, 1] - slope * poly[:, 0]
    for i in range(n):
        j = (i + 1) % n
        pi, pj, fi, fj = poly[i], poly[j], f[i], f[j]
        if fi >= 0:
            out.append(pi)
        if (fi >= 0) != (fj >= 0):
            t = fi / (fi - fj)
            out.append(pi + t * (pj - pi))
    return np.array(out)


def crossings(poly: np.ndarray, axis: int, value: float) -> np.ndarray:
    """Coordinates (the other axis) where the closed polygon crosses ``axis == value``."""
    a = poly[:, axis] - value
    b = np.roll(a, -1)
    other = poly[:, 1 - axis]
    other_n = np.roll(other, -1)
    m = (a * b < 0) | (a == 0)
    t = np.where(m, a / np.where(a - b == 0, 1, a - b), 0)
    return (other + t * (other_n - other))[m]


def profile_samples(cfg: WorldConfig) -> int:
    """Points per section of the wall mesh: the profile's length at ``wall_resolution`` spacing."""
    u, *_ = section_profile(cfg, 8)
    return max(16, (math.ceil(u[-1] / cfg.wall_resolution)) + 1)
