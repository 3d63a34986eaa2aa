"""The spec, the message classes and the Python codec (serial framing and CAN)."""

from __future__ import annotations

import dataclasses
import math
import random
import struct

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tunnelbot.firmware_protocol import codec, fault_injection
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.firmware_protocol import spec as specmod
from tunnelbot.firmware_protocol.errors import DecodeError, EncodeError, ProtocolError, SpecMismatchError
from tunnelbot.typed_yaml import SchemaError, to_mapping

CONTRACT_CLASSES = (
    "Hello Heartbeat MotorTargets Estop ClearEstop Telemetry SetParam GetParam ParamValue Ack Nack Fault Log "
    "SlaveTargets SlaveEncoders SlaveCurrents SlaveStatus SlaveParamSet SlaveParamValue"
).split()
CONTRACT_ENUMS = (
    "BoardKind ControlMode EstopSource NackCode FaultCode LogLevel ParamId SlaveState Status SlaveFaults".split()
)
SERIAL = [c for c in m.MESSAGES if c.LINK == "serial"]
CAN = [c for c in m.MESSAGES if c.LINK == "can"]


def spec_data() -> dict:
    return yaml.safe_load(specmod.DEFAULT_SPEC_PATH.read_text())


# ----------------------------------------------------------------------------- spec
def test_contract_names_exist_with_class_attributes() -> None:
    for name in CONTRACT_CLASSES:
        cls = getattr(m, name)
        assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen
        assert hasattr(cls, "__slots__")
        assert cls.LINK in ("serial", "can")
        assert hasattr(cls, "MSG_ID") if cls.LINK == "serial" else hasattr(cls, "BASE_ID")
    for name in CONTRACT_ENUMS:
        assert getattr(m, name)
    assert m.MESSAGES_BY_ID[0x20] is m.Telemetry
    assert m.CAN_MESSAGES_BY_BASE[0x180] is m.SlaveEncoders
    assert m.ControlMode.VELOCITY is m.ControlMode.velocity  # lower-case spec names alias the members
    assert 0 <= m.SPEC_HASH < 2**32 and m.PROTOCOL_VERSION == specmod.load_spec().protocol_version


def test_message_is_immutable_and_keyword_only() -> None:
    msg = m.Estop(source=m.EstopSource.PC)
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.source = 1  # type: ignore[misc]
    with pytest.raises(TypeError):
        m.Estop(0)  # type: ignore[misc]


def test_hash_ignores_comments_order_and_layout(tmp_path) -> None:
    data = spec_data()
    reordered = {k: data[k] for k in reversed(list(data))}
    text = "# another comment\n\n" + yaml.safe_dump(reordered, sort_keys=False, indent=4, width=60)
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    assert specmod.load_spec(path).spec_hash == m.SPEC_HASH


def test_any_message_change_changes_the_hash() -> None:
    base = m.SPEC_HASH
    hashes = set()
    for change in (
        lambda d: d["messages"][5]["fields"][2].update(range=[-31.0, 31.0]),
        lambda d: d["messages"][2]["fields"].append({"name": "extra", "type": "u8"}),
        lambda d: d["messages"][0].update(id=0x05),
        lambda d: d["enums"]["control_mode"]["values"].update(torque=3),
        lambda d: d["messages"][5]["fields"][3].update(type="i32"),
    ):
        data = spec_data()
        change(data)
        hashes.add(specmod.spec_from_mapping(data).spec_hash)
    assert base not in hashes and len(hashes) == 5


