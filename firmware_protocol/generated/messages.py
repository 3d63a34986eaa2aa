# Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit.
# protocol_version 1, spec hash 19eb99aa
"""The message classes and enums of spec.yaml, as source for editors and type checkers.

Import them from :mod:`tunnelbot.firmware_protocol.messages`, which binds each class's ``SPEC``
after checking that this file was generated from the spec in the tree.
"""

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:
    from ..spec import MessageSpec

__all__ = [
    "Ack",
    "AckFlags",
    "BoardKind",
    "ClearEstop",
    "ControlMode",
    "Estop",
    "EstopSource",
    "Fault",
    "FaultCode",
    "GetParam",
    "Heartbeat",
    "Hello",
    "Log",
    "LogLevel",
    "MotorTargets",
    "Nack",
    "NackCode",
    "ParamId",
    "ParamValue",
    "SetParam",
    "SlaveCurrents",
    "SlaveEncoders",
    "SlaveFaults",
    "SlaveParamSet",
    "SlaveParamValue",
    "SlaveState",
    "SlaveStatus",
    "SlaveTargets",
    "Status",
    "Telemetry",
]

PROTOCOL_VERSION = 1
SPEC_HASH = 0x19eb99aa


class BoardKind(enum.IntEnum):
    """What kind of device sent a HELLO."""

    HOST = 0
    SLAVE = 1
    SIMULATOR = 2
    PC = 3
    # the spec's lower-case names, aliases of the members above
    host = 0
    slave = 1
    simulator = 2
    pc = 3


class ControlMode(enum.IntEnum):
    """How a motor's target is interpreted."""

    OFF = 0
    VELOCITY = 1
    POSITION = 2
    # the spec's lower-case names, aliases of the members above
    off = 0
    velocity = 1
    position = 2


class EstopSource(enum.IntEnum):
    """Who asked for an emergency stop."""

    PC = 0
    OPERATOR_BUTTON = 1
    SUPERVISOR = 2
    # the spec's lower-case names, aliases of the members above
    pc = 0
    operator_button = 1
    supervisor = 2


class NackCode(enum.IntEnum):
    """Why the host refused a frame. A NACK answers a frame whose CRC is good (so its seq and id are trusted) that the board did not act on; a frame whose CRC fails is dropped unanswered."""

    UNKNOWN_MESSAGE = 1
    BAD_VALUE = 2
    ESTOPPED = 3
    UNKNOWN_PARAM = 4
    READ_ONLY_PARAM = 5
    BAD_LENGTH = 6
    NOT_READY = 7
    NO_HELLO = 8
    SPEC_MISMATCH = 9
    # the spec's lower-case names, aliases of the members above
    unknown_message = 1
    bad_value = 2
    estopped = 3
    unknown_param = 4
    read_only_param = 5
    bad_length = 6
    not_ready = 7
    no_hello = 8
    spec_mismatch = 9


class FaultCode(enum.IntEnum):
    """Faults a board reports."""

    BOARD_RESET = 1
    WATCHDOG_STOP = 2
    OVERCURRENT = 3
    SLAVE_LOST = 4
    CAN_BUS_OFF = 5
    ENCODER_FAULT = 6
    RANGE_STOP = 7
    TILT_LIMIT = 8
    BROWNOUT = 9
    SLAVE_SPEC_MISMATCH = 10
    # the spec's lower-case names, aliases of the members above
    board_reset = 1
    watchdog_stop = 2
    overcurrent = 3
    slave_lost = 4
    can_bus_off = 5
    encoder_fault = 6
    range_stop = 7
    tilt_limit = 8
    brownout = 9
    slave_spec_mismatch = 10


class LogLevel(enum.IntEnum):
    """Severity of a LOG message."""

    DEBUG = 0
    INFO = 1
    WARNING = 2
    ERROR = 3
    # the spec's lower-case names, aliases of the members above
    debug = 0
    info = 1
    warning = 2
    error = 3


