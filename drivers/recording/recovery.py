"""Making a recording readable again in place: an unclosed file, a damaged summary, a missing metadata.yaml.

A file the writer never closed (SIGKILL, power loss, full disk) ends in a torn chunk and
has no summary. Recovery walks its data section record by record, keeps every chunk that
is whole, cuts only the torn tail, and appends a summary (schemas, channels, statistics,
chunk indexes, CRC) built from the ``mcap`` library's record classes — in place, with no
copy, because a full disk is one of the reasons it is needed. A damaged stretch in the
middle is not a tail: the walk finds the next intact chunk after it, keeps the stretch in
place and lists it in the chunk index, so every reader reports it as a damaged chunk and
reads on past it. A closed file whose summary fails its CRC is rebuilt the same way (only
the summary, which is derived data, is replaced).
"""

from __future__ import annotations

import dataclasses
import fcntl
import io
import json
import logging
import os
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from .chunks import (
    CHANNEL_RECORD,
    FOOTER_BYTES,
    FOOTER_HEAD,
    MAGIC,
    MAX_CHUNK,
    ChunkDamagedError,
    FileSummary,
    NotClosedError,
    chunk_data,
    chunk_records,
    from_channel_record,
    message_offsets,
    parse_chunk,
    read_summary,
    rebuilt_chunk,
    summary_crc,
)
from .metadata import METADATA, FileList, bag_info, disagreements, find_files, is_recording, write_metadata
from .topics import FRAME_TOPICS, T_FRAME_INFO, RecordingError

log = logging.getLogger(__name__)

_REC = struct.Struct("<BQ")
_DATA_OPS = {Opcode.HEADER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.CHUNK, Opcode.MESSAGE_INDEX}
_DATA_OPS |= {Opcode.ATTACHMENT, Opcode.METADATA, Opcode.DATA_END}
_RESYNC_BLOCK = 1 << 20
#: a longer record (other than a chunk) is a damaged length field
_MAX_RECORD = 64 << 20


@dataclass(frozen=True)
class Recovery:
    """What was done to a recording that was not closed cleanly, or whose index was damaged."""

    bytes_before: int
    bytes_kept: int
    chunks: int
    messages: int
    frames: int
    partial_frames_dropped: int
    reason: str
    when_wall_ns: int = 0
    files: tuple[str, ...] = ()
    damaged_chunks: int = 0
    #: the writer had finished; only its summary or metadata.yaml was damaged or missing
    writer_closed: bool = False

    @property
    def bytes_discarded(self) -> int:
        return self.bytes_before - self.bytes_kept

    def describe(self) -> str:
        kept = f"kept {self.frames} complete frames and {self.messages} messages in {self.chunks} chunks"
        if not self.files:
            if self.writer_closed:  # only metadata.yaml was wrong
                return (
                    f"repaired metadata.yaml ({self.reason}): rewrote it from the MCAP files, which are intact"
                    f" (the old one is kept as metadata.yaml.damaged); {kept}"
                )
            return f"recovered an unclosed recording ({self.reason}): {kept}; wrote the missing metadata.yaml"
        damaged = (
            f", kept {self.damaged_chunks} damaged chunk(s) in place (each reported when read)"
            if self.damaged_chunks
            else ""
        )
        if self.writer_closed:
            what = f"repaired a damaged recording index ({self.reason}): {kept}"
            cut = f"replaced the damaged {self.bytes_discarded}-byte summary"
        else:
            what = f"recovered an unclosed recording ({self.reason}): {kept}"
            cut = f"cut {self.bytes_discarded} bytes of torn tail"
        return (
            f"{what}, dropped {self.partial_frames_dropped} partial frame(s) and {cut}{damaged};"
            " rebuilt the MCAP index and metadata.yaml"
        )

    @classmethod
    def from_json(cls, text: str) -> Recovery:
        d = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        d = {k: (tuple(v) if k == "files" else v) for k, v in d.items() if k in known}
        return cls(**d)


@dataclass
class State:
    """A recording as found on disk: its files, which are closed, and what is wrong with metadata.yaml."""

    listing: FileList
    summaries: dict[Path, FileSummary]
    unclosed: dict[Path, NotClosedError]
    metadata_problem: str | None

    @property
    def needs_repair(self) -> bool:
        return bool(self.unclosed) or self.metadata_problem is not None

    def first_problem(self) -> str:
        for p, err in self.unclosed.items():
            return f"{p.name}: {err.reason}"
        return self.metadata_problem or ""