@pytest.mark.parametrize(
    ("mutate", "key", "expected"),
    [
        (lambda d: d["messages"][2]["fields"][1].update(type="i17[2]"), "messages[2].fields[1].type", "u8 u16"),
        (lambda d: d["messages"][3].update(id=0x10), "messages[3].id", "not already used by MOTOR_TARGETS"),
        (lambda d: d["messages"][2]["fields"][0].update(enum="nope"), "messages[2].fields[0].enum", "one of"),
        (lambda d: d["messages"][-1]["fields"].insert(0, {"name": "x", "type": "u16"}), "messages[18].fields", "8"),
        (lambda d: d["messages"][2]["fields"][1].update(range=[-50, 50]), "messages[2].fields[1].range", "fits"),
        (lambda d: d["messages"][2]["fields"][1].update(colour=1), "messages[2].fields[1].colour", "unknown key"),
        (lambda d: d.pop("serial"), "serial", "required"),
        (lambda d: d["messages"][13]["fields"].pop(), "messages[13].fields", "counter"),
        (lambda d: d["parameters"].pop("track_kd"), "parameters", "missing track_kd"),
        (
            lambda d: d["parameters"].update(warp={"unit": "c", "default": 1, "range": [0, 9]}),
            "parameters.warp",
            "a name",
        ),
        (
            lambda d: d["parameters"]["watchdog_timeout"].update(default=11.0),
            "parameters.watchdog_timeout.default",
            "range",
        ),
        (lambda d: d["can"]["motors"][1].update(slave=9), "can.motors[1].slave", "one of slave_ids"),
        (lambda d: d["can"]["motors"][1].update(channel=0), "can.motors[1].channel", "no other motor"),
        (lambda d: d["enums"]["nack_code"]["meanings"].update(busy="x"), "enums.nack_code.meanings.busy", "a name"),
    ],
)
def test_malformed_spec_fails_naming_the_key(mutate, key, expected) -> None:
    data = spec_data()
    mutate(data)
    with pytest.raises(SchemaError) as err:
        specmod.spec_from_mapping(data, source="spec.yaml")
    assert err.value.key == key
    assert expected in str(err.value)
    assert str(err.value).startswith(f"spec.yaml: {key}: expected")


def test_spec_file_sizes_fit_their_links() -> None:
    spec = m.SPEC
    for msg in spec.can_messages:
        assert msg.size <= 8
    for msg in spec.serial_messages:
        assert msg.size <= spec.serial.max_payload
    assert spec.message("TELEMETRY").size == 52


# ----------------------------------------------------------------------------- values
def field_values(f: specmod.FieldSpec, cls: type) -> st.SearchStrategy:
    ft = f.ftype
    ms = m.DEFAULT
    if ft.is_str:
        one = st.text(
            st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=ft.count
        ).filter(lambda s: len(s.encode()) <= ft.count)
    elif ft.is_float:
        one = st.floats(width=32, allow_nan=False, allow_infinity=False)
    elif f.enum:
        one = st.sampled_from(list(ms.enums[f.enum]))
    elif f.flags:
        one = st.integers(0, ms.spec.flags[f.flags].mask).map(
            lambda v: ms.flags[f.flags](v & ms.spec.flags[f.flags].mask)
        )
    else:
        lo, hi = f.raw_bounds
        one = st.integers(lo, hi).map(lambda raw: codec.raw_to_value(f, raw))
    return st.tuples(*[one] * ft.count) if ft.is_array else one


def message_strategy(cls: type) -> st.SearchStrategy:
    return st.builds(cls, **{f.name: field_values(f, cls) for f in cls.SPEC.fields})


any_serial = st.one_of([message_strategy(c) for c in SERIAL])
any_can = st.one_of([message_strategy(c) for c in CAN])


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(msg=any_serial, seq=st.integers(0, 0xFFFF))
def test_serial_round_trip_every_message(msg, seq) -> None:
    frame = codec.encode_frame(msg, seq)
    assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]
    assert len(frame) <= codec.max_encoded_size(codec.wire(msg).size)
    out = codec.FrameDecoder().feed(frame)
    assert out == [codec.Decoded(msg=msg, seq=seq)]
    assert type(out[0].msg) is type(msg)
    assert codec.encode_frame(out[0].msg, seq) == frame


@settings(max_examples=200)
@given(msg=any_can, slave=st.sampled_from(m.SPEC.can.slave_ids))
def test_can_round_trip_every_message(msg, slave) -> None:
    arb, data = codec.can_encode(msg, slave)
    assert arb == msg.BASE_ID + slave and arb < 0x800 and len(data) <= 8
    assert codec.can_decode(arb, data) == (slave, msg)


@settings(max_examples=200)
@given(data=st.data())
def test_wire_bytes_round_trip_through_messages(data) -> None:
    """Any valid payload bytes decode to a message that encodes back to the same bytes."""
    cls = data.draw(st.sampled_from(m.MESSAGES))
    msg = data.draw(message_strategy(cls))
    payload = codec.encode_payload(msg)
    assert codec.encode_payload(codec.decode_payload(cls, payload)) == payload


