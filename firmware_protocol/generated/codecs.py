# Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit.
# protocol_version 1, spec hash 19eb99aa
"""Per-message encode, build and frame functions of spec.yaml: the codec's hot paths.

``encode_x(msg) -> payload``, ``build_x(raw values) -> msg`` and, for serial messages,
``frame_x(body) -> Decoded`` for a COBS-decoded frame whose CRC was checked. They raise on
anything the spec refuses; :mod:`tunnelbot.firmware_protocol.codec` says which field and why.
"""

from __future__ import annotations

from collections.abc import Callable
from struct import Struct
from typing import Any

from ..framing import Decoded, DecodedBuilder, FlagTable, InvalidValueError, decode_str, full_flag_table
from .messages import (
    Ack,
    AckFlags,
    BoardKind,
    ClearEstop,
    ControlMode,
    Estop,
    EstopSource,
    Fault,
    FaultCode,
    GetParam,
    Heartbeat,
    Hello,
    Log,
    LogLevel,
    MotorTargets,
    Nack,
    NackCode,
    ParamId,
    ParamValue,
    SetParam,
    SlaveCurrents,
    SlaveEncoders,
    SlaveFaults,
    SlaveParamSet,
    SlaveParamValue,
    SlaveState,
    SlaveStatus,
    SlaveTargets,
    Status,
    Telemetry,
)

SPEC_HASH = 0x19eb99aa
_from_bytes = int.from_bytes
#: (encode, build, frame or None for CAN) of one message
Codec = tuple[Callable[[Any], bytes], Callable[[tuple], Any], Callable[[bytes], Decoded] | None]

# enum lookups and flag tables the decoders share
_ok_board_kind = frozenset({0, 1, 2, 3})
_E_board_kind = {int(e): e for e in BoardKind}
_ok_control_mode = frozenset({0, 1, 2})
_E_control_mode = {int(e): e for e in ControlMode}
_ok_estop_source = frozenset({0, 1, 2})
_E_estop_source = {int(e): e for e in EstopSource}
_F_status = FlagTable(Status, 0x7ff)
_FF_status = full_flag_table(Status, 0x7ff)
_ok_param_id = frozenset({1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14})
_E_param_id = {int(e): e for e in ParamId}
_F_ack_flags = FlagTable(AckFlags, 0xf)
_FF_ack_flags = full_flag_table(AckFlags, 0xf)
_ok_nack_code = frozenset({1, 2, 3, 4, 5, 6, 7, 8, 9})
_E_nack_code = {int(e): e for e in NackCode}
_ok_fault_code = frozenset({1, 2, 3, 4, 5, 6, 7, 8, 9, 10})
_E_fault_code = {int(e): e for e in FaultCode}
_ok_log_level = frozenset({0, 1, 2, 3})
_E_log_level = {int(e): e for e in LogLevel}
_ok_slave_state = frozenset({0, 1, 2, 3, 4})
_E_slave_state = {int(e): e for e in SlaveState}
_F_slave_faults = FlagTable(SlaveFaults, 0xf)
_FF_slave_faults = full_flag_table(SlaveFaults, 0xf)


# ----------------------------------------------------------------- HELLO (serial id 0x01)
_unpack_frame_hello = Struct('<BHxBBIBB16sI4x').unpack
_pack_hello = Struct('<BIBB16sI').pack


class _HelloBuilder:
    """Hello's slots, mutable: built by plain stores, then its class is swapped to Hello."""

    __slots__ = Hello.__slots__


def encode_hello(msg: Hello) -> bytes:
    v_protocol_version = msg.protocol_version
    v_spec_hash = msg.spec_hash
    v_board_kind = msg.board_kind
    v_board_id = msg.board_id
    v_firmware_version = msg.firmware_version
    b_firmware_version = v_firmware_version.encode()
    v_uptime = msg.uptime
    if not (v_board_kind in _ok_board_kind
            and len(b_firmware_version) <= 16 and b'\x00' not in b_firmware_version
            and 0.0 <= v_uptime <= 4294967.295):
        raise InvalidValueError()
    return _pack_hello(v_protocol_version, v_spec_hash, v_board_kind, v_board_id, b_firmware_version, round(v_uptime * 1000.0))


def build_hello(v: tuple) -> Hello:
    r_protocol_version_0, r_spec_hash_0, r_board_kind_0, r_board_id_0, r_firmware_version_0, r_uptime_0, = v
    o: Any = _HelloBuilder()  # the twin becomes a Hello below
    o.protocol_version = r_protocol_version_0
    o.spec_hash = r_spec_hash_0
    o.board_kind = _E_board_kind[r_board_kind_0]
    o.board_id = r_board_id_0
    o.firmware_version = decode_str(r_firmware_version_0)
    o.uptime = r_uptime_0 / 1000
    o.__class__ = Hello
    return o


