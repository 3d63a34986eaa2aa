"""Walking an MCAP file's data section record by record, for a file with no summary to trust.

Every record is checked before the walk steps over it (chunks by their CRC, the others by
writing them back to the same bytes), because a damaged length field must not make the walk
skip what follows. A record that fails starts a damaged stretch, which ends at the next intact
chunk or channel record; when there is none, it is the torn tail a killed writer left. The walk
only reads: :mod:`.recovery` writes what it found.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Header, Message, MessageIndex, Metadata, MetadataIndex, Schema

from .chunks import (
    CHANNEL_RECORD,
    FOOTER_BYTES,
    FOOTER_HEAD,
    MAGIC,
    MAX_CHUNK,
    ChunkDamagedError,
    chunk_data,
    chunk_records,
    from_channel_record,
    parse_chunk,
    rebuilt_chunk,
)
from .topics import FRAME_TOPICS, T_FRAME_INFO

_REC = struct.Struct("<BQ")
_DATA_OPS = {Opcode.HEADER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.CHUNK, Opcode.MESSAGE_INDEX}
_DATA_OPS |= {Opcode.ATTACHMENT, Opcode.METADATA, Opcode.DATA_END}
_RESYNC_BLOCK = 1 << 20
#: a longer record (other than a chunk) is a damaged length field
_MAX_RECORD = 64 << 20


@dataclass
class Pending:
    """The chunk last read, waiting for the message index records that follow it."""

    index: ChunkIndex
    end: int
    wanted: set[int] | None  # channel ids of its messages (None: a damaged chunk, unknown)
    data: bytes | None = None  # a good chunk's uncompressed records, to rebuild its index
    seen: set[int] = field(default_factory=set)

    @property
    def complete(self) -> bool:
        return self.wanted is not None and self.wanted <= self.seen

    def index_bytes(self, counts: dict[int, int]) -> int:
        return sum(15 + 16 * counts.get(c, 0) for c in (self.wanted or set()) - self.seen)


@dataclass
class Scan:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkIndex] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    metadata: list[MetadataIndex] = field(default_factory=list)
    good: list[ChunkIndex] = field(default_factory=list)  # chunks whose records passed their CRC
    timed: set[int] = field(default_factory=set)  # ids of damaged chunks whose times their message index gave
    times: list[int] = field(default_factory=list)  # first and last message time seen in good chunks
    damaged: int = 0
    cut: int = len(MAGIC)
    header: bool = False
    data_end: bool = False
    regen: Pending | None = None  # a good last chunk whose message index must be written again
    header_at: int | None = None  # a damaged header record: where the record after it starts
    frame_parts: set[int] = field(default_factory=set)
    frames: set[int] = field(default_factory=set)
    lost_frames: int = 0  # frames the message indexes of damaged chunks list


def _plausible_chunk(buf: bytes, i: int, room: int) -> bool:
    """Cheap test of a chunk record header at ``buf[i]`` whose record fits in ``room`` bytes."""
    if i + 9 + 40 > len(buf):
        return False
    _op, length = _REC.unpack_from(buf, i)
    if not 40 <= length <= min(room, MAX_CHUNK):
        return False
    t0, t1, _usize, _crc, clen = struct.unpack_from("<QQQII", buf, i + 9)
    if t0 > t1 or clen > 4 or i + 9 + 32 + clen + 8 > len(buf):
        return False
    if bytes(buf[i + 41 : i + 41 + clen]) not in (b"", b"zstd", b"lz4"):
        return False
    (dlen,) = struct.unpack_from("<Q", buf, i + 41 + clen)
    return 32 + clen + 8 + dlen == length


def _resync(f: BinaryIO, start: int, size: int) -> int | None:
    """Offset of the first intact chunk record (or channel record) at or after ``start``; None: the
    rest is torn tail."""
    pos = start
    while pos < size:
        f.seek(pos)
        buf = f.read(_RESYNC_BLOCK + 64)
        for i in _candidates(buf):
            op, length = _REC.unpack_from(buf, i)
            if op == Opcode.CHUNK and _plausible_chunk(buf, i, size - (pos + i) - 9):
                f.seek(pos + i + 9)
                try:
                    chunk_records(parse_chunk(f.read(length)))
                    return pos + i
                except ChunkDamagedError:
                    pass
            elif op == Opcode.METADATA and 0 < length <= min(_MAX_RECORD, size - (pos + i) - 9):
                f.seek(pos + i + 9)
                r = _parsed(op, f.read(length))
                if isinstance(r, Metadata) and r.name == CHANNEL_RECORD and from_channel_record(r.metadata):
                    return pos + i
        pos += _RESYNC_BLOCK
    return None


def _candidates(buf: bytes) -> list[int]:
    """Places in ``buf`` (its first block) where a chunk or a metadata record could start."""
    out = []
    for byte in (b"\x06", b"\x0c"):
        i = buf.find(byte)
        while 0 <= i < min(len(buf) - 9, _RESYNC_BLOCK):
            out.append(i)
            i = buf.find(byte, i + 1)
    return sorted(out)


def _read_index(body: bytes) -> MessageIndex | None:
    try:
        mi = MessageIndex.read(ReadDataStream(io.BytesIO(body)))
    except (EndOfFile, struct.error):
        return None
    return mi if _same(mi, Opcode.MESSAGE_INDEX, body) else None


def _attach(s: Scan, pending: Pending, pos: int, mi: MessageIndex) -> None:
    """A message index record at ``pos`` belongs to the chunk before it."""
    pending.index.message_index_offsets[mi.channel_id] = pos
    pending.index.message_index_length += 9 + 6 + 16 * len(mi.records)
    pending.seen.add(mi.channel_id)
    if pending.wanted is None:  # a damaged chunk: its index still says what it held, and when
        times = [t for t, _ in mi.records]
        if times:
            ci = pending.index
            if id(ci) not in s.timed:
                ci.message_start_time, ci.message_end_time = min(times), max(times)
                s.timed.add(id(ci))
            ci.message_start_time = min(ci.message_start_time, *times)
            ci.message_end_time = max(ci.message_end_time, *times)
        s.counts[mi.channel_id] = s.counts.get(mi.channel_id, 0) + len(mi.records)
        ch = s.channels.get(mi.channel_id)
        if ch is not None and ch.topic == T_FRAME_INFO:
            s.lost_frames += len(mi.records)


def _trailing_index(f: BinaryIO, start: int, end: int, channels: dict[int, Channel]) -> list:
    """The message index records that end a damaged stretch exactly at ``end``: what its chunk held.

    Found by trying each 0x07 byte in the stretch's last 64 KiB as the start of a chain of
    index records on known channels that ends exactly where the next intact chunk begins.
    """
    lo = max(start, end - (64 << 10))
    f.seek(lo)
    buf = f.read(end - lo)
    i = buf.find(b"\x07")
    while i >= 0:
        chain, q = [], i
        while q + 15 <= len(buf) and buf[q] == Opcode.MESSAGE_INDEX:
            (length,) = struct.unpack_from("<Q", buf, q + 1)
            mi = _read_index(buf[q + 9 : q + 9 + length]) if q + 9 + length <= len(buf) else None
            if mi is None or mi.channel_id not in channels:
                break
            chain.append((lo + q, mi))
            q += 9 + length
        if chain and q == len(buf):
            return chain
        i = buf.find(b"\x07", i + 1)
    return []


def _data_end(f: BinaryIO, size: int) -> int | None:
    """Where a closed file's DataEnd record is, by its footer (None: no readable footer).

    Damage just before it is then a damaged stretch, never a torn tail to cut.
    """
    if size < len(MAGIC) + FOOTER_BYTES:
        return None
    f.seek(size - FOOTER_BYTES)
    tail = f.read(FOOTER_BYTES)
    if tail[-8:] != MAGIC or tail[:9] != FOOTER_HEAD:
        return None
    (summary_start,) = struct.unpack_from("<Q", tail, 9)
    at = summary_start - 13
    if not len(MAGIC) < at < size:
        return None
    f.seek(at)
    return at if f.read(9) == _REC.pack(Opcode.DATA_END, 4) else None


def _parsed(op: int, body: bytes):
    """A small record's body parsed by the library, or None unless writing it back gives the same bytes
    (a length field too long or too short for the record does not survive that)."""
    kind = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata}[op]
    try:
        r = kind.read(ReadDataStream(io.BytesIO(body)))
    except (EndOfFile, struct.error, UnicodeDecodeError):
        return None
    return r if _same(r, op, body) else None


def _same(r, op: int, body: bytes) -> bool:
    out = RecordBuilder()
    r.write(out)
    return out.end() == _REC.pack(op, len(body)) + body


def walk(f: BinaryIO, size: int) -> Scan:
    """Every whole record of the data section; stops at DataEnd or at the torn tail.

    Every record is checked before the walk steps over it (a damaged length field must not
    make it skip what follows): chunks by their CRC, the others by parsing exactly to their
    length. A record that fails is the start of a damaged stretch, which ends at the next
    intact chunk or channel record; when there is none, it is the torn tail.
    """
    s = Scan()
    pending: Pending | None = None
    data_end = _data_end(f, size)
    pos = len(MAGIC)
    while True:
        f.seek(pos)
        head = f.read(9)
        if len(head) < 9:
            break
        op, length = _REC.unpack(head)
        end = pos + 9 + length
        limit = MAX_CHUNK if op == Opcode.CHUNK else _MAX_RECORD
        rec: Any = None
        if op in _DATA_OPS and end <= size and length <= limit:
            body = f.read(length)
            if op == Opcode.CHUNK:
                rec = _chunk_at(body)  # (chunk, readable); chunk None when even its length is in doubt
                rec = rec if rec[0] is not None else None
            elif op == Opcode.MESSAGE_INDEX:
                rec = _read_index(body) if pending is not None else None
            elif op == Opcode.DATA_END:
                rec = op if length == 4 else None
            elif op == Opcode.ATTACHMENT:
                rec = op
            else:
                rec = _parsed(op, body)
        if rec is None:
            nxt = _resync(f, pos + 1, data_end or size)
            if nxt is None and data_end is not None and data_end > pos:
                nxt = data_end
            if nxt is None:
                break  # the torn tail
            _stretch(s, f, pending, pos, nxt)
            pending = None
            pos = nxt
            continue
        if op == Opcode.MESSAGE_INDEX:
            _attach(s, pending, pos, rec)
            pos = s.cut = end
            continue
        if pending is not None and not pending.complete and pending.wanted is not None:
            pending.index.message_index_offsets.clear()  # an index cut short mid-file: readers scan the chunk
            pending.index.message_index_length = 0
        pending = None
        if op == Opcode.DATA_END:
            s.data_end = True
            s.cut = pos
            break
        if op == Opcode.CHUNK:
            pending = _chunk(s, pos, end, *rec)
        elif isinstance(rec, Header):
            s.header = True
        elif isinstance(rec, Schema):
            s.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            s.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            s.metadata.append(MetadataIndex(offset=pos, length=9 + length, name=rec.name))
            found = from_channel_record(rec.metadata) if rec.name == CHANNEL_RECORD else None
            if found is not None:  # the copy of a definition whose chunk may be damaged
                s.channels.setdefault(found[0].id, found[0])
                s.schemas.setdefault(found[1].id, found[1])
        pos = s.cut = end
    if pending is not None and pending.wanted is not None and not pending.complete:
        s.cut = pending.end  # a whole last chunk whose index was not (all) written: write it again
        pending.index.message_index_offsets.clear()
        pending.index.message_index_length = 0
        s.regen = pending
    _damaged_times(s)
    return s


def _stretch(s: Scan, f: BinaryIO, pending: Pending | None, pos: int, nxt: int) -> None:
    """Account for the damaged bytes [pos, nxt) the walk steps over."""
    if pos == len(MAGIC):  # the file's header record: rewritten in place, it holds no data
        s.header_at = nxt
        return
    if pending is not None and not pending.complete and nxt - pos <= pending.index_bytes(s.counts):
        pending.index.message_index_offsets.clear()  # it was this chunk's message index that was damaged
        pending.index.message_index_length = 0
        return
    stretch = Pending(ChunkIndex(nxt - pos, pos, "", 0, 0, 0, {}, 0, 0), nxt, None)
    s.chunks.append(stretch.index)
    s.damaged += 1
    for at, found in _trailing_index(f, pos, nxt, s.channels):
        _attach(s, stretch, at, found)


def _damaged_times(s: Scan) -> None:
    """A damaged chunk's header times are unchecked: they stand only between its good neighbours'."""
    good = {id(c) for c in s.good}
    prev = None
    for k, c in enumerate(s.chunks):
        if id(c) in good:
            prev = c.message_end_time
            continue
        if id(c) in s.timed:
            continue
        nxt = next((d.message_start_time for d in s.chunks[k + 1 :] if id(d) in good), None)
        near = [t for t in (prev, nxt) if t is not None] or [c.message_start_time]
        lo, hi = min(near), max(near)  # (stamps need not grow from chunk to chunk: take the span either way)
        if not lo <= c.message_start_time <= c.message_end_time <= hi:  # strictly between the neighbours
            c.message_start_time = lo + 1 if hi > lo + 1 else lo
            c.message_end_time = hi - 1 if hi > lo + 1 else hi


def _chunk_at(body: bytes) -> tuple[Chunk | None, bool]:
    """(chunk, readable) for a chunk record's body: as its header says, or, for a damaged header
    field, by the record's length when the records pass their CRC. None when even the record's
    length cannot be trusted (the walk then looks for the next intact chunk)."""
    try:
        return parse_chunk(body), True
    except ChunkDamagedError:
        pass
    try:
        chunk = rebuilt_chunk(body)
        chunk_records(chunk)  # only the CRC can vouch for a rebuilt header
        return chunk, True
    except ChunkDamagedError:
        pass
    try:  # header and data both damaged, but the sizes add up to the record: a damaged chunk of known length
        t0, t1, usize, crc, clen = struct.unpack_from("<QQQII", body)
        if 32 + clen + 8 + struct.unpack_from("<Q", body, 32 + clen)[0] == len(body):
            return Chunk("", b"", t1, t0, crc, usize), False
    except struct.error:
        pass
    return None, False


def _chunk(s: Scan, pos: int, end: int, chunk: Chunk, readable: bool) -> Pending:
    """A chunk record read by the walk: a good one adds its schemas, channels and counts."""
    ci = ChunkIndex(
        chunk_length=end - pos,
        chunk_start_offset=pos,
        compression=chunk.compression,
        compressed_size=len(chunk.data),
        message_end_time=chunk.message_end_time,
        message_index_length=0,
        message_index_offsets={},
        message_start_time=chunk.message_start_time,
        uncompressed_size=chunk.uncompressed_size,
    )
    s.chunks.append(ci)
    try:
        if not readable:
            raise ChunkDamagedError("chunk header and data damaged")
        records = chunk_records(chunk, s.channels)
    except ChunkDamagedError:
        s.damaged += 1
        return Pending(ci, end, None)
    wanted: set[int] = set()
    times = [r.log_time for r in records if isinstance(r, Message)]
    if times:  # the header's times are outside the CRC: take the messages' own
        ci.message_start_time, ci.message_end_time = min(times), max(times)
        s.times = [min([*s.times, *times]), max([*s.times, *times])]
    s.good.append(ci)
    for r in records:
        if isinstance(r, Schema):
            s.schemas[r.id] = r
        elif isinstance(r, Channel):
            s.channels[r.id] = r
        elif isinstance(r, Message):
            wanted.add(r.channel_id)
            s.counts[r.channel_id] = s.counts.get(r.channel_id, 0) + 1
            topic = s.channels[r.channel_id].topic
            if topic in FRAME_TOPICS:
                s.frame_parts.add(r.log_time)
            if topic == T_FRAME_INFO:
                s.frames.add(r.log_time)
    return Pending(ci, end, wanted, chunk_data(chunk))
