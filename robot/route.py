"""Routes: where the robot drives while it scans, as a small YAML file.

A route is a polyline of waypoints in metres in the **odometry frame** (REP-105 ``odom``:
fixed to the ground where the odometry was anchored, z up). By default the odometry starts
at the origin heading +x, so ``[[0, 0], [10, 0]]`` is "ten metres straight ahead". A
surveyed start point goes in ``start``: the robot's pose at the start of the route in the
same frame; capture re-anchors the odometry there, so the map, the trajectory and the
route share one frame (the demo anchors it at the twins' true start pose, which puts the
map in the world frame its ground truth uses)::

    # tunnelbot route file (units m, m/s, rad)
    name: roadway-east
    start: {x: 0.0, y: 0.0, yaw: 0.0}      # optional: the robot's pose at the start
    speed: 0.4                              # optional: cruise speed (default: limits.max_linear_speed)
    capture: stop-and-scan                  # or continuous
    flippers: [0.35, 0.35, 0.35, 0.35]      # optional: arm angles held while driving (rad, + raised)
    scan_spacing: 1.0                       # m of route between stop-and-scan stations
    look_back_every: 2.0                    # optional: every 2 m also pivot and scan what is behind
    levelling: {every: 100.0}               # default: a levelling spin at the start and every 100 m
                                            # ({enabled: false}: none; the report says "not levelled")
    waypoints:
      - [0.0, 0.0]
      - [6.0, 0.0]
      - {x: 12.0, y: 1.5}                   # either form

Loaded with the project's schema loader, so a wrong key or value fails with the file, the
key and what was expected. :func:`route_from_centreline` makes a route from sampled tunnel
centreline points (the demo feeds it the simulated world's centreline).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from ..typed_yaml import from_mapping, load_yaml, param, to_mapping
from .errors import RobotError

__all__ = [
    "CaptureMode",
    "Levelling",
    "Route",
    "StartPose",
    "Waypoint",
    "dump_route",
    "load_route",
    "route_from_centreline",
]

CaptureMode = Literal["continuous", "stop-and-scan"]

_BIG = 1.0e6  # m, a bound that only catches typos (km instead of m) and NaN-like junk


@dataclass(frozen=True, kw_only=True)
class Waypoint:
    """A point to drive through (m, odometry frame)."""

    x: float = param(unit="m", ge=-_BIG, le=_BIG)
    y: float = param(unit="m", ge=-_BIG, le=_BIG)


@dataclass(frozen=True, kw_only=True)
class StartPose:
    """The robot's pose when the route starts, in the route's frame (the odometry is anchored there)."""

    x: float = param(default=0.0, unit="m", ge=-_BIG, le=_BIG)
    y: float = param(default=0.0, unit="m", ge=-_BIG, le=_BIG)
    z: float = param(default=0.0, unit="m", ge=-_BIG, le=_BIG)
    yaw: float = param(default=0.0, unit="rad", ge=-2 * math.pi, le=2 * math.pi)

    def matrix(self) -> np.ndarray:
        """``T_odom_base`` at the start (level: pitch and roll come from the tilt sensor)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = (self.x, self.y, self.z)
        return T


@dataclass(frozen=True, kw_only=True)
class Levelling:
    """Two-face levelling spins: the tilt sensor's bias measured before the first metre, and again
    every ``every`` m (sensors drift with temperature). See :mod:`recon.levelling` for why.

    The spin stands at eight headings 45 degrees apart going round and again coming back
    (pivoting on the spot; every pivot going round matched by one coming back, so the pivots'
    slip cancels and the robot faces the route again); ``stand`` s of tilt readings are taken at
    each, after the robot has settled.
    """

    enabled: bool = param(default=True, doc="false: no spin; the report then says the gradient is not levelled")
    every: float | None = param(default=100.0, unit="m", gt=1.0, le=1.0e5, doc="level again this often (null: once)")
    stand: float = param(default=1.0, unit="s", ge=0.5, le=60.0, doc="tilt readings taken at each heading")
    max_residual: float = param(
        default=0.003,
        unit="rad",
        gt=0.0,
        le=0.1,
        doc="a heading whose two stands disagree more is left out (the chassis rests two ways there)",
    )
    max_bias: float = param(default=0.05, unit="rad", gt=0.0, le=0.2, doc="a larger result is not applied")


