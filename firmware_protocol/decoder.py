"""The streaming serial decoder: feed bytes in any chunks, get typed messages, count every dropped frame.

COBS guarantees the only 0x00 on the line is the delimiter, so after any corruption the decoder
is back in sync at the next frame. Each frame is sent between two delimiters (back-to-back frames
give an empty part, skipped): line garbage, a truncated frame or a lost delimiter then costs only
the frame it hit, never the good one after it. The hot path is C COBS, C CRC-32C and one generated
``frame(body)`` per message id (``generated/codecs.py``); anything it refuses takes the slow path,
which delivers a HELLO or counts why the frame was dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import messages as m
from .framing import CRC_RESIDUE, Decoded, Rejected, RejectError, cobs_decode, crc, max_encoded_size
from .spec import CRC_SIZE, HEADER_SIZE
from .wire import WIRES, first_bad, register

__all__ = ["DecoderStats", "FrameDecoder"]


@dataclass(slots=True)
class DecoderStats:
    """What the decoder saw. Every dropped frame is counted under exactly one reason."""

    frames: int = 0  # accepted
    bytes: int = 0  # fed
    crc_errors: int = 0  # CRC mismatch (corruption, or a peer built from another spec)
    oversize: int = 0  # longer than max_frame before its delimiter
    bad_length: int = 0  # too short for a header, or len byte / payload size disagree
    unknown_id: int = 0  # CRC fine but the message id is not in the spec
    bad_value: int = 0  # CRC fine but a value the spec does not allow (range, enum, flags)
    cobs_errors: int = 0  # not valid COBS
    bad_version: int = 0  # CRC fine, but another protocol version (HELLO is still delivered)
    seq_gaps: int = 0  # times the sequence number jumped
    lost_frames: int = 0  # frames missing by the sequence numbers (sum of forward gaps)

    @property
    def dropped(self) -> int:
        return (
            self.crc_errors
            + self.oversize
            + self.bad_length
            + self.unknown_id
            + self.bad_value
            + self.cobs_errors
            + self.bad_version
        )


class FrameDecoder:
    """Streaming serial decoder: feed bytes in any chunks, get typed messages.

    Never raises on line data: every broken frame is counted in :attr:`stats` and the
    decoder resynchronises at the next 0x00. Sequence numbers are tracked across all
    messages of the peer (HELLO restarts the tracking: a board sends it after a reset).

    With ``rejects=True`` (the board's side) a frame whose CRC is good but whose content the
    spec refuses (unknown id, wrong length, another protocol version, a bad value) is also
    returned, in stream order, as a :class:`Rejected` carrying its seq and id, so the board
    can answer it with NACK instead of leaving the PC to time out. It is counted as before.
    """

    def __init__(
        self,
        spec_hash: int | None = None,
        *,
        max_frame: int | None = None,
        messages: m.MessageSet | None = None,
        rejects: bool = False,
    ) -> None:
        ms = messages or m.DEFAULT
        register(ms)
        self.messages = ms
        self._spec_hash = ms.spec_hash if spec_hash is None else spec_hash
        self._rejects = rejects
        #: longest COBS-encoded frame accepted (delimiter excluded): the spec's max_payload
        self.max_frame = max_encoded_size(ms.spec.serial.max_payload) - 2 if max_frame is None else max_frame
        self.stats = DecoderStats()
        self._table = {mid: (WIRES[c].size, WIRES[c].unpack_from, WIRES[c].build) for mid, c in ms.by_id.items()}
        self._hello = ms.by_name["HELLO"].MSG_ID
        self._version = ms.protocol_version
        # the hot path: every serial message but HELLO (HELLO's CRC is seeded with 0; _slow takes it)
        self._fast = {mid: WIRES[c].frame for mid, c in ms.by_id.items() if mid != self._hello}
        self._hello_frame = WIRES[ms.by_id[self._hello]].frame
        self._buf = b""
        self._skipping = False
        self._expect: int | None = None
        self._ctx = (self._fast, self._spec_hash)

    @property
    def spec_hash(self) -> int:
        """The CRC seed frames other than HELLO must carry (the local spec hash)."""
        return self._spec_hash

    @spec_hash.setter
    def spec_hash(self, value: int) -> None:
        self._spec_hash = value
        self._ctx = (self._fast, value)

    def _runaway(self, parts: list[bytes], tail: bytes) -> bytes:
        """Drop a frame longer than max_frame (counted once), however many feeds it spans."""
        if self._skipping and parts:
            parts[0] = b""  # the rest of the oversize frame, already counted
            self._skipping = False
        if len(tail) > self.max_frame:
            if not self._skipping:
                self.stats.oversize += 1
                self._skipping = True
            return b""
        return tail

    def _reject(self, part: bytes) -> Rejected | None:
        """Count why a frame was dropped (the slow path; never raises); a Rejected when its CRC is good."""
        stats = self.stats
        if len(part) > self.max_frame:
            stats.oversize += 1
            return None
        try:
            body = cobs_decode(part)
        except Exception:
            stats.cobs_errors += 1
            return None
        n = len(body)
        if n < HEADER_SIZE + CRC_SIZE:
            stats.bad_length += 1
            return None
        mid = body[3]
        if crc(body, 0 if mid == self._hello else self._spec_hash) != CRC_RESIDUE:
            stats.crc_errors += 1
            return None
        seq = body[1] | body[2] << 8
        entry = self._table.get(mid)
        field: str | None = None
        if entry is None:
            stats.unknown_id += 1
            reason, detail = "unknown_id", f"message id {mid:#04x} is not in the spec"
        elif body[4] != n - HEADER_SIZE - CRC_SIZE or entry[0] != body[4]:
            stats.bad_length += 1
            reason = "bad_length"
            size = n - HEADER_SIZE - CRC_SIZE
            detail = f"message id {mid:#04x}: {size} payload bytes (len byte {body[4]}), expected {entry[0]}"
        elif body[0] != self._version and mid != self._hello:
            stats.bad_version += 1
            reason, detail = "bad_version", f"header version {body[0]}, expected {self._version}"
        else:
            stats.bad_value += 1
            reason = "bad_value"
            w = WIRES[self.messages.by_id[mid]]
            field, detail = first_bad(w, w.unpack_from(body, HEADER_SIZE))
        if not self._rejects:
            return None
        return Rejected(seq=seq, msg_id=mid, reason=reason, field=field, detail=detail)

    def reset(self) -> None:
        """Forget any partial frame and the sequence tracking (stats are kept)."""
        self._buf = b""
        self._skipping = False
        self._expect = None

    def _slow(self, part: bytes) -> Decoded | Rejected | None:
        """A part the fast path refused: a HELLO (CRC seeded with 0), or counted (and reported or dropped)."""
        try:
            body = cobs_decode(part)
            if body[3] == self._hello and crc(body, 0) == CRC_RESIDUE:
                return self._hello_frame(body)
        except Exception:  # noqa: S110 - _reject below classifies and counts it
            pass
        return self._reject(part)

    def feed(self, data: bytes) -> list[Decoded | Rejected]:
        """Decode every frame completed by ``data`` (Rejected items only with ``rejects=True``)."""
        stats = self.stats
        stats.bytes += len(data)
        if self._buf:
            data = self._buf + data
        parts = data.split(b"\x00")
        tail = parts.pop()
        if self._skipping or len(tail) > self.max_frame:
            tail = self._runaway(parts, tail)
        self._buf = tail
        out: list[Decoded | Rejected] = []
        if not parts:
            return out
        fast, seed = self._ctx
        expect = self._expect
        rejected = 0
        for part in parts:
            if not part:
                continue
            # Fast path: C COBS, C CRC-32C, then the message id's generated frame(), which
            # unpacks, checks and builds in one call. Anything it refuses (and HELLO) goes
            # to _slow, off the hot path, which delivers a HELLO or counts why it dropped.
            try:
                body = cobs_decode(part)
                if crc(body, seed) != CRC_RESIDUE:
                    raise RejectError
                d = fast[body[3]](body)
            except Exception:
                d = self._slow(part)
                if d is None:
                    continue
                if d.__class__ is Rejected:
                    out.append(d)  # type: ignore[arg-type]
                    rejected += 1
                    continue
                expect = None  # a HELLO: the board (re)started, its sequence starts afresh
            seq = d.seq
            if seq != expect and expect is not None:
                stats.seq_gaps += 1
                gap = (seq - expect) & 0xFFFF
                if gap < 0x8000:
                    stats.lost_frames += gap
            expect = (seq + 1) & 0xFFFF
            out.append(d)
        self._expect = expect
        stats.frames += len(out) - rejected
        return out
