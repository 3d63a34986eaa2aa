"""Skid-steer kinematics of the tracked chassis: track surface speeds <-> body twist.

Ideal tracks that do not slip turn at ``(v_right - v_left) / gauge``. Real tracks skid
sideways while turning, so the body turns slower; the configuration folds this into one
``steering_efficiency`` factor (measured turn rate / ideal turn rate), i.e. an *effective
gauge* ``gauge / efficiency``. Both directions below use the effective gauge, so a turn
commanded through :meth:`TrackKinematics.to_tracks` is the turn the odometry measures back
through :meth:`TrackKinematics.to_body`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["TrackKinematics"]


@dataclass(frozen=True, kw_only=True)
class TrackKinematics:
    """Differential-drive model with an effective gauge (all SI: m, m/s, rad/s)."""

    track_gauge: float
    steering_efficiency: float = 1.0

    def __post_init__(self) -> None:
        if not self.track_gauge > 0:
            raise ValueError(f"track_gauge must be > 0 m, got {self.track_gauge}")
        if not 0 < self.steering_efficiency <= 1:
            raise ValueError(f"steering_efficiency must be in (0, 1], got {self.steering_efficiency}")

    @classmethod
    def from_geometry(cls, geometry) -> TrackKinematics:
        """Build from a :class:`robot.config.Geometry` (or anything with the two attributes)."""
        return cls(track_gauge=geometry.track_gauge, steering_efficiency=geometry.steering_efficiency)

    @property
    def effective_gauge(self) -> float:
        """Gauge that turns ideal track kinematics into the real turn rate (m)."""
        return self.track_gauge / self.steering_efficiency

    def to_body(self, v_left: float, v_right: float) -> tuple[float, float]:
        """Track surface speeds (m/s) -> (forward speed m/s, turn rate rad/s, positive left/CCW)."""
        return 0.5 * (v_left + v_right), (v_right - v_left) / self.effective_gauge

    def to_tracks(self, v: float, omega: float) -> tuple[float, float]:
        """(forward speed m/s, turn rate rad/s) -> (left, right) track surface speeds (m/s)."""
        half = 0.5 * omega * self.effective_gauge
        return v - half, v + half

    def displacement(self, d_left: float, d_right: float) -> tuple[float, float]:
        """Track travel (m) -> (body forward travel m, heading change rad) over one step."""
        return self.to_body(d_left, d_right)

    def saturate(self, v: float, omega: float, max_track_speed: float) -> tuple[float, float]:
        """Scale (v, omega) down together so neither track exceeds ``max_track_speed``.

        Scaling both keeps the path curvature, so a turn that is too fast becomes a slower
        version of the same arc instead of a different path.
        """
        vl, vr = self.to_tracks(v, omega)
        peak = max(abs(vl), abs(vr))
        if peak <= max_track_speed or peak == 0.0:
            return v, omega
        k = max_track_speed / peak
        return v * k, omega * k

    def turn_radius(self, v: float, omega: float) -> float:
        """Signed radius of the arc (m); ``inf`` when driving straight."""
        return math.inf if omega == 0 else v / omega
