"""RecordingReader: a recording back as Kinect frames, poses and streams, every file in order, chunk by chunk.

Streaming: one chunk (about one frame) is in memory at a time, whatever the recording's
size or number of files. A chunk that fails its checks is reported once (a warning line:
which file and chunk, which frames it held) and skipped; every other frame is read.
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..camera import FREENECT2_TICK, CameraCalibration, CameraModel, Freenect2ColorParams, KinectFrame
from . import topics as tp
from .chunks import ChunkDamagedError, FileSummary, indexed_times, read_chunk
from .metadata import is_recording
from .recovery import Recovery, inspect, recover
from .topics import RecordingError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OdometryTrack:
    """A pose stream: ``t`` s (host monotonic), ``T`` (N, 4, 4), ``covariance`` (N, 6, 6)."""

    t: np.ndarray
    T: np.ndarray
    covariance: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    # tuple-style unpacking: t, T, cov = reader.odometry()
    def __iter__(self):
        return iter((self.t, self.T, self.covariance))


def _spans(numbers: tuple[int, ...]) -> str:
    """0,1,2,5 → '0-2, 5'."""
    runs: list[list[int]] = []
    for n in numbers:
        if runs and n == runs[-1][1] + 1:
            runs[-1][1] = n
        else:
            runs.append([n, n])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


@dataclass(frozen=True)
class Damage:
    """A chunk that failed its checks: where it is, why, and what it held (its messages are not read)."""

    file: str
    chunk: int  # its place among the file's chunks (0 = first)
    offset: int
    length: int
    reason: str
    #: host times (ns) of the frames it held; empty with ``frames_known`` False when its index is unreadable too
    frames: tuple[int, ...]
    frames_known: bool
    start_ns: int
    end_ns: int
    topics: tuple[str, ...]
    #: the frames' places in the recording (0 = first frame), when the message indexes give them
    numbers: tuple[int, ...] = ()

    def describe(self, t0_ns: int = 0) -> str:
        where = f"{self.file} chunk {self.chunk} (bytes {self.offset}-{self.offset + self.length})"
        if self.frames:
            n = len(self.frames)
            a, b = (self.frames[0] - t0_ns) * 1e-9, (self.frames[-1] - t0_ns) * 1e-9
            at = f"{a:.3f} s" if n == 1 else f"{a:.3f}-{b:.3f} s"
            if self.numbers:
                held = f"lost frame {_spans(self.numbers)}" if n == 1 else f"lost {n} frames: {_spans(self.numbers)}"
            else:
                held = f"lost {n} frame{'s' if n > 1 else ''}"
            held += f" (t={at})"
        elif self.frames_known:
            held = "held no frames"
        else:
            a, b = (self.start_ns - t0_ns) * 1e-9, (self.end_ns - t0_ns) * 1e-9
            held = f"lost whatever it held between t={a:.3f} and {b:.3f} s (its index is unreadable too)"
        other = [t for t in self.topics if t not in tp.FRAME_TOPICS]
        if other:
            held += f"; also lost messages on {', '.join(other)}"
        return f"{where}: {self.reason}; {held}"

    def covers(self, t_ns: int) -> bool:
        return t_ns in self.frames if self.frames_known else self.start_ns <= t_ns <= self.end_ns


class RecordingReader:
    """Reads a recording back as :class:`~..camera.KinectFrame` objects plus poses.

    A recording that was not closed cleanly, or whose index or metadata.yaml is damaged,
    is repaired in place first (``repair=True``) and :attr:`recovered` says what was kept;
    with ``repair=False`` such a recording is refused with a message saying so. Damaged
    chunks found while reading are in :attr:`damaged` (and logged once each).
    """

    def __init__(self, path: str | os.PathLike[str], *, repair: bool = True) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise RecordingError(f"{self.path}: no such recording")
        if not is_recording(self.path):
            raise RecordingError(
                f"{self.path}: not a recording (expected a rosbag2 directory holding metadata.yaml and .mcap files)"
            )
        self.recovered: Recovery | None = None
        self.recovered_before: Recovery | None = None
        st = inspect(self.path)
        if st.needs_repair:
            if not repair:
                raise RecordingError(
                    f"{self.path}: was not closed cleanly or its index is damaged ({st.first_problem()});"
                    " open it with repair=True to recover it"
                )
            self.recovered = recover(self.path)
            st = inspect(self.path)
            if st.needs_repair:
                raise RecordingError(f"{self.path}: cannot recover: {st.first_problem()}")
        rj = self.path / "recovery.json"
        if self.recovered is None and rj.is_file():
            with contextlib.suppress(Exception):
                self.recovered_before = Recovery.from_json(rj.read_text("utf8"))
        #: what was noticed about the files (renamed, missing, not listed), one sentence each
        self.notes: list[str] = []
        for note in st.listing.notes:
            self._note(note)
        self.missing_files: list[str] = list(st.listing.missing)
        self._files: list[FileSummary] = [st.summaries[p] for p in st.listing.files]
        self._damage: dict[tuple[str, int], Damage] = {}
        self._frame_times: list[int] | None = None
        self._intact_frames: int | None = None  # frames read intact by the last whole pass of frames()
        self._latched_cache: dict[str, str | None] = {}
        self._ts = tp.typestore()

    def close(self) -> None:
        """Nothing stays open between reads; kept so the reader is a context manager like every driver."""

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- metadata

    @property
    def files(self) -> list[Path]:
        """The .mcap files, in recording order."""
        return [s.path for s in self._files]

    @property
    def damaged(self) -> list[Damage]:
        """The damaged chunks found so far (every one after :meth:`summary`), in file order."""
        order = {s.path.name: k for k, s in enumerate(self._files)}
        return sorted(self._damage.values(), key=lambda d: (order.get(d.file, 0), d.offset))

    def topics(self) -> dict[str, tuple[str, int]]:
        """topic → (message type, message count), over all files."""
        out: dict[str, tuple[str, int]] = {}
        for s in self._files:
            for topic, (ty, n) in s.topic_counts().items():
                out[topic] = (ty, out.get(topic, (ty, 0))[1] + n)
        return dict(sorted(out.items()))

    def count(self, topic: str) -> int:
        return self.topics().get(topic, ("", 0))[1]

    def __len__(self) -> int:
        """Frames recorded (a damaged one included: ``summary()['frames']`` counts those read)."""
        return self.count(tp.T_FRAME_INFO)

    def _start_ns(self) -> int:
        starts = [r[0] for s in self._files if (r := s.time_range())]
        return min(starts) if starts else 0

    # -- chunk by chunk

    def _read(self, topics: set[str] | None) -> Iterator[tuple[str, int, bytes, str, FileSummary, int]]:
        """(topic, log time ns, CDR bytes, message type, file, chunk number) of every readable message on
        ``topics`` (None: all), in file order."""
        for s in self._files:
            cids = s.channel_ids(topics)
            if not cids:
                continue
            with open(s.path, "rb") as f:
                for k, ci in enumerate(s.chunks):
                    if ci.message_index_offsets and not cids & ci.message_index_offsets.keys():
                        continue
                    try:
                        records, header_ok = read_chunk(f, ci, s.channels)
                    except ChunkDamagedError as err:
                        self._note_damage(s, f, k, str(err))
                        continue
                    if not header_ok:
                        self._note(
                            f"{s.path.name} chunk {k}: its header is damaged; its records pass their CRC and were read"
                        )
                    for r in records:
                        cid = getattr(r, "channel_id", None)
                        if cid in cids:
                            yield s.channels[cid].topic, r.log_time, r.data, s.msgtype(cid), s, k

    def _note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)
            log.warning("%s: %s", self.path, text)

    def _note_damage(self, s: FileSummary, f, k: int, reason: str, times: list[int] | None = None) -> None:
        ci = s.chunks[k]
        key = (s.path.name, ci.chunk_start_offset)
        if key in self._damage:
            return
        frame_cids = s.channel_ids({tp.T_FRAME_INFO})
        if times is None and ci.message_index_offsets:
            times = indexed_times(f, ci, frame_cids)
        known = times is not None
        numbers: tuple[int, ...] = ()
        if times:
            all_times = self._all_frame_times()
            if all_times is not None:
                numbers = tuple(bisect.bisect_left(all_times, t) for t in times)
        held = sorted({s.channels[c].topic for c in ci.message_index_offsets if c in s.channels})
        d = Damage(
            s.path.name, k, ci.chunk_start_offset, ci.chunk_length, reason, tuple(times or ()), known,
            ci.message_start_time, ci.message_end_time, tuple(held), numbers,
        )  # fmt: skip
        self._damage[key] = d
        log.warning("%s: damaged chunk: %s", self.path, d.describe(self._start_ns()))

    def _all_frame_times(self) -> list[int] | None:
        """Every frame's host time from the message indexes alone (to number a damaged chunk's frames)."""
        if self._frame_times is None:
            out: list[int] = []
            for s in self._files:
                cids = s.channel_ids({tp.T_FRAME_INFO})
                with open(s.path, "rb") as f:
                    for ci in s.chunks:
                        if not ci.message_index_offsets:
                            return None
                        times = indexed_times(f, ci, cids)
                        if times is None:
                            return None
                        out.extend(times)
            self._frame_times = sorted(out)
        return self._frame_times

    def _decode(self, item: tuple[bytes, str]):
        data, ty = item
        return self._ts.deserialize_cdr(data, ty)

    # -- latched

    def _latched(self, topic: str) -> str | None:
        if topic not in self._latched_cache:
            text = None
            for _topic, _t, data, ty, *_ in self._read({topic}):
                text = self._ts.deserialize_cdr(data, ty).data
            self._latched_cache[topic] = text
        return self._latched_cache[topic]

    def info(self) -> dict[str, Any]:
        """The writer's format info (``/recording/info``)."""
        text = self._latched(tp.T_INFO)
        return json.loads(text) if text else {}

    def config_yaml(self) -> str | None:
        """The robot configuration YAML the recording was made with."""
        return self._latched(tp.T_CONFIG)

    def camera_info(self) -> dict[str, Any]:
        """Calibration as plain numbers: depth/color intrinsics + distortion, T_depth_color, T_base_kinect."""
        text = self._latched(tp.T_CALIBRATION)
        out = json.loads(text) if text else {"depth": None, "color": None, "T_depth_color": None, "T_base_kinect": None}
        if out.get("depth") is None:  # a bag from elsewhere: fall back to the CameraInfo topic
            for _topic, _t, data, ty, *_ in self._read({tp.T_DEPTH_INFO}):
                out["depth"] = tp.camera_info_model(self._ts.deserialize_cdr(data, ty))
                break
        return out

    def calibration(self) -> CameraCalibration | None:
        """The calibration as the drivers' :class:`~..camera.CameraCalibration` (what ``replay://`` serves)."""
        ci = self.camera_info()
        if not ci.get("depth"):
            return None
        fc = ci.get("factory_color")
        return CameraCalibration(
            depth=CameraModel(**ci["depth"]),
            color=CameraModel(**ci["color"]) if ci.get("color") else None,
            T_depth_color=None if ci.get("T_depth_color") is None else np.asarray(ci["T_depth_color"], dtype=float),
            factory_color=Freenect2ColorParams(**fc) if fc else None,
            mirrored_factory=bool(ci.get("mirrored_factory", True)),
            source=ci.get("source", "") or f"recording {self.path}",
        )

    @property
    def T_base_kinect(self) -> np.ndarray | None:
        T = self.camera_info().get("T_base_kinect")
        return None if T is None else np.asarray(T, dtype=float)

    # -- streams

    def _track(self, topic: str) -> OdometryTrack:
        ts_, Ts, covs = [], [], []
        for _topic, _t, data, ty, *_ in self._read({topic}):
            m = self._ts.deserialize_cdr(data, ty)
            ts_.append(tp.stamp_ns(m.header.stamp) * 1e-9)
            Ts.append(tp.pose_T(m.pose.pose))
            covs.append(np.asarray(m.pose.covariance, dtype=float).reshape(6, 6))
        order = np.argsort(np.asarray(ts_, dtype=float), kind="stable")  # time order across chunks and files
        return OdometryTrack(
            np.asarray(ts_, dtype=float)[order],
            np.asarray(Ts, dtype=float).reshape(-1, 4, 4)[order],
            np.asarray(covs, dtype=float).reshape(-1, 6, 6)[order],
        )

    def odometry(self) -> OdometryTrack:
        """The raw odometry stream: t [s, host monotonic], T_odom_base (N,4,4), covariance (N,6,6).

        Falls back to the per-frame poses when the stream was not recorded.
        """
        if self.count(tp.T_ODOM):
            return self._track(tp.T_ODOM)
        return self._track(tp.T_FRAME_ODOM)

    def frame_poses(self) -> OdometryTrack:
        """The odometry pose interpolated at each frame's stamp, as recorded."""
        return self._track(tp.T_FRAME_ODOM)

    def truth(self) -> dict[str, Any] | None:
        """Ground truth from the twins: ``{"world": dict | None, "t", "T_world_base"}``, or None without any."""
        world_text = self._latched(tp.T_WORLD)
        track = self._track(tp.T_TRUTH) if self.count(tp.T_TRUTH) else None
        if world_text is None and track is None:
            return None
        return {
            "world": json.loads(world_text) if world_text else None,
            "t": None if track is None else track.t,
            "T_world_base": None if track is None else track.T,
        }

    def messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(log time ns, decoded message) for any topic, in recorded order."""
        for _topic, t, data, ty, *_ in self._read({topic}):
            yield t, self._ts.deserialize_cdr(data, ty)

    def events(self) -> list[dict[str, Any]]:
        """Safety and mission events, oldest first (``t`` added, s host monotonic)."""
        out = [{"t": t * 1e-9, **json.loads(m.data)} for t, m in self.messages(tp.T_EVENTS)]
        return sorted(out, key=lambda e: e["t"])

    def telemetry(self) -> Iterator[tuple[int, dict[str, Any]]]:
        for t, m in self.messages(tp.T_TELEMETRY):
            yield t, json.loads(m.data)

    def frames(
        self, *, every: int = 1, color: bool = True, ir: bool = True
    ) -> Iterator[tuple[KinectFrame, np.ndarray | None, np.ndarray | None]]:
        """(KinectFrame, odometry pose T_odom_base | None, 6x6 covariance | None) per complete, intact frame.

        ``every`` keeps every n-th frame; ``color``/``ir`` False skip decoding them.
        Truth poses (twins) come back in ``KinectFrame.T_world_base`` / ``T_world_camera``.
        A frame in a damaged chunk is left out (and in :attr:`damaged`).
        """
        every = max(1, int(every))
        wanted = {tp.T_DEPTH_PNG, tp.T_DEPTH_RAW, tp.T_FRAME_ODOM, tp.T_FRAME_INFO}
        wanted |= {tp.T_FRAME_TRUTH_BASE, tp.T_FRAME_TRUTH_CAMERA}
        if color:
            wanted |= {tp.T_COLOR_RAW, tp.T_COLOR_JPEG}
        if ir:
            wanted.add(tp.T_IR)
        index = 0
        for stamp, group, where in self._groups(wanted):
            if index % every == 0:
                try:
                    out = self._assemble(stamp, group)
                except Exception as err:  # only where the writer stored no CRC (older recordings) can data be bad
                    s, k = where
                    with open(s.path, "rb") as f:
                        self._note_damage(s, f, k, f"frame does not decode ({type(err).__name__})", [stamp])
                    continue
                if out is not None:
                    yield out
            index += 1

    def _groups(self, wanted: set[str]) -> Iterator[tuple[int, dict[str, tuple[bytes, str]], tuple]]:
        """A frame's messages grouped by their common stamp; only frames whose commit mark was read intact."""
        group: dict[str, tuple[bytes, str]] = {}
        stamp = None
        where: tuple = ()
        intact = 0
        for topic, t, data, ty, s, k in self._read(wanted):
            if stamp is not None and t != stamp:
                if self._whole(stamp, group):
                    intact += 1
                    yield stamp, group, where
                group = {}
            stamp, where = t, (s, k)
            group[topic] = (data, ty)
        if stamp is not None and self._whole(stamp, group):
            intact += 1
            yield stamp, group, where
        self._intact_frames = intact  # a whole pass: the frames recorded but not read are the damaged ones

    def _whole(self, stamp: int, group: dict) -> bool:
        """The frame's commit mark was read, and no damaged chunk held part of it (our frames are one chunk
        each; a frame of another writer can span chunks). Only a damaged chunk's own index names its
        frames: a time range alone would drop intact frames on a clock that did not grow."""
        return tp.T_FRAME_INFO in group and not any(stamp in d.frames for d in self._damage.values())

    def _assemble(self, stamp: int, g: dict[str, tuple[bytes, str]]):
        info = self._decode(g[tp.T_FRAME_INFO])
        meta = json.loads(info.source) if info.source.startswith("{") else {}
        if tp.T_DEPTH_PNG in g:
            m = self._decode(g[tp.T_DEPTH_PNG])
            mm = cv2.imdecode(np.asarray(m.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
            if mm is None or mm.dtype != np.uint16:
                raise RecordingError(f"{self.path}: frame at {stamp} ns: depth PNG is unreadable")
            depth = mm.astype(np.float32)
        elif tp.T_DEPTH_RAW in g:
            depth = tp.image_array(self._decode(g[tp.T_DEPTH_RAW]))
        else:
            return None
        color = None
        if tp.T_COLOR_RAW in g:
            color = tp.image_array(self._decode(g[tp.T_COLOR_RAW]))
        elif tp.T_COLOR_JPEG in g:
            m = self._decode(g[tp.T_COLOR_JPEG])
            color = cv2.imdecode(np.asarray(m.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        ir = tp.image_array(self._decode(g[tp.T_IR])) if tp.T_IR in g else None
        pose = cov = None
        if tp.T_FRAME_ODOM in g:
            m = self._decode(g[tp.T_FRAME_ODOM])
            pose = tp.pose_T(m.pose.pose)
            cov = np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)
        tb = tp.pose_T(self._decode(g[tp.T_FRAME_TRUTH_BASE]).pose) if tp.T_FRAME_TRUTH_BASE in g else None
        tc = tp.pose_T(self._decode(g[tp.T_FRAME_TRUTH_CAMERA]).pose) if tp.T_FRAME_TRUTH_CAMERA in g else None
        unit = float(meta.get("timestamp_unit", FREENECT2_TICK))
        dev = meta.get("device_timestamp")
        if dev is None:
            dev = round(tp.stamp_ns(info.time_ref) * 1e-9 / unit)
        frame = KinectFrame(
            depth=depth,
            ir=ir,
            color=color,
            device_timestamp=int(dev),
            sequence=int(meta.get("sequence", 0)),
            host_time_ns=int(stamp),
            timestamp_unit=unit,
            T_world_base=tb,
            T_world_camera=tc,
        )
        return frame, pose, cov

    # -- summary

    def damage_report(self) -> dict[str, Any]:
        """What the damage found so far cost, for a report: frames lost and one line per damaged chunk."""
        t0 = self._start_ns()
        named = sum(len(d.frames) for d in self.damaged)
        return {
            "damaged_frames": named if self._intact_frames is None else max(named, len(self) - self._intact_frames),
            "damaged_chunks": [d.describe(t0) for d in self.damaged],
            "unknown_contents": sum(not d.frames_known for d in self.damaged),
            "missing_files": list(self.missing_files),
        }

    def summary(self) -> dict[str, Any]:
        """Duration, frames, topics and counts, odometry/truth present, what was recovered, what is damaged.

        Reads every chunk once, so every damaged one is found and listed.
        """
        frame_ts = []
        for topic, t, *_ in self._read(None):
            if topic == tp.T_FRAME_INFO:
                frame_ts.append(t)
        frame_ts = sorted(t for t in frame_ts if not any(t in d.frames for d in self._damage.values()))
        rec = self.recovered or self.recovered_before
        starts = [r for s in self._files if (r := s.time_range())]
        n = sum(s.statistics.message_count for s in self._files if s.statistics)
        start, end = (min(a for a, _ in starts), max(b for _, b in starts)) if starts else (0, 0)
        t0 = self._start_ns()
        damaged = [{**dataclasses.asdict(d), "describe": d.describe(t0)} for d in self.damaged]
        span = (frame_ts[-1] - frame_ts[0]) * 1e-9 if len(frame_ts) > 1 else 0.0
        return {
            "path": str(self.path),
            "files": [p.name for p in self.files],
            "closed_cleanly": rec is None or rec.writer_closed,
            "recovered": None if rec is None else {**dataclasses.asdict(rec), "describe": rec.describe()},
            "recovered_now": self.recovered is not None,
            "bytes": sum(s.size for s in self._files),
            "messages": n,
            "duration_s": (end - start) * 1e-9 if n else 0.0,
            "frames": len(frame_ts),
            "frames_recorded": len(self),
            "damaged_frames": max(len(self) - len(frame_ts), sum(len(d.frames) for d in self.damaged)),
            "damaged_chunks": damaged,
            "missing_files": list(self.missing_files),
            "notes": list(self.notes),
            "frame_span_s": span,
            "frame_rate_hz": (len(frame_ts) - 1) / span if span > 0 else 0.0,
            "topics": {t: {"type": ty, "count": c} for t, (ty, c) in self.topics().items()},
            "odometry": self.count(tp.T_ODOM) > 0 or self.count(tp.T_FRAME_ODOM) > 0,
            "frame_poses": self.count(tp.T_FRAME_ODOM),
            "truth": self.count(tp.T_TRUTH) > 0 or self.count(tp.T_WORLD) > 0 or self.count(tp.T_FRAME_TRUTH_BASE) > 0,
            "config": self.config_yaml() is not None,  # read, not counted: its chunk may be the damaged one
            "calibration": self.camera_info().get("depth") is not None,
            "events": self.count(tp.T_EVENTS),
            "info": self.info(),
        }
