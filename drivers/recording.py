"""Recordings: a rosbag2 directory in MCAP storage that ROS 2, Foxglove and we all read.

A recording is a device on disk: this one module writes it (capture) and reads it
(``replay://``, ``tunnelbot replay``, ``tunnelbot reconstruct``). The layout is the one
``ros2 bag record -s mcap`` makes — ``REC/metadata.yaml`` and ``REC/REC.mcap`` — written
with the ``rosbags`` library, using only standard ROS 2 (Jazzy) message types, so a ROS
or Foxglove user opens it with the tools they already have.

Topics (all stamps and log times are host ``time.monotonic_ns()``; the device clock of
each frame is kept in ``/kinect/frame_info``):

========================================  =============================  ==================================
topic                                     type                           what
========================================  =============================  ==================================
/kinect/depth/image_raw/compressed        sensor_msgs/CompressedImage    depth, 16-bit PNG in mm
                                                                         (format ``16UC1; png compressed``)
/kinect/depth/image_raw                   sensor_msgs/Image 32FC1        depth, when ``depth="raw"``
/kinect/color/image_raw                   sensor_msgs/Image bgr8         color (``color="raw"``)
/kinect/color/image_raw/compressed        sensor_msgs/CompressedImage    color (``color="jpeg"``, lossy)
/kinect/ir/image_raw                      sensor_msgs/Image 32FC1        IR amplitude, exact
/kinect/depth/camera_info, .../color/..   sensor_msgs/CameraInfo         intrinsics + plumb_bob distortion
/kinect/odom                              nav_msgs/Odometry              odometry pose at the frame's stamp
/kinect/frame_info                        sensor_msgs/TimeReference      device clock + sequence; written
                                                                         LAST for each frame (commit mark)
/ground_truth/frame_base, .../frame_cam   geometry_msgs/PoseStamped      true pose of the frame (twins)
/odom                                     nav_msgs/Odometry              raw odometry stream with covariance
/tf, /tf_static                           tf2_msgs/TFMessage             odom→base_link; base_link→kinect
/robot/telemetry, /robot/events           std_msgs/String (JSON)         raw telemetry, safety events
/diagnostics                              diagnostic_msgs/DiagnosticArr  link health
/ground_truth/odom                        nav_msgs/Odometry              true pose stream (twins)
/robot/config, /kinect/calibration,       std_msgs/String, latched       robot YAML, calibration JSON,
/ground_truth/world, /recording/info                                     world truth JSON, format info
========================================  =============================  ==================================

Why PNG for depth and the plain ``compressed`` (not ``compressedDepth``) form: a 16-bit
PNG of millimetres is lossless, 3-5x smaller than raw, decodable by OpenCV, Foxglove and
``compressed_image_transport`` without the 12-byte ``compressedDepth`` header that only
one ROS plugin understands. Depth is rounded to whole millimetres (Kinect v2 noise is
1-2 mm); what was written reads back bit-exactly. ``depth="raw"`` keeps float32 as-is.

Crash safety: every frame's messages go into MCAP chunks that are flushed to the file
before ``write_frame`` returns (fsync at most every ``fsync_interval`` s), and
``/kinect/frame_info`` is written last, so a frame without it is the frame in flight. A
recording that was not closed (SIGKILL, power loss, disk full) has no MCAP summary and no
``metadata.yaml``; :class:`RecordingReader` recognises that, cuts the torn tail, rebuilds
the summary and ``metadata.yaml`` in place, says what it recovered, and records that in
``REC/recovery.json``. The writer holds an exclusive ``flock`` on the file so a reader
never "repairs" a recording that is still being written. A SIGKILL loses only the frame
in flight (flushed data is in the page cache); a power cut loses at most the last
``fsync_interval`` (0.25 s by default: fsyncing 1 s of 1080p frames at once stalls one
frame by ~65 ms on this machine, 0.25 s keeps the stall inside the 33 ms budget; see
``bench/recording.py``).

Throughput (``bench/recording.py``, this 2-core machine): raw bgr8 color is 6.2 MB a frame,
~190 MB/s at 30 Hz, and only just keeps up; ``color="jpeg"`` (q95, 1.4 MB a frame with
depth and IR) keeps up with room to spare. Continuous 30 Hz capture should pass
``color="jpeg"``; stop-and-scan capture can keep color exact.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import io
import json
import logging
import os
import shutil
import struct
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .camera import (
    FREENECT2_TICK,
    CameraCalibration,
    CameraModel,
    Freenect2ColorParams,
    KinectFrame,
    calibration_T_depth_color,
    field_getter,
)
from .errors import DriverError

__all__ = [
    "FORMAT_VERSION",
    "TOPICS",
    "RecordingError",
    "RecordingFullError",
    "RecordingReader",
    "RecordingWriter",
    "Recovery",
    "check_recording_path",
    "is_recording",
    "recover",
]

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
MAGIC = b"\x89MCAP0\r\n"
TYPESTORE_NAME = "ros2_jazzy"

ODOM_FRAME = "odom"
WORLD_FRAME = "world"
BASE_FRAME = "base_link"
DEPTH_FRAME = "kinect_depth_optical_frame"
COLOR_FRAME = "kinect_color_optical_frame"

T_DEPTH_PNG = "/kinect/depth/image_raw/compressed"
T_DEPTH_RAW = "/kinect/depth/image_raw"
T_COLOR_RAW = "/kinect/color/image_raw"
T_COLOR_JPEG = "/kinect/color/image_raw/compressed"
T_IR = "/kinect/ir/image_raw"
T_DEPTH_INFO = "/kinect/depth/camera_info"
T_COLOR_INFO = "/kinect/color/camera_info"
T_FRAME_ODOM = "/kinect/odom"
T_FRAME_INFO = "/kinect/frame_info"
T_FRAME_TRUTH_BASE = "/ground_truth/frame_base"
T_FRAME_TRUTH_CAMERA = "/ground_truth/frame_camera"
T_ODOM = "/odom"
T_TF = "/tf"
T_TF_STATIC = "/tf_static"
T_TELEMETRY = "/robot/telemetry"
T_EVENTS = "/robot/events"
T_DIAGNOSTICS = "/diagnostics"
T_TRUTH = "/ground_truth/odom"
T_CONFIG = "/robot/config"
T_CALIBRATION = "/kinect/calibration"
T_WORLD = "/ground_truth/world"
T_INFO = "/recording/info"

#: topic → ROS 2 message type
TOPICS: dict[str, str] = {
    T_DEPTH_PNG: "sensor_msgs/msg/CompressedImage",
    T_DEPTH_RAW: "sensor_msgs/msg/Image",
    T_COLOR_RAW: "sensor_msgs/msg/Image",
    T_COLOR_JPEG: "sensor_msgs/msg/CompressedImage",
    T_IR: "sensor_msgs/msg/Image",
    T_DEPTH_INFO: "sensor_msgs/msg/CameraInfo",
    T_COLOR_INFO: "sensor_msgs/msg/CameraInfo",
    T_FRAME_ODOM: "nav_msgs/msg/Odometry",
    T_FRAME_INFO: "sensor_msgs/msg/TimeReference",
    T_FRAME_TRUTH_BASE: "geometry_msgs/msg/PoseStamped",
    T_FRAME_TRUTH_CAMERA: "geometry_msgs/msg/PoseStamped",
    T_ODOM: "nav_msgs/msg/Odometry",
    T_TF: "tf2_msgs/msg/TFMessage",
    T_TF_STATIC: "tf2_msgs/msg/TFMessage",
    T_TELEMETRY: "std_msgs/msg/String",
    T_EVENTS: "std_msgs/msg/String",
    T_DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    T_TRUTH: "nav_msgs/msg/Odometry",
    T_CONFIG: "std_msgs/msg/String",
    T_CALIBRATION: "std_msgs/msg/String",
    T_WORLD: "std_msgs/msg/String",
    T_INFO: "std_msgs/msg/String",
}
LATCHED = frozenset({T_TF_STATIC, T_CONFIG, T_CALIBRATION, T_WORLD, T_INFO})
FRAME_TOPICS = frozenset(
    {
        T_DEPTH_PNG,
        T_DEPTH_RAW,
        T_COLOR_RAW,
        T_COLOR_JPEG,
        T_IR,
        T_FRAME_ODOM,
        T_FRAME_INFO,
        T_FRAME_TRUTH_BASE,
        T_FRAME_TRUTH_CAMERA,
    }
)
DEPTH_PNG_FORMAT = "16UC1; png compressed"
COLOR_JPEG_FORMAT = "bgr8; jpeg compressed bgr8"
MIB = 1 << 20


class RecordingError(DriverError):
    """A recording cannot be created, written or read; the message names the path."""


class RecordingFullError(RecordingError):
    """The writer stopped before the disk (or ``max_bytes``) filled; the recording was closed cleanly."""


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


# --------------------------------------------------------------------------- small helpers


def _stamp(ts, t_ns: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _header(ts, t_ns: int, frame_id: str):
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, t_ns), frame_id=frame_id)


def _check_T(T: Any, what: str) -> np.ndarray:
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise RecordingError(f"{what}: expected a finite 4x4 transform, found shape {arr.shape}")
    return arr


def _pose_msg(ts, T: np.ndarray):
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
    types = ts.types
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def _pose_T(pose) -> np.ndarray:
    T = np.eye(4)
    o = pose.orientation
    T[:3, :3] = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
    T[:3, 3] = (pose.position.x, pose.position.y, pose.position.z)
    return T


def _transform_msg(ts, t_ns: int, parent: str, child: str, T: np.ndarray):
    types = ts.types
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return types["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, t_ns, parent),
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        ),
    )


def _odometry_msg(ts, t_ns: int, parent: str, child: str, T: np.ndarray, cov: np.ndarray | None, twist=None):
    types = ts.types
    c = np.zeros(36) if cov is None else np.asarray(cov, dtype=np.float64).reshape(36)
    tw = np.zeros(6) if twist is None else np.asarray(twist, dtype=np.float64).reshape(6)
    v3 = types["geometry_msgs/msg/Vector3"]
    return types["nav_msgs/msg/Odometry"](
        header=_header(ts, t_ns, parent),
        child_frame_id=child,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=_pose_msg(ts, T), covariance=c),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](
                linear=v3(x=tw[0], y=tw[1], z=tw[2]), angular=v3(x=tw[3], y=tw[4], z=tw[5])
            ),
            covariance=np.zeros(36),
        ),
    )


def _model_dict(m: Any) -> dict[str, float] | None:
    """Camera model fields from a CameraModel, the robot config's CameraIntrinsics or a mapping."""
    if m is None:
        return None
    get = field_getter(m)
    out: dict[str, float] = {}
    for k in ("width", "height"):
        v = get(k)
        if v is None:
            raise RecordingError(f"calibration: camera model has no {k!r}")
        out[k] = int(v)
    for k in ("fx", "fy", "cx", "cy"):
        v = get(k)
        if v is None:
            raise RecordingError(f"calibration: camera model has no {k!r}")
        out[k] = float(v)
    for k in ("k1", "k2", "p1", "p2", "k3"):
        out[k] = float(get(k, 0.0) or 0.0)
    return out


