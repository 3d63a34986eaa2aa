"""The safety supervisor: decides whether the robot may move, and says why not.

It watches the link (telemetry arriving, the board's heartbeat watchdog), the range sensor
(an obstacle closer than :meth:`Limits.stop_distance` at the current speed), the tilt
sensor (pitch/roll limits) and the board's own stop bits (e-stop, watchdog stop, hardware
range stop). Every stop it starts, and every stop the board reports, becomes a
:class:`SafetyEvent` with a reason a field engineer can read; the event goes to the
registered callbacks and to :attr:`Supervisor.events`.

It does not talk to hardware itself: :meth:`Supervisor.filter` turns a requested
(v, omega) into an allowed one, and the ``on_stop`` callback (set by the robot) sends the
zero targets or the e-stop. Stops are *conditions*, re-evaluated on every sample; a
condition clears by itself when its cause goes away (an obstacle removed, the link back),
except a tilt stop and an e-stop, which latch until :meth:`Supervisor.clear`.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["SafetyEvent", "SafetyInput", "StopReason", "Supervisor"]

log = logging.getLogger(__name__)


class StopReason(enum.Enum):
    """Why the robot is stopped (the value is the short name shown to users)."""

    LINK_LOST = "link_lost"
    HEARTBEAT_LOST = "heartbeat_lost"
    OBSTACLE = "obstacle"
    TILT = "tilt"
    ESTOP = "estop"
    BOARD_RANGE_STOP = "board_range_stop"
    BOARD_FAULT = "board_fault"


#: Reasons that stay latched until :meth:`Supervisor.clear` even when the cause went away.
LATCHING = frozenset({StopReason.TILT, StopReason.ESTOP})


@dataclass(frozen=True, kw_only=True)
class SafetyEvent:
    """One change of the safety state. ``host_time_ns`` is ``time.monotonic_ns()``."""

    host_time_ns: int
    reason: StopReason
    active: bool  # True: a stop started; False: it cleared
    message: str

    def __str__(self) -> str:
        state = "STOP" if self.active else "clear"
        return f"{state} {self.reason.value}: {self.message}"


@dataclass(frozen=True, kw_only=True)
class SafetyInput:
    """What the supervisor needs from one telemetry sample (plain SI numbers)."""

    host_time_ns: int
    speed: float  # m/s, measured forward speed (odometry)
    range_m: float | None  # None when the range sensor has no valid reading
    pitch: float | None
    roll: float | None
    board_estop: bool = False
    board_watchdog_stop: bool = False
    board_range_stop: bool = False


class Supervisor:
    """Safety state machine; thread-safe (fed by the telemetry thread, queried by the controller)."""

    def __init__(
        self,
        limits,
        *,
        clock: Callable[[], int] = time.monotonic_ns,
        on_stop: Callable[[SafetyEvent], None] | None = None,
        max_events: int = 1000,
        tilt_persistence_s: float = 0.1,
    ) -> None:
        """``limits`` is a :class:`robot.config.Limits` (stop distance, tilt limits, link timeout)."""
        self.limits = limits
        self._clock = clock
        self._on_stop = on_stop
        self._lock = threading.RLock()
        self._active: dict[StopReason, str] = {}
        self._callbacks: list[Callable[[SafetyEvent], None]] = []
        self.events: deque[SafetyEvent] = deque(maxlen=max_events)
        self._emitted = 0  # events emitted so far: event k (from 0) is events[k - _first_kept]
        self._last_input_ns: int | None = None
        self._link_up = False
        self._commanded_v = 0.0
        self.last_input: SafetyInput | None = None
        # the tilt sensor is an accelerometer: a hard stop or a bump reads as tilt for a moment
        self.tilt_persistence_ns = int(tilt_persistence_s * 1e9)
        self._tilt_since: int | None = None

    # -- observers ---------------------------------------------------------------------
    def subscribe(self, callback: Callable[[SafetyEvent], None], *, replay_from: int | None = None) -> None:
        """Call ``callback(event)`` on every stop and every clear.

        With ``replay_from`` (a :meth:`mark` or what :meth:`unsubscribe` returned), first call it
        with the kept :attr:`events` emitted from that mark on, atomically with subscribing (none
        missed, none twice): a recorder that starts after the robot does still gets the stops that
        came before it. WHY counted, not timed: an event is stamped with its sample's receive time,
        which may be earlier than a mark taken while the sample was still being handled.
        """
        with self._lock:
            if replay_from is not None:
                for ev in list(self.events)[max(0, replay_from - self._first_kept) :]:
                    callback(ev)
            self._callbacks.append(callback)

    def unsubscribe(self, callback: Callable[[SafetyEvent], None]) -> int:
        """Stop calling ``callback``; returns the mark from which it has seen nothing (for
        ``subscribe(replay_from=...)`` of whoever records next)."""
        with self._lock:
            if callback in self._callbacks:
                self._callbacks.remove(callback)
            return self._emitted

    def mark(self, *, with_active: bool = True) -> int:
        """The mark a late subscriber replays from to see every event after now — and, with
        ``with_active``, the event that set each stop still in force (so its clear comes paired)."""
        with self._lock:
            mark = self._emitted
            need = set(self._active) if with_active else set()
            first = self._first_kept
            for k in range(len(self.events) - 1, -1, -1):  # the latest event that set each stop in force
                if not need:
                    break
                ev = self.events[k]
                if ev.active and ev.reason in need:
                    need.discard(ev.reason)
                    mark = first + k
            return mark

    @property
    def _first_kept(self) -> int:
        """The mark of the oldest event still in :attr:`events` (older ones fell off its end)."""
        return self._emitted - len(self.events)

    @property
    def active(self) -> dict[StopReason, str]:
        """The stops in force, with their reasons."""
        with self._lock:
            return dict(self._active)

    @property
    def ok(self) -> bool:
        """True when nothing stops the robot."""
        with self._lock:
            return not self._active

    def describe(self) -> str:
        """One line: ``ok`` or the active stops with reasons."""
        with self._lock:
            if not self._active:
                return "ok"
            return "; ".join(f"{r.value}: {m}" for r, m in self._active.items())

    # -- state changes -------------------------------------------------------------------
    def _set(self, reason: StopReason, message: str, now: int) -> None:
        if reason in self._active:
            return
        self._active[reason] = message
        ev = SafetyEvent(host_time_ns=now, reason=reason, active=True, message=message)
        self._emit(ev)
        if self._on_stop is not None:
            try:
                self._on_stop(ev)
            except Exception:  # a failing stop action must not kill the telemetry thread
                log.exception("safety stop action failed for %s", reason.value)

    def _clear(self, reason: StopReason, message: str, now: int) -> None:
        if reason not in self._active or reason in LATCHING:
            return
        del self._active[reason]
        self._emit(SafetyEvent(host_time_ns=now, reason=reason, active=False, message=message))

    def _emit(self, ev: SafetyEvent) -> None:
        self.events.append(ev)
        self._emitted += 1
        (log.warning if ev.active else log.info)("safety %s", ev)
        for cb in list(self._callbacks):
            try:
                cb(ev)
            except Exception:
                log.exception("safety event callback failed")

    def clear(self) -> list[StopReason]:
        """Operator reset: release latched stops whose cause is gone; returns what stays active."""
        with self._lock:
            now = self._clock()
            for reason in list(self._active):
                if reason in LATCHING and not self._cause_present(reason):
                    del self._active[reason]
                    self._emit(
                        SafetyEvent(host_time_ns=now, reason=reason, active=False, message="cleared by operator")
                    )
            return list(self._active)

    def _cause_present(self, reason: StopReason) -> bool:
        s = self.last_input
        if s is None:
            return False
        if reason is StopReason.TILT:
            return self._tilt_message(s) is not None
        if reason is StopReason.ESTOP:
            return s.board_estop
        return False

    def estop(self, message: str = "e-stop requested") -> None:
        """Latch an e-stop (the robot also sends ESTOP to the board)."""
        with self._lock:
            self._set(StopReason.ESTOP, message, self._clock())

    # -- inputs --------------------------------------------------------------------------
    def link_changed(self, up: bool, detail: str = "") -> None:
        """The serial link went down (cable, reset) or came back."""
        with self._lock:
            now = self._clock()
            self._link_up = up
            if up:
                self._last_input_ns = now
                self._clear(StopReason.LINK_LOST, "link back" + (f": {detail}" if detail else ""), now)
            else:
                self._set(StopReason.LINK_LOST, "serial link lost" + (f": {detail}" if detail else ""), now)

    def set_commanded_speed(self, v: float) -> None:
        """The forward speed the controller is about to command (for the stop distance)."""
        self._commanded_v = v

    def _tilt_message(self, s: SafetyInput) -> str | None:
        lim = self.limits
        if s.pitch is not None and abs(s.pitch) > lim.max_pitch:
            return f"pitch {s.pitch:+.3f} rad beyond ±{lim.max_pitch:.3f} rad"
        if s.roll is not None and abs(s.roll) > lim.max_roll:
            return f"roll {s.roll:+.3f} rad beyond ±{lim.max_roll:.3f} rad"
        return None

    def update(self, s: SafetyInput) -> None:
        """Evaluate one telemetry sample."""
        with self._lock:
            now = s.host_time_ns
            self.last_input = s
            self._last_input_ns = now
            lim = self.limits
            self._clear(StopReason.LINK_LOST, "telemetry flowing again", now)
            # heartbeat watchdog: the board stopped the motors itself
            if s.board_watchdog_stop:
                self._set(
                    StopReason.HEARTBEAT_LOST,
                    f"host board stopped the motors: no PC heartbeat within its watchdog "
                    f"({lim.watchdog_timeout * 1e3:.0f} ms)",
                    now,
                )
            else:
                self._clear(StopReason.HEARTBEAT_LOST, "heartbeats received again", now)
            # obstacle ahead, stop distance scaled with speed
            v = max(s.speed, self._commanded_v, 0.0)
            need = lim.stop_distance(v)
            if s.range_m is not None and s.range_m < need:
                self._set(
                    StopReason.OBSTACLE,
                    f"obstacle {s.range_m:.2f} m ahead, inside the stop distance {need:.2f} m at {v:.2f} m/s",
                    now,
                )
            elif s.range_m is None or s.range_m > need + 0.05:  # hysteresis
                self._clear(StopReason.OBSTACLE, "path ahead clear", now)
            if s.board_range_stop:
                self._set(StopReason.BOARD_RANGE_STOP, "host board's hardware range stop tripped", now)
            else:
                self._clear(StopReason.BOARD_RANGE_STOP, "hardware range stop released", now)
            msg = self._tilt_message(s)
            if msg is None:
                self._tilt_since = None
            else:
                self._tilt_since = now if self._tilt_since is None else self._tilt_since
                if now - self._tilt_since >= self.tilt_persistence_ns:
                    self._set(StopReason.TILT, f"{msg} for {(now - self._tilt_since) * 1e-6:.0f} ms", now)
            if s.board_estop:
                self._set(StopReason.ESTOP, "e-stop latched on the host board", now)

    def check_timeouts(self, now_ns: int | None = None) -> None:
        """Declare the link lost when no telemetry arrived for ``limits.link_timeout``."""
        with self._lock:
            now = self._clock() if now_ns is None else now_ns
            if self._last_input_ns is None:
                return
            silent = (now - self._last_input_ns) * 1e-9
            if silent > self.limits.link_timeout:
                self._set(
                    StopReason.LINK_LOST,
                    f"no telemetry for {silent * 1e3:.0f} ms (limit {self.limits.link_timeout * 1e3:.0f} ms)",
                    now,
                )

    def board_fault(self, message: str, *, stopping: bool) -> None:
        """A FAULT from the board; ``stopping`` faults stop the robot until cleared."""
        with self._lock:
            now = self._clock()
            if stopping:
                self._set(StopReason.BOARD_FAULT, message, now)
            else:
                self._emit(SafetyEvent(host_time_ns=now, reason=StopReason.BOARD_FAULT, active=False, message=message))

    def clear_fault(self) -> None:
        with self._lock:
            self._clear(StopReason.BOARD_FAULT, "fault cleared", self._clock())

    # -- the gate ------------------------------------------------------------------------
    def filter(self, v: float, omega: float) -> tuple[float, float]:
        """The part of a requested (v, omega) that is allowed now.

        An obstacle blocks forward motion only (backing away and turning on the spot stay
        possible); every other stop blocks all motion.
        """
        with self._lock:
            s = self.last_input
            if v > 0 and s is not None and s.range_m is not None:
                need = self.limits.stop_distance(max(v, s.speed))
                if s.range_m < need:
                    self._set(
                        StopReason.OBSTACLE,
                        f"obstacle {s.range_m:.2f} m ahead, inside the stop distance {need:.2f} m at {v:.2f} m/s",
                        self._clock(),
                    )
            if not self._active:
                return v, omega
            if set(self._active) <= {StopReason.OBSTACLE, StopReason.BOARD_RANGE_STOP}:
                return min(v, 0.0), omega
            return 0.0, 0.0
