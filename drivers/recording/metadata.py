"""``metadata.yaml``: the rosbag2 index of a recording's .mcap files, written from them and checked against them.

rosbag2 (and ``ros2 bag info``, rosbags, Foxglove's folder import) find the files through
``relative_file_paths``. The file carries no checksum, so a reader never trusts it
further than it can check: the files it lists must exist (else the directory's ``.mcap``
files are read, and the reader says so), and its counts, start and duration must agree
with the MCAP summaries it was written from.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .chunks import FileSummary
from .topics import typestore

METADATA = "metadata.yaml"
ROSBAG2_VERSION = 9


def file_name(path: Path, index: int | None) -> str:
    """``REC.mcap`` for a recording in one file, ``REC_<index>.mcap`` for a split one (rosbag2's names)."""
    return f"{path.name}.mcap" if index is None else f"{path.name}_{index}.mcap"


def _order(p: Path) -> tuple:
    """REC_2.mcap before REC_10.mcap: split files sort by their number."""
    m = re.match(r"(.*?)(?:_(\d+))?\.mcap$", p.name)
    assert m is not None
    return (m.group(1), int(m.group(2) or -1), p.name)


def mcap_files_in(path: Path) -> list[Path]:
    return sorted((p for p in path.glob("*.mcap") if p.is_file()), key=_order)


def is_recording(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` is a recording directory (closed or not): a directory holding .mcap files."""
    p = Path(path)
    return p.is_dir() and bool(mcap_files_in(p))


@dataclass
class FileList:
    """The recording's .mcap files in order, and how they were found."""

    files: list[Path]
    #: the parsed ``rosbag2_bagfile_information``, None when missing or unreadable
    info: dict[str, Any] | None
    #: why metadata.yaml cannot be used as it is (None: it can)
    problem: str | None = None
    #: files metadata.yaml lists that are not there (their messages are lost)
    missing: list[str] = field(default_factory=list)
    #: what the reader did about the files, one sentence each, to say
    notes: list[str] = field(default_factory=list)
    #: none of the listed files is there: the directory's .mcap files were taken instead
    renamed: bool = False


def read_info(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """The ``rosbag2_bagfile_information`` mapping of ``path/metadata.yaml``, or None and why not."""
    mp = path / METADATA
    if not mp.is_file():
        return None, "metadata.yaml missing"
    try:
        doc = yaml.safe_load(mp.read_text("utf8"))
        info = doc["rosbag2_bagfile_information"]
        names = info["relative_file_paths"]
        if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
            raise TypeError("relative_file_paths is not a list of names")
    except OSError as err:
        return None, f"metadata.yaml is unreadable ({err.strerror or err})"
    except UnicodeDecodeError:
        return None, "metadata.yaml is damaged (not UTF-8 text)"
    except yaml.YAMLError:
        return None, "metadata.yaml is damaged (not valid YAML)"
    except (KeyError, TypeError) as err:
        return None, f"metadata.yaml is damaged (no valid {err})"
    return info, None


def find_files(path: Path) -> FileList:
    """The files metadata.yaml lists when they are there, else the directory's .mcap files (and why)."""
    on_disk = mcap_files_in(path)
    info, problem = read_info(path)
    if info is None:
        return FileList(on_disk, None, problem)
    listed = [path / Path(n).name for n in info["relative_file_paths"]]
    present = [p for p in listed if p.is_file()]
    if not present:
        names = ", ".join(p.name for p in listed)
        found = ", ".join(p.name for p in on_disk) or "none"
        note = f"metadata.yaml lists {names}, not found here (renamed?); reading the .mcap files found instead: {found}"
        return FileList(on_disk, info, None, notes=[note], renamed=True)
    out = FileList(present, info, None, missing=[p.name for p in listed if not p.is_file()])
    if out.missing:
        out.notes.append(f"metadata.yaml lists {', '.join(out.missing)}, missing: the messages in it are lost")
    extra = [p.name for p in on_disk if p not in listed]
    if extra:
        out.notes.append(f"{', '.join(extra)} not listed in metadata.yaml: not read")
    return out


def _qos_list(channel) -> list[dict[str, Any]]:
    text = channel.metadata.get("offered_qos_profiles", "")
    try:
        q = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        q = []
    return q if isinstance(q, list) else []


def bag_info(summaries: list[FileSummary], custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` (version 9) for these files, from their MCAP summaries."""
    ts = typestore()
    topics: dict[str, dict[str, Any]] = {}
    files = []
    start, end, total = None, None, 0
    for s in summaries:
        counts = s.counts()
        for cid, ch in sorted(s.channels.items()):
            ty = s.msgtype(cid)
            entry = topics.get(ch.topic)
            if entry is None:
                digest = ch.metadata.get("topic_type_hash", "")
                if not digest:
                    try:
                        digest = ts.hash_rihs01(ty)
                    except Exception:  # a type this typestore does not know: the hash is optional
                        digest = ""
                meta = {
                    "name": ch.topic,
                    "type": ty,
                    "serialization_format": ch.message_encoding,
                    "offered_qos_profiles": _qos_list(ch),
                    "type_description_hash": digest,
                }
                entry = topics[ch.topic] = {"topic_metadata": meta, "message_count": 0}
            entry["message_count"] += counts.get(cid, 0)
        n = s.statistics.message_count if s.statistics else 0
        tr = s.time_range()
        f0, f1 = tr if tr else (0, 0)
        files.append(
            {
                "path": s.path.name,
                "starting_time": {"nanoseconds_since_epoch": f0},
                "duration": {"nanoseconds": f1 - f0},
                "message_count": n,
            }
        )
        total += n
        if tr:
            start = f0 if start is None else min(start, f0)
            end = f1 if end is None else max(end, f1)
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [s.path.name for s in summaries],
        "duration": {"nanoseconds": (end - start) if start is not None else 0},
        "starting_time": {"nanoseconds_since_epoch": start or 0},
        "message_count": total,
        "topics_with_message_count": [t for t in topics.values() if t["message_count"]],
        "compression_format": "",
        "compression_mode": "",
        "files": files,
        "custom_data": dict(custom_data or {}),
        "ros_distro": "jazzy",
    }


def disagreements(info: dict[str, Any], expected: dict[str, Any]) -> list[str]:
    """The fields of a metadata.yaml that do not match the MCAP files (what rosbag2 tools read)."""

    def topics(i: dict[str, Any]) -> dict[str, tuple]:
        out: dict[str, tuple] = {}
        for t in i.get("topics_with_message_count") or []:
            m = t["topic_metadata"]
            out[m["name"]] = (m["type"], t["message_count"])
        return out

    checks = {
        "relative_file_paths": lambda i: list(i["relative_file_paths"]),
        "message_count": lambda i: int(i["message_count"]),
        "starting_time": lambda i: int(i["starting_time"]["nanoseconds_since_epoch"]),
        "duration": lambda i: int(i["duration"]["nanoseconds"]),
        "topics_with_message_count": topics,
        "files": lambda i: [(f["path"], int(f["message_count"])) for f in i.get("files") or []],
    }
    bad = []
    for key, get in checks.items():
        try:
            same = get(info) == get(expected)
        except (KeyError, TypeError, ValueError, AttributeError):
            same = False
        if not same:
            bad.append(key)
    return bad


class _PlainDumper(yaml.SafeDumper):
    """No ``&id001`` anchors for repeated values: every rosbag2 reader reads the file without them."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def yaml_text(data: Any) -> str:
    return yaml.dump(data, Dumper=_PlainDumper, sort_keys=False, default_flow_style=False)


def write_metadata(path: Path, info: dict[str, Any]) -> None:
    """Write ``path/metadata.yaml`` atomically (a reader sees the old file or the new, never half of one)."""
    text = yaml_text({"rosbag2_bagfile_information": info})
    tmp = path / (METADATA + ".tmp")
    with open(tmp, "w", encoding="utf8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path / METADATA)
