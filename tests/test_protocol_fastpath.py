"""The decoder's generated per-message fast path agrees with the plain checked path.

FrameDecoder decodes with one generated ``frame(body)`` per message id (own struct
layout, inlined checks, flags through a precomputed table); ``decode_payload`` goes
through ``build(values)``. Any raw payload must give the same message from both, or be
refused by both (and then counted as a bad value, never raised).
"""

from __future__ import annotations

import struct

import crc32c
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.firmware_protocol.errors import DecodeError

SERIAL = [c for c in m.MESSAGES if c.LINK == "serial"]


def framed(
    cls: type, payload: bytes, seq: int = 7, *, version: int = m.PROTOCOL_VERSION, seed: int | None = None
) -> bytes:
    body = struct.pack("<BHBB", version, seq, cls.MSG_ID, len(payload)) + payload
    if seed is None:
        seed = 0 if cls.NAME == "HELLO" else m.SPEC_HASH
    return b"\x00" + cobs.encode(body + crc32c.crc32c(body, seed).to_bytes(4, "little")) + b"\x00"


def edge_payload(cls: type, pick: int) -> bytes:
    """A payload whose integer fields sit at (or just past) their raw bounds."""
    out = bytearray()
    for f in cls.SPEC.fields:
        ft = f.ftype
        size = ft.count if ft.is_str else ft.item_size
        for _ in range(1 if ft.is_str else ft.count):
            if ft.is_str or ft.is_float:
                out += bytes(size)
                continue
            lo, hi = f.raw_bounds
            tlo, thi = ft.int_bounds
            raw = [lo, hi, max(lo - 1, tlo), min(hi + 1, thi), 0 if lo <= 0 <= hi else lo][pick % 5]
            out += raw.to_bytes(size, "little", signed=ft.base[0] == "i")
    return bytes(out)


@settings(max_examples=400)
@given(cls=st.sampled_from(SERIAL), data=st.data())
def test_fast_path_agrees_with_decode_payload_on_any_payload(cls, data) -> None:
    size = codec.wire(cls).size
    payload = data.draw(st.binary(min_size=size, max_size=size) | st.integers(0, 4).map(lambda k: edge_payload(cls, k)))
    try:
        expected = codec.decode_payload(cls, payload)
    except DecodeError:
        expected = None
    d = codec.FrameDecoder()
    out = d.feed(framed(cls, payload))
    if expected is None:
        assert out == [] and d.stats.bad_value == 1 and d.stats.dropped == 1
    else:
        assert out == [codec.Decoded(msg=expected, seq=7)]
        assert type(out[0].msg) is cls and type(out[0]) is codec.Decoded
        assert d.stats.frames == 1 and d.stats.dropped == 0


def test_decoded_and_messages_from_the_fast_path_stay_frozen() -> None:
    msg = m.Telemetry(
        board_time=5,
        encoder=(1, -2, 3, -4, 5, -6),
        current=(0.5, -31.999, 32.0, -32.0, 0.0, 1.25),
        pitch=-3.1416,
        roll=3.1416,
        range=65.535,
        status=m.Status.ESTOP | m.Status.RANGE_VALID,
    )
    (d,) = codec.FrameDecoder().feed(codec.encode_frame(msg, 3))
    assert d.msg == msg and d.seq == 3 and hash(d.msg) == hash(msg)
    with pytest.raises(AttributeError):
        d.msg.pitch = 0.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        d.seq = 4  # type: ignore[misc]


def test_hello_only_with_its_zero_seed_and_any_version() -> None:
    hello = m.Hello(board_kind=0, board_id=0, firmware_version="1.2.3", uptime=1.5)
    payload = codec.encode_payload(hello)
    d = codec.FrameDecoder()
    assert d.feed(framed(m.Hello, payload, seed=m.SPEC_HASH)) == []  # HELLO seeded with the spec hash
    assert d.stats.crc_errors == 1
    (got,) = d.feed(framed(m.Hello, payload, seq=9, version=m.PROTOCOL_VERSION + 1))
    assert got == codec.Decoded(msg=hello, seq=9) and d.stats.bad_version == 0
    # every other message seeded with 0 is a CRC error, not a delivery
    hb = codec.encode_payload(m.Heartbeat(sender_time=1, echo_time=2))
    assert d.feed(framed(m.Heartbeat, hb, seed=0)) == [] and d.stats.crc_errors == 2


def test_decoder_with_a_zero_spec_hash_still_tells_hello_apart() -> None:
    d = codec.FrameDecoder(0)
    hello = m.Hello(board_kind=0, board_id=0, firmware_version="x", uptime=0.0)
    hb = m.Heartbeat(sender_time=1, echo_time=0)
    out = d.feed(codec.encode_frame(hello, 4) + codec.encode_frame(hb, 5, spec_hash=0))
    assert [o.msg for o in out] == [hello, hb] and d.stats.seq_gaps == 0
