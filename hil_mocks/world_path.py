"""The roadway's centreline in the horizontal plane: straight, a circular arc, straight again.

Why apart: every other part of the world is laid out in path coordinates ``(s, d)`` (arc
length, lateral offset, left positive), and this is the only place that knows how they map
to world x, y and back, analytically (no search), so the 1 kHz vehicle physics stays cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .world_config import WorldConfig

__all__ = ["Centreline"]


@dataclass(frozen=True, kw_only=True)
class Centreline:
    """Straight to ``curve_start``, an arc of ``curvature`` (1/m, + turns left) to ``curve_end``, then straight.

    Starts at the world origin heading +x; ``s`` is the horizontal arc length (m).
    """

    curvature: float
    curve_start: float
    curve_end: float
    radius: float  # 1/curvature, signed (inf when straight)
    centre: np.ndarray | None  # of the arc, world x, y
    end_heading: float  # rad, heading after the arc
    end_point: np.ndarray  # world x, y where the arc ends

    @classmethod
    def of(cls, config: WorldConfig) -> Centreline:
        kappa = config.curvature
        cs, ce = config.curve_start, config.curve_end
        p0 = np.array([cs, 0.0])
        if kappa != 0.0:
            radius = 1.0 / kappa
            centre = p0 + np.array([0.0, radius])
            psi_e = kappa * (ce - cs)
            end_point = p0 + radius * np.array([math.sin(psi_e), 1 - math.cos(psi_e)])
        else:
            radius = math.inf
            centre = None
            psi_e = 0.0
            end_point = p0
        return cls(curvature=kappa, curve_start=cs, curve_end=ce, radius=radius, centre=centre, end_heading=psi_e,
                   end_point=end_point)  # fmt: skip

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        """Heading (rad, from +x, CCW) of the centreline at arc length ``s``."""
        s = np.asarray(s, dtype=float)
        return self.curvature * np.clip(s - self.curve_start, 0.0, self.curve_end - self.curve_start)

    def centre_xy(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World x, y of the centreline at arc lengths ``s``."""
        s = np.asarray(s, dtype=float)
        x = s.copy()
        y = np.zeros_like(s)
        if self.curvature != 0.0:
            cs, ce, R = self.curve_start, self.curve_end, self.radius
            arc = (s > cs) & (s <= ce)
            psi = self.curvature * (s[arc] - cs)
            x[arc] = cs + R * np.sin(psi)
            y[arc] = R * (1 - np.cos(psi))
            after = s > ce
            ds = s[after] - ce
            x[after] = self.end_point[0] + ds * math.cos(self.end_heading)
            y[after] = self.end_point[1] + ds * math.sin(self.end_heading)
        return x, y

    def xy_of(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Path coordinates (s, d) → world x, y."""
        x, y = self.centre_xy(s)
        psi = self.heading(s)
        return x - d * np.sin(psi), y + d * np.cos(psi)

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World x, y → (s, d) path coordinates (closest centreline piece; analytic)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if self.curvature == 0.0:
            return x.copy(), y.copy()
        cs, ce, R, C, Pe = self.curve_start, self.curve_end, self.radius, self.centre, self.end_point
        s1, d1 = x, y
        v0 = x - C[0]
        v1 = y - C[1]
        rho = np.hypot(v0, v1)
        sg = math.copysign(1.0, R)
        nx, ny = -sg * v0 / np.maximum(rho, 1e-12), -sg * v1 / np.maximum(rho, 1e-12)
        psi = np.arctan2(-nx, ny)
        s2 = cs + psi / self.curvature
        d2 = R - sg * rho
        te = (math.cos(self.end_heading), math.sin(self.end_heading))
        ex, ey = x - Pe[0], y - Pe[1]
        s3 = ce + ex * te[0] + ey * te[1]
        d3 = -ex * te[1] + ey * te[0]
        inf = np.inf
        c1 = np.where(s1 <= cs, np.abs(d1), inf)
        c2 = np.where((s2 >= cs) & (s2 <= ce), np.abs(d2), inf)
        c3 = np.where(s3 >= ce, np.abs(d3), inf)
        best = np.argmin(np.stack([c1, c2, c3]), axis=0)
        none = ~np.isfinite(np.minimum(np.minimum(c1, c2), c3))
        # In the wedge outside every piece's range (far from the tunnel): use the nearest end point.
        best = np.where(none & (np.hypot(x - cs, y) < np.hypot(ex, ey)), 0, np.where(none, 2, best))
        s = np.choose(best, [s1, s2, s3])
        d = np.choose(best, [d1, d2, d3])
        return s, d
