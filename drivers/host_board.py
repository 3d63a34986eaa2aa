"""Typed driver for the host board: motor targets, e-stop, parameters and the telemetry stream.

It sits on a :class:`SerialLink` and speaks SI: track speeds in m/s, flipper angles in rad,
currents in A. The only hardware units are the raw encoder counts, kept in every sample
next to their SI conversion, which uses geometry passed in as plain numbers
(``metres_per_tick``, ``radians_per_flipper_tick``) so the driver needs no robot config.

The board clamps targets beyond its limits (``max_track_speed``, ``max_flipper_speed``, the
flipper angle limits) and says so in the ACK's flags; the driver warns once per kind of limit,
naming the value it was clamped to (the limits are read from the board at :meth:`HostBoard.open`),
and counts every such ACK in :attr:`HostBoard.limited`.

Telemetry arrives on the link's reader thread. Each :class:`TelemetrySample` carries both
clocks: ``board_time_us`` (the board's monotonic clock at sampling) and ``host_time_ns``
(``time.monotonic_ns()`` when the frame was read). Samples go to the callbacks (called on
the reader thread: keep them short) and into a bounded queue that drops the oldest sample
when the consumer falls behind (``stats['queue_dropped']``).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ..firmware_protocol import messages as m
from .errors import DeviceTimeoutError, DriverError
from .serial_link import LinkEvent, SerialLink

__all__ = ["FaultReport", "HostBoard", "TelemetrySample", "param_id"]

log = logging.getLogger(__name__)

_TWO32 = 1 << 32
_TWO31 = 1 << 31


P = m.ParamId
A = m.AckFlags
#: ACK flag -> (what was limited, the parameters that hold the limit, their unit)
_LIMITS: dict[A, tuple[str, tuple[P, ...], str]] = {
    A.TRACK_SPEED_LIMITED: ("track speed", (P.MAX_TRACK_SPEED,), "m/s"),
    A.FLIPPER_SPEED_LIMITED: ("flipper speed", (P.MAX_FLIPPER_SPEED,), "rad/s"),
    A.FLIPPER_ANGLE_LIMITED: ("flipper angle", (P.FLIPPER_MIN_ANGLE, P.FLIPPER_MAX_ANGLE), "rad"),
}
#: the parameters the warnings name, read at open
_LIMIT_PARAMS = tuple(pid for _, pids, _ in _LIMITS.values() for pid in pids)


def _wrap_delta(new: int, old: int) -> int:
    return ((new - old + _TWO31) % _TWO32) - _TWO31


def param_id(name: str | int) -> m.ParamId:
    """``ParamId`` from a name (``track_kp``, case-insensitive) or number; DriverError naming the choices."""
    if isinstance(name, m.ParamId):
        return name
    try:
        if isinstance(name, int) or (isinstance(name, str) and name.isdigit()):
            return m.ParamId(int(name))
        return m.ParamId[str(name).upper()]
    except (KeyError, ValueError):
        names = ", ".join(p.name.lower() for p in m.ParamId)
        raise DriverError(f"unknown host parameter {name!r}; the board has: {names}") from None


@dataclass(frozen=True, kw_only=True)
class TelemetrySample:
    """One TELEMETRY frame in SI, with both clocks."""

    seq: int
    board_time_us: int  # board monotonic clock at sampling (µs)
    host_time_ns: int  # host time.monotonic_ns() at receive
    encoder: tuple[int, ...]  # raw accumulated counts as the motors count, spec motor order (i32, wrapping)
    track_ticks: tuple[int, int]  # left, right counts in the robot's sense (positive = forward)
    track_velocity: tuple[float, float]  # m/s from the last two samples (0 for the first)
    flipper_angle: tuple[float, float, float, float]  # rad, from the counts since the board started
    current: tuple[float, ...]  # A
    pitch: float | None  # rad, None when the tilt sensor is not valid
    roll: float | None
    range: float | None  # m, None when the range sensor is not valid
    status: m.Status

    @property
    def estop(self) -> bool:
        return bool(self.status & m.Status.ESTOP)

    @property
    def watchdog_stop(self) -> bool:
        return bool(self.status & m.Status.WATCHDOG_STOP)

    @property
    def range_stop(self) -> bool:
        return bool(self.status & m.Status.RANGE_STOP)

    @property
    def motors_enabled(self) -> bool:
        return bool(self.status & m.Status.MOTORS_ENABLED)

    def slaves_ok(self) -> tuple[bool, bool, bool]:
        s = self.status
        return (bool(s & m.Status.SLAVE1_OK), bool(s & m.Status.SLAVE2_OK), bool(s & m.Status.SLAVE3_OK))


@dataclass(frozen=True, kw_only=True)
class FaultReport:
    """A FAULT from the board, with both clocks."""

    code: Any  # messages.FaultCode
    source: int
    detail: int
    board_time_us: int
    host_time_ns: int

    def __str__(self) -> str:
        who = "host" if self.source == 0 else f"slave {self.source}"
        return f"{getattr(self.code, 'name', self.code).lower()} on {who} (detail {self.detail})"


class HostBoard:
    """The host board through its serial link; a context manager."""

    def __init__(
        self,
        address: str,
        *,
        metres_per_tick: float,
        radians_per_flipper_tick: float,
        inverted: Sequence[bool] = (False,) * 6,
        baudrate: int = 1_000_000,
        queue_size: int = 2048,
        link: SerialLink | None = None,
        **link_options: Any,
    ) -> None:
        self.address = address
        self.metres_per_tick = float(metres_per_tick)
        self.radians_per_flipper_tick = float(radians_per_flipper_tick)
        if len(inverted) != 6:
            raise DriverError(f"{address}: 6 motor inversion flags expected, got {len(inverted)}")
        #: +1 / -1 per motor: the board reports the motors' own counts (an inverted motor counts down forward)
        self.signs = tuple(-1 if inv else 1 for inv in inverted)
        self.link = link or SerialLink(address, baudrate=baudrate, **link_options)
        self.telemetry: queue.Queue[TelemetrySample] = queue.Queue(maxsize=queue_size)
        self._tel_callbacks: list[Callable[[TelemetrySample], None]] = []
        self._fault_callbacks: list[Callable[[FaultReport], None]] = []
        self._state_callbacks: list[Callable[[LinkEvent], None]] = []
        self._lock = threading.Lock()
        self._last: TelemetrySample | None = None
        self._track_cmd = (0.0, 0.0)
        self._flipper_mode = (m.ControlMode.VELOCITY,) * 4
        self._flipper_cmd = (0.0, 0.0, 0.0, 0.0)
        self.params: dict[m.ParamId, float] = {}
        self.stats = {"telemetry": 0, "queue_dropped": 0, "faults": 0, "logs": 0}
        self.faults: list[FaultReport] = []
        #: ACKs whose flags said the board changed the command, by flag name (track_speed_limited, ...)
        self.limited: dict[str, int] = {}
        self._warned: set[int] = set()
        self.link.add_listener(self._on_message)
        self.link.add_frame_listener(self._on_frame)
        self.link.add_state_listener(self._on_state)

    # -- lifecycle -----------------------------------------------------------------------
    def open(self) -> HostBoard:
        self.link.open()
        self._read_limits()
        return self

    def _read_limits(self) -> None:
        """Read the limits a clamp warning names, one command at a time.

        Not in the background: a PARAM_VALUE does not say which request it answers, so an
        unawaited GET_PARAM's answer could complete a caller's SET_PARAM of the same parameter.
        """
        for pid in _LIMIT_PARAMS:
            try:
                self.get_param(pid)
            except DriverError as err:  # a board that does not answer: the warnings say "not read"
                log.debug("%s: reading %s: %s", self.address, pid.name.lower(), err)

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> HostBoard:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def hello(self) -> Any:
        """The board's last HELLO (kind, firmware version, spec hash, uptime)."""
        return self.link.hello

    # -- observers -----------------------------------------------------------------------
    def add_telemetry_callback(self, fn: Callable[[TelemetrySample], None]) -> None:
        self._tel_callbacks.append(fn)

    def add_fault_callback(self, fn: Callable[[FaultReport], None]) -> None:
        self._fault_callbacks.append(fn)

    def add_state_callback(self, fn: Callable[[LinkEvent], None]) -> None:
        """Link events (``connected``, ``lost``, ``reset``, ``refused``)."""
        self._state_callbacks.append(fn)

    @property
    def latest(self) -> TelemetrySample | None:
        return self._last

    def read_telemetry(self, timeout: float = 1.0) -> TelemetrySample:
        """The next queued sample; DeviceTimeoutError when none comes within ``timeout``."""
        try:
            return self.telemetry.get(timeout=timeout)
        except queue.Empty:
            raise DeviceTimeoutError(f"{self.address}: no telemetry within {timeout:g} s") from None

    def drain_telemetry(self) -> list[TelemetrySample]:
        out = []
        while True:
            try:
                out.append(self.telemetry.get_nowait())
            except queue.Empty:
                return out

    # -- commands ------------------------------------------------------------------------
    def _targets_msg(self) -> Any:
        return m.MotorTargets(
            track_mode=(m.ControlMode.VELOCITY, m.ControlMode.VELOCITY),
            track_velocity=tuple(round(v, 3) for v in self._track_cmd),
            flipper_mode=self._flipper_mode,
            flipper_target=tuple(round(v, 3) for v in self._flipper_cmd),
        )

    def _send_targets(self, wait: bool) -> None:
        msg = self._targets_msg()
        if wait:
            self.link.command(msg)
        else:
            self.link.send(msg)

    def set_tracks(self, left: float, right: float, *, wait: bool = False) -> None:
        """Track surface speeds (m/s, positive forward); flippers keep their last command."""
        with self._lock:
            self._track_cmd = (float(left), float(right))
            self._send_targets(wait)

    def set_flipper_positions(self, angles: Sequence[float], *, wait: bool = False) -> None:
        """Flipper arm angles (rad, 0 along the track, positive up), order FL, FR, RL, RR."""
        if len(angles) != 4:
            raise DriverError(f"{self.address}: 4 flipper angles expected, got {len(angles)}")
        with self._lock:
            self._flipper_mode = (m.ControlMode.POSITION,) * 4
            self._flipper_cmd = tuple(float(a) for a in angles)
            self._send_targets(wait)

    def set_flipper_velocities(self, rates: Sequence[float], *, wait: bool = False) -> None:
        """Flipper arm angular speeds (rad/s), order FL, FR, RL, RR."""
        if len(rates) != 4:
            raise DriverError(f"{self.address}: 4 flipper speeds expected, got {len(rates)}")
        with self._lock:
            self._flipper_mode = (m.ControlMode.VELOCITY,) * 4
            self._flipper_cmd = tuple(float(a) for a in rates)
            self._send_targets(wait)

    def stop_motors(self, *, wait: bool = False) -> None:
        """Zero track speeds and flipper speeds (not an e-stop: the next target moves again)."""
        with self._lock:
            self._track_cmd = (0.0, 0.0)
            if self._flipper_mode[0] == m.ControlMode.VELOCITY:
                self._flipper_cmd = (0.0, 0.0, 0.0, 0.0)
            self._send_targets(wait)

    def estop(self, source: m.EstopSource = m.EstopSource.PC) -> None:
        """Latch the board's e-stop (waits for the ACK)."""
        with self._lock:
            self._track_cmd = (0.0, 0.0)
        self.link.command(m.Estop(source=source))

    def clear_estop(self) -> None:
        """Release the e-stop latch; motors stay at zero until the next target."""
        self.link.command(m.ClearEstop())

    def get_param(self, name: str | int) -> float:
        """Read a host parameter (SI units, see the spec's param table)."""
        pid = param_id(name)
        reply = self.link.command(
            m.GetParam(param=pid), reply=lambda msg: msg.NAME == "PARAM_VALUE" and msg.param == pid
        )
        return self._remember(reply)

    def set_param(self, name: str | int, value: float) -> float:
        """Set a host parameter; returns the value the board now holds (it may clamp)."""
        pid = param_id(name)
        reply = self.link.command(
            m.SetParam(param=pid, value=float(value)),
            reply=lambda msg: msg.NAME == "PARAM_VALUE" and msg.param == pid,
        )
        return self._remember(reply)

    def _remember(self, reply: Any) -> float:
        if reply.NAME != "PARAM_VALUE":  # plain ACK without a value
            raise DriverError(f"{self.address}: board acknowledged but sent no PARAM_VALUE")
        self.params[reply.param] = float(reply.value)
        return float(reply.value)

    def list_params(self) -> dict[str, float]:
        """Every host parameter by name."""
        return {p.name.lower(): self.get_param(p) for p in m.ParamId}

    # -- receiving -----------------------------------------------------------------------
    def _on_state(self, ev: LinkEvent) -> None:
        if ev.kind in ("reset", "connected"):
            self._last = None  # counts restart: no velocity across the discontinuity
        if ev.kind == "reset":  # the board holds its defaults again, not what was read or set
            self.params.clear()
        for fn in list(self._state_callbacks):
            try:
                fn(ev)
            except Exception:
                log.exception("host board state callback failed")

    def _on_frame(self, msg: Any, seq: int, rx_ns: int) -> None:
        if msg.NAME == "ACK" and msg.flags:
            self._on_limited(msg.flags)

    def _on_limited(self, flags: Any) -> None:
        """An accepted command the board changed: count it, and warn once per kind with the limit it hit."""
        for flag in A:
            if not flags & flag:
                continue
            name = flag.name.lower()
            self.limited[name] = self.limited.get(name, 0) + 1
            if flag in self._warned:
                continue
            self._warned.add(flag)
            if flag == A.RANGE_STOP_HELD:
                log.warning("%s: the board's range stop holds the tracks at zero (forward targets)", self.address)
                continue
            what, pids, unit = _LIMITS[flag]
            values = [self.params.get(pid) for pid in pids]
            if any(v is None for v in values):
                limit = f"its {' / '.join(p.name.lower() for p in pids)} (not read since open or the board's reset)"
            elif len(values) == 1:
                limit = f"±{values[0]:g} {unit} ({pids[0].name.lower()})"
            else:
                limit = f"[{values[0]:g}, {values[1]:g}] {unit} ({' / '.join(p.name.lower() for p in pids)})"
            asked = self._track_cmd if flag == A.TRACK_SPEED_LIMITED else self._flipper_cmd
            log.warning(
                "%s: the board limited the %s to %s; asked %s %s (warned once; HostBoard.limited counts them)",
                self.address,
                what,
                limit,
                ", ".join(f"{v:g}" for v in asked),
                unit,
            )

    def _on_message(self, msg: Any, seq: int, rx_ns: int) -> None:
        name = msg.NAME
        if name == "TELEMETRY":
            self._on_telemetry(msg, seq, rx_ns)
        elif name == "FAULT":
            rep = FaultReport(
                code=msg.code, source=msg.source, detail=msg.detail, board_time_us=msg.board_time, host_time_ns=rx_ns
            )
            self.stats["faults"] += 1
            self.faults.append(rep)
            del self.faults[:-200]
            log.warning("%s: board fault: %s", self.address, rep)
            for fn in list(self._fault_callbacks):
                try:
                    fn(rep)
                except Exception:
                    log.exception("host board fault callback failed")
        elif name == "LOG":
            self.stats["logs"] += 1
            level = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}.get(int(msg.level), 20)
            log.log(level, "%s: board: %s", self.address, msg.text)
        elif name == "PARAM_VALUE":
            self.params[msg.param] = float(msg.value)

    def _on_telemetry(self, t: Any, seq: int, rx_ns: int) -> None:
        st = t.status
        prev = self._last
        vel = (0.0, 0.0)
        sg = self.signs
        ticks = (sg[0] * t.encoder[0], sg[1] * t.encoder[1])
        if prev is not None and t.board_time > prev.board_time_us:
            dt = (t.board_time - prev.board_time_us) * 1e-6
            vel = (
                _wrap_delta(ticks[0], prev.track_ticks[0]) * self.metres_per_tick / dt,
                _wrap_delta(ticks[1], prev.track_ticks[1]) * self.metres_per_tick / dt,
            )
        rpt = self.radians_per_flipper_tick
        sample = TelemetrySample(
            seq=seq,
            board_time_us=int(t.board_time),
            host_time_ns=rx_ns,
            encoder=tuple(t.encoder),
            track_ticks=ticks,
            track_velocity=vel,
            flipper_angle=tuple(sg[i] * t.encoder[i] * rpt for i in range(2, 6)),
            current=tuple(t.current),
            pitch=t.pitch if st & m.Status.TILT_VALID else None,
            roll=t.roll if st & m.Status.TILT_VALID else None,
            range=t.range if st & m.Status.RANGE_VALID else None,
            status=st,
        )
        self._last = sample
        self.stats["telemetry"] += 1
        q = self.telemetry
        while True:
            try:
                q.put_nowait(sample)
                break
            except queue.Full:
                try:
                    q.get_nowait()
                    self.stats["queue_dropped"] += 1
                except queue.Empty:
                    pass
        for fn in list(self._tel_callbacks):
            try:
                fn(sample)
            except Exception:
                log.exception("telemetry callback failed")