class ParamId(enum.IntEnum):
    """Parameters held by the host board (values are float32 in SI units; see the parameter table)."""

    TRACK_KP = 1
    TRACK_KI = 2
    TRACK_KD = 3
    FLIPPER_KP = 4
    FLIPPER_KI = 5
    FLIPPER_KD = 6
    WATCHDOG_TIMEOUT = 7
    TELEMETRY_RATE = 8
    RANGE_STOP_DISTANCE = 9
    MAX_TRACK_SPEED = 10
    SLAVE_REPORT_RATE = 11
    MAX_FLIPPER_SPEED = 12
    FLIPPER_MIN_ANGLE = 13
    FLIPPER_MAX_ANGLE = 14
    # the spec's lower-case names, aliases of the members above
    track_kp = 1
    track_ki = 2
    track_kd = 3
    flipper_kp = 4
    flipper_ki = 5
    flipper_kd = 6
    watchdog_timeout = 7
    telemetry_rate = 8
    range_stop_distance = 9
    max_track_speed = 10
    slave_report_rate = 11
    max_flipper_speed = 12
    flipper_min_angle = 13
    flipper_max_angle = 14


class SlaveState(enum.IntEnum):
    """A slave board's state machine."""

    BOOT = 0
    READY = 1
    RUNNING = 2
    FAULT = 3
    BUS_OFF = 4
    # the spec's lower-case names, aliases of the members above
    boot = 0
    ready = 1
    running = 2
    fault = 3
    bus_off = 4


class Status(enum.IntFlag):
    """TELEMETRY status bits."""

    ESTOP = 1 << 0
    WATCHDOG_STOP = 1 << 1
    RANGE_STOP = 1 << 2
    MOTORS_ENABLED = 1 << 3
    SLAVE1_OK = 1 << 4
    SLAVE2_OK = 1 << 5
    SLAVE3_OK = 1 << 6
    TILT_VALID = 1 << 7
    RANGE_VALID = 1 << 8
    OVERCURRENT = 1 << 9
    ENCODER_FAULT = 1 << 10
    # the spec's lower-case names, aliases of the members above
    estop = 1 << 0
    watchdog_stop = 1 << 1
    range_stop = 1 << 2
    motors_enabled = 1 << 3
    slave1_ok = 1 << 4
    slave2_ok = 1 << 5
    slave3_ok = 1 << 6
    tilt_valid = 1 << 7
    range_valid = 1 << 8
    overcurrent = 1 << 9
    encoder_fault = 1 << 10


class AckFlags(enum.IntFlag):
    """What the board changed in a command it accepted (ACK.flags); 0 when it took the command as sent."""

    TRACK_SPEED_LIMITED = 1 << 0
    FLIPPER_SPEED_LIMITED = 1 << 1
    FLIPPER_ANGLE_LIMITED = 1 << 2
    RANGE_STOP_HELD = 1 << 3
    # the spec's lower-case names, aliases of the members above
    track_speed_limited = 1 << 0
    flipper_speed_limited = 1 << 1
    flipper_angle_limited = 1 << 2
    range_stop_held = 1 << 3


class SlaveFaults(enum.IntFlag):
    """SLAVE_STATUS fault bits."""

    OVERCURRENT = 1 << 0
    ENCODER_FAULT = 1 << 1
    HOST_TIMEOUT = 1 << 2
    UNDERVOLTAGE = 1 << 3
    # the spec's lower-case names, aliases of the members above
    overcurrent = 1 << 0
    encoder_fault = 1 << 1
    host_timeout = 1 << 2
    undervoltage = 1 << 3


@dataclass(frozen=True, slots=True, kw_only=True)
class Hello:
    """Sent by the board as its first frame after power-on or a reset, and by the PC to open the link; the board answers every HELLO with its own. Its CRC is seeded with 0 and its layout never changes, so two ends built from different specs read each other's HELLO and refuse each other naming both hashes. The board accepts MOTOR_TARGETS, SET_PARAM and CLEAR_ESTOP only after a PC HELLO whose protocol_version and spec_hash match its own."""

    NAME = 'HELLO'
    LINK = 'serial'
    DIRECTION = 'both'
    MSG_ID = 0x01
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    protocol_version: int = field(default=1, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': "protocol_version of the sender's spec"})
    spec_hash: int = field(default=0x19eb99aa, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u32', 'description': "the sender's spec hash (CRC-32C of the canonical spec)"})
    board_kind: BoardKind = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': 'pc from the PC'})
    board_id: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': '0 for the host (and from the PC), the slave id for a slave'})
    firmware_version: str = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'str[16]', 'description': "the sender's software version, e.g. 1.4.2 (free text; the board ignores the PC's)"})
    uptime: float = field(metadata={'unit': 's', 'scale': 0.001, 'range': (0.0, 4294967.295), 'type': 'u32', 'description': "time since the sender started (the board's goes back after a reset; the PC may send 0)"})