def frame_hello(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_protocol_version_0, r_spec_hash_0, r_board_kind_0, r_board_id_0, r_firmware_version_0, r_uptime_0, = _unpack_frame_hello(body)
    if not (h_len == 27):
        raise InvalidValueError()
    o: Any = _HelloBuilder()  # the twin becomes a Hello below
    o.protocol_version = r_protocol_version_0
    o.spec_hash = r_spec_hash_0
    o.board_kind = _E_board_kind[r_board_kind_0]
    o.board_id = r_board_id_0
    o.firmware_version = decode_str(r_firmware_version_0)
    o.uptime = r_uptime_0 / 1000
    o.__class__ = Hello
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- HEARTBEAT (serial id 0x02)
_unpack_frame_heartbeat = Struct('<BHxBQQ4x').unpack
_pack_heartbeat = Struct('<QQ').pack


class _HeartbeatBuilder:
    """Heartbeat's slots, mutable: built by plain stores, then its class is swapped to Heartbeat."""

    __slots__ = Heartbeat.__slots__


def encode_heartbeat(msg: Heartbeat) -> bytes:
    v_sender_time = msg.sender_time
    v_echo_time = msg.echo_time
    return _pack_heartbeat(v_sender_time, v_echo_time)


def build_heartbeat(v: tuple) -> Heartbeat:
    r_sender_time_0, r_echo_time_0, = v
    o: Any = _HeartbeatBuilder()  # the twin becomes a Heartbeat below
    o.sender_time = r_sender_time_0
    o.echo_time = r_echo_time_0
    o.__class__ = Heartbeat
    return o


def frame_heartbeat(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_sender_time_0, r_echo_time_0, = _unpack_frame_heartbeat(body)
    if not (h_ver == 1
            and h_len == 16):
        raise InvalidValueError()
    o: Any = _HeartbeatBuilder()  # the twin becomes a Heartbeat below
    o.sender_time = r_sender_time_0
    o.echo_time = r_echo_time_0
    o.__class__ = Heartbeat
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- MOTOR_TARGETS (serial id 0x10)
_unpack_frame_motor_targets = Struct('<BHxBBBhhBBBBhhhh4x').unpack
_pack_motor_targets = Struct('<BBhhBBBBhhhh').pack


class _MotorTargetsBuilder:
    """MotorTargets's slots, mutable: built by plain stores, then its class is swapped to MotorTargets."""

    __slots__ = MotorTargets.__slots__


def encode_motor_targets(msg: MotorTargets) -> bytes:
    v_track_mode = msg.track_mode
    v_track_mode_0, v_track_mode_1, = v_track_mode
    v_track_velocity = msg.track_velocity
    v_track_velocity_0, v_track_velocity_1, = v_track_velocity
    v_flipper_mode = msg.flipper_mode
    v_flipper_mode_0, v_flipper_mode_1, v_flipper_mode_2, v_flipper_mode_3, = v_flipper_mode
    v_flipper_target = msg.flipper_target
    v_flipper_target_0, v_flipper_target_1, v_flipper_target_2, v_flipper_target_3, = v_flipper_target
    if not (v_track_mode_0 in _ok_control_mode
            and v_track_mode_1 in _ok_control_mode
            and -5.0 <= v_track_velocity_0 <= 5.0
            and -5.0 <= v_track_velocity_1 <= 5.0
            and v_flipper_mode_0 in _ok_control_mode
            and v_flipper_mode_1 in _ok_control_mode
            and v_flipper_mode_2 in _ok_control_mode
            and v_flipper_mode_3 in _ok_control_mode
            and -3.2 <= v_flipper_target_0 <= 3.2
            and -3.2 <= v_flipper_target_1 <= 3.2
            and -3.2 <= v_flipper_target_2 <= 3.2
            and -3.2 <= v_flipper_target_3 <= 3.2):
        raise InvalidValueError()
    return _pack_motor_targets(v_track_mode_0, v_track_mode_1, round(v_track_velocity_0 * 1000.0), round(v_track_velocity_1 * 1000.0), v_flipper_mode_0, v_flipper_mode_1, v_flipper_mode_2, v_flipper_mode_3, round(v_flipper_target_0 * 1000.0), round(v_flipper_target_1 * 1000.0), round(v_flipper_target_2 * 1000.0), round(v_flipper_target_3 * 1000.0))


def build_motor_targets(v: tuple) -> MotorTargets:
    r_track_mode_0, r_track_mode_1, r_track_velocity_0, r_track_velocity_1, r_flipper_mode_0, r_flipper_mode_1, r_flipper_mode_2, r_flipper_mode_3, r_flipper_target_0, r_flipper_target_1, r_flipper_target_2, r_flipper_target_3, = v
    if not (-5000 <= r_track_velocity_0 <= 5000
            and -5000 <= r_track_velocity_1 <= 5000
            and -3200 <= r_flipper_target_0 <= 3200
            and -3200 <= r_flipper_target_1 <= 3200
            and -3200 <= r_flipper_target_2 <= 3200
            and -3200 <= r_flipper_target_3 <= 3200):
        raise InvalidValueError()
    o: Any = _MotorTargetsBuilder()  # the twin becomes a MotorTargets below
    o.track_mode = (_E_control_mode[r_track_mode_0], _E_control_mode[r_track_mode_1],)
    o.track_velocity = (r_track_velocity_0 / 1000, r_track_velocity_1 / 1000,)
    o.flipper_mode = (_E_control_mode[r_flipper_mode_0], _E_control_mode[r_flipper_mode_1], _E_control_mode[r_flipper_mode_2], _E_control_mode[r_flipper_mode_3],)
    o.flipper_target = (r_flipper_target_0 / 1000, r_flipper_target_1 / 1000, r_flipper_target_2 / 1000, r_flipper_target_3 / 1000,)
    o.__class__ = MotorTargets
    return o


def frame_motor_targets(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_track_mode_0, r_track_mode_1, r_track_velocity_0, r_track_velocity_1, r_flipper_mode_0, r_flipper_mode_1, r_flipper_mode_2, r_flipper_mode_3, r_flipper_target_0, r_flipper_target_1, r_flipper_target_2, r_flipper_target_3, = _unpack_frame_motor_targets(body)
    if not (h_ver == 1
            and h_len == 18
            and -5000 <= r_track_velocity_0 <= 5000
            and -5000 <= r_track_velocity_1 <= 5000
            and -3200 <= r_flipper_target_0 <= 3200
            and -3200 <= r_flipper_target_1 <= 3200
            and -3200 <= r_flipper_target_2 <= 3200
            and -3200 <= r_flipper_target_3 <= 3200):
        raise InvalidValueError()
    o: Any = _MotorTargetsBuilder()  # the twin becomes a MotorTargets below
    o.track_mode = (_E_control_mode[r_track_mode_0], _E_control_mode[r_track_mode_1],)
    o.track_velocity = (r_track_velocity_0 / 1000, r_track_velocity_1 / 1000,)
    o.flipper_mode = (_E_control_mode[r_flipper_mode_0], _E_control_mode[r_flipper_mode_1], _E_control_mode[r_flipper_mode_2], _E_control_mode[r_flipper_mode_3],)
    o.flipper_target = (r_flipper_target_0 / 1000, r_flipper_target_1 / 1000, r_flipper_target_2 / 1000, r_flipper_target_3 / 1000,)
    o.__class__ = MotorTargets
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- ESTOP (serial id 0x11)
_unpack_frame_estop = Struct('<BHxBB4x').unpack
_pack_estop = Struct('<B').pack


class _EstopBuilder:
    """Estop's slots, mutable: built by plain stores, then its class is swapped to Estop."""

    __slots__ = Estop.__slots__


def encode_estop(msg: Estop) -> bytes:
    v_source = msg.source
    if not (v_source in _ok_estop_source):
        raise InvalidValueError()
    return _pack_estop(v_source)


def build_estop(v: tuple) -> Estop:
    r_source_0, = v
    o: Any = _EstopBuilder()  # the twin becomes a Estop below
    o.source = _E_estop_source[r_source_0]
    o.__class__ = Estop
    return o


def frame_estop(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_source_0, = _unpack_frame_estop(body)
    if not (h_ver == 1
            and h_len == 1):
        raise InvalidValueError()
    o: Any = _EstopBuilder()  # the twin becomes a Estop below
    o.source = _E_estop_source[r_source_0]
    o.__class__ = Estop
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- CLEAR_ESTOP (serial id 0x12)
_unpack_frame_clear_estop = Struct('<BHxB4x').unpack
_pack_clear_estop = Struct('<').pack


class _ClearEstopBuilder:
    """ClearEstop's slots, mutable: built by plain stores, then its class is swapped to ClearEstop."""

    __slots__ = ClearEstop.__slots__


def encode_clear_estop(msg: ClearEstop) -> bytes:
    return _pack_clear_estop()


def build_clear_estop(v: tuple) -> ClearEstop:
    o: Any = _ClearEstopBuilder()  # the twin becomes a ClearEstop below
    o.__class__ = ClearEstop
    return o


def frame_clear_estop(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, = _unpack_frame_clear_estop(body)
    if not (h_ver == 1
            and h_len == 0):
        raise InvalidValueError()
    o: Any = _ClearEstopBuilder()  # the twin becomes a ClearEstop below
    o.__class__ = ClearEstop
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- TELEMETRY (serial id 0x20)
_unpack_frame_telemetry = Struct('<BHxBQiiiiiihhhhhhhhHH4x').unpack
_pack_telemetry = Struct('<QiiiiiihhhhhhhhHH').pack


class _TelemetryBuilder:
    """Telemetry's slots, mutable: built by plain stores, then its class is swapped to Telemetry."""

    __slots__ = Telemetry.__slots__


def encode_telemetry(msg: Telemetry) -> bytes:
    v_board_time = msg.board_time
    v_encoder = msg.encoder
    v_encoder_0, v_encoder_1, v_encoder_2, v_encoder_3, v_encoder_4, v_encoder_5, = v_encoder
    v_current = msg.current
    v_current_0, v_current_1, v_current_2, v_current_3, v_current_4, v_current_5, = v_current
    v_pitch = msg.pitch
    v_roll = msg.roll
    v_range = msg.range
    v_status = msg.status
    if not (-32.0 <= v_current_0 <= 32.0
            and -32.0 <= v_current_1 <= 32.0
            and -32.0 <= v_current_2 <= 32.0
            and -32.0 <= v_current_3 <= 32.0
            and -32.0 <= v_current_4 <= 32.0
            and -32.0 <= v_current_5 <= 32.0
            and -3.1416 <= v_pitch <= 3.1416
            and -3.1416 <= v_roll <= 3.1416
            and 0.0 <= v_range <= 65.535
            and 0 <= v_status and not v_status & -2048):
        raise InvalidValueError()
    return _pack_telemetry(v_board_time, v_encoder_0, v_encoder_1, v_encoder_2, v_encoder_3, v_encoder_4, v_encoder_5, round(v_current_0 * 1000.0), round(v_current_1 * 1000.0), round(v_current_2 * 1000.0), round(v_current_3 * 1000.0), round(v_current_4 * 1000.0), round(v_current_5 * 1000.0), round(v_pitch * 10000.0), round(v_roll * 10000.0), round(v_range * 1000.0), v_status)


def build_telemetry(v: tuple) -> Telemetry:
    r_board_time_0, r_encoder_0, r_encoder_1, r_encoder_2, r_encoder_3, r_encoder_4, r_encoder_5, r_current_0, r_current_1, r_current_2, r_current_3, r_current_4, r_current_5, r_pitch_0, r_roll_0, r_range_0, r_status_0, = v
    if not (-32000 <= r_current_0 <= 32000
            and -32000 <= r_current_1 <= 32000
            and -32000 <= r_current_2 <= 32000
            and -32000 <= r_current_3 <= 32000
            and -32000 <= r_current_4 <= 32000
            and -32000 <= r_current_5 <= 32000
            and -31416 <= r_pitch_0 <= 31416
            and -31416 <= r_roll_0 <= 31416):
        raise InvalidValueError()
    o: Any = _TelemetryBuilder()  # the twin becomes a Telemetry below
    o.board_time = r_board_time_0
    o.encoder = (r_encoder_0, r_encoder_1, r_encoder_2, r_encoder_3, r_encoder_4, r_encoder_5,)
    o.current = (r_current_0 / 1000, r_current_1 / 1000, r_current_2 / 1000, r_current_3 / 1000, r_current_4 / 1000, r_current_5 / 1000,)
    o.pitch = r_pitch_0 / 10000
    o.roll = r_roll_0 / 10000
    o.range = r_range_0 / 1000
    o.status = _F_status[r_status_0]
    o.__class__ = Telemetry
    return o


def frame_telemetry(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_board_time_0, r_encoder_0, r_encoder_1, r_encoder_2, r_encoder_3, r_encoder_4, r_encoder_5, r_current_0, r_current_1, r_current_2, r_current_3, r_current_4, r_current_5, r_pitch_0, r_roll_0, r_range_0, r_status_0, = _unpack_frame_telemetry(body)
    if not (h_ver == 1
            and h_len == 52
            and -32000 <= r_current_0 <= 32000
            and -32000 <= r_current_1 <= 32000
            and -32000 <= r_current_2 <= 32000
            and -32000 <= r_current_3 <= 32000
            and -32000 <= r_current_4 <= 32000
            and -32000 <= r_current_5 <= 32000
            and -31416 <= r_pitch_0 <= 31416
            and -31416 <= r_roll_0 <= 31416):
        raise InvalidValueError()
    o: Any = _TelemetryBuilder()  # the twin becomes a Telemetry below
    o.board_time = r_board_time_0
    o.encoder = (r_encoder_0, r_encoder_1, r_encoder_2, r_encoder_3, r_encoder_4, r_encoder_5,)
    o.current = (r_current_0 / 1000, r_current_1 / 1000, r_current_2 / 1000, r_current_3 / 1000, r_current_4 / 1000, r_current_5 / 1000,)
    o.pitch = r_pitch_0 / 10000
    o.roll = r_roll_0 / 10000
    o.range = r_range_0 / 1000
    o.status = _FF_status[r_status_0]
    o.__class__ = Telemetry
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- SET_PARAM (serial id 0x30)
_unpack_frame_set_param = Struct('<BHxBHf4x').unpack
_pack_set_param = Struct('<Hf').pack


class _SetParamBuilder:
    """SetParam's slots, mutable: built by plain stores, then its class is swapped to SetParam."""

    __slots__ = SetParam.__slots__


def encode_set_param(msg: SetParam) -> bytes:
    v_param = msg.param
    v_value = msg.value
    if not (v_param in _ok_param_id
            and -3.4028234663852886e+38 <= v_value <= 3.4028234663852886e+38):
        raise InvalidValueError()
    return _pack_set_param(v_param, v_value)


def build_set_param(v: tuple) -> SetParam:
    r_param_0, r_value_0, = v
    if not (-3.4028234663852886e+38 <= r_value_0 <= 3.4028234663852886e+38):
        raise InvalidValueError()
    o: Any = _SetParamBuilder()  # the twin becomes a SetParam below
    o.param = _E_param_id[r_param_0]
    o.value = r_value_0
    o.__class__ = SetParam
    return o


def frame_set_param(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_param_0, r_value_0, = _unpack_frame_set_param(body)
    if not (h_ver == 1
            and h_len == 6
            and -3.4028234663852886e+38 <= r_value_0 <= 3.4028234663852886e+38):
        raise InvalidValueError()
    o: Any = _SetParamBuilder()  # the twin becomes a SetParam below
    o.param = _E_param_id[r_param_0]
    o.value = r_value_0
    o.__class__ = SetParam
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- GET_PARAM (serial id 0x31)
_unpack_frame_get_param = Struct('<BHxBH4x').unpack
_pack_get_param = Struct('<H').pack


class _GetParamBuilder:
    """GetParam's slots, mutable: built by plain stores, then its class is swapped to GetParam."""

    __slots__ = GetParam.__slots__


def encode_get_param(msg: GetParam) -> bytes:
    v_param = msg.param
    if not (v_param in _ok_param_id):
        raise InvalidValueError()
    return _pack_get_param(v_param)


def build_get_param(v: tuple) -> GetParam:
    r_param_0, = v
    o: Any = _GetParamBuilder()  # the twin becomes a GetParam below
    o.param = _E_param_id[r_param_0]
    o.__class__ = GetParam
    return o


def frame_get_param(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_param_0, = _unpack_frame_get_param(body)
    if not (h_ver == 1
            and h_len == 2):
        raise InvalidValueError()
    o: Any = _GetParamBuilder()  # the twin becomes a GetParam below
    o.param = _E_param_id[r_param_0]
    o.__class__ = GetParam
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- PARAM_VALUE (serial id 0x32)
_unpack_frame_param_value = Struct('<BHxBHf4x').unpack
_pack_param_value = Struct('<Hf').pack


class _ParamValueBuilder:
    """ParamValue's slots, mutable: built by plain stores, then its class is swapped to ParamValue."""

    __slots__ = ParamValue.__slots__


def encode_param_value(msg: ParamValue) -> bytes:
    v_param = msg.param
    v_value = msg.value
    if not (v_param in _ok_param_id
            and -3.4028234663852886e+38 <= v_value <= 3.4028234663852886e+38):
        raise InvalidValueError()
    return _pack_param_value(v_param, v_value)


def build_param_value(v: tuple) -> ParamValue:
    r_param_0, r_value_0, = v
    if not (-3.4028234663852886e+38 <= r_value_0 <= 3.4028234663852886e+38):
        raise InvalidValueError()
    o: Any = _ParamValueBuilder()  # the twin becomes a ParamValue below
    o.param = _E_param_id[r_param_0]
    o.value = r_value_0
    o.__class__ = ParamValue
    return o


def frame_param_value(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_param_0, r_value_0, = _unpack_frame_param_value(body)
    if not (h_ver == 1
            and h_len == 6
            and -3.4028234663852886e+38 <= r_value_0 <= 3.4028234663852886e+38):
        raise InvalidValueError()
    o: Any = _ParamValueBuilder()  # the twin becomes a ParamValue below
    o.param = _E_param_id[r_param_0]
    o.value = r_value_0
    o.__class__ = ParamValue
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- ACK (serial id 0x40)
_unpack_frame_ack = Struct('<BHxBBHB4x').unpack
_pack_ack = Struct('<BHB').pack


class _AckBuilder:
    """Ack's slots, mutable: built by plain stores, then its class is swapped to Ack."""

    __slots__ = Ack.__slots__


def encode_ack(msg: Ack) -> bytes:
    v_acked_id = msg.acked_id
    v_acked_seq = msg.acked_seq
    v_flags = msg.flags
    if not (0 <= v_flags and not v_flags & -16):
        raise InvalidValueError()
    return _pack_ack(v_acked_id, v_acked_seq, v_flags)


def build_ack(v: tuple) -> Ack:
    r_acked_id_0, r_acked_seq_0, r_flags_0, = v
    o: Any = _AckBuilder()  # the twin becomes a Ack below
    o.acked_id = r_acked_id_0
    o.acked_seq = r_acked_seq_0
    o.flags = _F_ack_flags[r_flags_0]
    o.__class__ = Ack
    return o


def frame_ack(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_acked_id_0, r_acked_seq_0, r_flags_0, = _unpack_frame_ack(body)
    if not (h_ver == 1
            and h_len == 4):
        raise InvalidValueError()
    o: Any = _AckBuilder()  # the twin becomes a Ack below
    o.acked_id = r_acked_id_0
    o.acked_seq = r_acked_seq_0
    o.flags = _FF_ack_flags[r_flags_0]
    o.__class__ = Ack
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- NACK (serial id 0x41)
_unpack_frame_nack = Struct('<BHxBBHB4x').unpack
_pack_nack = Struct('<BHB').pack


class _NackBuilder:
    """Nack's slots, mutable: built by plain stores, then its class is swapped to Nack."""

    __slots__ = Nack.__slots__


def encode_nack(msg: Nack) -> bytes:
    v_acked_id = msg.acked_id
    v_acked_seq = msg.acked_seq
    v_code = msg.code
    if not (v_code in _ok_nack_code):
        raise InvalidValueError()
    return _pack_nack(v_acked_id, v_acked_seq, v_code)


def build_nack(v: tuple) -> Nack:
    r_acked_id_0, r_acked_seq_0, r_code_0, = v
    o: Any = _NackBuilder()  # the twin becomes a Nack below
    o.acked_id = r_acked_id_0
    o.acked_seq = r_acked_seq_0
    o.code = _E_nack_code[r_code_0]
    o.__class__ = Nack
    return o


def frame_nack(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_acked_id_0, r_acked_seq_0, r_code_0, = _unpack_frame_nack(body)
    if not (h_ver == 1
            and h_len == 4):
        raise InvalidValueError()
    o: Any = _NackBuilder()  # the twin becomes a Nack below
    o.acked_id = r_acked_id_0
    o.acked_seq = r_acked_seq_0
    o.code = _E_nack_code[r_code_0]
    o.__class__ = Nack
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- FAULT (serial id 0x50)
_unpack_frame_fault = Struct('<BHxBHBiQ4x').unpack
_pack_fault = Struct('<HBiQ').pack


class _FaultBuilder:
    """Fault's slots, mutable: built by plain stores, then its class is swapped to Fault."""

    __slots__ = Fault.__slots__


def encode_fault(msg: Fault) -> bytes:
    v_code = msg.code
    v_source = msg.source
    v_detail = msg.detail
    v_board_time = msg.board_time
    if not (v_code in _ok_fault_code):
        raise InvalidValueError()
    return _pack_fault(v_code, v_source, v_detail, v_board_time)


def build_fault(v: tuple) -> Fault:
    r_code_0, r_source_0, r_detail_0, r_board_time_0, = v
    o: Any = _FaultBuilder()  # the twin becomes a Fault below
    o.code = _E_fault_code[r_code_0]
    o.source = r_source_0
    o.detail = r_detail_0
    o.board_time = r_board_time_0
    o.__class__ = Fault
    return o


def frame_fault(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_code_0, r_source_0, r_detail_0, r_board_time_0, = _unpack_frame_fault(body)
    if not (h_ver == 1
            and h_len == 15):
        raise InvalidValueError()
    o: Any = _FaultBuilder()  # the twin becomes a Fault below
    o.code = _E_fault_code[r_code_0]
    o.source = r_source_0
    o.detail = r_detail_0
    o.board_time = r_board_time_0
    o.__class__ = Fault
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- LOG (serial id 0x51)
_unpack_frame_log = Struct('<BHxBB96s4x').unpack
_pack_log = Struct('<B96s').pack


class _LogBuilder:
    """Log's slots, mutable: built by plain stores, then its class is swapped to Log."""

    __slots__ = Log.__slots__


def encode_log(msg: Log) -> bytes:
    v_level = msg.level
    v_text = msg.text
    b_text = v_text.encode()
    if not (v_level in _ok_log_level
            and len(b_text) <= 96 and b'\x00' not in b_text):
        raise InvalidValueError()
    return _pack_log(v_level, b_text)


def build_log(v: tuple) -> Log:
    r_level_0, r_text_0, = v
    o: Any = _LogBuilder()  # the twin becomes a Log below
    o.level = _E_log_level[r_level_0]
    o.text = decode_str(r_text_0)
    o.__class__ = Log
    return o


def frame_log(body: bytes) -> Decoded:
    h_ver, h_seq, h_len, r_level_0, r_text_0, = _unpack_frame_log(body)
    if not (h_ver == 1
            and h_len == 97):
        raise InvalidValueError()
    o: Any = _LogBuilder()  # the twin becomes a Log below
    o.level = _E_log_level[r_level_0]
    o.text = decode_str(r_text_0)
    o.__class__ = Log
    d: Any = DecodedBuilder()
    d.msg = o
    d.seq = h_seq
    d.__class__ = Decoded
    return d


# ----------------------------------------------------------------- SLAVE_TARGETS (CAN base id 0x100)
_pack_slave_targets = Struct('<BBhhB').pack


class _SlaveTargetsBuilder:
    """SlaveTargets's slots, mutable: built by plain stores, then its class is swapped to SlaveTargets."""

    __slots__ = SlaveTargets.__slots__


def encode_slave_targets(msg: SlaveTargets) -> bytes:
    v_mode = msg.mode
    v_mode_0, v_mode_1, = v_mode
    v_target = msg.target
    v_target_0, v_target_1, = v_target
    v_counter = msg.counter
    if not (v_mode_0 in _ok_control_mode
            and v_mode_1 in _ok_control_mode
            and -5.0 <= v_target_0 <= 5.0
            and -5.0 <= v_target_1 <= 5.0):
        raise InvalidValueError()
    return _pack_slave_targets(v_mode_0, v_mode_1, round(v_target_0 * 1000.0), round(v_target_1 * 1000.0), v_counter)


def build_slave_targets(v: tuple) -> SlaveTargets:
    r_mode_0, r_mode_1, r_target_0, r_target_1, r_counter_0, = v
    if not (-5000 <= r_target_0 <= 5000
            and -5000 <= r_target_1 <= 5000):
        raise InvalidValueError()
    o: Any = _SlaveTargetsBuilder()  # the twin becomes a SlaveTargets below
    o.mode = (_E_control_mode[r_mode_0], _E_control_mode[r_mode_1],)
    o.target = (r_target_0 / 1000, r_target_1 / 1000,)
    o.counter = r_counter_0
    o.__class__ = SlaveTargets
    return o


# ----------------------------------------------------------------- SLAVE_ENCODERS (CAN base id 0x180)
_pack_slave_encoders = Struct('<3s3sBB').pack


class _SlaveEncodersBuilder:
    """SlaveEncoders's slots, mutable: built by plain stores, then its class is swapped to SlaveEncoders."""

    __slots__ = SlaveEncoders.__slots__


def encode_slave_encoders(msg: SlaveEncoders) -> bytes:
    v_encoder = msg.encoder
    v_encoder_0, v_encoder_1, = v_encoder
    v_state = msg.state
    v_counter = msg.counter
    if not (-8388608 <= v_encoder_0 <= 8388607
            and -8388608 <= v_encoder_0 <= 8388607
            and -8388608 <= v_encoder_1 <= 8388607
            and -8388608 <= v_encoder_1 <= 8388607
            and v_state in _ok_slave_state):
        raise InvalidValueError()
    return _pack_slave_encoders((v_encoder_0).to_bytes(3, 'little', signed=True), (v_encoder_1).to_bytes(3, 'little', signed=True), v_state, v_counter)


def build_slave_encoders(v: tuple) -> SlaveEncoders:
    r_encoder_0, r_encoder_1, r_state_0, r_counter_0, = v
    r_encoder_0 = _from_bytes(r_encoder_0, 'little', signed=True)
    r_encoder_1 = _from_bytes(r_encoder_1, 'little', signed=True)
    o: Any = _SlaveEncodersBuilder()  # the twin becomes a SlaveEncoders below
    o.encoder = (r_encoder_0, r_encoder_1,)
    o.state = _E_slave_state[r_state_0]
    o.counter = r_counter_0
    o.__class__ = SlaveEncoders
    return o


# ----------------------------------------------------------------- SLAVE_CURRENTS (CAN base id 0x200)
_pack_slave_currents = Struct('<hhHB').pack


class _SlaveCurrentsBuilder:
    """SlaveCurrents's slots, mutable: built by plain stores, then its class is swapped to SlaveCurrents."""

    __slots__ = SlaveCurrents.__slots__


def encode_slave_currents(msg: SlaveCurrents) -> bytes:
    v_current = msg.current
    v_current_0, v_current_1, = v_current
    v_supply = msg.supply
    v_counter = msg.counter
    if not (-32.0 <= v_current_0 <= 32.0
            and -32.0 <= v_current_1 <= 32.0
            and 0.0 <= v_supply <= 655.35):
        raise InvalidValueError()
    return _pack_slave_currents(round(v_current_0 * 1000.0), round(v_current_1 * 1000.0), round(v_supply * 100.0), v_counter)


def build_slave_currents(v: tuple) -> SlaveCurrents:
    r_current_0, r_current_1, r_supply_0, r_counter_0, = v
    if not (-32000 <= r_current_0 <= 32000
            and -32000 <= r_current_1 <= 32000):
        raise InvalidValueError()
    o: Any = _SlaveCurrentsBuilder()  # the twin becomes a SlaveCurrents below
    o.current = (r_current_0 / 1000, r_current_1 / 1000,)
    o.supply = r_supply_0 / 100
    o.counter = r_counter_0
    o.__class__ = SlaveCurrents
    return o


# ----------------------------------------------------------------- SLAVE_STATUS (CAN base id 0x280)
_pack_slave_status = Struct('<BB3sHB').pack


class _SlaveStatusBuilder:
    """SlaveStatus's slots, mutable: built by plain stores, then its class is swapped to SlaveStatus."""

    __slots__ = SlaveStatus.__slots__


def encode_slave_status(msg: SlaveStatus) -> bytes:
    v_state = msg.state
    v_faults = msg.faults
    v_uptime = msg.uptime
    v_spec_hash16 = msg.spec_hash16
    v_counter = msg.counter
    if not (v_state in _ok_slave_state
            and 0 <= v_faults and not v_faults & -16
            and 0.0 <= v_uptime <= 1677721.5
            and 0 <= round(v_uptime * 10.0) <= 16777215):
        raise InvalidValueError()
    return _pack_slave_status(v_state, v_faults, (round(v_uptime * 10.0)).to_bytes(3, 'little', signed=False), v_spec_hash16, v_counter)


def build_slave_status(v: tuple) -> SlaveStatus:
    r_state_0, r_faults_0, r_uptime_0, r_spec_hash16_0, r_counter_0, = v
    r_uptime_0 = _from_bytes(r_uptime_0, 'little', signed=False)
    o: Any = _SlaveStatusBuilder()  # the twin becomes a SlaveStatus below
    o.state = _E_slave_state[r_state_0]
    o.faults = _F_slave_faults[r_faults_0]
    o.uptime = r_uptime_0 / 10
    o.spec_hash16 = r_spec_hash16_0
    o.counter = r_counter_0
    o.__class__ = SlaveStatus
    return o


# ----------------------------------------------------------------- SLAVE_PARAM_SET (CAN base id 0x300)
_pack_slave_param_set = Struct('<BfBB').pack


class _SlaveParamSetBuilder:
    """SlaveParamSet's slots, mutable: built by plain stores, then its class is swapped to SlaveParamSet."""

    __slots__ = SlaveParamSet.__slots__


def encode_slave_param_set(msg: SlaveParamSet) -> bytes:
    v_param = msg.param
    v_value = msg.value
    v_get_only = msg.get_only
    v_counter = msg.counter
    if not (v_param in _ok_param_id
            and -3.4028234663852886e+38 <= v_value <= 3.4028234663852886e+38):
        raise InvalidValueError()
    return _pack_slave_param_set(v_param, v_value, v_get_only, v_counter)


def build_slave_param_set(v: tuple) -> SlaveParamSet:
    r_param_0, r_value_0, r_get_only_0, r_counter_0, = v
    if not (-3.4028234663852886e+38 <= r_value_0 <= 3.4028234663852886e+38):
        raise InvalidValueError()
    o: Any = _SlaveParamSetBuilder()  # the twin becomes a SlaveParamSet below
    o.param = _E_param_id[r_param_0]
    o.value = r_value_0
    o.get_only = r_get_only_0
    o.counter = r_counter_0
    o.__class__ = SlaveParamSet
    return o


# ----------------------------------------------------------------- SLAVE_PARAM_VALUE (CAN base id 0x380)
_pack_slave_param_value = Struct('<BfBB').pack


class _SlaveParamValueBuilder:
    """SlaveParamValue's slots, mutable: built by plain stores, then its class is swapped to SlaveParamValue."""

    __slots__ = SlaveParamValue.__slots__


def encode_slave_param_value(msg: SlaveParamValue) -> bytes:
    v_param = msg.param
    v_value = msg.value
    v_ok = msg.ok
    v_counter = msg.counter
    if not (v_param in _ok_param_id
            and -3.4028234663852886e+38 <= v_value <= 3.4028234663852886e+38):
        raise InvalidValueError()
    return _pack_slave_param_value(v_param, v_value, v_ok, v_counter)


def build_slave_param_value(v: tuple) -> SlaveParamValue:
    r_param_0, r_value_0, r_ok_0, r_counter_0, = v
    if not (-3.4028234663852886e+38 <= r_value_0 <= 3.4028234663852886e+38):
        raise InvalidValueError()
    o: Any = _SlaveParamValueBuilder()  # the twin becomes a SlaveParamValue below
    o.param = _E_param_id[r_param_0]
    o.value = r_value_0
    o.ok = r_ok_0
    o.counter = r_counter_0
    o.__class__ = SlaveParamValue
    return o


#: message name -> its functions
CODECS: dict[str, Codec] = {
    'HELLO': (encode_hello, build_hello, frame_hello),
    'HEARTBEAT': (encode_heartbeat, build_heartbeat, frame_heartbeat),
    'MOTOR_TARGETS': (encode_motor_targets, build_motor_targets, frame_motor_targets),
    'ESTOP': (encode_estop, build_estop, frame_estop),
    'CLEAR_ESTOP': (encode_clear_estop, build_clear_estop, frame_clear_estop),
    'TELEMETRY': (encode_telemetry, build_telemetry, frame_telemetry),
    'SET_PARAM': (encode_set_param, build_set_param, frame_set_param),
    'GET_PARAM': (encode_get_param, build_get_param, frame_get_param),
    'PARAM_VALUE': (encode_param_value, build_param_value, frame_param_value),
    'ACK': (encode_ack, build_ack, frame_ack),
    'NACK': (encode_nack, build_nack, frame_nack),
    'FAULT': (encode_fault, build_fault, frame_fault),
    'LOG': (encode_log, build_log, frame_log),
    'SLAVE_TARGETS': (encode_slave_targets, build_slave_targets, None),
    'SLAVE_ENCODERS': (encode_slave_encoders, build_slave_encoders, None),
    'SLAVE_CURRENTS': (encode_slave_currents, build_slave_currents, None),
    'SLAVE_STATUS': (encode_slave_status, build_slave_status, None),
    'SLAVE_PARAM_SET': (encode_slave_param_set, build_slave_param_set, None),
    'SLAVE_PARAM_VALUE': (encode_slave_param_value, build_slave_param_value, None),
}
