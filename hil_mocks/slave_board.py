"""Slave-board twins: each drives two motors and talks to the host over CAN.

A slave is the firmware of one motor board, run against the shared :class:`~.motor.MotorBank`:

* **Control loop (1 kHz, inside the physics step).** Track channels run a velocity PID on
  track surface speed (m/s) with the gains ``track_kp/ki/kd`` plus a feed-forward of the
  motor's back-EMF at the target speed. Flipper channels run a position PID on arm angle
  (rad) with ``flipper_kp/ki/kd``; the setpoint moves toward a position target, or at a
  velocity target's rate, no faster than ``max_flipper_speed``. Feedback is the quadrature
  count (quantized, and through the encoder faults), never the model's true angle.
* **CAN.** ``SLAVE_TARGETS`` and ``SLAVE_PARAM_SET`` addressed to this slave are obeyed
  (from the host or from anyone else on the bus, as on a real bus); ``SLAVE_ENCODERS`` and
  ``SLAVE_CURRENTS`` go out at ``slave_report_rate``, ``SLAVE_STATUS`` at ``status_rate``,
  each with its own rolling 8-bit counter.
* **Safety.** Without targets for ``host_timeout`` the slave holds its motors at zero speed
  and raises ``host_timeout``; sustained current at the limit raises ``overcurrent``; a
  motor driven hard for ``ENCODER_FAULT_TIME`` while its encoder does not move (and its
  current says it is not stalled) raises ``encoder_fault``.

Targets are in the motor's own sense of rotation (the host applies the wiring inversion).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import can
import numpy as np

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m
from ..firmware_protocol.errors import ProtocolError
from .can_bus import waiting_frames

if TYPE_CHECKING:
    from .faults import FaultSchedule
    from .motor import MotorBank

__all__ = ["Channel", "SlaveBoard", "SlaveParams"]

log = logging.getLogger(__name__)

ChannelKind = Literal["track", "flipper"]
_MASK24 = (1 << 24) - 1


def wrap24(value: int) -> int:
    """A count as the signed 24-bit value the wire carries."""
    return ((int(value) + (1 << 23)) & _MASK24) - (1 << 23)


@dataclass(kw_only=True)
class SlaveParams:
    """The loop parameters a slave holds (settable over CAN with SLAVE_PARAM_SET)."""

    track_kp: float = 20.0  # V per (m/s)
    track_ki: float = 150.0  # V per m
    track_kd: float = 0.0  # V per (m/s²)
    flipper_kp: float = 400.0  # V per rad
    flipper_ki: float = 200.0  # V per (rad·s)
    flipper_kd: float = 5.0  # V per (rad/s)
    slave_report_rate: float = 100.0  # Hz
    max_flipper_speed: float = 1.0  # rad/s
    max_track_speed: float = 1.0  # m/s
    track_accel: float = 2.0  # m/s², the speed setpoint's ramp (keeps the tracks within traction)

    _BOUNDS = {  # noqa: RUF012 - a class constant, not a field
        "track_kp": (0.0, 1e4),
        "track_ki": (0.0, 1e5),
        "track_kd": (0.0, 1e3),
        "flipper_kp": (0.0, 1e5),
        "flipper_ki": (0.0, 1e5),
        "flipper_kd": (0.0, 1e3),
        "slave_report_rate": (1.0, 1000.0),
        "max_flipper_speed": (0.01, 20.0),
        "max_track_speed": (0.01, 5.0),
        "track_accel": (0.01, 100.0),
    }

    def set(self, name: str, value: float) -> bool:
        lo, hi = self._BOUNDS[name]
        if not (math.isfinite(value) and lo <= value <= hi):
            return False
        setattr(self, name, float(value))
        return True


@dataclass(kw_only=True)
class Channel:
    """One motor channel of a slave and its loop state."""

    motor: int  # index into the MotorBank (and into the six-motor order)
    kind: ChannelKind
    unit_per_rad: float  # output unit (m of track, or rad of arm) per motor radian
    ticks_per_unit: float
    min_pos: float = -math.inf
    max_pos: float = math.inf
    mode: int = 0  # m.ControlMode value
    target: float = 0.0
    setpoint: float = 0.0  # flipper: position setpoint (rad); track: ramped speed setpoint (m/s)
    integral: float = 0.0
    prev_pos: float | None = None
    speed: float = 0.0  # filtered measured speed (unit/s)
    last_count: int = 0
    stuck_count: int | None = None
    still_since: float = 0.0  # s, when the encoder count last changed
    driven_since: float | None = None  # s, since when the drive has been hard (None: it is not)
    at_limit_since: float | None = None
    faults: int = 0  # m.SlaveFaults bits raised by this channel


class SlaveBoard:
    """The firmware of one slave board (``slave_id`` 1-3), on its own python-can bus."""

    SPEED_FILTER_TAU = 0.004  # s, low-pass on the encoder-derived speed
    ENCODER_FAULT_TIME = 0.15  # s of full drive with a motionless encoder
    OVERCURRENT_TIME = 0.5  # s at the current limit

    def __init__(
        self,
        slave_id: int,
        channels: tuple[Channel, Channel],
        bank: MotorBank,
        bus: can.BusABC | None,
        *,
        params: SlaveParams | None = None,
        supply_voltage: float = 24.0,
        host_timeout: float = 0.1,
        status_rate: float = 10.0,
        boot_time: float = 0.02,
        faults: FaultSchedule | None = None,
        spec_hash: int = m.SPEC_HASH,
    ) -> None:
        self.slave_id = slave_id
        self.channels = channels
        self.bank = bank
        self.bus = bus
        self.params = params or SlaveParams()
        self.supply = supply_voltage
        self.host_timeout = host_timeout
        self.status_period = 1.0 / status_rate
        self.boot_time = boot_time
        self.faults = faults
        self.spec_hash16 = spec_hash & 0xFFFF
        self.counters = {"enc": 0, "cur": 0, "status": 0, "param": 0}
        self.rx_counters = codec.CounterTracker()
        self.stats = {"tx": 0, "rx": 0, "rx_errors": 0, "tx_errors": 0}
        self.boot_t = 0.0
        self.last_targets_t: float | None = None
        self.host_timed_out = False
        self.bus_off_until: float | None = None
        self.report_bus_off = False
        self.next_report = 0.0
        self.next_status = 0.0
        self.reported_counts = [0, 0]
        self._ke = [float(bank.k[c.motor]) for c in channels]

    # -- state -------------------------------------------------------------------------
    @property
    def fault_bits(self) -> int:
        bits = 0
        for ch in self.channels:
            bits |= ch.faults
        if self.host_timed_out:
            bits |= int(m.SlaveFaults.HOST_TIMEOUT)
        return bits

    def state(self, t: float) -> m.SlaveState:
        if self.bus_off_until is not None or self.report_bus_off:
            return m.SlaveState.BUS_OFF
        if t - self.boot_t < self.boot_time:
            return m.SlaveState.BOOT
        if self.fault_bits & int(m.SlaveFaults.OVERCURRENT | m.SlaveFaults.ENCODER_FAULT):
            return m.SlaveState.FAULT
        if not self.host_timed_out and any(ch.mode != m.ControlMode.OFF for ch in self.channels):
            return m.SlaveState.RUNNING
        return m.SlaveState.READY

    def bus_off(self, t: float, duration: float | None) -> None:
        """The CAN controller goes bus-off: nothing sent or received until it recovers."""
        self.bus_off_until = math.inf if duration is None else t + duration
        log.info("slave %d: bus-off at %.3f s", self.slave_id, t)

    # -- CAN in ------------------------------------------------------------------------
    def poll(self, t: float) -> None:
        """Handle every frame waiting on this slave's own bus (when it has one)."""
        if self.bus is None:
            return
        for msg in waiting_frames(self.bus, self.stats, "rx_errors"):
            self.handle(t, msg)

    def handle(self, t: float, msg: can.Message) -> None:
        """One frame from the bus: obeyed when it is a command addressed to this slave."""
        if self.bus_off_until is not None or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        aid = msg.arbitration_id
        if aid & 0x7F != self.slave_id or (aid & ~0x7F) not in (0x100, 0x300):
            return  # not addressed to this slave (or a report echoed back by the bus)
        try:
            _, decoded = codec.can_decode(aid, bytes(msg.data))
        except ProtocolError:
            self.stats["rx_errors"] += 1
            return
        self.stats["rx"] += 1
        self.rx_counters.update(aid, decoded.counter)
        if isinstance(decoded, m.SlaveTargets):
            self._on_targets(t, decoded)
        elif isinstance(decoded, m.SlaveParamSet):
            self._on_param(decoded)

    def _on_targets(self, t: float, msg: m.SlaveTargets) -> None:
        self.last_targets_t = t
        self.host_timed_out = False
        for ch, mode, target in zip(self.channels, msg.mode, msg.target, strict=True):
            mode = int(mode)
            if ch.kind == "track" and mode == m.ControlMode.POSITION:
                mode = int(m.ControlMode.OFF)  # tracks have no position mode: refuse by coasting
            if mode != ch.mode:
                ch.integral = 0.0
                if ch.kind == "flipper" and ch.prev_pos is not None:
                    ch.setpoint = ch.prev_pos
                elif ch.kind == "track" and ch.mode == m.ControlMode.OFF:
                    ch.setpoint = ch.speed
                if mode == m.ControlMode.OFF:
                    ch.faults &= ~int(m.SlaveFaults.ENCODER_FAULT)
            ch.mode = mode
            ch.target = float(target)

    def _on_param(self, msg: m.SlaveParamSet) -> None:
        name = m.ParamId(msg.param).name.lower()
        ok = name in SlaveParams._BOUNDS
        if ok and not msg.get_only:
            ok = self.params.set(name, msg.value)
        value = float(getattr(self.params, name)) if name in SlaveParams._BOUNDS else 0.0
        self._send(m.SlaveParamValue(param=msg.param, value=value, ok=int(ok), counter=self._count("param")))

    # -- control (every physics step) ----------------------------------------------------
    def control(self, t: float, dt: float, voltage: np.ndarray) -> None:
        """Run both channels' loops; write the commanded voltages into ``voltage``."""
        if self.last_targets_t is not None and not self.host_timed_out and t - self.last_targets_t > self.host_timeout:
            self.host_timed_out = True
            log.info("slave %d: no targets from the host for %.3f s: holding", self.slave_id, self.host_timeout)
        booting = t - self.boot_t < self.boot_time
        counts = self.bank.counts
        faults = self.faults
        p = self.params
        for k, ch in enumerate(self.channels):
            count = int(counts[ch.motor])
            if faults is not None:
                if faults.encoder_stuck(ch.motor, t):
                    if ch.stuck_count is None:
                        ch.stuck_count = ch.last_count
                    count = ch.stuck_count
                else:
                    ch.stuck_count = None
                    noise = faults.encoder_noise(ch.motor, t)
                    if noise:
                        count += round(noise)
            if count != ch.last_count:
                ch.still_since = t
            ch.last_count = count
            pos = count / ch.ticks_per_unit
            if ch.prev_pos is None:
                ch.prev_pos = pos
                ch.setpoint = pos
            raw_speed = (pos - ch.prev_pos) / dt
            alpha = dt / (self.SPEED_FILTER_TAU + dt)
            prev_speed = ch.speed
            ch.speed += alpha * (raw_speed - ch.speed)
            accel = (ch.speed - prev_speed) / dt
            ch.prev_pos = pos
            mode = ch.mode
            if booting or mode == m.ControlMode.OFF:
                ch.integral = 0.0
                ch.setpoint = pos if ch.kind == "flipper" else ch.speed
                ch.driven_since = None  # not driven: the encoder-fault timer starts afresh
                voltage[ch.motor] = 0.0
                continue
            hold = self.host_timed_out
            if ch.kind == "track":
                goal = 0.0 if hold else max(-p.max_track_speed, min(p.max_track_speed, ch.target))
                step = p.track_accel * dt
                target = ch.setpoint + max(-step, min(step, goal - ch.setpoint))
                ch.setpoint = target
                err = target - ch.speed
                ff = self._ke[k] * target / ch.unit_per_rad
                ki = p.track_ki
                v_unsat = ff + p.track_kp * err + ki * ch.integral
                if abs(v_unsat) < self.supply or (v_unsat > 0) != (err > 0):
                    ch.integral += err * dt  # anti-windup: stop integrating into saturation
                v = ff + p.track_kp * err + ki * ch.integral - p.track_kd * accel  # D on measurement
            else:
                vmax = p.max_flipper_speed
                if hold:
                    rate = 0.0
                elif mode == m.ControlMode.POSITION:
                    goal = max(ch.min_pos, min(ch.max_pos, ch.target))
                    rate = max(-vmax, min(vmax, (goal - ch.setpoint) / dt))
                else:
                    rate = max(-vmax, min(vmax, ch.target))
                new_sp = ch.setpoint + rate * dt
                if new_sp > ch.max_pos or new_sp < ch.min_pos:
                    new_sp = max(ch.min_pos, min(ch.max_pos, new_sp))
                    rate = (new_sp - ch.setpoint) / dt
                ch.setpoint = new_sp
                err = ch.setpoint - pos
                ff = self._ke[k] * rate / ch.unit_per_rad
                v_unsat = ff + p.flipper_kp * err + p.flipper_ki * ch.integral + p.flipper_kd * (rate - ch.speed)
                if abs(v_unsat) < self.supply or (v_unsat > 0) != (err > 0):
                    ch.integral += err * dt
                v = ff + p.flipper_kp * err + p.flipper_ki * ch.integral + p.flipper_kd * (rate - ch.speed)
            v = max(-self.supply, min(self.supply, v))
            voltage[ch.motor] = v
            self._diagnose(ch, t, v)

    def _diagnose(self, ch: Channel, t: float, v: float) -> None:
        enc_bit = int(m.SlaveFaults.ENCODER_FAULT)
        i = abs(float(self.bank.current[ch.motor]))
        # Driven hard with a motionless encoder is an encoder fault only if the motor is turning:
        # a turning motor's back-EMF keeps its current well below the stall current V/R, while
        # an arm pressed against the floor (a stall, not a fault) draws close to V/R (or the limit).
        stall_current = min(abs(v) / float(self.bank.R[ch.motor]), float(self.bank.i_max[ch.motor]))
        # Timed from the later of the last tick and the start of the hard drive: an arm held still
        # for a second and then told to rise has not been "driven and still" for that second (it
        # tripped at every demo start, when the raise's first step met 1 A of a current still rising).
        if abs(v) <= 0.3 * self.supply:
            ch.driven_since = None
        elif ch.driven_since is None:
            ch.driven_since = t
        driven_still = 0.0 if ch.driven_since is None else t - max(ch.still_since, ch.driven_since)
        if driven_still > self.ENCODER_FAULT_TIME and i < 0.5 * stall_current:
            if not ch.faults & enc_bit:
                log.info("slave %d: motor %d driven but its encoder does not move", self.slave_id, ch.motor)
            ch.faults |= enc_bit
        oc_bit = int(m.SlaveFaults.OVERCURRENT)
        if i >= 0.98 * float(self.bank.i_max[ch.motor]):
            if ch.at_limit_since is None:
                ch.at_limit_since = t
            elif t - ch.at_limit_since > self.OVERCURRENT_TIME:
                ch.faults |= oc_bit
        else:
            ch.at_limit_since = None
            ch.faults &= ~oc_bit

    # -- CAN out (every physics step; cheap when nothing is due) ---------------------------
    def report(self, t: float) -> None:
        """Send the reports that are due at ``t``."""
        if t < self.next_report and t < self.next_status:
            return
        if self.bus_off_until is not None:
            if t < self.bus_off_until:
                self.next_report = t + 1.0 / self.params.slave_report_rate
                return
            self.bus_off_until = None
            self.report_bus_off = True  # first status after recovery tells the host why it went quiet
            self.next_status = t
        silent = self.faults is not None and self.faults.slave_silent(self.slave_id, t)
        if t >= self.next_report:
            self.next_report = max(self.next_report + 1.0 / self.params.slave_report_rate, t)
            if not silent:
                enc = tuple(wrap24(ch.last_count) for ch in self.channels)
                state = self.state(t)
                self._send(m.SlaveEncoders(encoder=enc, state=state, counter=self._count("enc")))
                cur = tuple(max(-32.0, min(32.0, float(self.bank.current[ch.motor]))) for ch in self.channels)
                self._send(m.SlaveCurrents(current=cur, supply=self.supply, counter=self._count("cur")))
        if t >= self.next_status:
            self.next_status = max(self.next_status + self.status_period, t)
            if not silent:
                self._send(
                    m.SlaveStatus(
                        state=self.state(t),
                        faults=m.SlaveFaults(self.fault_bits),
                        uptime=((t - self.boot_t) % 1677721.5),
                        spec_hash16=self.spec_hash16,
                        counter=self._count("status"),
                    )
                )
                self.report_bus_off = False

    def _count(self, key: str) -> int:
        c = self.counters[key]
        self.counters[key] = (c + 1) & 0xFF
        return c

    def _send(self, msg: object) -> None:
        if self.bus is None or self.bus_off_until is not None:
            return
        aid, data = codec.can_encode(msg, self.slave_id)
        try:
            self.bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False), timeout=0.01)
            self.stats["tx"] += 1
        except (can.CanError, OSError):
            self.stats["tx_errors"] += 1