def _calibration_dict(cal: Any, T_base_kinect: np.ndarray | None) -> dict[str, Any]:
    """Plain-JSON calibration from a drivers CameraCalibration, a robot KinectCalibration or a mapping."""
    out: dict[str, Any] = {"depth": None, "color": None, "T_depth_color": None, "factory_color": None, "source": ""}
    if cal is not None:
        get = field_getter(cal)
        out["depth"] = _model_dict(get("depth"))
        out["color"] = _model_dict(get("color"))
        T = calibration_T_depth_color(get)
        out["T_depth_color"] = None if T is None else _check_T(T, "calibration T_depth_color").tolist()
        fc = get("factory_color")
        if fc is not None:
            out["factory_color"] = dataclasses.asdict(fc) if dataclasses.is_dataclass(fc) else dict(fc)
        out["mirrored_factory"] = bool(get("mirrored_factory", True))
        out["source"] = str(get("source", "") or "")
        for k in ("depth_shift", "depth_min", "depth_max"):
            if get(k) is not None:
                out[k] = float(get(k))
    out["T_base_kinect"] = None if T_base_kinect is None else _check_T(T_base_kinect, "T_base_kinect").tolist()
    return out


def _image_msg(ts, t_ns: int, frame_id: str, img: np.ndarray, encoding: str):
    """sensor_msgs/Image of a C-contiguous array: bgr8 (H, W, 3) uint8 or 32FC1 (H, W) little-endian float32."""
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, t_ns, frame_id),
        height=img.shape[0],
        width=img.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=img.strides[0],  # bytes per row
        data=img.view(np.uint8).reshape(-1),
    )


def _camera_info_msg(ts, t_ns: int, frame_id: str, m: dict[str, float]):
    return ts.types["sensor_msgs/msg/CameraInfo"](
        header=_header(ts, t_ns, frame_id),
        height=m["height"],
        width=m["width"],
        distortion_model="plumb_bob",
        d=np.array([m["k1"], m["k2"], m["p1"], m["p2"], m["k3"]], dtype=np.float64),
        k=np.array([m["fx"], 0, m["cx"], 0, m["fy"], m["cy"], 0, 0, 1], dtype=np.float64),
        r=np.eye(3).reshape(9),
        p=np.array([m["fx"], 0, m["cx"], 0, 0, m["fy"], m["cy"], 0, 0, 0, 1, 0], dtype=np.float64),
        binning_x=0,
        binning_y=0,
        roi=ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def _latched_qos():
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(sec=0, nsec=0)
    return [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=1,
            reliability=QosReliability.RELIABLE,
            durability=QosDurability.TRANSIENT_LOCAL,
            deadline=zero,
            lifespan=zero,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=zero,
            avoid_ros_namespace_conventions=False,
        )
    ]


