"""How a mission drives and scans: the options the mission (:mod:`.mission`), the recorder
(:mod:`.recorder`) and the capture that joins them (:mod:`.capture`) all read.

A module of its own so the three import it without importing each other; the modes are
described in :mod:`.capture`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from .errors import RobotError
from .route import Levelling, Route

__all__ = ["CaptureOptions"]


@dataclass(frozen=True, kw_only=True)
class CaptureOptions:
    """How to scan; :meth:`from_route` takes the route file's choices."""

    mode: Literal["continuous", "stop-and-scan"] = "stop-and-scan"
    scan_spacing: float = 1.0  # m of route between stations (stop-and-scan)
    frames_per_scan: int = 1
    skip_frames: int = 1  # frames after the stop that are dropped: they may have been exposed while moving
    settle_time: float = 0.3  # s the odometry must report standstill before a scan
    settle_timeout: float = 5.0  # s
    stride: int = 1  # continuous: record every n-th frame
    look_back_every: float | None = None  # m of route between look-back scans (stop-and-scan); None: never
    look_back_angle: float = math.pi  # rad the robot pivots (left) to look back
    turn_speed: float = 0.6  # rad/s of a pivot on the spot (slower pivots slip less)
    turn_tolerance: float = 0.01  # rad, a pivot is done within this of its angle (by the odometry)
    latency: float = 0.0  # s, continuous: exposure-to-receive latency subtracted from the frame stamp
    frame_clock: Literal["receive", "device"] = "receive"  # continuous: how a frame's capture time is found
    speed: float | None = None  # m/s cruise; None: limits.max_linear_speed
    lookahead: float = 0.5  # m, pure pursuit
    tolerance: float = 0.15  # m, goal reached
    stop_timeout: float = 2.0  # s held by the supervisor before the route ends there
    fault_retries: int = 0  # board faults (only) the capture may clear and drive on after (each an event)
    frame_timeout: float = 10.0  # s without a frame before the camera is declared gone
    route_timeout: float | None = None  # s; None: from the route length and speed
    diagnostics_period: float = 1.0  # s
    progress_period: float = 0.5  # s
    levelling: Levelling | None = None  # a levelling spin at the start and every levelling.every m; None: none

    def __post_init__(self) -> None:
        if self.mode not in ("continuous", "stop-and-scan"):
            raise RobotError(f"capture mode: expected 'continuous' or 'stop-and-scan', found {self.mode!r}")
        for name in ("scan_spacing", "settle_timeout", "frame_timeout", "stop_timeout"):
            if not getattr(self, name) > 0:
                raise RobotError(f"capture option {name}: expected a positive number, found {getattr(self, name)}")
        if self.frames_per_scan < 1 or self.skip_frames < 0 or self.stride < 1 or self.fault_retries < 0:
            raise RobotError(
                "capture options: expected frames_per_scan >= 1, skip_frames >= 0, stride >= 1; found"
                f" {self.frames_per_scan}, {self.skip_frames}, {self.stride}"
            )
        if self.frame_clock not in ("receive", "device"):
            raise RobotError(f"capture frame_clock: expected 'receive' or 'device', found {self.frame_clock!r}")
        if self.speed is not None and not self.speed > 0:
            raise RobotError(f"capture speed: expected a positive speed in m/s, found {self.speed}")
        if self.look_back_every is not None and (self.mode != "stop-and-scan" or not self.look_back_every > 0):
            raise RobotError(
                f"capture look_back_every: expected a positive distance in m with stop-and-scan, found"
                f" {self.look_back_every} with {self.mode}"
            )
        if not (0 < self.look_back_angle <= math.pi and self.turn_speed > 0 and self.turn_tolerance > 0):
            raise RobotError(
                f"capture options: expected 0 < look_back_angle <= pi, turn_speed > 0, turn_tolerance > 0; found"
                f" {self.look_back_angle}, {self.turn_speed}, {self.turn_tolerance}"
            )

    @classmethod
    def from_route(cls, route: Route, **overrides: Any) -> CaptureOptions:
        base = {"mode": route.capture, "scan_spacing": route.scan_spacing, "stride": route.stride, "speed": route.speed,
                "look_back_every": route.look_back_every, "look_back_angle": route.look_back_angle,
                "levelling": route.levelling if route.levelling.enabled else None}  # fmt: skip
        base.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**base)