def test_decoded_value_types_follow_the_contract() -> None:
    t = fault_injection.random_message(random.Random(3), m.Telemetry)
    (d,) = codec.FrameDecoder().feed(codec.encode_frame(t, 1))
    assert isinstance(d.msg.board_time, int) and isinstance(d.msg.encoder, tuple)
    assert all(isinstance(c, float) for c in d.msg.current) and isinstance(d.msg.pitch, float)
    assert isinstance(d.msg.status, m.Status)
    mt = m.MotorTargets(
        track_mode=(1, 1), track_velocity=(0.5, -0.5), flipper_mode=(2, 2, 2, 2), flipper_target=(0,) * 4
    )
    (d,) = codec.FrameDecoder().feed(codec.encode_frame(mt, 2))
    assert d.msg.track_mode == (m.ControlMode.VELOCITY,) * 2 and isinstance(d.msg.track_mode[0], m.ControlMode)
    assert d.msg.track_velocity == (0.5, -0.5) and d.msg == mt


def test_scaled_values_round_to_the_wire_grid() -> None:
    mt = m.MotorTargets(
        track_mode=(1, 1), track_velocity=(0.12345, 5.0), flipper_mode=(0,) * 4, flipper_target=(0,) * 4
    )
    (d,) = codec.FrameDecoder().feed(codec.encode_frame(mt, 0))
    assert d.msg.track_velocity == (0.123, 5.0)


# ----------------------------------------------------------------------------- encode errors
def motor(**kw) -> m.MotorTargets:
    base = {"track_mode": (1, 1), "track_velocity": (0.0, 0.0), "flipper_mode": (1,) * 4, "flipper_target": (0.0,) * 4}
    return m.MotorTargets(**(base | kw))


@pytest.mark.parametrize(
    ("msg", "text"),
    [
        (motor(track_velocity=(7.0, 0.0)), "MOTOR_TARGETS.track_velocity[0]: 7.0 m/s outside [-5.0, 5.0]"),
        (motor(track_velocity=(0.0, math.nan)), "MOTOR_TARGETS.track_velocity[1]: nan m/s outside [-5.0, 5.0]"),
        (motor(flipper_target=(0, 0, 0, -3.3)), "MOTOR_TARGETS.flipper_target[3]: -3.3 rad or rad/s outside"),
        (motor(track_mode=(1, 7)), "MOTOR_TARGETS.track_mode[1]: 7 is not a ControlMode (expected one of OFF=0"),
        (motor(track_velocity=(0.0,)), "MOTOR_TARGETS.track_velocity: expected 2 values, found 1 value(s)"),
        (motor(track_velocity=("fast", 0.0)), "MOTOR_TARGETS.track_velocity[0]: expected a number m/s, found str"),
        (m.Log(level=1, text="x" * 97), "LOG.text: 97 UTF-8 bytes, at most 96 fit"),
        (m.Log(level=1, text="a\x00b"), "LOG.text: a NUL character cannot be sent"),
        (m.Ack(acked_id=256, acked_seq=1), "ACK.acked_id: 256 outside [0, 255]"),
        (m.Ack(acked_id=1.5, acked_seq=1), "ACK.acked_id: expected an integer, found float 1.5"),
        (m.SetParam(param=99, value=1.0), "SET_PARAM.param: 99 is not a ParamId"),
        (m.SetParam(param=1, value=math.inf), "SET_PARAM.value: inf outside"),
    ],
)
def test_encode_errors_name_message_and_field(msg, text) -> None:
    with pytest.raises(EncodeError) as err:
        codec.encode_frame(msg, 0)
    assert str(err.value).startswith(text)
    assert isinstance(err.value, ProtocolError)


