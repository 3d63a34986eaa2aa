"""Encode and decode messages: serial frames, bare payloads, CAN frames.

Serial frame (PC <-> host board)::

    0x00 COBS( ver/flags u8 | seq u16 | msg_id u8 | len u8 | payload[len] | CRC-32C u32 ) 0x00

All little-endian. ``ver/flags``: low nibble the protocol version, high nibble flags
(reserved, 0). The CRC covers header and payload and is *seeded with the spec hash*
(``crc32c(body, spec_hash)``), so a frame from a peer built from another spec fails its
CRC; HELLO alone is seeded with 0 and its layout never changes, so a mismatched peer can
still read the other's HELLO and say "spec mismatch: PC …, board …" instead of dropping
frames silently. The streaming decoder (:class:`FrameDecoder`) lives in :mod:`.decoder`.

This module is the codec's public face: its functions, and the names it takes from
:mod:`.framing`, :mod:`.wire` and :mod:`.decoder`, are what the rest of tunnelbot calls.
The per-message encode/decode functions are generated from the spec into
``generated/codecs.py`` (checked in, like the boards' C): the decode path is C COBS,
C CRC-32C, one ``unpack`` and one generated function with the range checks inlined.
"""

from __future__ import annotations

from typing import Any

from . import messages as m
from .decoder import DecoderStats, FrameDecoder
from .errors import DecodeError, EncodeError, ProtocolError, SpecMismatchError, VersionMismatchError
from .framing import HEADER, Decoded, Rejected, cobs_encode, crc, max_encoded_size
from .spec import CAN_ID_SPACING
from .wire import WIRES, Wire, explain, explain_raw, raw_to_value, register, round_f32, set_of, value_to_raw, wire

__all__ = [
    "CounterTracker",
    "DecodeError",
    "Decoded",
    "DecoderStats",
    "EncodeError",
    "FrameDecoder",
    "ProtocolError",
    "Rejected",
    "SpecMismatchError",
    "VersionMismatchError",
    "can_decode",
    "can_encode",
    "check_hello",
    "decode_payload",
    "encode_frame",
    "encode_payload",
    "max_encoded_size",
    "raw_to_value",
    "register",
    "round_f32",
    "value_to_raw",
    "wire",
]


# --------------------------------------------------------------------- encode
def encode_payload(msg: Any) -> bytes:
    """The message's payload bytes (no framing); EncodeError names the offending field."""
    w = wire(msg)
    try:
        return w.encode(msg)
    except Exception as err:
        problem = explain(w, msg) or f"{w.name}: cannot encode ({err})"
        raise EncodeError(problem) from None


def encode_frame(msg: Any, seq: int, *, spec_hash: int | None = None) -> bytes:
    """One complete serial frame for ``msg``: ``0x00 + COBS(header + payload + CRC) + 0x00``.

    ``spec_hash`` seeds the CRC (default: the hash of the spec ``msg``'s class was built
    from); HELLO is always seeded with 0.
    """
    w = wire(msg)
    if w.link != "serial":
        raise EncodeError(f"{w.name} is a CAN message; use can_encode(msg, slave_id)")
    if not 0 <= seq <= 0xFFFF or isinstance(seq, bool):
        raise EncodeError(f"{w.name}: sequence number {seq!r} outside [0, 65535]")
    try:
        payload = w.encode(msg)
    except Exception as err:
        problem = explain(w, msg) or f"{w.name}: cannot encode ({err})"
        raise EncodeError(problem) from None
    ms = set_of(w)
    body = HEADER.pack(ms.protocol_version, seq, w.key, len(payload)) + payload
    if w.key == _HELLO_ID:
        seed = 0
    else:
        seed = ms.spec_hash if spec_hash is None else spec_hash
    return b"\x00" + cobs_encode(body + crc(body, seed).to_bytes(4, "little")) + b"\x00"


_HELLO_ID: int = m.DEFAULT.by_name["HELLO"].MSG_ID