def inspect(path: Path) -> State:
    """Read every file's summary and check metadata.yaml against them (nothing is changed)."""
    listing = find_files(path)
    summaries: dict[Path, FileSummary] = {}
    unclosed: dict[Path, NotClosedError] = {}
    for p in listing.files:
        try:
            summaries[p] = read_summary(p)
        except NotClosedError as err:
            unclosed[p] = err
    problem = listing.problem
    if problem is None and not unclosed and not listing.renamed and not listing.missing:
        bad = disagreements(listing.info, bag_info([summaries[p] for p in listing.files]))
        if bad:
            problem = f"metadata.yaml disagrees with the MCAP files ({', '.join(bad)})"
    return State(listing, summaries, unclosed, problem)


# --------------------------------------------------------------------------- walking a data section


@dataclass
class _Pending:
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
class _Scan:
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
    regen: _Pending | None = None  # a good last chunk whose message index must be written again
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


def _attach(s: _Scan, pending: _Pending, pos: int, mi: MessageIndex) -> None:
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


def _walk(f: BinaryIO, size: int) -> _Scan:
    """Every whole record of the data section; stops at DataEnd or at the torn tail.

    Every record is checked before the walk steps over it (a damaged length field must not
    make it skip what follows): chunks by their CRC, the others by parsing exactly to their
    length. A record that fails is the start of a damaged stretch, which ends at the next
    intact chunk or channel record; when there is none, it is the torn tail.
    """
    s = _Scan()
    pending: _Pending | None = None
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


def _stretch(s: _Scan, f: BinaryIO, pending: _Pending | None, pos: int, nxt: int) -> None:
    """Account for the damaged bytes [pos, nxt) the walk steps over."""
    if pos == len(MAGIC):  # the file's header record: rewritten in place, it holds no data
        s.header_at = nxt
        return
    if pending is not None and not pending.complete and nxt - pos <= pending.index_bytes(s.counts):
        pending.index.message_index_offsets.clear()  # it was this chunk's message index that was damaged
        pending.index.message_index_length = 0
        return
    stretch = _Pending(ChunkIndex(nxt - pos, pos, "", 0, 0, 0, {}, 0, 0), nxt, None)
    s.chunks.append(stretch.index)
    s.damaged += 1
    for at, found in _trailing_index(f, pos, nxt, s.channels):
        _attach(s, stretch, at, found)


def _damaged_times(s: _Scan) -> None:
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


def _chunk(s: _Scan, pos: int, end: int, chunk: Chunk, readable: bool) -> _Pending:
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
        return _Pending(ci, end, None)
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
    return _Pending(ci, end, wanted, chunk_data(chunk))


# --------------------------------------------------------------------------- writing the summary


def _tail(start: int, s: _Scan, header: bool) -> bytes:
    """What goes at ``start``: [a header], [the last chunk's message index], DataEnd, summary, footer, magic."""
    out = RecordBuilder()
    if header:
        Header("ros2", "tunnelbot-recover").write(out)
    if s.regen is not None:
        ci = s.regen.index
        for cid, entries in sorted(message_offsets(s.regen.data).items()):
            ci.message_index_offsets[cid] = start + out.count
            MessageIndex(cid, entries).write(out)
        ci.message_index_length = start + out.count - s.regen.end
    DataEnd(0).write(out)
    summary_start = start + out.count
    offsets: list[SummaryOffset] = []

    def group(op: Opcode, records: list) -> None:
        a = out.count
        for r in records:
            r.write(out)
        if records:
            offsets.append(SummaryOffset(group_opcode=op, group_start=start + a, group_length=out.count - a))

    timed = [c for c in s.chunks if id(c) in s.timed]
    times = s.times + [c.message_start_time for c in timed] + [c.message_end_time for c in timed]
    stats = Statistics(
        attachment_count=0,
        channel_count=len(s.channels),
        channel_message_counts=dict(sorted(s.counts.items())),
        chunk_count=len(s.chunks),
        message_count=sum(s.counts.values()),
        message_end_time=max(times) if times else 0,
        message_start_time=min(times) if times else 0,
        metadata_count=len(s.metadata),
        schema_count=len(s.schemas),
    )
    group(Opcode.SCHEMA, [s.schemas[k] for k in sorted(s.schemas)])
    group(Opcode.CHANNEL, [s.channels[k] for k in sorted(s.channels)])
    group(Opcode.STATISTICS, [stats])
    group(Opcode.CHUNK_INDEX, s.chunks)
    group(Opcode.METADATA_INDEX, s.metadata)
    offset_start = start + out.count
    for o in offsets:
        o.write(out)
    data = out.end()
    crc = summary_crc(data[summary_start - start :], summary_start, offset_start)
    Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc).write(out)
    return data + out.end() + MAGIC


@dataclass(frozen=True)
class _Fix:
    size: int
    kept: int
    chunks: int
    messages: int
    partial_frames: int
    damaged: int
    lost_frames: int
    closed: bool


