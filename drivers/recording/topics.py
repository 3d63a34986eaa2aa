"""The recording's topics and the standard ROS 2 messages on them, built and taken apart.

Only standard ROS 2 (Jazzy) message types, serialised as CDR by the ``rosbags``
typestore (its public serializer), so ``ros2 bag``, Foxglove and any MCAP reader decode
them without our code. docs/recording.md has the table of topics.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import calibration_T_depth_color, field_getter
from ..errors import DriverError

FORMAT_VERSION = 1
TYPESTORE_NAME = "ros2_jazzy"
MIB = 1 << 20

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
#: written once (transient-local QoS, as a ROS 2 latched publisher offers) and again at the start of each split file
LATCHED = frozenset({T_TF_STATIC, T_CONFIG, T_CALIBRATION, T_WORLD, T_INFO})
#: the topics of one Kinect frame: all stamped with the frame's host time, frame_info last
FRAME_TOPICS = frozenset(
    {
        T_DEPTH_PNG,
        T_DEPTH_RAW,
        T_COLOR_RAW,
        T_COLOR_JPEG,
        T_IR,
        T_DEPTH_INFO,
        T_COLOR_INFO,
        T_FRAME_ODOM,
        T_FRAME_INFO,
        T_FRAME_TRUTH_BASE,
        T_FRAME_TRUTH_CAMERA,
    }
)
DEPTH_PNG_FORMAT = "16UC1; png compressed"
COLOR_JPEG_FORMAT = "bgr8; jpeg compressed bgr8"

_ZERO = {"sec": 0, "nsec": 0}
#: rosbag2 metadata (version 9) form of the QoS a latched ROS 2 publisher offers
LATCHED_QOS: list[dict[str, Any]] = [
    {
        "history": "keep_last",
        "depth": 1,
        "reliability": "reliable",
        "durability": "transient_local",
        "deadline": _ZERO,
        "lifespan": _ZERO,
        "liveliness": "automatic",
        "liveliness_lease_duration": _ZERO,
        "avoid_ros_namespace_conventions": False,
    }
]


class RecordingError(DriverError):
    """A recording cannot be created, written or read; the message names the path."""


class RecordingFullError(RecordingError):
    """The writer stopped before the disk (or ``max_bytes``) filled; the recording was closed cleanly."""


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy typestore: message classes, CDR (de)serialisation, definitions and hashes."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


# --------------------------------------------------------------------------- builders


def stamp(ts, t_ns: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def stamp_ns(s) -> int:
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def header(ts, t_ns: int, frame_id: str):
    return ts.types["std_msgs/msg/Header"](stamp=stamp(ts, t_ns), frame_id=frame_id)


def check_T(T: Any, what: str) -> np.ndarray:
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise RecordingError(f"{what}: expected a finite 4x4 transform, found shape {arr.shape}")
    return arr


def pose_msg(ts, T: np.ndarray):
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
    types = ts.types
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def pose_T(pose) -> np.ndarray:
    T = np.eye(4)
    o = pose.orientation
    T[:3, :3] = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
    T[:3, 3] = (pose.position.x, pose.position.y, pose.position.z)
    return T


def transform_msg(ts, t_ns: int, parent: str, child: str, T: np.ndarray):
    types = ts.types
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return types["geometry_msgs/msg/TransformStamped"](
        header=header(ts, t_ns, parent),
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
            rotation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        ),
    )


def odometry_msg(ts, t_ns: int, parent: str, child: str, T: np.ndarray, cov: np.ndarray | None, twist=None):
    types = ts.types
    c = np.zeros(36) if cov is None else np.asarray(cov, dtype=np.float64).reshape(36)
    tw = np.zeros(6) if twist is None else np.asarray(twist, dtype=np.float64).reshape(6)
    v3 = types["geometry_msgs/msg/Vector3"]
    return types["nav_msgs/msg/Odometry"](
        header=header(ts, t_ns, parent),
        child_frame_id=child,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg(ts, T), covariance=c),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](
                linear=v3(x=tw[0], y=tw[1], z=tw[2]), angular=v3(x=tw[3], y=tw[4], z=tw[5])
            ),
            covariance=np.zeros(36),
        ),
    )


def image_msg(ts, t_ns: int, frame_id: str, img: np.ndarray, encoding: str):
    """sensor_msgs/Image of a C-contiguous array: bgr8 (H, W, 3) uint8 or 32FC1 (H, W) little-endian float32."""
    return ts.types["sensor_msgs/msg/Image"](
        header=header(ts, t_ns, frame_id),
        height=img.shape[0],
        width=img.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=img.strides[0],  # bytes per row
        data=img.view(np.uint8).reshape(-1),
    )


def compressed_msg(ts, t_ns: int, frame_id: str, fmt: str, buf: np.ndarray):
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=header(ts, t_ns, frame_id), format=fmt, data=buf.reshape(-1)
    )


def camera_info_msg(ts, t_ns: int, frame_id: str, m: dict[str, float]):
    return ts.types["sensor_msgs/msg/CameraInfo"](
        header=header(ts, t_ns, frame_id),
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


def camera_info_model(m) -> dict[str, float]:
    """A CameraInfo message back as camera model numbers (for bags that carry no calibration JSON)."""
    k, d = m.k, [*list(m.d), 0.0, 0.0, 0.0, 0.0, 0.0]
    return {
        "width": int(m.width), "height": int(m.height), "fx": float(k[0]), "fy": float(k[4]),
        "cx": float(k[2]), "cy": float(k[5]), "k1": d[0], "k2": d[1], "p1": d[2], "p2": d[3], "k3": d[4],
    }  # fmt: skip


def image_array(m) -> np.ndarray:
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


# --------------------------------------------------------------------------- calibration as plain JSON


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


def calibration_dict(cal: Any, T_base_kinect: np.ndarray | None) -> dict[str, Any]:
    """Plain-JSON calibration from a drivers CameraCalibration, a robot KinectCalibration or a mapping."""
    out: dict[str, Any] = {"depth": None, "color": None, "T_depth_color": None, "factory_color": None, "source": ""}
    if cal is not None:
        get = field_getter(cal)
        out["depth"] = _model_dict(get("depth"))
        out["color"] = _model_dict(get("color"))
        T = calibration_T_depth_color(get)
        out["T_depth_color"] = None if T is None else check_T(T, "calibration T_depth_color").tolist()
        fc = get("factory_color")
        if fc is not None:
            out["factory_color"] = dataclasses.asdict(fc) if dataclasses.is_dataclass(fc) else dict(fc)
        out["mirrored_factory"] = bool(get("mirrored_factory", True))
        out["source"] = str(get("source", "") or "")
        for k in ("depth_shift", "depth_min", "depth_max"):
            if get(k) is not None:
                out[k] = float(get(k))
    out["T_base_kinect"] = None if T_base_kinect is None else check_T(T_base_kinect, "T_base_kinect").tolist()
    return out


def json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    return str(o)
