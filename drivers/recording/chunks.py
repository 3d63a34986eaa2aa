"""One MCAP file, chunk by chunk, through the ``mcap`` library's records: a checked summary, checked chunks.

The library's own readers stop at the first bad chunk (``iter_messages`` raises and the
iteration is over), and trust a record's length field enough to read that many bytes. A
recording must keep every intact frame around a damaged one, so this module reads the
summary and each chunk itself, bounded by the sizes the summary gives, with the library's
record classes doing the parsing and ``breakup_chunk`` checking each chunk's CRC.
A chunk is damaged when its record disagrees with its index entry, does not parse, does
not decompress, fails its CRC, or holds a message on a channel the file never declared.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Message, MessageIndex, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk, get_chunk_data_stream

MAGIC = b"\x89MCAP0\r\n"
FOOTER_HEAD = struct.pack("<BQ", Opcode.FOOTER, 20)
FOOTER_BYTES = 9 + 20 + len(MAGIC)  # footer record + closing magic
_REC = struct.Struct("<BQ")
#: a summary bigger than this is a damaged footer pointing at the wrong place (ours are KiB per 1000 chunks)
MAX_SUMMARY = 1 << 30
#: a chunk bigger than this is a damaged size field (ours hold one frame: a few MB)
MAX_CHUNK = 256 << 20


class NotClosedError(Exception):
    """The file has no usable summary: it was not closed, or its footer or summary is damaged."""

    def __init__(self, reason: str, *, damaged: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.damaged = damaged


class ChunkDamagedError(Exception):
    """A chunk cannot be trusted; ``reason`` says why in a few words."""


@dataclass
class FileSummary:
    """What the summary section of one closed MCAP file says (chunks in file order)."""

    path: Path
    size: int
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkIndex] = field(default_factory=list)
    statistics: Statistics | None = None

    def msgtype(self, channel_id: int) -> str:
        ch = self.channels[channel_id]
        schema = self.schemas.get(ch.schema_id)
        return schema.name if schema is not None else ""

    def channel_ids(self, topics: set[str] | frozenset[str] | None) -> set[int]:
        """The channels of ``topics`` (None: every channel)."""
        return {cid for cid, ch in self.channels.items() if topics is None or ch.topic in topics}

    def counts(self) -> dict[int, int]:
        return dict(self.statistics.channel_message_counts) if self.statistics else {}

    def topic_counts(self) -> dict[str, tuple[str, int]]:
        """topic → (message type, message count); a channel with no messages is not listed."""
        out: dict[str, tuple[str, int]] = {}
        for cid, n in self.counts().items():
            if cid in self.channels and n:
                topic = self.channels[cid].topic
                ty, m = out.get(topic, (self.msgtype(cid), 0))
                out[topic] = (ty, m + n)
        return out

    def time_range(self) -> tuple[int, int] | None:
        st = self.statistics
        return (st.message_start_time, st.message_end_time) if st is not None and st.message_count else None


def _size(f: BinaryIO) -> int:
    f.seek(0, io.SEEK_END)
    return f.tell()


def summary_crc(body: bytes, summary_start: int, summary_offset_start: int) -> int:
    """The footer's CRC as the MCAP spec defines it: the summary section, then the footer up to the CRC field."""
    crc = zlib.crc32(body)
    return zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)


def read_summary(path: Path) -> FileSummary:
    """The checked summary of a closed file; :class:`NotClosedError` says why there is none to trust."""
    with open(path, "rb") as f:
        size = _size(f)
        if size < len(MAGIC) + FOOTER_BYTES:
            raise NotClosedError("no MCAP footer (the file ends before one)")
        f.seek(size - FOOTER_BYTES)
        tail = f.read(FOOTER_BYTES)
        if tail[-8:] != MAGIC or tail[:9] != FOOTER_HEAD:
            raise NotClosedError("no MCAP summary/footer: the writer was killed, lost power or ran out of disk")
        summary_start, offset_start, crc = struct.unpack_from("<QQI", tail, 9)
        footer_pos = size - FOOTER_BYTES
        if summary_start == 0:
            raise NotClosedError("the MCAP file has no summary section")
        if not len(MAGIC) < summary_start <= footer_pos or footer_pos - summary_start > MAX_SUMMARY:
            raise NotClosedError("the MCAP footer points outside the file (damaged)", damaged=True)
        f.seek(summary_start)
        body = f.read(footer_pos - summary_start)
    if crc and summary_crc(body, summary_start, offset_start) != crc:
        raise NotClosedError("the MCAP summary fails its CRC (damaged)", damaged=True)
    out = FileSummary(path, size)
    try:
        for r in StreamReader(io.BytesIO(body), skip_magic=True, record_size_limit=len(body)).records:
            if isinstance(r, Schema):
                out.schemas[r.id] = r
            elif isinstance(r, Channel):
                out.channels[r.id] = r
            elif isinstance(r, ChunkIndex):
                out.chunks.append(r)
            elif isinstance(r, Statistics):
                out.statistics = r
    except EndOfFile:
        pass  # the summary section ends where the footer starts
    except Exception as err:  # a summary without a CRC (older writers) that does not parse
        raise NotClosedError(f"the MCAP summary does not parse ({type(err).__name__}; damaged)", damaged=True) from None
    data_end = summary_start
    for ci in out.chunks:
        if not len(MAGIC) < ci.chunk_start_offset < ci.chunk_start_offset + ci.chunk_length <= data_end:
            raise NotClosedError("the MCAP chunk index points outside the data section (damaged)", damaged=True)
    out.chunks.sort(key=lambda c: c.chunk_start_offset)
    return out