def _rebuild(path: Path) -> _Fix:
    """Cut the torn tail of one .mcap file and append a summary for what is kept."""
    with open(path, "r+b") as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MAGIC))
        if len(head) < len(MAGIC) and MAGIC.startswith(head):  # killed while the file was being created
            s, header = _Scan(), True
        elif head != MAGIC:
            raise RecordingError(f"{path.name}: the file does not start with the MCAP magic (not an MCAP file)")
        else:
            s = _walk(f, size)
            header = not s.header and s.cut == len(MAGIC)
        if header and len(head) < len(MAGIC):
            f.seek(0)
            f.write(MAGIC)
        if s.header_at is not None and s.header_at - len(MAGIC) >= 21:  # a damaged header, the same size again
            out = RecordBuilder()
            Header("ros2", "tunnelbot-recover".ljust(s.header_at - len(MAGIC) - 21)).write(out)
            f.seek(len(MAGIC))
            f.write(out.end()[: s.header_at - len(MAGIC)])
        tail = _tail(s.cut, s, header)
        f.seek(s.cut)
        f.truncate(s.cut)
        f.write(tail)
        f.flush()
        os.fsync(f.fileno())
    partial = len(s.frame_parts - s.frames)
    return _Fix(size, s.cut, len(s.chunks), sum(s.counts.values()), partial, s.damaged, s.lost_frames, s.data_end)


def recover(path: str | os.PathLike[str]) -> Recovery | None:
    """Make a recording readable in place; ``None`` when it was closed cleanly and is intact.

    Per file: cuts the torn tail (the frame in flight) and appends a rebuilt MCAP summary
    and footer. Then regenerates ``metadata.yaml`` from the files (a damaged one is kept
    beside it as ``metadata.yaml.damaged``). Refuses while a writer still holds the recording.
    """
    p = Path(path)
    if not is_recording(p):
        raise RecordingError(f"{p}: not a recording (expected .mcap files inside a rosbag2 directory)")
    st = inspect(p)
    if not st.needs_repair:
        return None
    if not os.access(p, os.W_OK) or not all(os.access(f, os.W_OK) for f in st.unclosed):
        raise RecordingError(
            f"{p}: {st.first_problem()}; it needs its index rebuilt, but it is read-only;"
            " copy it somewhere writable and open the copy"
        )
    fd = os.open(p, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise RecordingError(f"{p}: is still being written by another process; wait until it closes") from None
        st = inspect(p)  # under the lock: the writer may just have finished
        if not st.needs_repair:
            return None
        rec = _repair(p, st)
    finally:
        os.close(fd)
    log.warning("%s: %s", p, rec.describe())
    return rec


def _repair(p: Path, st: State) -> Recovery:
    fixes: dict[str, _Fix] = {}
    for f in st.unclosed:
        try:
            fixes[f.name] = _rebuild(f)
        except RecordingError as err:
            raise RecordingError(f"{p}: cannot recover: {err}") from None
    summaries = [read_summary(f) for f in st.listing.files]
    if st.metadata_problem is not None and (p / METADATA).is_file():
        (p / METADATA).replace(p / (METADATA + ".damaged"))
    write_metadata(p, bag_info(summaries, {"tunnelbot.recovered": "true"}))
    frames = sum(s.topic_counts().get(T_FRAME_INFO, ("", 0))[1] for s in summaries)
    frames -= sum(x.lost_frames for x in fixes.values())
    reasons = [f"{name}: {st.unclosed[p / name].reason}" for name in fixes] if len(fixes) > 1 else []
    if len(fixes) == 1:
        reasons = [next(iter(st.unclosed.values())).reason]
    if st.metadata_problem is not None and not fixes:
        reasons.append(st.metadata_problem)
    closed = all(x.closed for x in fixes.values()) and all(e.damaged for e in st.unclosed.values())
    closed = closed and st.metadata_problem != "metadata.yaml missing"
    size = sum(x.size for x in fixes.values())
    kept = sum(x.kept for x in fixes.values())
    rec = Recovery(
        bytes_before=size,
        bytes_kept=kept,
        chunks=sum(len(s.chunks) for s in summaries),
        messages=sum(s.statistics.message_count if s.statistics else 0 for s in summaries),
        frames=frames,
        partial_frames_dropped=sum(x.partial_frames for x in fixes.values()),
        reason="; ".join(reasons),
        when_wall_ns=time.time_ns(),
        files=tuple(fixes),
        damaged_chunks=sum(x.damaged for x in fixes.values()),
        writer_closed=closed,
    )
    (p / "recovery.json").write_text(json.dumps(dataclasses.asdict(rec), indent=1), "utf8")
    return rec