@dataclass(frozen=True, kw_only=True)
class Route:
    """A route file (see the module docstring)."""

    name: str = param(default="", max_len=200)
    frame: Literal["odom"] = "odom"
    start: StartPose | None = None
    waypoints: tuple[Waypoint | tuple[float, float], ...] = param(min_len=1, max_len=100_000)
    speed: float | None = param(default=None, unit="m/s", gt=0.0, le=5.0, doc="cruise speed")
    capture: CaptureMode = "stop-and-scan"
    scan_spacing: float = param(default=1.0, unit="m", gt=0.05, le=1000.0, doc="stop-and-scan station spacing")
    stride: int = param(default=1, ge=1, le=1000, doc="continuous capture: keep every n-th frame")
    look_back_every: float | None = param(
        default=None, unit="m", gt=0.05, le=1000.0, doc="stop-and-scan: pivot and scan behind at a station this often"
    )
    look_back_angle: float = param(
        default=math.pi, unit="rad", gt=0.0, le=math.pi, doc="how far the robot pivots (left) to look back"
    )
    flippers: tuple[float, float, float, float] | None = param(
        default=None, unit="rad", ge=-math.pi, le=math.pi, doc="flipper arm angles held while driving (FL FR RL RR)"
    )
    levelling: Levelling = field(default_factory=Levelling)

    def validate(self, fail) -> None:
        if self.look_back_every is not None and self.capture != "stop-and-scan":
            fail("look_back_every", "capture: stop-and-scan (the robot looks back at a standstill)", self.capture)
        pts = self.points
        for i, (x, y) in enumerate(pts):
            if not (abs(x) <= _BIG and abs(y) <= _BIG):
                fail(f"waypoints[{i}]", f"coordinates within +-{_BIG:g} m", f"({x}, {y})")
        d = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
        for i, di in enumerate(d):
            if di < 1e-3:
                fail(f"waypoints[{i + 1}]", f"a point apart from waypoints[{i}] (at least 1 mm)", "the same point")

    @property
    def points(self) -> np.ndarray:
        """(N, 2) waypoints as float64."""
        out = np.empty((len(self.waypoints), 2))
        for i, w in enumerate(self.waypoints):
            out[i] = (w.x, w.y) if isinstance(w, Waypoint) else (float(w[0]), float(w[1]))
        return out

    @property
    def length(self) -> float:
        """Length of the polyline (m); driving from the robot's pose to the first waypoint comes on top."""
        p = self.points
        return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0

    def stations(self, spacing: float | None = None) -> np.ndarray:
        """Arc lengths (m) of the stop-and-scan stations: 0, spacing, 2·spacing, ..., and the end."""
        step = float(spacing if spacing is not None else self.scan_spacing)
        if not step > 0:
            raise RobotError(f"{self._who}: scan spacing must be > 0 m, found {step}")
        L = self.length
        if L <= 0.0:
            return np.zeros(1)
        s = np.arange(0.0, L, step)
        if L - s[-1] < 0.25 * step and len(s) > 1:  # do not add a station a few cm before the end
            s = s[:-1]
        return np.append(s, L)

    @property
    def _who(self) -> str:
        """How messages name the route: "route NAME", or "route" when it has none."""
        return f"route {self.name}" if self.name else "route"

    def cautions(self) -> list[str]:
        """What in this route is valid but likely to cost the map, one line each (capture logs
        and records them at the route's start, before the robot moves)."""
        out = []
        if self.look_back_every is not None and self.flippers is None:
            out.append(
                f"{self._who}: look_back_every without flippers: the arms stay where they are,"
                " and one resting on the floor props the chassis differently facing each way, which"
                " spoils the tilt sensor's bias that reconstruct finds from the look-backs; set flippers"
                " (e.g. [0.35, 0.35, 0.35, 0.35]) unless they are already clear of the floor"
            )
        return out

    def start_matrix(self) -> np.ndarray | None:
        return None if self.start is None else self.start.matrix()

    def with_options(self, **changes) -> Route:
        """A copy with some options replaced (command-line overrides), validated again."""
        data = to_mapping(replace(self, **{k: v for k, v in changes.items() if v is not None}))
        return from_mapping(Route, data, source=f"route {self.name or '(command line)'}")