def test_flag_and_misc_encode_errors() -> None:
    t = fault_injection.random_message(random.Random(0), m.Telemetry)
    with pytest.raises(EncodeError, match=r"TELEMETRY.status: 0x8000 sets bits Status does not define"):
        codec.encode_frame(dataclasses.replace(t, status=0x8000), 0)
    with pytest.raises(EncodeError, match=r"sequence number 65536"):
        codec.encode_frame(t, 65536)
    with pytest.raises(EncodeError, match="CAN message; use can_encode"):
        codec.encode_frame(m.SlaveTargets(mode=(1, 1), target=(0, 0)), 0)
    with pytest.raises(EncodeError, match="serial message; use encode_frame"):
        codec.can_encode(t, 1)
    with pytest.raises(EncodeError, match="slave id 9 is not one of"):
        codec.can_encode(m.SlaveTargets(mode=(1, 1), target=(0, 0)), 9)
    with pytest.raises(EncodeError, match="not a protocol message"):
        codec.encode_frame(object(), 0)


# ----------------------------------------------------------------------------- decoder
def frames_for(n: int, seed: int = 0) -> tuple[list, bytes]:
    rng = random.Random(seed)
    msgs = [fault_injection.random_message(rng, rng.choice(SERIAL)) for _ in range(n)]
    return msgs, b"".join(codec.encode_frame(x, i) for i, x in enumerate(msgs))


@settings(max_examples=100)
@given(cuts=st.lists(st.integers(0, 4000), max_size=40))
def test_any_chunking_gives_the_same_messages(cuts) -> None:
    msgs, stream = frames_for(40, seed=4)
    points = sorted({c % (len(stream) + 1) for c in cuts})
    decoder = codec.FrameDecoder()
    out = []
    for a, b in zip([0, *points], [*points, len(stream)], strict=True):
        out.extend(decoder.feed(stream[a:b]))
    assert [d.msg for d in out] == msgs and [d.seq for d in out] == list(range(40))
    assert decoder.stats.frames == 40 and decoder.stats.dropped == 0 and decoder.stats.bytes == len(stream)


@settings(max_examples=300)
@given(garbage=st.binary(max_size=600))
def test_garbage_never_raises_and_the_next_frame_decodes(garbage) -> None:
    decoder = codec.FrameDecoder()
    msg = m.Heartbeat(sender_time=5, echo_time=3)
    decoder.feed(garbage)
    out = decoder.feed(codec.encode_frame(msg, 9))
    assert out[-1] == codec.Decoded(msg=msg, seq=9)


def valid_body_frame(body_wo_crc: bytes, seed: int = m.SPEC_HASH) -> bytes:
    """A frame with a correct CRC around arbitrary header+payload bytes (to reach the later checks)."""
    import crc32c
    from cobs import cobs

    return b"\x00" + cobs.encode(body_wo_crc + crc32c.crc32c(body_wo_crc, seed).to_bytes(4, "little")) + b"\x00"


def test_each_drop_reason_is_counted() -> None:
    d = codec.FrameDecoder()
    good = codec.encode_frame(m.Estop(source=0), 1)
    flipped = bytearray(good)
    flipped[-2] ^= 0x80  # the CRC's last byte (a data byte, not a COBS code)
    d.feed(bytes(flipped))
    assert d.stats.crc_errors == 1
    d.feed(valid_body_frame(struct.pack("<BHBB", 1, 2, 0x7E, 1) + b"\x05"))
    assert d.stats.unknown_id == 1
    d.feed(valid_body_frame(struct.pack("<BHBB", 1, 3, 0x11, 2) + b"\x00\x00"))  # ESTOP payload is 1 byte
    d.feed(valid_body_frame(struct.pack("<BHBB", 1, 3, 0x11, 1) + b"\x00\x00"))  # len byte disagrees
    d.feed(valid_body_frame(b"\x01\x02"))
    assert d.stats.bad_length == 3
    d.feed(valid_body_frame(struct.pack("<BHBB", 1, 4, 0x11, 1) + b"\x09"))  # estop source 9: no such EstopSource
    assert d.stats.bad_value == 1
    d.feed(valid_body_frame(struct.pack("<BHBB", 2, 5, 0x11, 1) + b"\x00"))
    assert d.stats.bad_version == 1
    d.feed(b"\x00\x05\x01\x00")  # COBS code 5 but only one byte follows
    assert d.stats.cobs_errors == 1
    d.feed(b"\x01" * 100)
    d.feed(b"\x01" * 100)
    assert d.stats.oversize == 1  # counted once per runaway frame
    out = d.feed(b"\x01" * 10 + good)
    assert out == [codec.Decoded(msg=m.Estop(source=0), seq=1)]
    assert d.stats.oversize == 1 and d.stats.frames == 1