def decode_payload(cls: type, payload: bytes) -> Any:
    """A message from its payload bytes (no framing); DecodeError on a bad length or value."""
    w = wire(cls)
    if len(payload) != w.size:
        raise DecodeError(f"{w.name}: payload of {len(payload)} bytes, expected {w.size}")
    return _build_or_raise(w, payload)


def _build_or_raise(w: Wire, payload: bytes) -> Any:
    values = w.unpack_from(payload)
    try:
        return w.build(values)
    except (ValueError, KeyError, UnicodeError):
        raise DecodeError(explain_raw(w, values)) from None


def check_hello(hello: Any, *, local_hash: int | None = None, local_version: int | None = None) -> None:
    """Refuse a peer built from another spec or protocol version, saying which."""
    local_hash = m.SPEC_HASH if local_hash is None else local_hash
    local_version = m.PROTOCOL_VERSION if local_version is None else local_version
    if hello.protocol_version != local_version:
        raise VersionMismatchError(
            f"protocol version mismatch: PC {local_version}, board {hello.protocol_version}",
            pc=local_version,
            board=hello.protocol_version,
        )
    if hello.spec_hash != local_hash:
        raise SpecMismatchError(
            f"spec mismatch: PC {local_hash:08x}, board {hello.spec_hash:08x}", pc=local_hash, board=hello.spec_hash
        )


# --------------------------------------------------------------------- CAN
_CAN_BY_BASE: dict[int, Wire] = {base: WIRES[c] for base, c in m.CAN_MESSAGES_BY_BASE.items()}
_SLAVE_IDS = frozenset(m.SPEC.can.slave_ids)
_SLAVE_MASK = CAN_ID_SPACING - 1


def can_encode(msg: Any, slave_id: int) -> tuple[int, bytes]:
    """(11-bit arbitration id = BASE_ID + slave_id, data) for a CAN message."""
    w = wire(msg)
    if w.link != "can":
        raise EncodeError(f"{w.name} is a serial message; use encode_frame(msg, seq)")
    if slave_id not in _SLAVE_IDS:
        raise EncodeError(f"{w.name}: slave id {slave_id!r} is not one of the spec's slave ids {sorted(_SLAVE_IDS)}")
    try:
        data = w.encode(msg)
    except Exception as err:
        problem = explain(w, msg) or f"{w.name}: cannot encode ({err})"
        raise EncodeError(problem) from None
    return w.key + slave_id, data


def can_decode(arbitration_id: int, data: bytes) -> tuple[int, Any]:
    """(slave_id, msg) for a CAN frame; DecodeError (a ProtocolError) on unknown id, bad length or value."""
    w = _CAN_BY_BASE.get(arbitration_id & ~_SLAVE_MASK)
    slave_id = arbitration_id & _SLAVE_MASK
    if w is None or slave_id not in _SLAVE_IDS:
        raise DecodeError(f"CAN id {arbitration_id:#05x}: not a message of the spec (unknown base id or slave id)")
    if len(data) != w.size:
        raise DecodeError(f"CAN id {arbitration_id:#05x} ({w.name}): {len(data)} data bytes, expected {w.size}")
    values = w.unpack_from(data)
    try:
        return slave_id, w.build(values)
    except (ValueError, KeyError):
        raise DecodeError(f"CAN id {arbitration_id:#05x}: {explain_raw(w, values)}") from None


class CounterTracker:
    """Rolling 8-bit counters per CAN arbitration id: how many frames were lost or repeated."""

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self.lost = 0
        self.repeated = 0
        self.frames = 0

    def update(self, arbitration_id: int, counter: int) -> int:
        """Frames lost since the previous frame of this id (0 normal, -1 a repeat)."""
        self.frames += 1
        last = self._last.get(arbitration_id)
        self._last[arbitration_id] = counter & 0xFF
        if last is None:
            return 0
        if counter == last:
            self.repeated += 1
            return -1
        gap = (counter - last - 1) & 0xFF
        self.lost += gap
        return gap

    def reset(self, arbitration_id: int | None = None) -> None:
        """Forget one id's counter (a slave rebooted) or all of them."""
        if arbitration_id is None:
            self._last.clear()
        else:
            self._last.pop(arbitration_id, None)
