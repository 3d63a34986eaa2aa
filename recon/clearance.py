"""Clearance along the roadway: per station, the lowest overhead point over a driving corridor
and the nearest structure (props, walls, obstacles) left and right of the axis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .axis import Centerline, frame_coords
from .floor import Plane, map_points

__all__ = ["Clearance", "clearance"]


@dataclass(frozen=True, kw_only=True)
class Clearance:
    """Per station: lowest overhead point over the corridor, nearest structure left and right of the axis."""

    s: np.ndarray
    overhead_m: np.ndarray  # nan where nothing was seen overhead
    left_m: np.ndarray
    right_m: np.ndarray

    def summary(self) -> dict:
        def worst(a):
            if not np.isfinite(a).any():
                return {"min_m": None, "at_s_m": None}
            k = int(np.nanargmin(a))
            return {"min_m": float(a[k]), "at_s_m": float(self.s[k])}

        return {"overhead": worst(self.overhead_m), "left": worst(self.left_m), "right": worst(self.right_m)}


def clearance(
    points: np.ndarray,
    floor: Plane,
    line: Centerline,
    *,
    spacing: float = 0.25,
    corridor_width: float = 1.0,
    body_height: float = 1.2,
    end_margin: float = 0.25,
    coords: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> Clearance:
    """Clearance to the roof supports, props and walls along the axis.

    Overhead: the lowest point higher than ``body_height`` within ±corridor/2 of the axis
    (roof, arch sets, hanging cables). Left/right: the nearest point between 0.1 m and
    ``body_height`` above the floor, measured laterally from the axis (props, walls, blocks).
    Stations within ``end_margin`` of either end of the map along the axis are NaN: there the
    map ends across the axis (the face, the far end of the scans), which is not a clearance.
    """
    p = map_points(points)
    s, lat, h = coords if coords is not None else frame_coords(p, floor, line)
    stations = np.arange(0.0, line.length + 1e-9, spacing)
    k = np.clip(np.round(s / spacing).astype(np.int64), 0, len(stations) - 1)
    inside = np.abs(s - stations[k]) <= spacing / 2
    over = inside & (np.abs(lat) <= corridor_width / 2) & (h > body_height)
    side = inside & (h > 0.1) & (h < body_height)
    n = len(stations)
    oh = np.full(n, np.inf)
    np.minimum.at(oh, k[over], h[over])
    lm = np.full(n, np.inf)
    np.minimum.at(lm, k[side & (lat > 0)], lat[side & (lat > 0)])
    rm = np.full(n, np.inf)
    np.minimum.at(rm, k[side & (lat < 0)], -lat[side & (lat < 0)])
    ends = (stations < s.min() + end_margin) | (stations > s.max() - end_margin)
    fix = lambda a: np.where(np.isfinite(a) & ~ends, a, np.nan)  # noqa: E731
    return Clearance(s=stations, overhead_m=fix(oh), left_m=fix(lm), right_m=fix(rm))