def load_route(path: str | os.PathLike[str]) -> Route:
    """Read and validate a route YAML file; a bad file raises a one-line SchemaError naming the key."""
    return load_yaml(Route, path)


def dump_route(route: Route, path: str | os.PathLike[str] | None = None) -> str:
    """The route as YAML text (written to ``path`` when given); :func:`load_route` reads it back."""
    data = to_mapping(route)
    data["waypoints"] = [[round(float(x), 4), round(float(y), 4)] for x, y in route.points]
    if data.get("start") is None:
        data.pop("start", None)
    for key in ("speed", "flippers", "look_back_every"):
        if data.get(key) is None:
            data.pop(key, None)
    text = "# tunnelbot route file: waypoints in metres in the odometry frame (see robot/route.py)\n"
    text += yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120)
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


def route_from_centreline(
    centreline: np.ndarray,
    *,
    start_xy_yaw: tuple[float, float, float] | None = None,
    start_z: float = 0.0,
    spacing: float = 0.5,
    end_margin: float = 0.0,
    name: str = "centreline",
    speed: float | None = None,
    capture: CaptureMode = "stop-and-scan",
    scan_spacing: float = 1.0,
    flippers: tuple[float, float, float, float] | None = None,
    look_back_every: float | None = None,
) -> Route:
    """A route along sampled centreline points (N, 2+) from the point nearest the start onwards.

    ``start_xy_yaw`` is the robot's start pose in the centreline's frame; it becomes the
    route's ``start`` (so the odometry is anchored in that frame) and the route begins at
    the centreline point abreast of it. Points are resampled every ``spacing`` m;
    ``end_margin`` m are left off the far end (e.g. to stop short of a working face).
    """
    c = np.asarray(centreline, dtype=float)
    if c.ndim != 2 or c.shape[1] < 2 or len(c) < 2:
        raise RobotError(f"centreline: expected (N, 2) points with N >= 2, found shape {c.shape}")
    c = c[:, :2]
    seg = np.hypot(*np.diff(c, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s0 = 0.0
    start = None
    if start_xy_yaw is not None:
        x0, y0, yaw0 = start_xy_yaw
        start = StartPose(x=float(x0), y=float(y0), z=float(start_z), yaw=float(yaw0))
        # arc length of the closest point on the polyline
        best = (math.inf, 0.0)
        for i in range(len(seg)):
            a, b = c[i], c[i + 1]
            L2 = max(seg[i] ** 2, 1e-18)
            u = min(1.0, max(0.0, float(np.dot((x0, y0) - a, b - a)) / L2))
            d = float(np.hypot(*(a + u * (b - a) - (x0, y0))))
            if d < best[0]:
                best = (d, cum[i] + u * seg[i])
        s0 = best[1]
    s1 = cum[-1] - end_margin
    if s1 - s0 < 0.1:
        raise RobotError(
            f"centreline: only {max(0.0, s1 - s0):.2f} m of centreline ahead of the start; expected a longer roadway"
        )
    s = np.append(np.arange(s0, s1, spacing), s1)
    if len(s) > 2 and s[-1] - s[-2] < 0.2 * spacing:
        s = np.delete(s, -2)
    pts = np.column_stack([np.interp(s, cum, c[:, 0]), np.interp(s, cum, c[:, 1])])
    wps = tuple((round(float(x), 4), round(float(y), 4)) for x, y in pts)
    data = {
        "name": name,
        "waypoints": [list(w) for w in wps],
        "capture": capture,
        "scan_spacing": scan_spacing,
    }
    if start is not None:
        data["start"] = to_mapping(start)
    if speed is not None:
        data["speed"] = speed
    if flippers is not None:
        data["flippers"] = list(flippers)
    if look_back_every is not None:
        data["look_back_every"] = look_back_every
    return from_mapping(Route, data, source=f"route {name}")