def test_the_boards_decoder_reports_refused_good_crc_frames_with_seq_id_and_field() -> None:
    """rejects=True (the board's side): every frame whose CRC is good but that the spec refuses comes back in
    stream order with what it takes to NACK it; a CRC failure never does (nothing in it can be trusted)."""
    frames = [
        valid_body_frame(struct.pack("<BHBB", 1, 7, 0x7E, 1) + b"\x05"),  # unknown id
        valid_body_frame(struct.pack("<BHBB", 1, 8, 0x31, 1) + b"\x07"),  # GET_PARAM, a byte short
        valid_body_frame(struct.pack("<BHBB", 3, 9, 0x12, 0)),  # CLEAR_ESTOP, protocol version 3
        valid_body_frame(struct.pack("<BHBB", 1, 10, 0x30, 6) + struct.pack("<Hf", 99, 1.0)),  # unknown param
        valid_body_frame(struct.pack("<BHBB", 1, 11, 0x30, 6) + struct.pack("<Hf", 7, float("nan"))),
        valid_body_frame(struct.pack("<BHBB", 1, 12, 0x10, 18) + struct.pack("<BBhh4B4h", 1, 1, 6000, 0, *[1] * 8)),
        codec.encode_frame(m.Heartbeat(sender_time=1, echo_time=0), 13, spec_hash=m.SPEC_HASH ^ 1),  # CRC error
        codec.encode_frame(m.ClearEstop(), 14),
    ]
    board = codec.FrameDecoder(rejects=True)
    got = board.feed(b"".join(frames))
    rejected = [d for d in got if isinstance(d, codec.Rejected)]
    assert [(r.seq, r.msg_id, r.reason, r.field) for r in rejected] == [
        (7, 0x7E, "unknown_id", None),
        (8, 0x31, "bad_length", None),
        (9, 0x12, "bad_version", None),
        (10, 0x30, "bad_value", "param"),
        (11, 0x30, "bad_value", "value"),
        (12, 0x10, "bad_value", "track_velocity"),
    ]
    assert "track_velocity[0]: raw value 6000 outside [-5000, 5000]" in rejected[-1].detail
    assert got[-1] == codec.Decoded(msg=m.ClearEstop(), seq=14)
    s = board.stats
    assert (s.frames, s.unknown_id, s.bad_length, s.bad_version, s.bad_value, s.crc_errors) == (1, 1, 1, 1, 3, 1)
    pc = codec.FrameDecoder()  # the PC's side keeps counting and dropping
    assert pc.feed(b"".join(frames)) == [got[-1]]
    assert dataclasses.astuple(pc.stats) == dataclasses.astuple(board.stats)


def test_sequence_gaps_are_counted() -> None:
    d = codec.FrameDecoder()
    hb = m.Heartbeat(sender_time=1, echo_time=0)
    d.feed(b"".join(codec.encode_frame(hb, s) for s in (65534, 65535, 0, 4, 5, 5)))
    assert d.stats.seq_gaps == 2 and d.stats.lost_frames == 3  # 1..3 lost; the repeat of 5 is a gap, not loss
    d.feed(codec.encode_frame(m.Hello(board_kind=0, board_id=0, firmware_version="1", uptime=0.0), 0))
    d.feed(codec.encode_frame(hb, 1))
    assert d.stats.seq_gaps == 2  # HELLO restarts the sequence (a board reset)


def test_fault_injection_small() -> None:
    report = fault_injection.run_fault_injection(30000, seed=11)
    assert report.exceptions == 0
    assert report.corrupted_accepted == 0
    assert report.good_missed == 0
    assert report.good_after_corrupted > 5000
    assert report.good_after_corrupted_decoded == report.good_after_corrupted
    assert set(report.by_kind) == set(fault_injection.KINDS)
    assert report.stats.crc_errors > 0 and report.stats.cobs_errors > 0 and report.ok


