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
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Statistics,
    SummaryOffset,
)

from .chunks import (
    MAGIC,
    FileSummary,
    NotClosedError,
    message_offsets,
    read_summary,
    summary_crc,
)
from .metadata import METADATA, FileList, bag_info, disagreements, find_files, is_recording, write_metadata
from .scan import Scan, walk
from .topics import T_FRAME_INFO, RecordingError

log = logging.getLogger(__name__)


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


# --------------------------------------------------------------------------- writing the summary


def _tail(start: int, s: Scan, header: bool) -> bytes:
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
            s, header = Scan(), True
        elif head != MAGIC:
            raise RecordingError(f"{path.name}: the file does not start with the MCAP magic (not an MCAP file)")
        else:
            s = walk(f, size)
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
