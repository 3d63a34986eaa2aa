"""RecordingWriter: capture's side of a recording, on the ``mcap`` library's writer.

Invariants (docs/recording.md says why each matters):

- every chunk carries its CRC (``enable_crcs``), so a reader tells a damaged chunk from an intact one;
- a frame's messages are one chunk, flushed to the OS before ``write_frame`` returns, with
  ``/kinect/frame_info`` last: a chunk that is not whole is the frame in flight;
- fsync at most every ``fsync_interval`` seconds (and on every file and recording end);
- a split starts a new file only between frames, and every file is a closed, self-contained
  MCAP file (its own schemas and channels, the latched topics again) before the next one opens;
- ``metadata.yaml`` is written last, from the files' own summaries: its presence means the
  writer finished;
- the writer holds an exclusive ``flock`` on the recording directory while it writes, so a
  reader never "repairs" a recording that is still growing.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import math
import os
import shutil
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np

from ..camera import KinectFrame
from . import topics as tp
from .chunks import read_summary
from .filewriter import McapFile
from .metadata import bag_info, file_name, write_metadata
from .topics import MIB, RecordingError, RecordingFullError

log = logging.getLogger(__name__)


def check_recording_path(path: str | os.PathLike[str], *, reserve_bytes: int = 256 * MIB) -> Path:
    """``path`` as a Path when a recording can be created there, else the one-line reason.

    :meth:`RecordingWriter.open` runs it; a caller runs it first too to refuse a bad output
    before any device is touched.
    """
    p = Path(path)
    if p.exists():
        raise RecordingError(f"{p}: already exists; expected a new recording path (not overwriting)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise RecordingError(f"{p}: cannot create recording: parent directory {parent} does not exist")
    try:  # a real probe: os.access says yes to root on read-only mounts and pseudo file systems
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as err:
        raise RecordingError(
            f"{p}: cannot create recording: directory {parent} is not writable ({err.strerror or err})"
        ) from None
    free = shutil.disk_usage(parent).free
    if free < reserve_bytes + 16 * MIB:
        raise RecordingFullError(
            f"{p}: only {free / MIB:.0f} MiB free on {parent}; need more than the reserve of"
            f" {reserve_bytes / MIB:.0f} MiB to start recording"
        )
    return p


@dataclass
class WriterStats:
    """What a writer has put on disk so far (``bytes`` over all of its files)."""

    frames: int = 0
    messages: int = 0
    bytes: int = 0
    files: int = 0
    raw_depth_bytes: int = 0
    stored_depth_bytes: int = 0
    depth_rounding_max_mm: float = 0.0
    fsyncs: int = 0
    fsync_seconds: float = 0.0


class RecordingWriter:
    """Writes one recording; a context manager (``close`` writes the summaries and metadata.yaml).

    ``config_yaml`` is the robot config text; ``calibration`` a drivers
    :class:`~..camera.CameraCalibration` or the robot config's ``kinect_calibration``;
    ``T_base_kinect`` the depth camera's mount. ``color``: ``"raw"`` (bgr8, exact),
    ``"jpeg"`` (lossy, ~15x smaller) or ``"none"``; ``depth``: ``"png"`` (16-bit mm, exact
    to the mm) or ``"raw"`` (float32). ``compression="zstd"`` compresses MCAP chunks too.
    ``split_bytes``/``split_seconds`` start a new file ``REC_<n>.mcap`` before a frame
    would take the current one past that size or duration (``ros2 bag record
    --max-bag-size/--max-bag-duration``); without them the recording is one ``REC.mcap``.
    The writer stops (closing cleanly and raising :class:`RecordingFullError`) when the
    free space would drop below ``reserve_bytes`` or the recording would pass ``max_bytes``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        config_yaml: str | None = None,
        calibration: Any = None,
        T_base_kinect: Any = None,
        world_truth: Mapping[str, Any] | None = None,
        color: Literal["raw", "jpeg", "none"] = "raw",
        ir: bool = True,
        depth: Literal["png", "raw"] = "png",
        jpeg_quality: int = 95,
        png_level: int = 1,
        compression: Literal["none", "zstd"] = "none",
        fsync_interval: float = 0.25,
        flush_interval: float = 0.25,
        reserve_bytes: int = 256 * MIB,
        max_bytes: int | None = None,
        split_bytes: int | None = None,
        split_seconds: float | None = None,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        if color not in ("raw", "jpeg", "none"):
            raise RecordingError(f"{self.path}: color: expected 'raw', 'jpeg' or 'none', found {color!r}")
        if depth not in ("png", "raw"):
            raise RecordingError(f"{self.path}: depth: expected 'png' or 'raw', found {depth!r}")
        if compression not in ("none", "zstd"):
            raise RecordingError(f"{self.path}: compression: expected 'none' or 'zstd', found {compression!r}")
        if split_bytes is not None and not (isinstance(split_bytes, int) and split_bytes > 0):
            raise RecordingError(f"{self.path}: split_bytes: expected a whole number of bytes > 0, found {split_bytes}")
        if split_seconds is not None and not (math.isfinite(split_seconds) and split_seconds > 0):
            raise RecordingError(f"{self.path}: split_seconds: expected a duration > 0 s, found {split_seconds}")
        self.color_mode = color
        self.ir = ir
        self.depth_mode = depth
        self.jpeg_quality = int(jpeg_quality)
        self.png_level = int(png_level)
        self.compression = compression
        self.fsync_interval = float(fsync_interval)
        self.flush_interval = float(flush_interval)
        self.reserve_bytes = int(reserve_bytes)
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self.split_bytes = split_bytes
        self.split_seconds = split_seconds
        self.config_yaml = config_yaml
        self.T_base_kinect = None if T_base_kinect is None else tp.check_T(T_base_kinect, "T_base_kinect")
        self.calibration = tp.calibration_dict(calibration, self.T_base_kinect)
        self.world_truth = dict(world_truth) if world_truth is not None else None
        self.info = dict(info or {})
        self.stats = WriterStats()
        #: the recording's files so far, in order
        self.files: list[Path] = []
        self._file: McapFile | None = None
        self._dir_fd: int | None = None
        self._done_bytes = 0  # bytes in the files already finished
        self._latched: dict[str, tuple[int, bytes]] = {}
        self._ts = None
        self._last_fsync = 0.0
        self._last_flush = 0.0
        self._last_frame_bytes = 0
        self._frame_growth = 0  # what the last frame and the streams before it added to its file (bytes)
        self._growth_from = 0
        self._last_host_ns = -1
        self._opened = False
        self._closed = False
        self._failed: str | None = None

    # -- lifecycle

    def __enter__(self) -> RecordingWriter:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def split(self) -> bool:
        return self.split_bytes is not None or self.split_seconds is not None

    def open(self) -> None:
        """Create the recording directory and write the latched topics (robot config, calibration, tf_static)."""
        if self._opened:
            return
        check_recording_path(self.path, reserve_bytes=self.reserve_bytes)
        try:
            self.path.mkdir(mode=0o755)
            self._dir_fd = os.open(self.path, os.O_RDONLY)
        except OSError as err:
            raise RecordingError(f"{self.path}: cannot create recording: {err.strerror or err}") from None
        try:
            fcntl.flock(self._dir_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            log.warning("%s: could not lock the recording directory", self.path)
        self._ts = tp.typestore()
        self._opened = True
        self._guard(self._next_file, None)
        t = time.monotonic_ns()
        info = {
            "format": "tunnelbot-recording",
            "format_version": tp.FORMAT_VERSION,
            "typestore": tp.TYPESTORE_NAME,
            "clock": "host CLOCK_MONOTONIC ns (time.monotonic_ns); device clock in /kinect/frame_info",
            "start_monotonic_ns": t,
            "start_wall_time_ns": time.time_ns(),
            "color": self.color_mode,
            "ir": self.ir,
            "depth": self.depth_mode,
            "depth_format": tp.DEPTH_PNG_FORMAT if self.depth_mode == "png" else "32FC1",
            "compression": self.compression,
            "split_bytes": self.split_bytes,
            "split_seconds": self.split_seconds,
            **self.info,
        }
        self._guard(self._write_string, tp.T_INFO, t, json.dumps(info, sort_keys=True))
        if self.config_yaml is not None:
            self._guard(self._write_string, tp.T_CONFIG, t, self.config_yaml)
        self._guard(self._write_string, tp.T_CALIBRATION, t, json.dumps(self.calibration, sort_keys=True))
        if self.world_truth is not None:
            text = json.dumps(self.world_truth, sort_keys=True, default=float)
            self._guard(self._write_string, tp.T_WORLD, t, text)
        ts = self._ts
        tfs = []
        if self.T_base_kinect is not None:
            tfs.append(tp.transform_msg(ts, t, tp.BASE_FRAME, tp.DEPTH_FRAME, self.T_base_kinect))
        if self.calibration.get("T_depth_color") is not None:
            T = np.asarray(self.calibration["T_depth_color"])
            tfs.append(tp.transform_msg(ts, t, tp.DEPTH_FRAME, tp.COLOR_FRAME, T))
        if tfs:
            self._guard(self._write, tp.T_TF_STATIC, t, ts.types["tf2_msgs/msg/TFMessage"](transforms=tfs))
        self._guard(self._commit, force_fsync=True)

    def close(self) -> None:
        """Finish the current file and write ``metadata.yaml`` (idempotent)."""
        if not self._opened or self._closed:
            return
        self._closed = True
        if self._failed is not None:
            self._abort()
            return
        try:
            if self._file is not None:
                self._finish_file()
            summaries = [read_summary(p) for p in self.files]
            write_metadata(self.path, bag_info(summaries, {"tunnelbot.frames": str(self.stats.frames)}))
            os.fsync(self._dir_fd)
        except OSError as err:
            self._failed = str(err)
            self._abort()
            raise RecordingError(
                f"{self.path}: could not finish the recording ({err.strerror or err}); it is marked incomplete"
                f" and `tunnelbot replay {self.path}` recovers its {self.stats.frames} frames"
            ) from None
        self.stats.bytes = self._done_bytes
        self._unlock()

    @property
    def closed(self) -> bool:
        return self._closed

    def _unlock(self) -> None:
        if self._dir_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._dir_fd)  # releases the flock
            self._dir_fd = None

    def _abort(self) -> None:
        """Leave the recording without a summary or metadata.yaml: a reader recovers it."""
        if self._file is not None:
            self._file.abort()
            self._file = None
        self._unlock()

    # -- files

    def _next_file(self, t_ns: int | None) -> None:
        """Open the next .mcap file; a split file starts with the latched topics again (stamped ``t_ns``)."""
        index = len(self.files) if self.split else None
        f = McapFile(self.path / file_name(self.path, index), self.compression)
        self._file = f
        self._growth_from = 0
        self.files.append(f.path)
        self.stats.files = len(self.files)
        if self._dir_fd is not None:
            os.fsync(self._dir_fd)  # the new file's name survives a power cut
        for topic, (_t, data) in self._latched.items():
            f.add(topic, int(t_ns if t_ns is not None else _t), data)
            self.stats.messages += 1

    def _finish_file(self) -> None:
        f, self._file = self._file, None
        f.finish()
        self.stats.fsyncs += 1
        self._done_bytes += f.path.stat().st_size

    def _maybe_split(self, t_ns: int, upcoming: int) -> None:
        f = self._file
        if not self.split or f.frames == 0:
            return  # a file holds at least one frame, whatever the limit
        self._commit()  # the streams since the last frame go first, so the file's size is known
        full = self.split_bytes is not None and f.stream.tell() + upcoming + f.summary_size() > self.split_bytes
        if full or self._too_long(t_ns):
            self._finish_file()
            self._next_file(t_ns)

    def _too_long(self, t_ns: int) -> bool:
        f = self._file
        return (
            self.split_seconds is not None and f.first_ns is not None and t_ns - f.first_ns > self.split_seconds * 1e9
        )

    def _split_for(self, t_ns: int) -> None:
        """A stream sample past the file's duration starts the next file (between frames: frames stay whole)."""
        if self.split_seconds is not None and self._file.frames and self._too_long(t_ns):
            self._commit()
            self._finish_file()
            self._next_file(t_ns)

    # -- low level

    def _write(self, topic: str, t_ns: int, msg) -> int:
        data = self._ts.serialize_cdr(msg, tp.TOPICS[topic])
        self._file.add(topic, int(t_ns), data)
        if topic in tp.LATCHED:
            self._latched[topic] = (int(t_ns), bytes(data))
        self.stats.messages += 1
        return len(data)

    def _write_string(self, topic: str, t_ns: int, text: str) -> int:
        return self._write(topic, t_ns, self._ts.types["std_msgs/msg/String"](data=text))

    def _commit(self, *, force_fsync: bool = False) -> None:
        """Close the pending MCAP chunk and hand it to the OS (fsync at a bounded interval)."""
        f = self._file
        f.mcap.flush()  # ends the chunk, writes it and its message indexes, flushes the stream
        f.chunks += f.pending
        f.pending = False
        now = time.monotonic()
        self._last_flush = now
        if force_fsync or now - self._last_fsync >= self.fsync_interval:
            t0 = time.perf_counter()
            os.fsync(f.stream.fileno())
            self.stats.fsync_seconds += time.perf_counter() - t0
            self.stats.fsyncs += 1
            self._last_fsync = now
        self.stats.bytes = self._done_bytes + f.stream.tell()

    def _guard(self, fn, *a, **kw):
        """Run a write; an OS error (disk full, file too large) leaves a recording marked incomplete."""
        if not self._opened:
            raise RecordingError(f"{self.path}: recording is not open")
        if self._closed:
            raise RecordingError(f"{self.path}: recording is closed")
        try:
            return fn(*a, **kw)
        except OSError as err:
            self._failed = f"{err.strerror or err}"
            self._closed = True
            self._abort()
            hint = " (disk full)" if err.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT) else ""
            raise RecordingError(
                f"{self.path}: write failed{hint}: {err.strerror or err}; the recording is marked incomplete"
                f" (no index) and `tunnelbot replay {self.path}` recovers its {self.stats.frames} complete frames"
            ) from None

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self._commit()

    def _check_space(self, upcoming: int) -> None:
        """Stop cleanly before the disk or the size limit is reached."""
        summary_room = 64 * 1024 + 128 * (self.stats.frames + 16) * 3
        need = upcoming + summary_room
        reason = None
        if self.max_bytes is not None and self.stats.bytes + need > self.max_bytes:
            reason = (
                f"size limit reached: {self.stats.bytes / MIB:.1f} MiB written, the next frame would pass"
                f" max_bytes {self.max_bytes / MIB:.1f} MiB"
            )
        else:
            free = shutil.disk_usage(self.path).free
            if free - need < self.reserve_bytes:
                reserve = self.reserve_bytes / MIB
                reason = f"disk almost full: {free / MIB:.0f} MiB free, keeping a reserve of {reserve:.0f} MiB"
        if reason is not None:
            self.close()
            raise RecordingFullError(
                f"{self.path}: recording stopped cleanly after {self.stats.frames} frames: {reason}"
            )

    # -- public writes

    def write_frame(self, frame: KinectFrame, pose: Any = None, covariance: Any = None) -> int:
        """Record one Kinect frame with the odometry pose ``T_odom_base`` (4x4) and its 6x6 covariance.

        Returns the bytes written. The frame is on its way to the disk (flushed) when this
        returns; ``/kinect/frame_info`` goes last so a torn frame is recognisable.
        """
        if not self._opened or self._closed:
            raise RecordingError(f"{self.path}: recording is not open")
        t = int(frame.host_time_ns)
        if t <= self._last_host_ns:
            raise RecordingError(
                f"{self.path}: frame {frame.sequence}: host_time_ns {t} is not after the previous frame's"
                f" {self._last_host_ns}; expected increasing monotonic timestamps"
            )
        depth = np.asarray(frame.depth)
        if depth.ndim != 2:
            raise RecordingError(
                f"{self.path}: frame {frame.sequence}: expected a 2-D depth image, found {depth.shape}"
            )
        T = None if pose is None else tp.check_T(pose, f"frame {frame.sequence} pose")
        cov = None
        if covariance is not None:
            cov = np.asarray(covariance, dtype=np.float64)
            if cov.shape != (6, 6):
                raise RecordingError(
                    f"{self.path}: frame {frame.sequence}: expected a 6x6 covariance, found {cov.shape}"
                )
        estimate = self._last_frame_bytes or (depth.size * 4 + (0 if frame.color is None else frame.color.size))
        self._check_space(int(estimate * 1.2) + 4096)
        self._guard(self._maybe_split, t, int((self._frame_growth or estimate) * 1.2))
        return self._guard(self._write_frame, frame, t, depth, T, cov)

    def _write_frame(self, frame: KinectFrame, t: int, depth: np.ndarray, T, cov) -> int:
        ts = self._ts
        n = 0
        if frame.color is not None and self.color_mode != "none":
            color = np.ascontiguousarray(frame.color, dtype=np.uint8)
            if color.ndim != 3 or color.shape[2] != 3:
                raise RecordingError(
                    f"{self.path}: frame {frame.sequence}: expected color (H, W, 3), found {color.shape}"
                )
            if self.color_mode == "raw":
                n += self._write(tp.T_COLOR_RAW, t, tp.image_msg(ts, t, tp.COLOR_FRAME, color, "bgr8"))
            else:
                ok, buf = cv2.imencode(".jpg", color, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
                if not ok:
                    raise RecordingError(f"{self.path}: frame {frame.sequence}: JPEG encoding failed")
                n += self._write(
                    tp.T_COLOR_JPEG, t, tp.compressed_msg(ts, t, tp.COLOR_FRAME, tp.COLOR_JPEG_FORMAT, buf)
                )
            if self.calibration.get("color"):
                msg = tp.camera_info_msg(ts, t, tp.COLOR_FRAME, self.calibration["color"])
                n += self._write(tp.T_COLOR_INFO, t, msg)
        if frame.ir is not None and self.ir:
            ir = np.ascontiguousarray(frame.ir, dtype="<f4")
            n += self._write(tp.T_IR, t, tp.image_msg(ts, t, tp.DEPTH_FRAME, ir, "32FC1"))
        if self.depth_mode == "png":
            d = np.nan_to_num(depth.astype(np.float32, copy=False), nan=0.0, posinf=0.0, neginf=0.0)
            mm = np.clip(np.rint(d), 0, 65535).astype(np.uint16)
            err = float(np.abs(mm.astype(np.float32) - d).max()) if d.size else 0.0
            self.stats.depth_rounding_max_mm = max(self.stats.depth_rounding_max_mm, err)
            ok, buf = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, self.png_level])
            if not ok:
                raise RecordingError(f"{self.path}: frame {frame.sequence}: PNG encoding failed")
            n += self._write(tp.T_DEPTH_PNG, t, tp.compressed_msg(ts, t, tp.DEPTH_FRAME, tp.DEPTH_PNG_FORMAT, buf))
            self.stats.raw_depth_bytes += mm.nbytes
            self.stats.stored_depth_bytes += buf.size
        else:
            d = np.ascontiguousarray(depth, dtype="<f4")
            n += self._write(tp.T_DEPTH_RAW, t, tp.image_msg(ts, t, tp.DEPTH_FRAME, d, "32FC1"))
            self.stats.raw_depth_bytes += d.nbytes
            self.stats.stored_depth_bytes += d.nbytes
        if self.calibration.get("depth"):
            msg = tp.camera_info_msg(ts, t, tp.DEPTH_FRAME, self.calibration["depth"])
            n += self._write(tp.T_DEPTH_INFO, t, msg)
        if T is not None:
            msg = tp.odometry_msg(ts, t, tp.ODOM_FRAME, tp.BASE_FRAME, T, cov)
            n += self._write(tp.T_FRAME_ODOM, t, msg)
        for topic, truth, child in (
            (tp.T_FRAME_TRUTH_BASE, frame.T_world_base, tp.BASE_FRAME),
            (tp.T_FRAME_TRUTH_CAMERA, frame.T_world_camera, tp.DEPTH_FRAME),
        ):
            if truth is not None:
                Tt = tp.check_T(truth, f"frame {frame.sequence} {child} truth")
                pose = tp.pose_msg(ts, Tt)
                msg = ts.types["geometry_msgs/msg/PoseStamped"](header=tp.header(ts, t, tp.WORLD_FRAME), pose=pose)
                n += self._write(topic, t, msg)
        source = json.dumps(
            {
                "sequence": int(frame.sequence),
                "device_timestamp": int(frame.device_timestamp),
                "timestamp_unit": float(frame.timestamp_unit),
                "has_pose": T is not None,
            },
            sort_keys=True,
        )
        dev_ns = round(frame.device_timestamp * frame.timestamp_unit * 1e9)
        msg = ts.types["sensor_msgs/msg/TimeReference"](
            header=tp.header(ts, t, tp.DEPTH_FRAME), time_ref=tp.stamp(ts, dev_ns), source=source
        )
        n += self._write(tp.T_FRAME_INFO, t, msg)  # the commit mark: last
        self._commit()
        self.stats.frames += 1
        tell = self._file.stream.tell()
        if self._file.frames:  # a file's first chunk also holds its schemas and the latched topics: not typical
            self._frame_growth = tell - self._growth_from
        self._growth_from = tell
        self._file.frames += 1
        self._last_frame_bytes = n
        self._last_host_ns = t
        return n

    def write_odometry(self, t_ns: int, T_odom_base: Any, covariance: Any = None, twist: Any = None) -> None:
        """One sample of the raw odometry stream (also published on /tf as odom→base_link)."""
        T = tp.check_T(T_odom_base, "odometry pose")
        ts = self._ts

        def go():
            self._split_for(t_ns)
            self._write(tp.T_ODOM, t_ns, tp.odometry_msg(ts, t_ns, tp.ODOM_FRAME, tp.BASE_FRAME, T, covariance, twist))
            tf = tp.transform_msg(ts, t_ns, tp.ODOM_FRAME, tp.BASE_FRAME, T)
            self._write(tp.T_TF, t_ns, ts.types["tf2_msgs/msg/TFMessage"](transforms=[tf]))
            self._maybe_flush()

        self._guard(go)

    def write_truth(self, t_ns: int, T_world_base: Any, twist: Any = None) -> None:
        """One ground-truth pose sample from the twins (/ground_truth/odom)."""
        T = tp.check_T(T_world_base, "ground-truth pose")

        def go():
            self._split_for(t_ns)
            msg = tp.odometry_msg(self._ts, t_ns, tp.WORLD_FRAME, tp.BASE_FRAME, T, None, twist)
            self._write(tp.T_TRUTH, t_ns, msg)
            self._maybe_flush()

        self._guard(go)

    def write_world_truth(self, truth: Mapping[str, Any], t_ns: int | None = None) -> None:
        """The world's truth (debris volumes, sections...) as latched JSON."""
        text = json.dumps(dict(truth), sort_keys=True, default=float)
        self._guard(self._write_string, tp.T_WORLD, time.monotonic_ns() if t_ns is None else t_ns, text)

    def write_telemetry(self, t_ns: int, data: Mapping[str, Any]) -> None:
        """One raw telemetry sample as JSON (``std_msgs/String``)."""

        def go():
            self._split_for(t_ns)
            text = json.dumps(dict(data), sort_keys=True, default=tp.json_default)
            self._write_string(tp.T_TELEMETRY, t_ns, text)
            self._maybe_flush()

        self._guard(go)

    def write_event(self, t_ns: int, kind: str, message: str = "", **fields: Any) -> None:
        """A safety or mission event (``{"kind", "message", ...}`` JSON); flushed at once."""
        text = json.dumps({"kind": kind, "message": message, **fields}, sort_keys=True, default=tp.json_default)

        def go():
            self._split_for(t_ns)
            self._write_string(tp.T_EVENTS, t_ns, text)
            self._commit()

        self._guard(go)

    def write_diagnostics(
        self, t_ns: int, name: str, level: int, message: str, values: Mapping[str, Any] | None = None
    ) -> None:
        """Link health as ``diagnostic_msgs/DiagnosticArray`` (level 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""
        types = self._ts.types
        status = types["diagnostic_msgs/msg/DiagnosticStatus"](
            level=int(level),
            name=name,
            message=message,
            hardware_id="tunnelbot",
            values=[types["diagnostic_msgs/msg/KeyValue"](key=str(k), value=str(v)) for k, v in (values or {}).items()],
        )
        msg = types["diagnostic_msgs/msg/DiagnosticArray"](header=tp.header(self._ts, t_ns, ""), status=[status])

        def go():
            self._split_for(t_ns)
            self._write(tp.T_DIAGNOSTICS, t_ns, msg)
            self._maybe_flush()

        self._guard(go)

    def flush(self) -> None:
        """Push everything written so far to the file (and fsync)."""
        self._guard(self._commit, force_fsync=True)