def parse_chunk(body: bytes) -> Chunk:
    """A chunk record's body as the library's Chunk; ChunkDamagedError when its fields do not add up."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        chunk = Chunk.read(stream)
    except (EndOfFile, struct.error, UnicodeDecodeError):
        raise ChunkDamagedError("chunk header does not parse") from None
    clen = len(chunk.compression.encode())
    if stream.count != len(body) or struct.unpack_from("<Q", body, 32 + clen)[0] != len(chunk.data):
        raise ChunkDamagedError("chunk header's sizes do not match its record length")
    if chunk.compression not in ("", "zstd", "lz4"):
        raise ChunkDamagedError("unknown chunk compression")
    if chunk.compression == "" and chunk.uncompressed_size != len(chunk.data):
        raise ChunkDamagedError("chunk size fields disagree")
    return chunk


def chunk_records(chunk: Chunk, channels: dict[int, Channel] | None = None, *, header_damaged: bool = False) -> list:
    """The records inside a chunk, its CRC checked (a CRC of 0 means the writer computed none)."""
    try:
        records = breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError:
        raise ChunkDamagedError("header damaged and CRC mismatch" if header_damaged else "CRC mismatch") from None
    except Exception as err:  # a decompressor's error, EndOfFile, struct.error, a bad string
        raise ChunkDamagedError(f"chunk data does not decode ({type(err).__name__})") from None
    if channels is not None:
        declared = set(channels) | {r.id for r in records if isinstance(r, Channel)}
        if any(isinstance(r, Message) and r.channel_id not in declared for r in records):
            raise ChunkDamagedError("message on an undeclared channel")
    return records


def read_chunk(f: BinaryIO, ci: ChunkIndex, channels: dict[int, Channel]) -> tuple[list, bool]:
    """The records of the chunk ``ci`` indexes, checked against the index entry and the CRC, and
    whether the chunk's header was intact.

    The index (inside the summary's CRC) says where the chunk is and how long; the CRC
    covers only the chunk's records, not its header. So a header that disagrees with the
    index is read by the index, and its records are kept when they pass the CRC.
    """
    f.seek(ci.chunk_start_offset)
    data = f.read(ci.chunk_length)
    if len(data) < ci.chunk_length:
        raise ChunkDamagedError("file ends inside the chunk")
    want = (ci.compression, ci.compressed_size, ci.uncompressed_size, ci.message_start_time, ci.message_end_time)
    try:
        op, length = _REC.unpack_from(data)
        chunk = parse_chunk(data[9:]) if op == Opcode.CHUNK and length == len(data) - 9 else None
    except (ChunkDamagedError, struct.error):
        chunk = None
    if chunk is not None:
        c = chunk
        if (c.compression, len(c.data), c.uncompressed_size, c.message_start_time, c.message_end_time) == want:
            return chunk_records(chunk, channels), True
    try:
        chunk = rebuilt_chunk(data[9:], ci.compression, ci.compressed_size, ci.uncompressed_size)
        return chunk_records(chunk, channels, header_damaged=True), False
    except ChunkDamagedError:
        if data[0] != Opcode.CHUNK and ci.compressed_size == 0:  # what recovery indexed as a damaged stretch
            raise ChunkDamagedError("a damaged stretch with no readable chunk record") from None
        raise


def rebuilt_chunk(
    body: bytes, compression: str | None = None, size: int | None = None, uncompressed_size: int | None = None
) -> Chunk:
    """The chunk in ``body`` (a chunk record after its opcode and length) read with the sizes given
    (its index entry's), or else the record's own length, instead of its header's: for a header
    with a damaged field. Only the records' CRC can vouch for what this returns."""
    try:
        t0, t1, usize, crc, clen = struct.unpack_from("<QQQII", body)
        if compression is None:
            compression = body[32 : 32 + clen].decode() if clen <= 4 else "?"
    except (struct.error, UnicodeDecodeError):
        raise ChunkDamagedError("chunk header damaged") from None
    if crc == 0:  # nothing to check the records against
        raise ChunkDamagedError("chunk header damaged (and the writer stored no CRC)")
    if compression not in ("", "zstd", "lz4"):
        raise ChunkDamagedError("chunk header damaged (unknown compression)")
    start = 32 + len(compression.encode()) + 8
    data = body[start:] if size is None else body[start : start + size]
    if uncompressed_size is None:
        uncompressed_size = len(data) if compression == "" else usize
    if (size is not None and len(data) != size) or uncompressed_size > MAX_CHUNK:
        raise ChunkDamagedError("chunk header damaged (sizes)")
    return Chunk(compression, data, t1, t0, crc, uncompressed_size)


def read_message_index(f: BinaryIO, offset: int, limit: int) -> MessageIndex | None:
    """The MessageIndex record at ``offset`` (no longer than ``limit``), None when it is not one."""
    f.seek(offset)
    head = f.read(9)
    if len(head) < 9:
        return None
    op, length = _REC.unpack(head)
    if op != Opcode.MESSAGE_INDEX or not 6 <= length <= limit:
        return None
    try:
        return MessageIndex.read(ReadDataStream(io.BytesIO(f.read(length))))
    except (EndOfFile, struct.error):
        return None


def indexed_times(f: BinaryIO, ci: ChunkIndex, channel_ids: set[int]) -> list[int] | None:
    """Log times the message indexes give for ``channel_ids`` in chunk ``ci`` (no chunk data read).

    None when an index is unreadable or names times outside the chunk's range (the message
    indexes carry no CRC, so they are believed only when they agree with the chunk index).
    """
    times: list[int] = []
    for cid in sorted(channel_ids & ci.message_index_offsets.keys()):
        mi = read_message_index(f, ci.message_index_offsets[cid], max(6, ci.message_index_length))
        if mi is None or mi.channel_id != cid:
            return None
        ts = [t for t, _off in mi.records]
        if any(not ci.message_start_time <= t <= ci.message_end_time for t in ts):
            return None
        times.extend(ts)
    return sorted(set(times))


#: name of the Metadata record that repeats each channel's definition outside the chunks
CHANNEL_RECORD = "tunnelbot.channel"


def channel_record(channel: Channel, schema: Schema) -> dict[str, str]:
    """A channel and its schema as a Metadata record's strings, with a CRC of their own.

    The mcap writer declares a channel inside the first chunk that uses it. In a file whose
    summary is lost (a killed writer) that chunk is then the only place the channel is
    defined: one flipped bit in it would make every later message on the channel
    unreadable. The writer repeats the definition in this record, outside any chunk.
    """
    body = {
        "channel_id": str(channel.id),
        "topic": channel.topic,
        "message_encoding": channel.message_encoding,
        "channel_metadata": json.dumps(channel.metadata, sort_keys=True),
        "schema_id": str(schema.id),
        "schema_name": schema.name,
        "schema_encoding": schema.encoding,
        "schema_data": schema.data.decode(),
    }
    return {**body, "crc": str(zlib.crc32(json.dumps(body, sort_keys=True).encode()))}


def from_channel_record(m: dict[str, str]) -> tuple[Channel, Schema] | None:
    """The channel and schema of a :func:`channel_record`; None when the record is damaged."""
    body = {k: v for k, v in m.items() if k != "crc"}
    try:
        if str(zlib.crc32(json.dumps(body, sort_keys=True).encode())) != m.get("crc"):
            return None
        sid = int(body["schema_id"])
        schema = Schema(
            id=sid, name=body["schema_name"], encoding=body["schema_encoding"], data=body["schema_data"].encode()
        )
        channel = Channel(
            id=int(body["channel_id"]),
            topic=body["topic"],
            message_encoding=body["message_encoding"],
            metadata=json.loads(body["channel_metadata"]),
            schema_id=sid,
        )
    except (KeyError, ValueError):
        return None
    return channel, schema


def chunk_data(chunk: Chunk) -> bytes:
    """The chunk's records as bytes (decompressed by the library)."""
    stream, n = get_chunk_data_stream(chunk)
    return stream.read(n)


def message_offsets(data: bytes) -> dict[int, list[tuple[int, int]]]:
    """channel id → [(log time, offset in the uncompressed chunk)]: the message index a chunk needs."""
    out: dict[int, list[tuple[int, int]]] = {}
    i = 0
    while i + 9 <= len(data):
        op, length = _REC.unpack_from(data, i)
        if op == Opcode.MESSAGE:
            cid, _seq, t = struct.unpack_from("<HIQ", data, i + 9)
            out.setdefault(cid, []).append((t, i))
        i += 9 + length
    return out