# ----------------------------------------------------------------------------- spec mismatch
def other_spec_messages() -> m.MessageSet:
    data = to_mapping(m.SPEC)
    data["messages"][5]["fields"][2]["range"] = [-30.0, 30.0]  # TELEMETRY.current range changed
    return m.build_messages(specmod.spec_from_mapping(data))


def test_spec_change_shows_as_a_clear_mismatch_not_silent_drops() -> None:
    board = other_spec_messages()
    codec.register(board)
    assert board.spec_hash != m.SPEC_HASH
    hello = board.by_name["HELLO"](board_kind=0, board_id=0, firmware_version="2.0.0", uptime=1.0)
    telemetry = fault_injection.random_message(random.Random(1), board.by_name["TELEMETRY"], board)
    pc = codec.FrameDecoder()
    out = pc.feed(codec.encode_frame(hello, 0) + codec.encode_frame(telemetry, 1))
    assert len(out) == 1 and out[0].msg.spec_hash == board.spec_hash and pc.stats.crc_errors == 1
    with pytest.raises(SpecMismatchError) as err:
        codec.check_hello(out[0].msg)
    assert str(err.value) == f"spec mismatch: PC {m.SPEC_HASH:08x}, board {board.spec_hash:08x}"
    assert err.value.pc == m.SPEC_HASH and err.value.board == board.spec_hash
    codec.check_hello(m.Hello(board_kind=0, board_id=0, firmware_version="1", uptime=0.0))  # same spec: fine


def test_protocol_version_mismatch() -> None:
    hello = m.Hello(protocol_version=m.PROTOCOL_VERSION + 1, board_kind=0, board_id=0, firmware_version="", uptime=0.0)
    (d,) = codec.FrameDecoder().feed(codec.encode_frame(hello, 0))
    with pytest.raises(SpecMismatchError, match=rf"protocol version mismatch: PC {m.PROTOCOL_VERSION}, board"):
        codec.check_hello(d.msg)


# ----------------------------------------------------------------------------- CAN
def test_can_decode_errors() -> None:
    with pytest.raises(DecodeError, match="not a message of the spec"):
        codec.can_decode(0x7F0, b"")
    with pytest.raises(DecodeError, match="not a message of the spec"):
        codec.can_decode(0x100 + 9, b"\x00" * 7)
    with pytest.raises(DecodeError, match=r"SLAVE_TARGETS\): 3 data bytes, expected 7"):
        codec.can_decode(0x101, b"\x00" * 3)
    with pytest.raises(DecodeError, match=r"SLAVE_TARGETS.mode\[0\]: raw value 5 is not a ControlMode"):
        codec.can_decode(0x101, bytes([5, 0, 0, 0, 0, 0, 0]))
    with pytest.raises(DecodeError, match=r"SLAVE_TARGETS.target\[1\]: raw value -6000 outside \[-5000, 5000\]"):
        codec.can_decode(0x101, bytes([1, 1, 0, 0]) + struct.pack("<h", -6000) + b"\x00")
    assert isinstance(DecodeError("x"), ProtocolError)


def test_can_24_bit_encoder_edges() -> None:
    msg = m.SlaveEncoders(encoder=(-(2**23), 2**23 - 1), state=m.SlaveState.RUNNING, counter=255)
    arb, data = codec.can_encode(msg, 3)
    assert arb == 0x183 and data == bytes([0, 0, 0x80, 0xFF, 0xFF, 0x7F, 2, 255])
    assert codec.can_decode(arb, data) == (3, msg)
    with pytest.raises(EncodeError, match=r"SLAVE_ENCODERS.encoder\[1\]: 8388608 ticks outside"):
        codec.can_encode(dataclasses.replace(msg, encoder=(0, 2**23)), 1)


def test_counter_tracker() -> None:
    t = codec.CounterTracker()
    assert t.update(0x181, 254) == 0
    assert t.update(0x181, 255) == 0
    assert t.update(0x181, 2) == 2  # 0 and 1 lost across the wrap
    assert t.update(0x181, 2) == -1
    assert t.update(0x182, 7) == 0  # ids are tracked separately
    assert (t.lost, t.repeated, t.frames) == (2, 1, 5)
    t.reset(0x181)
    assert t.update(0x181, 100) == 0
