"""The mission state machine: driving a route with its stations, levelling spins, pivots and safety holds.

Both route-following loops of the robot are this one: :meth:`Robot.follow_route` (drive the
waypoints, stop at the last) and :class:`~robot.capture.Capture` (the same loop, stopping at the
scan stations, levelling at the start and every N m, looking back). Capture plugs its recording
side in through three callables (``event``, ``scan``, ``check``); ``follow_route`` plugs in none.

The state is explicit (:class:`MissionState`, whose values are the phases progress displays
show) and moves only along :data:`TRANSITIONS`, the ones the loop below takes::

    starting  -> settling (a levelling spin or a scan first), driving
    driving   -> settling (a station, a levelling spin), blocked
    blocked   -> driving (the hold ended), settling (a station reached, the obstacle's last scan)
    settling  -> levelling, scanning, turning (a spin's next pivot), driving (a spin done)
    levelling -> settling, turning
    turning   -> settling, driving (a spin's pivot failed: the route ends)
    scanning  -> driving, turning (a look-back), settling (a levelling spin)
    any state -> done (completed, or ended: obstacle, safety, turn, timeout), aborted (an error)

A transition the table does not hold is a bug (:class:`MissionStateError`). One state is kept
as the loop always had it: after a board fault is cleared (``fault_retries``) the state stays
``blocked`` until the next hold ends or the next station.

When the supervisor holds the robot for ``stop_timeout`` s the route ends there: an obstacle
ahead with a final scan of it (``ended_by="obstacle"``, when a recorder scans), any other stop
without (``"safety"``); a pivot that does not finish ends it too (``"turn"``), and so does the
route's time allowance (``"timeout"``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from ..recon.levelling import LevelStation
from .capture_options import CaptureOptions
from .drive import RouteFollower, wrap_angle
from .levelling import LEVELLING_TURNS, level
from .pose import Pose
from .route import Route
from .safety import StopReason

__all__ = [
    "LOOK_BACK_MIN",
    "STATION_CREEP",
    "TRANSITIONS",
    "Mission",
    "MissionEnd",
    "MissionState",
    "MissionStateError",
    "slow_on_the_same_arc",
]

log = logging.getLogger(__name__)

#: m of route before the first look-back. The forward view reaches a 4 m roadway's walls only 3.5-4.5 m
#: ahead, so the walls a look-back sees (1-4.5 m behind) have been mapped once the robot is ~6 m in;
#: earlier, the look-back frame has only floor (or the end wall, never seen) to register against
LOOK_BACK_MIN = 6.0
#: m/s: the slowest approach to a station (the last millimetres are crept, not braked)
STATION_CREEP = 0.05


class MissionState(StrEnum):
    """Where a mission is; the value is the phase progress lines show."""

    STARTING = "starting"  # wired, not moving yet
    DRIVING = "driving"  # following the route
    SETTLING = "settling"  # stopped, waiting for the odometry to report standstill
    SCANNING = "scanning"  # standing, frames being recorded
    TURNING = "turning"  # a pivot on the spot (a look-back, a levelling spin's)
    LEVELLING = "levelling"  # a levelling spin (its stands settle, its pivots turn)
    BLOCKED = "blocked"  # held by the safety supervisor (obstacle, e-stop, link, tilt, board fault)
    DONE = "done"  # the route completed or ended (see MissionEnd.ended_by)
    ABORTED = "aborted"  # an error (the capture thread's, the disk's, a signal) ended it


_S = MissionState
#: The states each state may go on to (staying is always allowed; DONE from any state not ended,
#: ABORTED from any state).
TRANSITIONS: dict[MissionState, frozenset[MissionState]] = {
    _S.STARTING: frozenset({_S.SETTLING, _S.DRIVING}),
    _S.DRIVING: frozenset({_S.SETTLING, _S.BLOCKED}),
    _S.BLOCKED: frozenset({_S.DRIVING, _S.SETTLING}),
    _S.SETTLING: frozenset({_S.LEVELLING, _S.SCANNING, _S.TURNING, _S.DRIVING}),
    _S.LEVELLING: frozenset({_S.SETTLING, _S.TURNING}),
    _S.TURNING: frozenset({_S.SETTLING, _S.DRIVING}),
    _S.SCANNING: frozenset({_S.DRIVING, _S.TURNING, _S.SETTLING}),
    _S.DONE: frozenset(),
    _S.ABORTED: frozenset(),
}


class MissionStateError(RuntimeError):
    """A transition :data:`TRANSITIONS` does not hold: a bug in the mission loop, not a robot fault."""


@dataclass(frozen=True, kw_only=True)
class MissionEnd:
    """How a route ended: ``ended_by`` None (completed), "obstacle", "safety", "turn" or "timeout"."""

    completed: bool
    ended_by: str | None
    message: str
    progress_m: float = 0.0  # along the route when it ended
    pose: Pose | None = None  # the last pose the loop drove by
    safety: str = ""  # the supervisor's description when a hold ended it


def slow_on_the_same_arc(v: float, w: float, v_max: float) -> tuple[float, float]:
    """(v, w) with forward speed at most ``v_max`` m/s and the turn rate scaled alike.

    WHY: the follower's turn rate is for its own speed; braking to a station with it unscaled
    turned the last 0.2 m before each station up to 10 times tighter than the route.
    """
    if v > v_max >= 0.0:
        return v_max, w * v_max / v
    return v, w


def _nothing(*_args: Any, **_kw: Any) -> None:
    return None


@dataclass
class _Plan:
    """Where along the route the next station, look-back and levelling spin are (m)."""

    stations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    k: int = 0  # the next station's index
    next_look: float = math.inf
    next_level: float = math.inf
    level_every: float = math.inf


class Mission:
    """One route driven by ``robot`` (see the module docstring).

    ``event(kind, message, **fields)`` records a mission event; ``scan(station, s, look_back)``
    records a scan at a standstill and returns its frames (None: nothing scans, and an obstacle
    ends the route without a last scan); ``check()`` raises what went wrong elsewhere (the
    capture thread). The counters (stations, look-backs, levellings, faults cleared, progress)
    are read by progress displays from other threads.
    """

    def __init__(
        self,
        robot,
        options: CaptureOptions | None = None,
        *,
        route_length: float = 0.0,
        flippers: Sequence[float] | None = None,
        event: Callable[..., None] | None = None,
        scan: Callable[[int, float, bool], int] | None = None,
        check: Callable[[], None] | None = None,
    ) -> None:
        self.robot = robot
        self.options = options or CaptureOptions()
        self.route_length = route_length
        self.flippers = flippers
        self.event = event or _nothing
        self._scan = scan
        self.check = check or _nothing
        self.state = MissionState.STARTING
        self.stations_done = 0
        self.look_backs_done = 0
        self.stations_total = 0
        self.progress_m = 0.0
        self.faults_cleared = 0
        self.levellings: list[LevelStation] = []  # levelling stations applied, in order

    def enter(self, state: MissionState) -> None:
        """Go to ``state`` along :data:`TRANSITIONS`."""
        now = self.state
        if state is now:
            return
        ended = now in (_S.DONE, _S.ABORTED)
        if state is _S.ABORTED or (state is _S.DONE and not ended) or state in TRANSITIONS[now]:
            self.state = state
            return
        raise MissionStateError(f"mission: no transition from {now.value} to {state.value}")

    def abort(self) -> None:
        """An error ends the mission: motors to zero (ramped), state aborted."""
        self.robot.stop()
        self.enter(_S.ABORTED)

    # -- standing still -----------------------------------------------------------------
    def settle(self) -> None:
        """Wait until the odometry reports standstill for ``settle_time``."""
        self.enter(_S.SETTLING)
        opt = self.options
        still_since = None
        deadline = time.monotonic() + opt.settle_timeout
        while time.monotonic() < deadline:
            self.check()
            p = self.robot.odometry.latest()
            now = time.monotonic()
            if p is not None and abs(p.v) < 0.01 and abs(p.omega) < 0.02:
                still_since = still_since or now
                if now - still_since >= opt.settle_time:
                    return
            else:
                still_since = None
            time.sleep(0.01)
        self.event("settle_timeout", f"the robot did not come to rest within {opt.settle_timeout:g} s; scanning anyway")

    def scan_here(self, station: int, s: float, *, look_back: bool = False) -> int:
        """Record a scan at a standstill (the recorder's ``scan``); returns the frames recorded."""
        assert self._scan is not None
        self.enter(_S.SCANNING)
        recorded = self._scan(station, s, look_back)
        p = self.robot.odometry.latest()
        xy = (float("nan"), float("nan")) if p is None else (float(p.position[0]), float(p.position[1]))
        what = "looking back" if look_back else "at"
        self.event("scan", f"station {station} {what} {s:.2f} m of the route", station=station, s=s,
                   frames=recorded, x=xy[0], y=xy[1], look_back=look_back)  # fmt: skip
        if look_back:
            self.look_backs_done += 1
        else:
            self.stations_done += 1
        return recorded

    # -- pivots and levelling -----------------------------------------------------------
    def turn(self, angle: float) -> str | None:
        """Pivot on the spot by ``angle`` (rad, + left) as the odometry measures it; why not, when it could not.

        The yaw is summed sample by sample, so a half turn does not wrap. The rate slows near
        the end so the robot does not overshoot; an obstacle or range stop does not hold a pivot
        (the supervisor only blocks forward motion for them), any other stop does.
        """
        robot, opt = self.robot, self.options
        w_max = self._turn_rate()
        period = 1.0 / robot.control_rate
        last = robot.wait_for_telemetry().yaw
        turned = 0.0
        start = time.monotonic()
        deadline = start + self.pivot_allowance(angle)
        held_since: float | None = None
        self.enter(_S.TURNING)
        try:
            while True:
                self.check()
                yaw = robot.wait_for_telemetry().yaw
                turned += wrap_angle(yaw - last)
                last = yaw
                err = angle - turned
                if abs(err) <= opt.turn_tolerance:
                    return None
                w = math.copysign(min(w_max, max(0.1, 2.0 * abs(err))), err)
                robot.controller.request(0.0, w)
                now = time.monotonic()
                if set(robot.supervisor.active) - {StopReason.OBSTACLE, StopReason.BOARD_RANGE_STOP}:
                    held_since = held_since or now
                    if now - held_since > opt.stop_timeout:
                        return f"pivot held at {turned:+.2f} of {angle:+.2f} rad: {robot.supervisor.describe()}"
                else:
                    held_since = None
                if now > deadline:
                    return f"pivot of {angle:+.2f} rad reached only {turned:+.2f} rad in {deadline - start:.0f} s"
                time.sleep(period)
        finally:
            robot.stop()

    def _turn_rate(self) -> float:
        """rad/s of a pivot: the option's, within the robot's limit."""
        return min(self.options.turn_speed, self.robot.config.limits.max_angular_speed)

    def pivot_allowance(self, angle: float) -> float:
        """s a pivot of ``angle`` may take before it is given up (three times its time at the rate, + 10 s)."""
        return 10.0 + 3.0 * abs(angle) / self._turn_rate()

    def look_back(self, station: int, s: float) -> str | None:
        """Pivot, settle, scan what is behind, pivot back, settle; why not, when a pivot did not finish."""
        angle = self.options.look_back_angle
        why = self.turn(angle)
        if why is None:
            self.settle()
            self.scan_here(station, s, look_back=True)
            why = self.turn(-angle)
        if why is None:
            self.settle()
        return why

    def levelling_allowance(self) -> float:
        """s a levelling spin may take: its pivots' allowances, a settle and a stand at each heading."""
        lev = self.options.levelling
        stand = 0.0 if lev is None else lev.stand
        return sum(self.pivot_allowance(a) for a in LEVELLING_TURNS if a) + len(LEVELLING_TURNS) * (
            self.options.settle_timeout + stand + 1.0
        )

    def level(self, s: float) -> str | None:
        """A levelling spin here (see :mod:`.levelling`); the station goes into the recording as an event.
        Returns why the route must end (a pivot that did not finish), else None: a spin whose result is
        refused is reported and the route goes on, not levelled there."""
        lev = self.options.levelling
        assert lev is not None
        self.robot.stop()
        self.settle()
        self.enter(_S.LEVELLING)
        out = level(self.robot.odometry, lev, turn=self.turn, settle=self.settle)
        self.enter(_S.DRIVING)
        fields = {"s": s, "applied": out.applied, **({} if out.station is None else out.station.as_dict())}
        if out.applied and out.station is not None:
            st = out.station
            msg = (f"levelled at {s:.1f} m: the tilt sensor reads pitch {1e3 * (st.applied_pitch or 0):+.1f},"
                   f" roll {1e3 * (st.applied_roll or 0):+.1f} mrad high ({st.stands} stands, misfit"
                   f" {1e3 * st.residual:.2f} mrad); taken out of the odometry from here")  # fmt: skip
            self.levellings.append(st)
            self.event("levelling", msg, **fields)
            return None
        log.warning("%s", out.why)
        self.event("levelling_refused", out.why or "not levelled", **fields)
        if out.turn_failed:
            msg = f"route ended at {s:.1f} m of {self.route_length:.1f} m: {out.why}"
            self.event("route_blocked", msg, reason="turn", s=s)
            return msg
        return None

    # -- a capture's route --------------------------------------------------------------
    def survey(self, route: Route) -> MissionEnd:
        """Drive ``route`` as a capture does: level at the start (and every ``levelling.every`` m),
        scan at the start and at each station (stop-and-scan), look back, end at a hold."""
        robot, opt = self.robot, self.options
        lim = robot.config.limits
        max_v = min(opt.speed or lim.max_linear_speed, lim.max_linear_speed)
        follower = RouteFollower(route.points, max_v=max_v, max_omega=lim.max_angular_speed,
                                 lookahead=opt.lookahead, tolerance=opt.tolerance)  # fmt: skip
        stations = route.stations(opt.scan_spacing) if opt.mode == "stop-and-scan" else np.zeros(0)
        self.stations_total = len(stations)
        plan = _Plan(stations=stations)
        plan.next_look = math.inf if opt.look_back_every is None else max(opt.look_back_every, LOOK_BACK_MIN)
        timeout = opt.route_timeout
        if timeout is None:
            timeout = 60.0 + 3.0 * (route.length + 2.0) / max_v + len(stations) * (opt.settle_timeout + 10.0)
            if opt.look_back_every is not None:  # each: two pivots (each with its own deadline), settles, a scan
                pivot = self.pivot_allowance(opt.look_back_angle)
                timeout += math.ceil(route.length / opt.look_back_every) * (2 * pivot + 2 * opt.settle_timeout + 10.0)
        lev = opt.levelling
        if lev is not None:
            timeout += math.ceil(route.length / (lev.every or math.inf) + 1) * self.levelling_allowance()
            if (why := self.level(0.0)) is not None:
                return MissionEnd(completed=False, ended_by="turn", message=why)
            plan.next_level = math.inf if lev.every is None else lev.every
            plan.level_every = lev.every or math.inf
        if len(stations):
            self.settle()
            self.scan_here(0, 0.0)
            plan.k = 1
        return self.follow(follower, timeout=timeout, stop_timeout=opt.stop_timeout, plan=plan)

    # -- the driving loop (both users) --------------------------------------------------
    def follow(
        self,
        follower: RouteFollower,
        *,
        timeout: float,
        stop_timeout: float,
        on_step: Callable[[Pose, RouteFollower], None] | None = None,
        plan: _Plan | None = None,
    ) -> MissionEnd:
        """Drive ``follower``'s route to its end, stopping where ``plan`` says; how it ended.

        Held stopped by the supervisor for ``stop_timeout`` s, the route ends (after clearing a
        board fault, when ``fault_retries`` allows); after ``timeout`` s too. ``on_step(pose,
        follower)`` is called after each drive request.
        """
        robot = self.robot
        plan = plan or _Plan()
        stations = plan.stations
        period = 1.0 / robot.control_rate
        start = time.monotonic()
        blocked_since: float | None = None
        self.enter(_S.DRIVING)
        while True:
            self.check()
            pose = robot.wait_for_telemetry()
            x, y, _ = pose.position
            v, w, done = follower.command(x, y, pose.yaw)
            self.progress_m = follower.progress if not done else self.route_length
            if plan.k < len(stations) and (done or follower.progress >= stations[plan.k] - 1e-6):
                if (end := self._at_station(follower, plan, done)) is not None:
                    return end
                continue
            if plan.k >= len(stations) and follower.progress >= plan.next_level - 1e-6 and not done:  # continuous
                robot.stop()
                plan.next_level = follower.progress + plan.level_every
                if (why := self.level(follower.progress)) is not None:
                    return MissionEnd(completed=False, ended_by="turn", message=why, progress_m=follower.progress)
                self.enter(_S.DRIVING)
                continue
            if done:
                robot.stop()
                msg = f"route completed: {self.route_length:.1f} m"
                return MissionEnd(completed=True, ended_by=None, message=msg, progress_m=self.progress_m, pose=pose)
            if plan.k < len(stations):
                v, w = slow_on_the_same_arc(v, w, self._approach_speed(float(stations[plan.k]) - follower.progress))
            robot.controller.request(v, w)
            if on_step is not None:
                on_step(pose, follower)
            now = time.monotonic()
            if not robot.supervisor.ok:
                self.enter(_S.BLOCKED)
                blocked_since = blocked_since or now
                if now - blocked_since > stop_timeout:
                    robot.stop()
                    if self._clear_fault(stop_timeout):
                        blocked_since = None
                        continue
                    return self._blocked(follower)
            else:
                if blocked_since is not None:
                    self.enter(_S.DRIVING)
                blocked_since = None
            if now - start > timeout:
                robot.stop()
                where = f"{follower.progress:.1f} of {self.route_length:.1f} m"
                msg = f"route not finished within {timeout:.0f} s ({where})"
                self.event("route_timeout", msg)
                return MissionEnd(completed=False, ended_by="timeout", message=msg, progress_m=follower.progress)
            time.sleep(period)

    def _at_station(self, follower: RouteFollower, plan: _Plan, done: bool) -> MissionEnd | None:
        """Stop, settle and scan at the next station; look back and level there when due."""
        robot, opt = self.robot, self.options
        s = float(plan.stations[plan.k])
        robot.stop()
        self.settle()
        self.scan_here(plan.k, s)
        if s >= plan.next_look - 1e-6:
            plan.next_look = s + opt.look_back_every
            why = self.look_back(plan.k, s)
            if why is not None:
                msg = f"route ended at {follower.progress:.1f} m of {self.route_length:.1f} m: {why}"
                self.event("route_blocked", msg, reason="turn", s=follower.progress)
                return MissionEnd(completed=False, ended_by="turn", message=msg, progress_m=follower.progress)
        if follower.progress >= plan.next_level - 1e-6 and not done:
            plan.next_level = follower.progress + plan.level_every
            if (why := self.level(follower.progress)) is not None:
                return MissionEnd(completed=False, ended_by="turn", message=why, progress_m=follower.progress)
        plan.k += 1
        self.enter(_S.DRIVING)
        return None

    def _approach_speed(self, to_go: float) -> float:
        """m/s that stops at a station ``to_go`` m ahead, braking at 80 % of the limit: braking only
        once past it left every scan 8 cm beyond its station on the twin (15 cm at the full limit)."""
        decel = 0.8 * self.robot.config.limits.max_linear_accel
        return max(STATION_CREEP, math.sqrt(2.0 * decel * max(0.0, to_go)))

    def _clear_fault(self, stop_timeout: float) -> bool:
        """Clear a stop that is only a board fault, when ``fault_retries`` allows; True when driving may go on."""
        robot = self.robot
        active = robot.supervisor.active
        if not active or set(active) != {StopReason.BOARD_FAULT} or self.faults_cleared >= self.options.fault_retries:
            return False
        what = robot.supervisor.describe()
        robot.clear()
        if not robot.supervisor.ok:
            return False
        self.faults_cleared += 1
        self.event("fault_cleared", f"cleared after {stop_timeout:g} s stopped: {what}",
                   retries_left=self.options.fault_retries - self.faults_cleared)  # fmt: skip
        if self.flippers is not None:
            robot.set_flippers(self.flippers)
        return True

    def _blocked(self, follower: RouteFollower) -> MissionEnd:
        robot = self.robot
        active = robot.supervisor.active
        safety = robot.supervisor.describe()
        where = f"at {follower.progress:.1f} m of {self.route_length:.1f} m"
        if StopReason.OBSTACLE in active or StopReason.BOARD_RANGE_STOP in active:
            tel = robot.board.latest
            rng = "" if tel is None or tel.range is None else f" {tel.range:.2f} m ahead"
            msg = f"route ended {where}: obstacle{rng} (safety stop: {safety})"
            self.event("route_blocked", msg, reason="obstacle", s=follower.progress)
            if self._scan is not None and self.options.mode == "stop-and-scan":
                self.settle()
                self.scan_here(self.stations_done, follower.progress)
            return MissionEnd(completed=False, ended_by="obstacle", message=msg, progress_m=follower.progress,
                              safety=safety)  # fmt: skip
        msg = f"route ended {where}: {safety}"
        self.event("route_blocked", msg, reason="safety", s=follower.progress)
        return MissionEnd(completed=False, ended_by="safety", message=msg, progress_m=follower.progress, safety=safety)