@dataclass(frozen=True, slots=True, kw_only=True)
class Heartbeat:
    """Periodic keep-alive, both ways, never answered. The host stops the motors when the PC's heartbeats stop for watchdog_timeout."""

    NAME = 'HEARTBEAT'
    LINK = 'serial'
    DIRECTION = 'both'
    MSG_ID = 0x02
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    sender_time: int = field(metadata={'unit': 'us', 'scale': None, 'range': None, 'type': 'u64', 'description': "the sender's monotonic clock"})
    echo_time: int = field(metadata={'unit': 'us', 'scale': None, 'range': None, 'type': 'u64', 'description': 'sender_time of the last heartbeat received from the other end (for round-trip time), 0 if none'})


@dataclass(frozen=True, slots=True, kw_only=True)
class MotorTargets:
    """Targets for all six motors, in the robot's sense (positive forward, arms up). Tracks run in velocity mode (or off); flippers in position, velocity or off. Values beyond the board's limits are clamped and the ACK says so (ACK.flags). An accepted target clears a watchdog stop."""

    NAME = 'MOTOR_TARGETS'
    LINK = 'serial'
    DIRECTION = 'pc_to_board'
    MSG_ID = 0x10
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    track_mode: tuple[ControlMode, ...] = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8[2]', 'description': 'left and right track mode'})
    track_velocity: tuple[float, ...] = field(metadata={'unit': 'm/s', 'scale': 0.001, 'range': (-5.0, 5.0), 'type': 'i16[2]', 'description': 'left and right track surface speed, positive forward'})
    flipper_mode: tuple[ControlMode, ...] = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8[4]', 'description': 'front-left, front-right, rear-left, rear-right flipper mode'})
    flipper_target: tuple[float, ...] = field(metadata={'unit': 'rad or rad/s', 'scale': 0.001, 'range': (-3.2, 3.2), 'type': 'i16[4]', 'description': 'arm angle (position mode, 0 = along the track, positive up) or angular speed (velocity mode)'})


@dataclass(frozen=True, slots=True, kw_only=True)
class Estop:
    """Latch the emergency stop; motors off until CLEAR_ESTOP. Fail-safe - a frame with this id and a good CRC latches the stop whatever else it holds (a wrong length, an undefined source, no HELLO yet) and is ACKed."""

    NAME = 'ESTOP'
    LINK = 'serial'
    DIRECTION = 'pc_to_board'
    MSG_ID = 0x11
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    source: EstopSource = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class ClearEstop:
    """Release the e-stop latch. Motors stay at zero until a fresh MOTOR_TARGETS."""

    NAME = 'CLEAR_ESTOP'
    LINK = 'serial'
    DIRECTION = 'pc_to_board'
    MSG_ID = 0x12
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]


