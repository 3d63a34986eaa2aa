"""Drive control: acceleration-limited velocity commands, drive-to-waypoint, follow-a-route.

Three small pieces, each testable without hardware:

- :class:`DriveController` turns a requested body twist (v, omega) into track speeds every
  control tick: the supervisor gate first (a stop is obeyed at once, not ramped), then the
  acceleration limits, then the speed limits and the track-speed saturation (which keeps
  the path curvature).
- :class:`RouteFollower` is a pure-pursuit follower of a polyline of (x, y) waypoints in
  the odometry frame: it steers at a look-ahead point on the route, turns on the spot when
  the route is behind it, and slows down for the last waypoint.
- :func:`waypoint_command` is the same law for a single goal point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import RobotError
from .kinematics import TrackKinematics

__all__ = ["DriveCommand", "DriveController", "RouteFollower", "waypoint_command", "wrap_angle"]


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _approach(current: float, target: float, max_step: float) -> float:
    return current + _clamp(target - current, -max_step, max_step)


@dataclass(frozen=True, kw_only=True)
class DriveCommand:
    """What the controller decided for one tick (all SI)."""

    v: float
    omega: float
    left: float
    right: float
    blocked: bool  # the supervisor reduced the request


class DriveController:
    """Velocity commands with acceleration limits and the supervisor in the loop."""

    def __init__(self, kinematics: TrackKinematics, limits, supervisor=None) -> None:
        """``limits`` is a :class:`robot.config.Limits`; ``supervisor`` a :class:`robot.safety.Supervisor`."""
        self.kin = kinematics
        self.limits = limits
        self.supervisor = supervisor
        self._req = (0.0, 0.0)
        self.v = 0.0
        self.omega = 0.0

    def request(self, v: float, omega: float) -> None:
        """Ask for a body twist (m/s, rad/s); clipped to the limits, reached at the accel limits.

        A NaN passes every comparison of a clamp, so a non-finite request is refused here, at
        the last place before the motors, whatever the caller checked.
        """
        v, omega = float(v), float(omega)
        if not (math.isfinite(v) and math.isfinite(omega)):
            raise RobotError(f"drive request v={v} m/s, omega={omega} rad/s: expected finite numbers")
        lim = self.limits
        self._req = (
            _clamp(v, -lim.max_linear_speed, lim.max_linear_speed),
            _clamp(omega, -lim.max_angular_speed, lim.max_angular_speed),
        )

    @property
    def requested(self) -> tuple[float, float]:
        return self._req

    def stop(self) -> None:
        """Request zero twist and drop the ramp state at once (a stop is not ramped)."""
        self._req = (0.0, 0.0)
        self.v = self.omega = 0.0

    def step(self, dt: float) -> DriveCommand:
        """Advance one control tick of ``dt`` seconds; returns the command to send."""
        lim = self.limits
        v_req, w_req = self._req
        blocked = False
        if self.supervisor is not None:
            self.supervisor.set_commanded_speed(max(v_req, self.v))
            v_ok, w_ok = self.supervisor.filter(v_req, w_req)
            blocked = (v_ok, w_ok) != (v_req, w_req)
            if blocked:
                # obey a stop at once: the motor loops on the board do the braking
                if v_ok != v_req and (v_ok == 0.0 or v_ok < 0.0 < self.v):
                    self.v = 0.0
                if w_ok != w_req and w_ok == 0.0:
                    self.omega = 0.0
            v_req, w_req = v_ok, w_ok
        self.v = _approach(self.v, v_req, lim.max_linear_accel * dt)
        self.omega = _approach(self.omega, w_req, lim.max_angular_accel * dt)
        v, w = self.kin.saturate(self.v, self.omega, lim.max_track_speed)
        left, right = self.kin.to_tracks(v, w)
        return DriveCommand(v=v, omega=w, left=left, right=right, blocked=blocked)


def wrap_angle(a: float) -> float:
    """``a`` in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def waypoint_command(
    x: float,
    y: float,
    yaw: float,
    goal: tuple[float, float],
    *,
    max_v: float,
    max_omega: float,
    tolerance: float = 0.1,
    slow_radius: float = 0.6,
    turn_in_place: float = math.radians(60),
) -> tuple[float, float, bool]:
    """(v, omega, done) that drives a pose (x, y, yaw) to ``goal`` (pure pursuit on the goal).

    Turns on the spot while the goal is more than ``turn_in_place`` off the heading; slows
    linearly inside ``slow_radius``; done within ``tolerance`` (m).
    """
    dx, dy = goal[0] - x, goal[1] - y
    dist = math.hypot(dx, dy)
    if dist <= tolerance:
        return 0.0, 0.0, True
    err = wrap_angle(math.atan2(dy, dx) - yaw)
    if abs(err) > turn_in_place:
        return 0.0, math.copysign(max_omega, err), False
    # body-frame goal; curvature of the arc through it
    c, s = math.cos(yaw), math.sin(yaw)
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    kappa = 2.0 * ly / (lx * lx + ly * ly)
    v = max_v * min(1.0, dist / slow_radius) * max(0.2, math.cos(err))
    v = max(v, 0.05 * max_v)
    omega = kappa * v
    if abs(omega) > max_omega:
        v *= max_omega / abs(omega)
        omega = math.copysign(max_omega, omega)
    return v, omega, False


