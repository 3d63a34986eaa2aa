"""The serial frame's fixed parts and the records the codec returns, shared by the codec and its generated code.

Serial frame (PC <-> host board)::

    0x00 COBS( ver/flags u8 | seq u16 | msg_id u8 | len u8 | payload[len] | CRC-32C u32 ) 0x00

This module holds what the generated per-message functions (``generated/codecs.py``) and the
hand-written codec both need, so neither imports the other: the CRC and COBS primitives, the
:class:`Decoded` / :class:`Rejected` records, and the helpers the generated decoders call.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import crc32c as _crc32c
from cobs import cobs as _cobs

from .spec import CRC_SIZE, HEADER_SIZE

__all__ = [
    "CRC_RESIDUE",
    "HEADER",
    "Decoded",
    "DecodedBuilder",
    "FlagTable",
    "InvalidValueError",
    "RejectError",
    "Rejected",
    "cobs_decode",
    "cobs_encode",
    "crc",
    "decode_str",
    "full_flag_table",
    "max_encoded_size",
]

crc = _crc32c.crc32c
cobs_encode = _cobs.encode
cobs_decode = _cobs.decode
#: CRC-32C over data followed by its own CRC (little-endian) is this constant, whatever the seed
CRC_RESIDUE = 0x48674BC7
#: ver/flags, seq, msg_id, len
HEADER = struct.Struct("<BHBB")


class RejectError(Exception):
    """A frame the fast path refuses; FrameDecoder._reject says why."""


class InvalidValueError(ValueError):
    """A value the spec does not allow (raised by generated code; the codec turns it into a message)."""


def max_encoded_size(payload: int) -> int:
    """Bytes on the wire for a payload of ``payload`` bytes, both delimiters included."""
    body = HEADER_SIZE + payload + CRC_SIZE
    return body + (body + 253) // 254 + 2


@dataclass(frozen=True, slots=True)
class Decoded:
    """One accepted frame: the typed message and its sequence number."""

    msg: Any
    seq: int


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame whose CRC is good, so its ``seq`` and ``msg_id`` are trusted, that the spec does not allow.

    Only a decoder built with ``rejects=True`` (the board's side) returns these, so the board can
    answer them with NACK; the PC's decoder counts and drops them. A frame whose CRC fails is never
    one: nothing in it can be trusted, not even who to answer.
    """

    seq: int
    msg_id: int
    #: why, as the :class:`DecoderStats` counter it was counted under
    reason: str  # "unknown_id" | "bad_length" | "bad_version" | "bad_value"
    #: the first field the spec refuses (reason ``bad_value``), e.g. ``"param"``; None otherwise
    field: str | None
    detail: str  # one line for a log: what was wrong, where


class DecodedBuilder:
    """Same slots as Decoded, mutable: built by plain stores, then its class is swapped (fast)."""

    __slots__ = Decoded.__slots__  # type: ignore[attr-defined]


class FlagTable(dict):
    """raw int -> IntFlag member, built on first use; refuses undefined bits."""

    def __init__(self, flag_cls: type, mask: int) -> None:
        super().__init__()
        self.flag_cls = flag_cls
        self.mask = mask

    def __missing__(self, raw: int) -> Any:
        if raw & ~self.mask or raw < 0:
            raise InvalidValueError(raw)
        value = self[raw] = self.flag_cls(raw)
        return value


def full_flag_table(flag_cls: type, mask: int) -> dict[int, Any]:
    """Every allowed raw -> IntFlag member, as a plain dict (its lookup is specialised; a dict subclass's is not)."""
    bits = [1 << i for i in range(mask.bit_length()) if mask >> i & 1]
    raws = [0]
    for b in bits:
        raws += [r | b for r in raws]
    return {r: flag_cls(r) for r in raws}


def decode_str(raw: bytes) -> str:
    """A zero-padded ``str[N]`` field's text; bytes after the terminator are not what an encoder writes."""
    text = raw.rstrip(b"\x00")
    if b"\x00" in text:
        raise InvalidValueError("bytes after the string terminator")
    return text.decode("utf-8", "replace")