@dataclass(frozen=True, slots=True, kw_only=True)
class Telemetry:
    """The host's periodic state report (telemetry_rate, 100 Hz by default)."""

    NAME = 'TELEMETRY'
    LINK = 'serial'
    DIRECTION = 'board_to_pc'
    MSG_ID = 0x20
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    board_time: int = field(metadata={'unit': 'us', 'scale': None, 'range': None, 'type': 'u64', 'description': 'host board monotonic clock at sampling'})
    encoder: tuple[int, ...] = field(metadata={'unit': 'ticks', 'scale': None, 'range': None, 'type': 'i32[6]', 'description': "accumulated quadrature counts per motor, in the motor's own sense (an inverted motor counts down while its part moves forward / up); wraps at 2^31; restart from the slaves' counts after a board reset"})
    current: tuple[float, ...] = field(metadata={'unit': 'A', 'scale': 0.001, 'range': (-32.0, 32.0), 'type': 'i16[6]', 'description': "motor currents, in the motor's own sense"})
    pitch: float = field(metadata={'unit': 'rad', 'scale': 0.0001, 'range': (-3.1416, 3.1416), 'type': 'i16', 'description': 'body pitch from the tilt sensor, positive nose down (REP-103 about y)'})
    roll: float = field(metadata={'unit': 'rad', 'scale': 0.0001, 'range': (-3.1416, 3.1416), 'type': 'i16', 'description': 'body roll, positive left side up (about x)'})
    range: float = field(metadata={'unit': 'm', 'scale': 0.001, 'range': (0.0, 65.535), 'type': 'u16', 'description': 'forward range sensor distance (valid when status.range_valid, else 0)'})
    status: Status = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class SetParam:
    """Set a host parameter; answered by PARAM_VALUE with the value now held, then ACK; or by NACK (never clamped)."""

    NAME = 'SET_PARAM'
    LINK = 'serial'
    DIRECTION = 'pc_to_board'
    MSG_ID = 0x30
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    param: ParamId = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': ''})
    value: float = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'f32', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class GetParam:
    """Read a host parameter; answered by PARAM_VALUE, then ACK; or by NACK."""

    NAME = 'GET_PARAM'
    LINK = 'serial'
    DIRECTION = 'pc_to_board'
    MSG_ID = 0x31
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    param: ParamId = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class ParamValue:
    """A parameter's current value (the answer to GET_PARAM and SET_PARAM)."""

    NAME = 'PARAM_VALUE'
    LINK = 'serial'
    DIRECTION = 'board_to_pc'
    MSG_ID = 0x32
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    param: ParamId = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': ''})
    value: float = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'f32', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class Ack:
    """A command was accepted; flags say what the board changed in it."""

    NAME = 'ACK'
    LINK = 'serial'
    DIRECTION = 'board_to_pc'
    MSG_ID = 0x40
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    acked_id: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': 'message id of the command'})
    acked_seq: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': 'frame sequence number of the command'})
    flags: AckFlags = field(default=AckFlags(0), metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': '0 when the command was taken as sent'})


@dataclass(frozen=True, slots=True, kw_only=True)
class Nack:
    """A frame with a good CRC was refused, with the reason. The board acted on nothing in it."""

    NAME = 'NACK'
    LINK = 'serial'
    DIRECTION = 'board_to_pc'
    MSG_ID = 0x41
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    acked_id: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': 'message id of the refused frame (whatever it was, even one not in the spec)'})
    acked_seq: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': 'its frame sequence number'})
    code: NackCode = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class Fault:
    """A fault or reset the board detected."""

    NAME = 'FAULT'
    LINK = 'serial'
    DIRECTION = 'board_to_pc'
    MSG_ID = 0x50
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    code: FaultCode = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': ''})
    source: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': '0 for the host, the slave id for a slave'})
    detail: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'i32', 'description': 'code-specific detail (see fault_code)'})
    board_time: int = field(metadata={'unit': 'us', 'scale': None, 'range': None, 'type': 'u64', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class Log:
    """Board diagnostics text."""

    NAME = 'LOG'
    LINK = 'serial'
    DIRECTION = 'board_to_pc'
    MSG_ID = 0x51
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    level: LogLevel = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})
    text: str = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'str[96]', 'description': 'UTF-8, cut at a character boundary'})


