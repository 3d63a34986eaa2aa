"""The host-board twin: the robot's main firmware, serving the serial protocol on a pty.

Behaviour (what a driver and its tests can rely on):

* **HELLO** on every boot (power-on and after a reset; seq 0, the first frame), and in answer
  to every PC HELLO (without restarting its seq). A PC HELLO with another spec hash or protocol
  version still gets an answer (seeded with 0, so the PC can read it and report the mismatch)
  plus a LOG error. **Motion needs a matching HELLO**: MOTOR_TARGETS, SET_PARAM and CLEAR_ESTOP
  are refused with NACK ``no_hello`` until a PC HELLO since this boot, and with ``spec_mismatch``
  after one that does not match, until a matching one (a PC that sends the wrong hash in its
  HELLO but seeds its CRCs right would otherwise drive a board it believes is another build).
* **A good CRC earns an answer.** A frame whose CRC is good has a trusted seq and id, so one the
  firmware does not act on gets a NACK saying why (``unknown_message``, ``bad_length``,
  ``spec_mismatch`` for another header version, ``unknown_param``, ``bad_value``) instead of a
  silent drop that leaves the PC to time out. A frame whose CRC fails is dropped unanswered
  (nothing in it, not even who to answer, can be trusted); ACK / NACK are never answered.
* **Heartbeat watchdog.** Motors run only while the PC's HEARTBEATs arrive: more than
  ``watchdog_timeout`` after the last one, all targets drop to zero (tracks held at 0 m/s,
  flippers hold their angle), ``status.watchdog_stop`` is set, a FAULT ``watchdog_stop`` and a
  TELEMETRY frame go out at once. Restarting needs heartbeats again *and* a fresh
  MOTOR_TARGETS (which clears the flag). MOTOR_TARGETS while no heartbeat is alive is refused
  (NACK ``not_ready``). The board sends its own HEARTBEAT at 10 Hz, echoing the PC's time.
* **E-stop latch.** ESTOP zeroes the targets and latches ``status.estop``; MOTOR_TARGETS is
  refused (NACK ``estopped``) until CLEAR_ESTOP, after which motors stay at zero until a
  fresh MOTOR_TARGETS. Fail-safe: any frame with ESTOP's id and a good CRC latches, whatever
  else is wrong with it.
* **Range stop.** When the range sensor reads below ``range_stop_distance`` while the tracks
  are commanded forward (mean target > 0), the track targets drop to zero, ``status.range_stop``
  is set and a FAULT ``range_stop`` (detail: range in mm) goes out. Reversing or turning on the
  spot stays allowed; the flag clears when the obstacle is 10 % (at least 5 cm) farther than the
  limit again (or a non-forward command is accepted); driving on needs a fresh MOTOR_TARGETS.
* **Clamping is said.** Track and flipper targets beyond the board's limits (``max_track_speed``,
  ``max_flipper_speed``, the read-only flipper angle limits) are clamped and the ACK's flags say
  which; so is a forward command held at zero by the range stop.
* **Parameters** (the spec's parameter table: defaults, ranges, read-only, forwarding).
  SET_PARAM / GET_PARAM answer PARAM_VALUE then ACK, or NACK ``bad_value`` for a value outside
  the parameter's range (bounds compared as float32) and ``read_only_param``; parameters are
  forwarded to the slaves with SLAVE_PARAM_SET as the spec says.
* **Telemetry** at ``telemetry_rate`` (sampled on the 1 kHz firmware tick): encoder counts
  accumulated from the slaves' 24-bit reports, currents, tilt, range, status bits.
* **Faults.** FAULT for watchdog and range stops, a slave lost or back after bus-off, slave
  overcurrent / encoder faults, a slave built from another spec, and ``board_reset`` after a
  reset. LOG lines say what happened in words.

Units on the wire are the spec's: MOTOR_TARGETS are robot-frame (positive forward / arm up);
the host applies each motor's wiring inversion when commanding the slaves. TELEMETRY encoder
counts and currents are the motors' own (an inverted motor counts down while the robot drives
forward), as the slaves measure them.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m
from ..firmware_protocol.errors import ProtocolError
from . import host_rules as rules
from .host_can import Notice, SlaveSide

if TYPE_CHECKING:
    from .pty_port import PtyPort

__all__ = ["HostBoard", "HostSettings"]

log = logging.getLogger(__name__)

P = m.ParamId
S = m.Status
F = m.FaultCode
N = m.NackCode
A = m.AckFlags
_OFF, _VEL, _POS = rules.OFF, rules.VEL, rules.POS
_ESTOP_ID = m.Estop.MSG_ID
#: answers: never answered themselves, so a peer that echoes what it hears cannot make a loop
_ANSWER_IDS = frozenset({m.Ack.MSG_ID, m.Nack.MSG_ID})
#: commands refused until the PC's matching HELLO since this boot (the HELLO rule)
_NEED_HELLO = (m.MotorTargets, m.SetParam, m.ClearEstop)


class ResetCause(enum.IntEnum):
    """FAULT board_reset detail."""

    POWER_ON = 0
    EXTERNAL = 1  # reset line / injected
    BROWNOUT = 2


@dataclass(frozen=True, kw_only=True)
class HostSettings:
    """What the host firmware is built and wired with (from the robot configuration)."""

    params: dict[int, float]  # ParamId -> default value
    motor_slave: tuple[int, ...]  # slave id per motor (six motors, spec order)
    motor_channel: tuple[int, ...]
    motor_inverted: tuple[bool, ...]
    motor_kind: tuple[str, ...]  # "track" / "flipper"
    slave_ids: tuple[int, ...] = (1, 2, 3)
    flipper_min_angle: float = m.SPEC.parameters["flipper_min_angle"].default  # rad, the arms' mechanical stops
    flipper_max_angle: float = m.SPEC.parameters["flipper_max_angle"].default
    firmware_version: str = "1.0.0-sim"
    board_kind: int = int(m.BoardKind.SIMULATOR)
    heartbeat_rate: float = m.SPEC.serial.board_heartbeat_rate  # Hz, the board's own HEARTBEAT
    slave_command_rate: float = m.SPEC.can.host_command_rate  # Hz, SLAVE_TARGETS to each slave
    slave_timeout: float = m.SPEC.can.slave_timeout  # s without any frame from a slave -> slave_lost
    sensor_rate: float = 100.0  # Hz, tilt and range sampling
    boot_time: float = m.SPEC.serial.boot_time  # s from reset release to HELLO


class HostBoard:
    """Host firmware: serial protocol to the PC on ``port``, CAN to the slaves on ``bus``.

    The simulation calls :meth:`poll` once per tick (CAN, power-on, and serial bytes unless
    :meth:`serve_serial` answers them as they arrive) and :meth:`step` on every 1 kHz firmware
    tick; ``read_tilt`` / ``read_range`` sample the sensors (None = no reading). Every entry
    point takes :attr:`lock`, so the UART interrupt and the main loop never interleave.
    """

    def __init__(
        self,
        settings: HostSettings,
        port: PtyPort,
        bus: can.BusABC | None,
        *,
        read_tilt: Callable[[float], tuple[float, float] | None],
        read_range: Callable[[float], float | None],
        clock: Callable[[float], float] | None = None,
    ) -> None:
        self.settings = settings
        self.port = port
        self.bus = bus
        self.read_tilt = read_tilt
        self.read_range = read_range
        self.clock = clock  # time.monotonic() of a received chunk -> simulation time
        #: the board's decoder reports frames with a good CRC it refuses, so it can NACK them
        self.decoder = codec.FrameDecoder(rejects=True)
        #: held for every state change: the 1 kHz step, the main-loop poll and the UART interrupt
        self.lock = threading.RLock()
        self._now: Callable[[], float] | None = None
        self.stats = {"rx_frames": 0, "tx_frames": 0, "can_tx": 0, "can_rx": 0, "can_errors": 0, "resets": 0}
        #: NACKs sent, by code name (what a test or a bench reads to see the board's refusals)
        self.nacks: dict[str, int] = {}
        self.alive = False
        self._power_on_at: float | None = 0.0
        self._boot(0.0, ResetCause.POWER_ON, announce=False)

    # -- power and reset -----------------------------------------------------------------
    def _boot(self, t: float, cause: ResetCause, *, announce: bool = True) -> None:
        st = self.settings
        self.boot_t = t
        self.cause = cause
        # the spec's defaults, the build's values over them, the wiring's limits for the read-only ones
        self.params: dict[int, float] = {pid: ps.default for pid, ps in rules.PARAMS.items()} | dict(st.params)
        self.params[P.FLIPPER_MIN_ANGLE] = st.flipper_min_angle
        self.params[P.FLIPPER_MAX_ANGLE] = st.flipper_max_angle
        self.seq = 0
        #: the PC's HELLO since this boot: None (none yet), True (matches this build), False (another spec)
        self.pc_hello: bool | None = None
        self.decoder.reset()
        self.last_hb: float | None = None
        self.pc_time = 0
        self.estop = False
        self.watchdog_stop = False
        self.range_stop = False
        self.targets_valid = False  # a MOTOR_TARGETS is in force
        self.modes = [_OFF] * 6
        self.targets = [0.0] * 6  # robot frame
        self.tilt: tuple[float, float] | None = None
        self.range: float | None = None
        #: the CAN side: the slaves as last heard, the encoder counts and currents they report
        self.can = SlaveSide(st, self.bus, self.stats)
        self.next_telemetry = t + st.boot_time
        self.next_heartbeat = t + st.boot_time
        self.next_command = t + st.boot_time
        self.next_sensor = t + st.boot_time
        self.hello_due: float | None = t + st.boot_time
        self.announce = announce
        self.alive = True

    def reset(self, t: float, downtime: float = 0.2, cause: ResetCause = ResetCause.EXTERNAL) -> None:
        """Pull the reset line: silent for ``downtime`` s, then boot with all state lost."""
        with self.lock:
            self.alive = False
            self.stats["resets"] += 1
            self._power_on_at = t + downtime
            self._pending_cause = cause
        log.info("host twin: reset at %.3f s (%.3f s down)", t, downtime)

    # -- helpers ------------------------------------------------------------------------
    def uptime(self, t: float) -> float:
        return max(0.0, t - self.boot_t)

    def board_us(self, t: float) -> int:
        return round(self.uptime(t) * 1e6)

    def send(self, msg: object) -> None:
        frame = codec.encode_frame(msg, self.seq)
        self.seq = (self.seq + 1) & 0xFFFF
        self.port.write(frame)
        self.stats["tx_frames"] += 1

    def fault(self, t: float, code: F, source: int = 0, detail: int = 0) -> None:
        self.send(m.Fault(code=code, source=source, detail=int(detail), board_time=self.board_us(t)))

    def log_line(self, level: m.LogLevel, text: str) -> None:
        raw = text.encode("utf-8")[:96]
        self.send(m.Log(level=level, text=raw.decode("utf-8", "ignore")))
        log.debug("host twin LOG %s: %s", level.name, text)

    def hello(self, t: float) -> None:
        self.send(
            m.Hello(
                board_kind=self.settings.board_kind,
                board_id=0,
                firmware_version=self.settings.firmware_version[:16],
                uptime=min(self.uptime(t), 4294967.0),
            )
        )

    def heartbeat_alive(self, t: float) -> bool:
        return self.last_hb is not None and t - self.last_hb <= self.params[P.WATCHDOG_TIMEOUT]

    def status(self) -> int:
        bits = 0
        if self.estop:
            bits |= S.ESTOP
        if self.watchdog_stop:
            bits |= S.WATCHDOG_STOP
        if self.range_stop:
            bits |= S.RANGE_STOP
        if self.targets_valid and not self.estop and any(mo != _OFF for mo in self.modes):
            bits |= S.MOTORS_ENABLED
        bits |= self.can.status_bits()
        if self.tilt is not None:
            bits |= S.TILT_VALID
        if self.range is not None:
            bits |= S.RANGE_VALID
        return bits

    def telemetry(self, t: float) -> None:
        enc = tuple(((e + (1 << 31)) & 0xFFFFFFFF) - (1 << 31) for e in self.can.enc)
        cur = tuple(max(-32.0, min(32.0, c)) for c in self.can.current)
        pitch, roll = self.tilt if self.tilt is not None else (0.0, 0.0)
        rng = self.range if self.range is not None else 0.0
        self.send(
            m.Telemetry(
                board_time=self.board_us(t),
                encoder=enc,
                current=cur,
                pitch=max(-3.1416, min(3.1416, pitch)),
                roll=max(-3.1416, min(3.1416, roll)),
                range=max(0.0, min(65.535, rng)),
                status=m.Status(self.status()),
            )
        )

    def stop_all(self, t: float) -> None:
        """Targets to zero: tracks held at 0 m/s, flippers hold where they are."""
        self.targets_valid = False
        self.modes = [_VEL if mo != _OFF else _OFF for mo in self.modes]
        self.targets = [0.0] * 6
        self.next_command = t  # tell the slaves now

    # -- the firmware's I/O: UART interrupt and main-loop poll ------------------------------
    def serve_serial(self, now: Callable[[], float]) -> None:
        """Answer the serial line as it arrives (the UART interrupt), not once per :meth:`poll`.

        ``now()`` is the simulation time at the moment of the call. Each chunk is decoded and
        handled on the port's thread under :attr:`lock`: ACK / NACK / PARAM_VALUE go out at
        once through the paced writer; new motor targets reach the slaves on the next 1 kHz
        step, as on the real board. :meth:`poll` still handles the CAN bus and power-on.
        """
        self._now = now
        self.port.on_receive = self._uart_rx

    def clock_slipped(self, dt: float) -> None:
        """The simulation let its clock fall ``dt`` s behind the wall clock (the machine stalled).

        Heartbeat arrivals were stamped on the wall clock; their image on the simulation clock
        moves back with it, so the watchdog keeps timing them as the PC sent them: a stall
        neither fires it early (the PC was on time) nor holds it off (the PC really stopped).
        Call under :attr:`lock`, together with the change of the mapping.
        """
        if self.last_hb is not None:
            self.last_hb -= dt

    def stop_serving(self) -> None:
        """Back to polling the UART from :meth:`poll` (a hand-stepped simulation)."""
        if self.port.on_receive == self._uart_rx:
            self.port.on_receive = None
        self._now = None

    def _uart_rx(self, stamp: float, data: bytes) -> None:
        now = self._now
        if now is None:
            return
        with self.lock:
            if not self.alive or self.hello_due is not None:
                return  # in reset or still booting: the UART is not listening yet
            self._serial_chunk(now(), stamp, data)

    def poll(self, t: float) -> None:
        """Main-loop I/O at ``t``: power-on after a reset, queued serial bytes, the CAN bus."""
        with self.lock:
            chunks = self.port.read()  # empty while serve_serial() takes the bytes as they arrive
            if not self.alive:
                if self._power_on_at is not None and t >= self._power_on_at:
                    self._power_on_at = None
                    self._boot(t, getattr(self, "_pending_cause", ResetCause.EXTERNAL))
                else:
                    self.can.receive(t, discard=True)
                    return
            if self.hello_due is not None:  # still booting: the UART is not listening yet
                self.can.receive(t, discard=True)
                return
            for stamp, data in chunks:
                self._serial_chunk(t, stamp, data)
            self._report(t, self.can.receive(t))

    def _serial_chunk(self, t: float, stamp: float, data: bytes) -> None:
        # arrival on the simulation clock (the same clock the watchdog runs on); may be slightly
        # ahead of ``t`` when the simulation lags the wall clock, never before this boot
        t_rx = t if self.clock is None else max(self.boot_t, self.clock(stamp))
        for d in self.decoder.feed(data):
            self.stats["rx_frames"] += 1
            try:
                if isinstance(d, codec.Rejected):
                    self._on_rejected(t, d)
                else:
                    self._on_serial(t, d.msg, d.seq, t_rx)
            except ProtocolError as err:  # a reply we could not encode: a firmware bug, say so
                log.error("host twin: %s", err)

    def _report(self, t: float, notices: list[Notice]) -> None:
        """Tell the PC what the CAN side saw, in order; a lost slave stops the motors."""
        for n in notices:
            if n.fault is not None:
                self.fault(t, *n.fault)
            if n.log is not None:
                self.log_line(*n.log)
            if n.lost and self.targets_valid:
                self.stop_all(t)

    # -- serial commands -----------------------------------------------------------------
    def _ack(self, msg: object, seq: int, flags: int = 0) -> None:
        self.send(m.Ack(acked_id=type(msg).MSG_ID, acked_seq=seq, flags=A(flags)))

    def _nack(self, msg_id: int, seq: int, code: m.NackCode) -> None:
        self.nacks[code.name.lower()] = self.nacks.get(code.name.lower(), 0) + 1
        self.send(m.Nack(acked_id=msg_id, acked_seq=seq, code=code))

    def _on_rejected(self, t: float, r: codec.Rejected) -> None:
        """A frame with a good CRC the spec refuses: answer it (the PC would otherwise wait for a timeout)."""
        log.debug("host twin: refused frame seq %d: %s", r.seq, r.detail)
        if r.msg_id == _ESTOP_ID:  # fail-safe: whatever is wrong with it, the PC asked to stop
            self._latch_estop(t, r.seq, f"unknown: a malformed ESTOP, {r.detail}")
            return
        if r.msg_id in _ANSWER_IDS:
            return
        self._nack(r.msg_id, r.seq, rules.refusal(r))

    def _on_serial(self, t: float, msg: object, seq: int, t_rx: float | None = None) -> None:
        if isinstance(msg, m.Heartbeat):
            # the watchdog counts from when the bytes arrived, not from when they were handled
            arrived = t if t_rx is None else t_rx
            self.last_hb = arrived if self.last_hb is None else max(self.last_hb, arrived)
            self.pc_time = msg.sender_time
            return
        if isinstance(msg, m.Hello):
            self._on_hello(t, msg)
            return
        msg_id = type(msg).MSG_ID
        if type(msg).DIRECTION != "pc_to_board":  # a board-to-PC message: not the PC's to send
            if msg_id not in _ANSWER_IDS:
                self._nack(msg_id, seq, N.UNKNOWN_MESSAGE)
            return
        if isinstance(msg, _NEED_HELLO) and not self.pc_hello:
            self._nack(msg_id, seq, N.NO_HELLO if self.pc_hello is None else N.SPEC_MISMATCH)
            return
        if isinstance(msg, m.MotorTargets):
            self._on_targets(t, msg, seq)
        elif isinstance(msg, m.Estop):
            self._latch_estop(t, seq, m.EstopSource(msg.source).name.lower())
        elif isinstance(msg, m.ClearEstop):
            if self.estop:
                self.log_line(m.LogLevel.INFO, "e-stop cleared; motors stay at zero until new targets")
            self.estop = False
            self._ack(msg, seq)
        elif isinstance(msg, m.SetParam):
            self._on_set_param(t, msg, seq)
        elif isinstance(msg, m.GetParam):
            self.send(m.ParamValue(param=msg.param, value=self.params[int(msg.param)]))
            self._ack(msg, seq)
        else:  # a pc_to_board message this firmware does not implement
            self._nack(msg_id, seq, N.UNKNOWN_MESSAGE)

    def _on_hello(self, t: float, msg: m.Hello) -> None:
        """Answer every HELLO (seq not restarted); only a matching one opens motion (the HELLO rule)."""
        matches = msg.spec_hash == m.SPEC_HASH and msg.protocol_version == m.PROTOCOL_VERSION
        if not matches:
            self.log_line(
                m.LogLevel.ERROR,
                f"spec mismatch: PC {msg.spec_hash:08x} v{msg.protocol_version}, "
                f"board {m.SPEC_HASH:08x} v{m.PROTOCOL_VERSION}: motion refused until a matching HELLO",
            )
        self.pc_hello = matches
        self.hello(t)

    def _latch_estop(self, t: float, seq: int, source: str) -> None:
        if not self.estop:
            self.log_line(m.LogLevel.WARNING, f"e-stop latched (source: {source})")
        self.estop = True
        self.stop_all(t)
        self.send(m.Ack(acked_id=_ESTOP_ID, acked_seq=seq))
        self.telemetry(t)

    def _on_targets(self, t: float, msg: m.MotorTargets, seq: int) -> None:
        if self.estop:
            self._nack(msg.MSG_ID, seq, N.ESTOPPED)
            return
        if not self.heartbeat_alive(t):
            self._nack(msg.MSG_ID, seq, N.NOT_READY)
            return
        if any(int(mo) == _POS for mo in msg.track_mode):
            self._nack(msg.MSG_ID, seq, N.BAD_VALUE)
            return
        modes, targets, flags = rules.clamp_targets(msg, self.params)
        forward = rules.drives_forward(modes, targets)
        if forward and self.range is not None and self.range < self.params[P.RANGE_STOP_DISTANCE]:
            targets[0] = targets[1] = 0.0  # the hardware stop holds: no driving into the obstacle
            self.range_stop = True
            flags |= A.RANGE_STOP_HELD
        elif self.range_stop and not forward:
            self.range_stop = False
        self.modes = modes
        self.targets = targets
        self.targets_valid = True
        if self.watchdog_stop:
            self.watchdog_stop = False
            self.log_line(m.LogLevel.INFO, "watchdog stop cleared by new targets")
        self.next_command = t
        self._ack(msg, seq, flags)

    def _on_set_param(self, t: float, msg: m.SetParam, seq: int) -> None:
        pid = int(msg.param)
        if pid in rules.READ_ONLY:
            self._nack(msg.MSG_ID, seq, N.READ_ONLY_PARAM)
            return
        lo, hi = rules.F32_LIMITS[pid]
        value = float(msg.value)
        if not (math.isfinite(value) and lo <= value <= hi):
            self._nack(msg.MSG_ID, seq, N.BAD_VALUE)
            return
        self.params[pid] = value
        if pid == P.TELEMETRY_RATE:
            self.next_telemetry = min(self.next_telemetry, t + 1.0 / value)
        self._forward_param(pid, value)
        self.send(m.ParamValue(param=msg.param, value=value))
        self._ack(msg, seq)

    def _forward_param(self, pid: int, value: float) -> None:
        kinds = rules.FORWARDED.get(pid)
        if kinds is None:
            return
        st = self.settings
        sids = sorted({st.motor_slave[i] for i in range(6) if st.motor_kind[i] in kinds})
        self.can.send_param(pid, value, sids)

    # -- the 1 kHz firmware tick -----------------------------------------------------------
    def step(self, t: float) -> None:
        """Timed work due at ``t``: boot messages, watchdog, sensors, telemetry, slave commands."""
        if not self.alive:
            return
        with self.lock:
            self._step(t)

    def _step(self, t: float) -> None:
        if self.hello_due is not None and t >= self.hello_due:
            self.hello_due = None
            self._on_booted(t)
        if (
            self.targets_valid
            and not self.watchdog_stop
            and not self.heartbeat_alive(t)
            and not (self._now is not None and self.port.rx_pending())  # the UART interrupt runs first
        ):
            self.watchdog_stop = True
            self.stop_all(t)
            self.fault(t, F.WATCHDOG_STOP, 0, round(self.params[P.WATCHDOG_TIMEOUT] * 1000))
            self.log_line(m.LogLevel.WARNING, "no heartbeat from the PC: motors stopped")
            self.telemetry(t)
            self.next_telemetry = t + 1.0 / self.params[P.TELEMETRY_RATE]
        if t >= self.next_sensor:
            self.next_sensor = max(self.next_sensor + 1.0 / self.settings.sensor_rate, t)
            self._sample_sensors(t)
        if t >= self.next_command:
            self.next_command = max(self.next_command + 1.0 / self.settings.slave_command_rate, t)
            self._command_slaves(t)
            self._check_slaves(t)
        if t >= self.next_telemetry:
            self.next_telemetry = max(self.next_telemetry + 1.0 / self.params[P.TELEMETRY_RATE], t)
            self.telemetry(t)
        if t >= self.next_heartbeat:
            self.next_heartbeat = max(self.next_heartbeat + 1.0 / self.settings.heartbeat_rate, t)
            self.send(m.Heartbeat(sender_time=self.board_us(t), echo_time=self.pc_time))

    def _on_booted(self, t: float) -> None:
        self.hello(t)
        cause = self.cause
        if self.announce and cause != ResetCause.POWER_ON:
            self.fault(t, F.BOARD_RESET, 0, int(cause))
        self.log_line(m.LogLevel.INFO, f"host twin {self.settings.firmware_version} booted ({cause.name.lower()})")
        for pid, value in self.params.items():  # the slaves may hold values from before our reset
            self._forward_param(pid, value)

    def _sample_sensors(self, t: float) -> None:
        self.tilt = self.read_tilt(t)
        self.range = self.read_range(t)
        limit = self.params[P.RANGE_STOP_DISTANCE]
        if self.range is None:
            return
        if self.range < limit and rules.drives_forward(self.modes, self.targets) and not self.estop:
            self.targets[0] = self.targets[1] = 0.0
            self.next_command = t
            if not self.range_stop:
                self.range_stop = True
                self.fault(t, F.RANGE_STOP, 0, round(self.range * 1000))
                self.log_line(m.LogLevel.WARNING, f"range stop: obstacle at {self.range:.2f} m ahead")
        elif self.range_stop and self.range >= limit + max(0.05, 0.1 * limit):  # hysteresis over the noise
            self.range_stop = False

    def _command_slaves(self, t: float) -> None:
        st = self.settings
        self.can.send_targets(
            rules.slave_commands(st, self.modes, self.targets, valid=self.targets_valid, estop=self.estop)
        )

    def _check_slaves(self, t: float) -> None:
        self._report(t, self.can.check_lost(t, self.boot_t + self.settings.boot_time))