def _mcap_file(path: Path) -> Path:
    return path / f"{path.name}.mcap"


def is_recording(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` is a recording directory (closed or not)."""
    p = Path(path)
    return p.is_dir() and _mcap_file(p).is_file()


# --------------------------------------------------------------------------- writer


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
    """What a writer has put on disk so far."""

    frames: int = 0
    messages: int = 0
    bytes: int = 0
    raw_depth_bytes: int = 0
    stored_depth_bytes: int = 0
    depth_rounding_max_mm: float = 0.0
    fsyncs: int = 0
    fsync_seconds: float = 0.0


class RecordingWriter:
    """Writes one recording; a context manager (``close`` writes the index and metadata).

    ``config_yaml`` is the robot config text; ``calibration`` a drivers
    :class:`~.camera.CameraCalibration` or the robot config's ``kinect_calibration``;
    ``T_base_kinect`` the depth camera's mount. ``color``: ``"raw"`` (bgr8, exact),
    ``"jpeg"`` (lossy, ~15x smaller) or ``"none"``; ``depth``: ``"png"`` (16-bit mm, exact
    to the mm) or ``"raw"`` (float32). ``compression="zstd"`` compresses MCAP chunks too.
    The writer stops (closing cleanly and raising :class:`RecordingFullError`) when the
    free space would drop below ``reserve_bytes`` or the file would pass ``max_bytes``.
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
        info: Mapping[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        if color not in ("raw", "jpeg", "none"):
            raise RecordingError(f"{self.path}: color: expected 'raw', 'jpeg' or 'none', found {color!r}")
        if depth not in ("png", "raw"):
            raise RecordingError(f"{self.path}: depth: expected 'png' or 'raw', found {depth!r}")
        if compression not in ("none", "zstd"):
            raise RecordingError(f"{self.path}: compression: expected 'none' or 'zstd', found {compression!r}")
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
        self.config_yaml = config_yaml
        self.T_base_kinect = None if T_base_kinect is None else _check_T(T_base_kinect, "T_base_kinect")
        self.calibration = _calibration_dict(calibration, self.T_base_kinect)
        self.world_truth = dict(world_truth) if world_truth is not None else None
        self.info = dict(info or {})
        self.stats = WriterStats()
        self._bag = None
        self._ts = None
        self._conns: dict[str, Any] = {}
        self._last_fsync = 0.0
        self._last_flush = 0.0
        self._last_frame_bytes = 0
        self._last_host_ns = -1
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

    def open(self) -> None:
        """Create the recording directory and write the latched topics (robot config, calibration, tf_static)."""
        if self._bag is not None:
            return
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        check_recording_path(self.path, reserve_bytes=self.reserve_bytes)
        self._ts = _typestore()
        bag = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if self.compression == "zstd":
            bag.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            bag.open()
        except PermissionError as err:
            raise RecordingError(f"{self.path}: cannot create recording: {err.strerror}") from None
        except OSError as err:
            raise RecordingError(f"{self.path}: cannot create recording: {err.strerror or err}") from None
        self._bag = bag
        storage = bag.storage
        try:
            fcntl.flock(storage.bio.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            log.warning("%s: could not lock the recording file", self.path)
        t = time.monotonic_ns()
        info = {
            "format": "tunnelbot-recording",
            "format_version": FORMAT_VERSION,
            "typestore": TYPESTORE_NAME,
            "clock": "host CLOCK_MONOTONIC ns (time.monotonic_ns); device clock in /kinect/frame_info",
            "start_monotonic_ns": t,
            "start_wall_time_ns": time.time_ns(),
            "color": self.color_mode,
            "ir": self.ir,
            "depth": self.depth_mode,
            "depth_format": DEPTH_PNG_FORMAT if self.depth_mode == "png" else "32FC1",
            "compression": self.compression,
            **self.info,
        }
        self._guard(self._write_string, T_INFO, t, json.dumps(info, sort_keys=True))
        if self.config_yaml is not None:
            self._guard(self._write_string, T_CONFIG, t, self.config_yaml)
        self._guard(self._write_string, T_CALIBRATION, t, json.dumps(self.calibration, sort_keys=True))
        if self.world_truth is not None:
            self._guard(self._write_string, T_WORLD, t, json.dumps(self.world_truth, sort_keys=True, default=float))
        tfs = []
        if self.T_base_kinect is not None:
            tfs.append(_transform_msg(self._ts, t, BASE_FRAME, DEPTH_FRAME, self.T_base_kinect))
        if self.calibration.get("T_depth_color") is not None:
            T = np.asarray(self.calibration["T_depth_color"])
            tfs.append(_transform_msg(self._ts, t, DEPTH_FRAME, COLOR_FRAME, T))
        if tfs:
            self._guard(self._write, T_TF_STATIC, t, self._ts.types["tf2_msgs/msg/TFMessage"](transforms=tfs))
        self._guard(self._commit, force_fsync=True)

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml`` (idempotent)."""
        if self._bag is None or self._closed:
            return
        self._closed = True
        bag = self._bag
        if self._failed is not None:
            with contextlib.suppress(Exception):
                bag.abort()
            return
        try:
            bag.set_custom_data("tunnelbot.frames", str(self.stats.frames))
            bag.close()
        except OSError as err:
            with contextlib.suppress(Exception):
                bag.abort()
            self._failed = str(err)
            raise RecordingError(
                f"{self.path}: could not finish the recording ({err.strerror or err}); it is marked incomplete"
                f" and `tunnelbot replay {self.path}` recovers its {self.stats.frames} frames"
            ) from None
        self.stats.bytes = _mcap_file(self.path).stat().st_size

    @property
    def closed(self) -> bool:
        return self._closed

    # -- low level

    def _conn(self, topic: str):
        c = self._conns.get(topic)
        if c is None:
            qos = _latched_qos() if topic in LATCHED else ()
            c = self._bag.add_connection(topic, TOPICS[topic], typestore=self._ts, offered_qos_profiles=qos)
            self._conns[topic] = c
        return c

    def _write(self, topic: str, t_ns: int, msg) -> int:
        data = self._ts.serialize_cdr(msg, TOPICS[topic])
        self._bag.write(self._conn(topic), int(t_ns), data)
        self.stats.messages += 1
        return len(data)

    def _write_string(self, topic: str, t_ns: int, text: str) -> int:
        return self._write(topic, t_ns, self._ts.types["std_msgs/msg/String"](data=text))

    def _commit(self, *, force_fsync: bool = False) -> None:
        """Close the pending MCAP chunk and hand it to the OS (fsync at a bounded interval)."""
        storage = self._bag.storage
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        now = time.monotonic()
        self._last_flush = now
        if force_fsync or now - self._last_fsync >= self.fsync_interval:
            t0 = time.perf_counter()
            os.fsync(storage.bio.fileno())
            self.stats.fsync_seconds += time.perf_counter() - t0
            self.stats.fsyncs += 1
            self._last_fsync = now
        self.stats.bytes = storage.bio.tell()

    def _guard(self, fn, *a, **kw):
        """Run a write; an OS error (disk full, file too large) leaves a recording marked incomplete."""
        if self._bag is None:
            raise RecordingError(f"{self.path}: recording is not open")
        if self._closed:
            raise RecordingError(f"{self.path}: recording is closed")
        try:
            return fn(*a, **kw)
        except OSError as err:
            self._failed = f"{err.strerror or err}"
            self._closed = True
            with contextlib.suppress(Exception):
                self._bag.abort()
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
        if self._bag is None or self._closed:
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
        T = None if pose is None else _check_T(pose, f"frame {frame.sequence} pose")
        cov = None
        if covariance is not None:
            cov = np.asarray(covariance, dtype=np.float64)
            if cov.shape != (6, 6):
                raise RecordingError(
                    f"{self.path}: frame {frame.sequence}: expected a 6x6 covariance, found {cov.shape}"
                )
        estimate = self._last_frame_bytes or (depth.size * 4 + (0 if frame.color is None else frame.color.size))
        self._check_space(int(estimate * 1.2) + 4096)
        return self._guard(self._write_frame, frame, t, depth, T, cov)

    def _write_frame(self, frame: KinectFrame, t: int, depth: np.ndarray, T, cov) -> int:
        ts = self._ts
        types = ts.types
        n = 0
        if frame.color is not None and self.color_mode != "none":
            color = np.ascontiguousarray(frame.color, dtype=np.uint8)
            if color.ndim != 3 or color.shape[2] != 3:
                raise RecordingError(
                    f"{self.path}: frame {frame.sequence}: expected color (H, W, 3), found {color.shape}"
                )
            if self.color_mode == "raw":
                n += self._write(T_COLOR_RAW, t, _image_msg(ts, t, COLOR_FRAME, color, "bgr8"))
            else:
                ok, buf = cv2.imencode(".jpg", color, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
                if not ok:
                    raise RecordingError(f"{self.path}: frame {frame.sequence}: JPEG encoding failed")
                msg = types["sensor_msgs/msg/CompressedImage"](
                    header=_header(ts, t, COLOR_FRAME), format=COLOR_JPEG_FORMAT, data=buf.reshape(-1)
                )
                n += self._write(T_COLOR_JPEG, t, msg)
            if self.calibration.get("color"):
                n += self._write(T_COLOR_INFO, t, _camera_info_msg(ts, t, COLOR_FRAME, self.calibration["color"]))
        if frame.ir is not None and self.ir:
            ir = np.ascontiguousarray(frame.ir, dtype="<f4")
            n += self._write(T_IR, t, _image_msg(ts, t, DEPTH_FRAME, ir, "32FC1"))
        if self.depth_mode == "png":
            d = np.nan_to_num(depth.astype(np.float32, copy=False), nan=0.0, posinf=0.0, neginf=0.0)
            mm = np.clip(np.rint(d), 0, 65535).astype(np.uint16)
            err = float(np.abs(mm.astype(np.float32) - d).max()) if d.size else 0.0
            self.stats.depth_rounding_max_mm = max(self.stats.depth_rounding_max_mm, err)
            ok, buf = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, self.png_level])
            if not ok:
                raise RecordingError(f"{self.path}: frame {frame.sequence}: PNG encoding failed")
            msg = types["sensor_msgs/msg/CompressedImage"](
                header=_header(ts, t, DEPTH_FRAME), format=DEPTH_PNG_FORMAT, data=buf.reshape(-1)
            )
            n += self._write(T_DEPTH_PNG, t, msg)
            self.stats.raw_depth_bytes += mm.nbytes
            self.stats.stored_depth_bytes += buf.size
        else:
            d = np.ascontiguousarray(depth, dtype="<f4")
            n += self._write(T_DEPTH_RAW, t, _image_msg(ts, t, DEPTH_FRAME, d, "32FC1"))
            self.stats.raw_depth_bytes += d.nbytes
            self.stats.stored_depth_bytes += d.nbytes
        if self.calibration.get("depth"):
            n += self._write(T_DEPTH_INFO, t, _camera_info_msg(ts, t, DEPTH_FRAME, self.calibration["depth"]))
        if T is not None:
            n += self._write(T_FRAME_ODOM, t, _odometry_msg(ts, t, ODOM_FRAME, BASE_FRAME, T, cov))
        for topic, truth, child in (
            (T_FRAME_TRUTH_BASE, frame.T_world_base, BASE_FRAME),
            (T_FRAME_TRUTH_CAMERA, frame.T_world_camera, DEPTH_FRAME),
        ):
            if truth is not None:
                Tt = _check_T(truth, f"frame {frame.sequence} {child} truth")
                msg = types["geometry_msgs/msg/PoseStamped"](header=_header(ts, t, WORLD_FRAME), pose=_pose_msg(ts, Tt))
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
        msg = types["sensor_msgs/msg/TimeReference"](
            header=_header(ts, t, DEPTH_FRAME), time_ref=_stamp(ts, dev_ns), source=source
        )
        n += self._write(T_FRAME_INFO, t, msg)
        self._commit()
        self.stats.frames += 1
        self._last_frame_bytes = n
        self._last_host_ns = t
        return n

    def write_odometry(self, t_ns: int, T_odom_base: Any, covariance: Any = None, twist: Any = None) -> None:
        """One sample of the raw odometry stream (also published on /tf as odom→base_link)."""
        T = _check_T(T_odom_base, "odometry pose")
        ts = self._ts

        def go():
            self._write(T_ODOM, t_ns, _odometry_msg(ts, t_ns, ODOM_FRAME, BASE_FRAME, T, covariance, twist))
            tf = ts.types["tf2_msgs/msg/TFMessage"](transforms=[_transform_msg(ts, t_ns, ODOM_FRAME, BASE_FRAME, T)])
            self._write(T_TF, t_ns, tf)
            self._maybe_flush()

        self._guard(go)

    def write_truth(self, t_ns: int, T_world_base: Any, twist: Any = None) -> None:
        """One ground-truth pose sample from the twins (/ground_truth/odom)."""
        T = _check_T(T_world_base, "ground-truth pose")

        def go():
            self._write(T_TRUTH, t_ns, _odometry_msg(self._ts, t_ns, WORLD_FRAME, BASE_FRAME, T, None, twist))
            self._maybe_flush()

        self._guard(go)

    def write_world_truth(self, truth: Mapping[str, Any], t_ns: int | None = None) -> None:
        """The world's truth (debris volumes, sections...) as latched JSON."""
        text = json.dumps(dict(truth), sort_keys=True, default=float)
        self._guard(self._write_string, T_WORLD, time.monotonic_ns() if t_ns is None else t_ns, text)

    def write_telemetry(self, t_ns: int, data: Mapping[str, Any]) -> None:
        """One raw telemetry sample as JSON (``std_msgs/String``)."""

        def go():
            self._write_string(T_TELEMETRY, t_ns, json.dumps(dict(data), sort_keys=True, default=_json_default))
            self._maybe_flush()

        self._guard(go)

    def write_event(self, t_ns: int, kind: str, message: str = "", **fields: Any) -> None:
        """A safety or mission event (``{"kind", "message", ...}`` JSON); flushed at once."""
        text = json.dumps({"kind": kind, "message": message, **fields}, sort_keys=True, default=_json_default)

        def go():
            self._write_string(T_EVENTS, t_ns, text)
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
        msg = types["diagnostic_msgs/msg/DiagnosticArray"](header=_header(self._ts, t_ns, ""), status=[status])

        def go():
            self._write(T_DIAGNOSTICS, t_ns, msg)
            self._maybe_flush()

        self._guard(go)

    def flush(self) -> None:
        """Push everything written so far to the file (and fsync)."""
        self._guard(self._commit, force_fsync=True)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    return str(o)


# --------------------------------------------------------------------------- recovery

_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")


@dataclass(frozen=True)
class Recovery:
    """What was done to a recording that had not been closed cleanly."""

    bytes_before: int
    bytes_kept: int
    chunks: int
    messages: int
    frames: int
    partial_frames_dropped: int
    reason: str
    when_wall_ns: int = 0

    @property
    def bytes_discarded(self) -> int:
        return self.bytes_before - self.bytes_kept

    def describe(self) -> str:
        return (
            f"recovered an unclosed recording ({self.reason}): kept {self.frames} complete frames and"
            f" {self.messages} messages in {self.chunks} chunks, dropped {self.partial_frames_dropped} partial"
            f" frame(s) and cut {self.bytes_discarded} bytes of torn tail; rebuilt the MCAP index and metadata.yaml"
        )


@dataclass
class _ChunkInfo:
    start: int
    length: int
    t0: int
    t1: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    index_offsets: dict[int, int] = field(default_factory=dict)
    index_length: int = 0
    counts: dict[int, int] = field(default_factory=dict)


def _read_str(b: memoryview, o: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", b, o)
    return bytes(b[o + 4 : o + 4 + n]).decode(), o + 4 + n


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd  # type: ignore[no-redef]
        return zstd.decompress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def _scan(f, size: int):
    """Walk the data section; return the last offset where everything before is whole."""
    f.seek(0)
    head = f.read(8)
    if head != MAGIC:
        raise RecordingError("the file does not start with the MCAP magic (empty or not an MCAP file)")
    schemas: dict[int, bytes] = {}
    channels: dict[int, bytes] = {}
    channel_topic: dict[int, str] = {}
    chunks: list[_ChunkInfo] = []
    pos = 8
    good = 8
    pending: _ChunkInfo | None = None
    frame_stamps: set[int] = set()
    info_stamps: set[int] = set()
    good_frames: tuple[int, int] = (0, 0)
    while True:
        f.seek(pos)
        hdr = f.read(9)
        if len(hdr) < 9:
            break
        op, length = _REC.unpack(hdr)
        if pos + 9 + length > size or op == 0 or op > 0x0F:
            break
        if op == 0x0F:  # DataEnd: the writer was closing; everything before is whole
            if pending is not None:
                chunks.append(pending)
                pending = None
            good = pos
            good_frames = (len(frame_stamps), len(info_stamps))
            break
        if op == 0x07:
            if pending is None:
                break
            body = f.read(length)
            (cid,) = struct.unpack_from("<H", body, 0)
            pending.index_offsets[cid] = pos
            pending.index_length += 9 + length
            pos += 9 + length
            if set(pending.index_offsets) >= set(pending.counts):
                chunks.append(pending)
                pending = None
                good = pos
                good_frames = (len(frame_stamps), len(info_stamps))
            continue
        if pending is not None:  # a chunk whose message index is incomplete: stop before it
            break
        body = f.read(length)
        if op == 0x01:
            pos += 9 + length
            good = pos
            continue
        if op != 0x06:
            pos += 9 + length
            good = pos
            continue
        mv = memoryview(body)
        t0, t1, usize, _crc = struct.unpack_from("<QQQI", mv, 0)
        comp, o = _read_str(mv, 28)
        (csize,) = struct.unpack_from("<Q", mv, o)
        o += 8
        try:
            raw = _decompress(bytes(mv[o : o + csize]), comp, usize)
        except Exception:
            break
        if len(raw) != usize:
            break
        info = _ChunkInfo(pos, 9 + length, t0, t1, comp, csize, usize)
        counts: dict[int, int] = defaultdict(int)
        r = memoryview(raw)
        i = 0
        new_frames: set[int] = set()
        new_infos: set[int] = set()
        new_schemas: dict[int, bytes] = {}
        new_channels: dict[int, tuple[bytes, str]] = {}
        while i + 9 <= len(r):
            rop, rlen = _REC.unpack_from(r, i)
            rb = r[i + 9 : i + 9 + rlen]
            if rop == 0x03:
                (sid,) = struct.unpack_from("<H", rb, 0)
                new_schemas[sid] = bytes(rb)
            elif rop == 0x04:
                (cid,) = struct.unpack_from("<H", rb, 0)
                topic, _ = _read_str(rb, 4)
                new_channels[cid] = (bytes(rb), topic)
            elif rop == 0x05:
                (cid,) = struct.unpack_from("<H", rb, 0)
                (lt,) = struct.unpack_from("<Q", rb, 6)
                counts[cid] += 1
                topic = new_channels[cid][1] if cid in new_channels else channel_topic.get(cid, "")
                if topic in FRAME_TOPICS:
                    new_frames.add(lt)
                if topic == T_FRAME_INFO:
                    new_infos.add(lt)
            i += 9 + rlen
        schemas.update(new_schemas)
        for cid, (b, topic) in new_channels.items():
            channels[cid] = b
            channel_topic[cid] = topic
        frame_stamps |= new_frames
        info_stamps |= new_infos
        info.counts = dict(counts)
        pos += 9 + length
        if not counts:
            chunks.append(info)
            good = pos
            good_frames = (len(frame_stamps), len(info_stamps))
        else:
            pending = info
    # drop whatever belongs to an incomplete trailing chunk from the frame tally
    return good, schemas, channels, channel_topic, chunks, good_frames


def _write_rec(out, op: int, body: bytes) -> None:
    out.write(_REC.pack(op, len(body)))
    out.write(body)


def _summary_bytes(data_end: int, schemas, channels, chunks: list[_ChunkInfo]) -> bytes:
    """DataEnd + summary section + footer, as ``rosbags`` and the MCAP spec lay them out."""
    out = io.BytesIO()
    _write_rec(out, 0x0F, struct.pack("<I", 0))
    summary_start = data_end + out.tell()
    schema_start = out.tell()
    for sid in sorted(schemas):
        _write_rec(out, 0x03, schemas[sid])
    channel_start = out.tell()
    for cid in sorted(channels):
        _write_rec(out, 0x04, channels[cid])
    chunk_start = out.tell()
    totals: dict[int, int] = defaultdict(int)
    t0, t1, nmsg = 2**63 - 1, 0, 0
    for c in chunks:
        offs = b"".join(struct.pack("<HQ", cid, off) for cid, off in sorted(c.index_offsets.items()))
        body = (
            struct.pack("<QQQQ", c.t0, c.t1, c.start, c.length)
            + struct.pack("<I", len(offs))
            + offs
            + struct.pack("<Q", c.index_length)
            + struct.pack("<I", len(c.compression))
            + c.compression.encode()
            + struct.pack("<QQ", c.compressed_size, c.uncompressed_size)
        )
        _write_rec(out, 0x08, body)
        for cid, n in c.counts.items():
            totals[cid] += n
            nmsg += n
        if c.counts:
            t0, t1 = min(t0, c.t0), max(t1, c.t1)
    stats_start = out.tell()
    counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(totals.items()))
    body = struct.pack("<QHIIII", nmsg, len(schemas), len(channels), 0, 0, len(chunks))
    body += struct.pack("<QQ", t0 if nmsg else 0, t1) + struct.pack("<I", len(counts)) + counts
    _write_rec(out, 0x0B, body)
    offsets_start = out.tell()
    for op, a, b in (
        (0x03, schema_start, channel_start),
        (0x04, channel_start, chunk_start),
        (0x08, chunk_start, stats_start),
    ):
        if b > a:
            _write_rec(out, 0x0E, struct.pack("<BQQ", op, data_end + a, b - a))
    _write_rec(out, 0x0E, struct.pack("<BQQ", 0x0B, data_end + stats_start, offsets_start - stats_start))
    _write_rec(out, 0x02, struct.pack("<QQI", summary_start, data_end + offsets_start, 0))
    out.write(MAGIC)
    return out.getvalue()


def _is_closed_mcap(f, size: int) -> bool:
    if size < 8 + 9 + 37 + 8:
        return False
    f.seek(size - 8)
    if f.read(8) != MAGIC:
        return False
    f.seek(size - 37)
    return f.read(9) == b"\x02\x14\x00\x00\x00\x00\x00\x00\x00"


def _write_metadata_yaml(path: Path) -> None:
    """(Re)generate ``metadata.yaml`` from the MCAP summary, as ``ros2 bag reindex`` does."""
    from io import StringIO

    from rosbags.rosbag2.metadata import dump_qos_v9
    from rosbags.rosbag2.storage_mcap import McapReader
    from ruamel.yaml import YAML

    mcap = _mcap_file(path)
    reader = McapReader(mcap)
    reader.open()
    try:
        ts = _typestore()
        topics = []
        for c in reader.connections:
            try:
                digest = ts.hash_rihs01(c.msgtype)
            except Exception:
                digest = ""
            topics.append(
                {
                    "topic_metadata": {
                        "name": c.topic,
                        "type": c.msgtype,
                        "serialization_format": c.ext.serialization_format,
                        "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                        "type_description_hash": digest,
                    },
                    "message_count": c.msgcount,
                }
            )
        md = reader.metadata
        start = md.start_time if md.message_count else 0
        duration = max(0, md.duration - 1) if md.message_count else 0
        info = {
            "version": 9,
            "storage_identifier": "mcap",
            "relative_file_paths": [mcap.name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": md.message_count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": mcap.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": md.message_count,
                }
            ],
            "custom_data": {"tunnelbot.recovered": "true"},
            "ros_distro": "rosbags",
        }
    finally:
        reader.close()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    s = StringIO()
    yaml.dump({"rosbag2_bagfile_information": info}, s)
    tmp = path / "metadata.yaml.tmp"
    tmp.write_text(s.getvalue(), "utf8")
    tmp.replace(path / "metadata.yaml")


def recover(path: str | os.PathLike[str]) -> Recovery | None:
    """Make an unclosed recording readable in place; ``None`` when it was closed cleanly.

    Cuts the torn tail (the frame in flight), appends a rebuilt MCAP summary and footer,
    and regenerates ``metadata.yaml``. Refuses while a writer still holds the file.
    """
    p = Path(path)
    mcap = _mcap_file(p)
    if not mcap.is_file():
        raise RecordingError(f"{p}: not a recording (expected {mcap.name} inside a rosbag2 directory)")
    with open(mcap, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        closed = _is_closed_mcap(f, size)
    if closed and (p / "metadata.yaml").is_file():
        return None
    if not os.access(p, os.W_OK) or not os.access(mcap, os.W_OK):
        raise RecordingError(
            f"{p}: was not closed cleanly and needs its index rebuilt, but it is read-only;"
            " copy it somewhere writable and open the copy"
        )
    with open(mcap, "r+b") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise RecordingError(f"{p}: is still being written by another process; wait until it closes") from None
        if closed:
            reason = "metadata.yaml missing"
            rec = Recovery(size, size, 0, 0, 0, 0, reason, time.time_ns())
        else:
            try:
                good, schemas, channels, _topics, chunks, (nstamps, ninfos) = _scan(f, size)
            except RecordingError as err:
                raise RecordingError(f"{p}: cannot recover: {err}") from None
            reason = "no MCAP summary/footer: the writer was killed, lost power or ran out of disk"
            head = b""
            if good == 8:  # killed before even the MCAP header record was whole: write a fresh one
                hb = io.BytesIO()
                for text in ("ros2", "tunnelbot-recover"):
                    hb.write(struct.pack("<I", len(text)) + text.encode())
                rec_io = io.BytesIO()
                _write_rec(rec_io, 0x01, hb.getvalue())
                head = rec_io.getvalue()
            tail = head + _summary_bytes(good + len(head), schemas, channels, chunks)
            f.seek(good)
            f.truncate(good)
            f.write(tail)
            f.flush()
            os.fsync(f.fileno())
            nmsg = sum(sum(c.counts.values()) for c in chunks)
            rec = Recovery(size, good, len(chunks), nmsg, ninfos, max(0, nstamps - ninfos), reason, time.time_ns())
    _write_metadata_yaml(p)
    if not closed:
        (p / "recovery.json").write_text(json.dumps(dataclasses.asdict(rec), indent=1), "utf8")
    log.warning("%s: %s", p, rec.describe())
    return rec


# --------------------------------------------------------------------------- reader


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


class RecordingReader:
    """Reads a recording back as :class:`~.camera.KinectFrame` objects plus poses.

    A recording that was not closed cleanly is recovered in place first (``repair=True``)
    and :attr:`recovered` says what was kept; with ``repair=False`` such a recording is
    refused with a message saying so.
    """

    def __init__(self, path: str | os.PathLike[str], *, repair: bool = True) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise RecordingError(f"{self.path}: no such recording")
        if not is_recording(self.path):
            raise RecordingError(
                f"{self.path}: not a recording (expected a rosbag2 directory holding {self.path.name}.mcap)"
            )
        self.recovered: Recovery | None = None
        self.recovered_before: Recovery | None = None
        mcap = _mcap_file(self.path)
        with open(mcap, "rb") as f:
            closed = _is_closed_mcap(f, os.fstat(f.fileno()).st_size)
        if not closed or not (self.path / "metadata.yaml").is_file():
            if not repair:
                raise RecordingError(f"{self.path}: was not closed cleanly; open it with repair=True to recover it")
            self.recovered = recover(self.path)
        rj = self.path / "recovery.json"
        if self.recovered is None and rj.is_file():
            with contextlib.suppress(Exception):
                self.recovered_before = Recovery(**json.loads(rj.read_text("utf8")))
        from rosbags.highlevel import AnyReader

        self._ts = _typestore()
        self._reader = AnyReader([self.path], default_typestore=self._ts)
        try:
            self._reader.open()
        except Exception as err:
            raise RecordingError(f"{self.path}: cannot read the recording: {err}") from None
        self._by_topic: dict[str, list] = defaultdict(list)
        for c in self._reader.connections:
            self._by_topic[c.topic].append(c)
        self._latched_cache: dict[str, str | None] = {}

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- metadata

    def topics(self) -> dict[str, tuple[str, int]]:
        """topic → (message type, message count)."""
        return {t: (cs[0].msgtype, sum(c.msgcount for c in cs)) for t, cs in sorted(self._by_topic.items())}

    def _read(self, connections: list) -> Iterator[tuple[Any, int, bytes]]:
        """Messages on ``connections`` only. rosbags reads *every* connection when handed an empty
        list, so a topic the recording does not have must yield nothing rather than everything."""
        if not connections:
            return iter(())
        return self._reader.messages(connections=connections)

    def count(self, topic: str) -> int:
        return sum(c.msgcount for c in self._by_topic.get(topic, []))

    def __len__(self) -> int:
        return self.count(T_FRAME_INFO)

    def _latched(self, topic: str) -> str | None:
        if topic not in self._latched_cache:
            text = None
            for conn, _t, raw in self._read(self._by_topic.get(topic, [])):
                text = self._ts.deserialize_cdr(raw, conn.msgtype).data
            self._latched_cache[topic] = text
        return self._latched_cache[topic]

    def info(self) -> dict[str, Any]:
        """The writer's format info (``/recording/info``)."""
        text = self._latched(T_INFO)
        return json.loads(text) if text else {}

    def config_yaml(self) -> str | None:
        """The robot configuration YAML the recording was made with."""
        return self._latched(T_CONFIG)

    def camera_info(self) -> dict[str, Any]:
        """Calibration as plain numbers: depth/color intrinsics + distortion, T_depth_color, T_base_kinect."""
        text = self._latched(T_CALIBRATION)
        out = json.loads(text) if text else {"depth": None, "color": None, "T_depth_color": None, "T_base_kinect": None}
        if out.get("depth") is None:  # a bag from elsewhere: fall back to the CameraInfo topic
            for conn, _t, raw in self._read(self._by_topic.get(T_DEPTH_INFO, [])):
                m = self._ts.deserialize_cdr(raw, conn.msgtype)
                k, d = m.k, list(m.d) + [0.0] * 5
                out["depth"] = {
                    "width": int(m.width), "height": int(m.height), "fx": float(k[0]), "fy": float(k[4]),
                    "cx": float(k[2]), "cy": float(k[5]), "k1": d[0], "k2": d[1], "p1": d[2], "p2": d[3], "k3": d[4],
                }  # fmt: skip
                break
        return out

    def calibration(self) -> CameraCalibration | None:
        """The calibration as the drivers' :class:`~.camera.CameraCalibration` (what ``replay://`` serves)."""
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
        for conn, _t, raw in self._read(self._by_topic.get(topic, [])):
            m = self._ts.deserialize_cdr(raw, conn.msgtype)
            ts_.append(_stamp_ns(m.header.stamp) * 1e-9)
            Ts.append(_pose_T(m.pose.pose))
            covs.append(np.asarray(m.pose.covariance, dtype=float).reshape(6, 6))
        return OdometryTrack(
            np.asarray(ts_, dtype=float),
            np.asarray(Ts, dtype=float).reshape(-1, 4, 4),
            np.asarray(covs, dtype=float).reshape(-1, 6, 6),
        )

    def odometry(self) -> OdometryTrack:
        """The raw odometry stream: t [s, host monotonic], T_odom_base (N,4,4), covariance (N,6,6).

        Falls back to the per-frame poses when the stream was not recorded.
        """
        if self.count(T_ODOM):
            return self._track(T_ODOM)
        return self._track(T_FRAME_ODOM)

    def frame_poses(self) -> OdometryTrack:
        """The odometry pose interpolated at each frame's stamp, as recorded."""
        return self._track(T_FRAME_ODOM)

    def truth(self) -> dict[str, Any] | None:
        """Ground truth from the twins: ``{"world": dict | None, "t", "T_world_base"}``, or None without any."""
        world_text = self._latched(T_WORLD)
        track = self._track(T_TRUTH) if self.count(T_TRUTH) else None
        if world_text is None and track is None:
            return None
        return {
            "world": json.loads(world_text) if world_text else None,
            "t": None if track is None else track.t,
            "T_world_base": None if track is None else track.T,
        }

    def messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(log time ns, decoded message) for any topic."""
        for conn, t, raw in self._read(self._by_topic.get(topic, [])):
            yield t, self._ts.deserialize_cdr(raw, conn.msgtype)

    def events(self) -> list[dict[str, Any]]:
        """Safety and mission events, oldest first (``t`` added, s host monotonic)."""
        return [{"t": t * 1e-9, **json.loads(m.data)} for t, m in self.messages(T_EVENTS)]

    def telemetry(self) -> Iterator[tuple[int, dict[str, Any]]]:
        for t, m in self.messages(T_TELEMETRY):
            yield t, json.loads(m.data)

    def frames(
        self, *, every: int = 1, color: bool = True, ir: bool = True
    ) -> Iterator[tuple[KinectFrame, np.ndarray | None, np.ndarray | None]]:
        """(KinectFrame, odometry pose T_odom_base | None, 6x6 covariance | None) per complete frame.

        ``every`` keeps every n-th frame; ``color``/``ir`` False skip decoding them.
        Truth poses (twins) come back in ``KinectFrame.T_world_base`` / ``T_world_camera``.
        """
        every = max(1, int(every))
        wanted = {T_DEPTH_PNG, T_DEPTH_RAW, T_FRAME_ODOM, T_FRAME_INFO, T_FRAME_TRUTH_BASE, T_FRAME_TRUTH_CAMERA}
        if color:
            wanted |= {T_COLOR_RAW, T_COLOR_JPEG}
        if ir:
            wanted.add(T_IR)
        conns = [c for t in wanted for c in self._by_topic.get(t, [])]
        group: dict[str, tuple] = {}
        stamp = None
        index = 0
        for conn, t, raw in self._read(conns):
            if stamp is not None and t != stamp:
                if T_FRAME_INFO in group:
                    if index % every == 0:
                        out = self._assemble(stamp, group)
                        if out is not None:
                            yield out
                    index += 1
                group = {}
            stamp = t
            group[conn.topic] = (conn, raw)
        if stamp is not None and T_FRAME_INFO in group and index % every == 0:
            out = self._assemble(stamp, group)
            if out is not None:
                yield out

    def _decode(self, item):
        conn, raw = item
        return self._ts.deserialize_cdr(raw, conn.msgtype)

    def _assemble(self, stamp: int, g: dict[str, tuple]):
        info = self._decode(g[T_FRAME_INFO])
        meta = json.loads(info.source) if info.source.startswith("{") else {}
        if T_DEPTH_PNG in g:
            m = self._decode(g[T_DEPTH_PNG])
            mm = cv2.imdecode(np.asarray(m.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
            if mm is None or mm.dtype != np.uint16:
                raise RecordingError(f"{self.path}: frame at {stamp} ns: depth PNG is unreadable")
            depth = mm.astype(np.float32)
        elif T_DEPTH_RAW in g:
            depth = _image_array(self._decode(g[T_DEPTH_RAW]))
        else:
            return None
        color = None
        if T_COLOR_RAW in g:
            color = _image_array(self._decode(g[T_COLOR_RAW]))
        elif T_COLOR_JPEG in g:
            m = self._decode(g[T_COLOR_JPEG])
            color = cv2.imdecode(np.asarray(m.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        ir = _image_array(self._decode(g[T_IR])) if T_IR in g else None
        pose = cov = None
        if T_FRAME_ODOM in g:
            m = self._decode(g[T_FRAME_ODOM])
            pose = _pose_T(m.pose.pose)
            cov = np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)
        tb = _pose_T(self._decode(g[T_FRAME_TRUTH_BASE]).pose) if T_FRAME_TRUTH_BASE in g else None
        tc = _pose_T(self._decode(g[T_FRAME_TRUTH_CAMERA]).pose) if T_FRAME_TRUTH_CAMERA in g else None
        unit = float(meta.get("timestamp_unit", FREENECT2_TICK))
        dev = meta.get("device_timestamp")
        if dev is None:
            dev = round(_stamp_ns(info.time_ref) * 1e-9 / unit)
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

    def summary(self) -> dict[str, Any]:
        """Duration, frames, topics and counts, odometry/truth present, what was recovered."""
        r = self._reader
        n = r.message_count
        start, end = (r.start_time, r.end_time) if n else (0, 0)
        frame_ts = [t for t, _ in self.messages(T_FRAME_INFO)]
        rec = self.recovered or self.recovered_before
        return {
            "path": str(self.path),
            "closed_cleanly": self.recovered is None and self.recovered_before is None,
            "recovered": None if rec is None else {**dataclasses.asdict(rec), "describe": rec.describe()},
            "recovered_now": self.recovered is not None,
            "bytes": _mcap_file(self.path).stat().st_size,
            "messages": n,
            "duration_s": (end - start) * 1e-9 if n else 0.0,
            "frames": len(frame_ts),
            "frame_span_s": (frame_ts[-1] - frame_ts[0]) * 1e-9 if len(frame_ts) > 1 else 0.0,
            "frame_rate_hz": (len(frame_ts) - 1) / ((frame_ts[-1] - frame_ts[0]) * 1e-9)
            if len(frame_ts) > 1 and frame_ts[-1] > frame_ts[0]
            else 0.0,
            "topics": {t: {"type": ty, "count": c} for t, (ty, c) in self.topics().items()},
            "odometry": self.count(T_ODOM) > 0 or self.count(T_FRAME_ODOM) > 0,
            "frame_poses": self.count(T_FRAME_ODOM),
            "truth": self.count(T_TRUTH) > 0 or self.count(T_WORLD) > 0 or self.count(T_FRAME_TRUTH_BASE) > 0,
            "config": self.count(T_CONFIG) > 0,
            "calibration": self.count(T_CALIBRATION) > 0 or self.count(T_DEPTH_INFO) > 0,
            "events": self.count(T_EVENTS),
            "info": self.info(),
        }


def _image_array(m) -> np.ndarray:
    """A sensor_msgs/Image as a numpy array (bgr8, rgb8, mono8, 16UC1/mono16, 32FC1)."""
    data = np.asarray(m.data, dtype=np.uint8)
    h, w = int(m.height), int(m.width)
    enc = m.encoding
    if enc in ("bgr8", "rgb8"):
        a = data.reshape(h, int(m.step))[:, : w * 3].reshape(h, w, 3)
        return a[:, :, ::-1].copy() if enc == "rgb8" else a.copy()
    if enc in ("mono8", "8UC1"):
        return data.reshape(h, int(m.step))[:, :w].copy()
    dt = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}.get(enc)
    if dt is None:
        raise RecordingError(f"image encoding {enc!r} not supported; expected bgr8, rgb8, mono8, 16UC1 or 32FC1")
    dtype = np.dtype(("<" if not m.is_bigendian else ">") + dt)
    rows = data.reshape(h, int(m.step))[:, : w * dtype.itemsize]
    out = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
    return out.astype(np.float32)