@dataclass(frozen=True, slots=True, kw_only=True)
class SlaveTargets:
    """Targets for the slave's two motors (channel 0, 1), sent at host_command_rate. Units as in MOTOR_TARGETS but in the motor's own sense - the host negates an inverted motor's target - and already clamped to the host's limits."""

    NAME = 'SLAVE_TARGETS'
    LINK = 'can'
    DIRECTION = 'host_to_slave'
    BASE_ID = 0x100
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    mode: tuple[ControlMode, ...] = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8[2]', 'description': ''})
    target: tuple[float, ...] = field(metadata={'unit': 'm/s or rad or rad/s', 'scale': 0.001, 'range': (-5.0, 5.0), 'type': 'i16[2]', 'description': ''})
    counter: int = field(default=0, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class SlaveEncoders:
    """The slave's two encoder counts (channel 0, 1; 24-bit, wrapping; the host accumulates the deltas), at slave_report_rate."""

    NAME = 'SLAVE_ENCODERS'
    LINK = 'can'
    DIRECTION = 'slave_to_host'
    BASE_ID = 0x180
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    encoder: tuple[int, ...] = field(metadata={'unit': 'ticks', 'scale': None, 'range': None, 'type': 'i24[2]', 'description': ''})
    state: SlaveState = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})
    counter: int = field(default=0, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class SlaveCurrents:
    """The slave's two motor currents (motor's own sense) and supply voltage, at slave_report_rate."""

    NAME = 'SLAVE_CURRENTS'
    LINK = 'can'
    DIRECTION = 'slave_to_host'
    BASE_ID = 0x200
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    current: tuple[float, ...] = field(metadata={'unit': 'A', 'scale': 0.001, 'range': (-32.0, 32.0), 'type': 'i16[2]', 'description': ''})
    supply: float = field(metadata={'unit': 'V', 'scale': 0.01, 'range': (0.0, 655.35), 'type': 'u16', 'description': ''})
    counter: int = field(default=0, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class SlaveStatus:
    """The slave's heartbeat, at slave_status_rate. spec_hash16 (low 16 bits of the spec hash) catches a slave built from another spec."""

    NAME = 'SLAVE_STATUS'
    LINK = 'can'
    DIRECTION = 'slave_to_host'
    BASE_ID = 0x280
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    state: SlaveState = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})
    faults: SlaveFaults = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})
    uptime: float = field(metadata={'unit': 's', 'scale': 0.1, 'range': (0.0, 1677721.5), 'type': 'u24', 'description': 'time since the slave started (the firmware sends it modulo 2^24 tenths, wrapping after 19.4 days; 8 CAN bytes hold no more)'})
    spec_hash16: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u16', 'description': ''})
    counter: int = field(default=0, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class SlaveParamSet:
    """Set one of the slave's loop parameters (param ids as for the host); the slave answers SLAVE_PARAM_VALUE."""

    NAME = 'SLAVE_PARAM_SET'
    LINK = 'can'
    DIRECTION = 'host_to_slave'
    BASE_ID = 0x300
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    param: ParamId = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})
    value: float = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'f32', 'description': ''})
    get_only: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': '1 to read without setting'})
    counter: int = field(default=0, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


@dataclass(frozen=True, slots=True, kw_only=True)
class SlaveParamValue:
    """A slave parameter's current value."""

    NAME = 'SLAVE_PARAM_VALUE'
    LINK = 'can'
    DIRECTION = 'slave_to_host'
    BASE_ID = 0x380
    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches
        SPEC: ClassVar[MessageSpec]

    param: ParamId = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})
    value: float = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'f32', 'description': ''})
    ok: int = field(metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': '1 when the parameter exists and was set/read'})
    counter: int = field(default=0, metadata={'unit': None, 'scale': None, 'range': None, 'type': 'u8', 'description': ''})


#: every message class, in the spec's order
MESSAGES = (
    Hello,
    Heartbeat,
    MotorTargets,
    Estop,
    ClearEstop,
    Telemetry,
    SetParam,
    GetParam,
    ParamValue,
    Ack,
    Nack,
    Fault,
    Log,
    SlaveTargets,
    SlaveEncoders,
    SlaveCurrents,
    SlaveStatus,
    SlaveParamSet,
    SlaveParamValue,
)
ENUMS = {
    'board_kind': BoardKind,
    'control_mode': ControlMode,
    'estop_source': EstopSource,
    'nack_code': NackCode,
    'fault_code': FaultCode,
    'log_level': LogLevel,
    'param_id': ParamId,
    'slave_state': SlaveState,
}
FLAGS = {
    'status': Status,
    'ack_flags': AckFlags,
    'slave_faults': SlaveFaults,
}