class RouteFollower:
    """Pure pursuit along a polyline of waypoints (x, y) in the odometry (world) frame."""

    def __init__(
        self,
        waypoints,
        *,
        max_v: float,
        max_omega: float,
        lookahead: float = 0.5,
        tolerance: float = 0.1,
    ) -> None:
        pts = np.asarray(waypoints, dtype=float)[:, :2]
        if len(pts) < 1:
            raise ValueError("a route needs at least one waypoint")
        self.points = pts
        seg = np.diff(pts, axis=0)
        self._seglen = np.hypot(seg[:, 0], seg[:, 1]) if len(pts) > 1 else np.zeros(0)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seglen)])
        self.length = float(self._cum[-1])
        self.max_v, self.max_omega = max_v, max_omega
        self.lookahead, self.tolerance = lookahead, tolerance
        self.progress = 0.0  # arc length reached along the route (m), never decreases
        self.done = False

    def _point_at(self, s: float) -> np.ndarray:
        s = _clamp(s, 0.0, self.length)
        i = int(np.searchsorted(self._cum, s, side="right") - 1)
        i = min(i, len(self._seglen) - 1)
        if i < 0:
            return self.points[0]
        u = 0.0 if self._seglen[i] == 0 else (s - self._cum[i]) / self._seglen[i]
        return self.points[i] + u * (self.points[i + 1] - self.points[i])

    def _project(self, p: np.ndarray) -> float:
        """Arc length of the closest route point at or ahead of the progress, within a window.

        WHY the progress bounds each segment's projection (rather than dropping projections behind
        it): a robot that settles a few mm back after a stop projects just behind its progress;
        dropped, the nearest point left would be the next waypoint, and the progress (and the
        stations it triggers) would jump there.
        """
        best_s, best_d = self.progress, math.inf
        for i, L in enumerate(self._seglen):
            if (
                L == 0
                or self._cum[i + 1] < self.progress - 1e-9
                or self._cum[i] > self.progress + 2 * self.lookahead + 1.0
            ):
                continue
            a, b = self.points[i], self.points[i + 1]
            u_min = _clamp((self.progress - self._cum[i]) / L, 0.0, 1.0)
            u = _clamp(float(np.dot(p - a, b - a)) / (L * L), u_min, 1.0)
            d = float(np.hypot(*(a + u * (b - a) - p)))
            if d < best_d:
                best_s, best_d = max(self.progress, self._cum[i] + u * L), d
        return best_s

    def command(self, x: float, y: float, yaw: float) -> tuple[float, float, bool]:
        """(v, omega, done) for the current pose."""
        if self.done:
            return 0.0, 0.0, True
        p = np.array([x, y])
        if len(self._seglen):
            self.progress = max(self.progress, self._project(p))
        goal = self.points[-1]
        remaining = self.length - self.progress
        if remaining <= self.lookahead:
            v, w, done = waypoint_command(
                x, y, yaw, (goal[0], goal[1]), max_v=self.max_v, max_omega=self.max_omega, tolerance=self.tolerance
            )
            self.done = done
            return v, w, done
        target = self._point_at(self.progress + self.lookahead)
        v, w, _ = waypoint_command(
            x,
            y,
            yaw,
            (target[0], target[1]),
            max_v=self.max_v,
            max_omega=self.max_omega,
            tolerance=0.0,
            slow_radius=1e-6,
        )
        return v, w, False
