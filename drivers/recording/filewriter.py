"""One .mcap file of a recording being written, on the ``mcap`` library's writer.

Its schemas and channels are registered as first used (the writer puts them in that chunk)
and repeated in a channel record outside the chunks; it knows about how big the summary it
will end with is, which is what a split by size must leave room for.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import BinaryIO

from mcap.records import Channel, Schema
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter

from . import topics as tp
from .chunks import CHANNEL_RECORD, channel_record
from .metadata import yaml_text
from .topics import MIB

#: the mcap writer closes a chunk by itself past this size; ours end at each frame long before
CHUNK_LIMIT = 64 * MIB


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"tunnelbot {version('tunnelbot')}; {LIBRARY_IDENTIFIER}"
    except PackageNotFoundError:
        return f"tunnelbot; {LIBRARY_IDENTIFIER}"


def _qos_text(topic: str) -> str:
    """A channel's ``offered_qos_profiles`` metadata: the YAML text rosbag2 stores there."""
    return yaml_text(tp.LATCHED_QOS).strip() if topic in tp.LATCHED else "[]"


class McapFile:
    """One open .mcap file of a recording: the stream, the mcap writer, its schema and channel ids."""

    def __init__(self, path: Path, compression: str) -> None:
        self.path = path
        self.stream: BinaryIO = open(path, "xb")  # closed by finish() or abort()
        self.mcap = McapWriter(
            self.stream,
            chunk_size=CHUNK_LIMIT,
            compression=CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE,
            enable_crcs=True,
        )
        self.mcap.start(profile="ros2", library=_library())
        self.schemas: dict[str, int] = {}
        self.msgdefs: dict[int, tuple[str, str]] = {}
        self.channels: dict[str, int] = {}
        self.first_ns: int | None = None
        self.frames = 0
        self.chunks = 0
        self.pending = False
        self.repeated = 0  # bytes of the schema and channel records the summary repeats

    def channel(self, topic: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            ts, ty = tp.typestore(), tp.TOPICS[topic]
            sid = self.schemas.get(ty)
            if sid is None:
                msgdef, _ = ts.generate_msgdef(ty, ros_version=2)
                sid = self.schemas[ty] = self.mcap.register_schema(ty, "ros2msg", msgdef.encode())
                self.repeated += 9 + 2 + 12 + len(ty) + len("ros2msg") + len(msgdef.encode())
                self.msgdefs[sid] = (ty, msgdef)
            meta = {"offered_qos_profiles": _qos_text(topic), "topic_type_hash": ts.hash_rihs01(ty)}
            cid = self.channels[topic] = self.mcap.register_channel(topic, "cdr", sid, meta)
            self.repeated += 9 + 4 + 12 + len(topic) + 3 + sum(8 + len(k) + len(v) for k, v in meta.items())
            name, msgdef = self.msgdefs[sid]
            channel = Channel(id=cid, topic=topic, message_encoding="cdr", metadata=meta, schema_id=sid)
            schema = Schema(id=sid, data=msgdef.encode(), encoding="ros2msg", name=name)
            self.mcap.add_metadata(CHANNEL_RECORD, channel_record(channel, schema))  # outside the chunks
        return cid

    def summary_size(self) -> int:
        """About what the summary at the end of this file will take: what a split must leave room for."""
        return self.repeated + 100 * (self.chunks + 1) + 10 * len(self.channels) + 512

    def add(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        self.mcap.add_message(self.channel(topic), t_ns, data, t_ns)
        self.pending = True
        if self.first_ns is None and topic not in tp.LATCHED:  # a split's duration runs from the first stream sample
            self.first_ns = t_ns

    def finish(self) -> None:
        self.mcap.finish()
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()

    def abort(self) -> None:
        with contextlib.suppress(OSError):
            self.stream.close()
