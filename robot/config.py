"""The robot configuration: one YAML file per robot, validated at load into frozen objects.

Geometry, motors and their boards, sensor mounts, Kinect v2 calibration, device
addresses and limits. Everything is SI (metres, seconds, radians) except the fields that
name a hardware unit (encoder ticks). A wrong key or value fails here, at start, with the
file, the key path, what was expected and what was found.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from ..drivers.addresses import AddressError, parse_camera_address, parse_can_channel, parse_serial_address
from ..typed_yaml import FailFn, SchemaError, from_mapping, param, read_yaml, to_mapping
from .errors import ConfigError

__all__ = [
    "Config",
    "ConfigError",
    "default_config_path",
    "load_config",
    "parse_config",
    "rpy_xyz_to_matrix",
]

MotorName = Literal[
    "left_track",
    "right_track",
    "front_left_flipper",
    "front_right_flipper",
    "rear_left_flipper",
    "rear_right_flipper",
]
MOTOR_NAMES: tuple[str, ...] = MotorName.__args__  # type: ignore[attr-defined]


def rpy_xyz_to_matrix(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> np.ndarray:
    """4x4 transform from a translation (m) and roll-pitch-yaw (rad, fixed axes X-Y-Z, as URDF)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rot = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = xyz
    return out


@dataclass(frozen=True, kw_only=True)
class Mount:
    """A sensor pose in the body frame ``base`` (REP-103: x forward, y left, z up)."""

    xyz: tuple[float, float, float] = param(unit="m", ge=-5.0, le=5.0)
    rpy: tuple[float, float, float] = param(unit="rad", ge=-2 * math.pi, le=2 * math.pi)

    def matrix(self) -> np.ndarray:
        """``T_base_sensor`` as a 4x4 float64 array."""
        return rpy_xyz_to_matrix(self.xyz, self.rpy)


@dataclass(frozen=True, kw_only=True)
class Geometry:
    """Chassis geometry and drivetrain."""

    track_gauge: float = param(unit="m", gt=0.05, le=3.0, doc="centre-to-centre distance of the tracks")
    steering_efficiency: float = param(
        gt=0.1, le=1.0, doc="turn rate achieved / turn rate of ideal no-slip tracks (effective gauge = gauge / this)"
    )
    sprocket_radius: float = param(unit="m", gt=0.005, le=0.5)
    track_gear_ratio: float = param(gt=0.0, le=10000.0, doc="motor turns per sprocket turn")
    flipper_gear_ratio: float = param(gt=0.0, le=100000.0, doc="motor turns per flipper-arm turn")
    encoder_ticks_per_rev: int = param(ge=4, le=1 << 20, doc="quadrature counts per motor revolution")
    track_length: float = param(unit="m", gt=0.05, le=5.0, doc="ground contact length of one track")
    flipper_length: float = param(unit="m", gt=0.01, le=2.0)
    flipper_min_angle: float = param(unit="rad", ge=-math.pi, le=math.pi)
    flipper_max_angle: float = param(unit="rad", ge=-math.pi, le=math.pi)
    body_length: float = param(unit="m", gt=0.05, le=5.0)
    body_width: float = param(unit="m", gt=0.05, le=5.0)
    body_height: float = param(unit="m", gt=0.02, le=3.0)
    mass: float = param(unit="kg", gt=0.1, le=5000.0)

    def validate(self, fail) -> None:
        if self.flipper_min_angle >= self.flipper_max_angle:
            fail(
                "flipper_min_angle",
                f"a value below flipper_max_angle ({self.flipper_max_angle:g} rad)",
                f"{self.flipper_min_angle:g} rad",
            )
        if self.track_gauge > self.body_width + 0.5:
            fail("track_gauge", f"at most body_width + 0.5 m ({self.body_width + 0.5:g} m)", f"{self.track_gauge:g} m")

    @property
    def effective_gauge(self) -> float:
        """Gauge that turns ideal track kinematics into the measured turn rate."""
        return self.track_gauge / self.steering_efficiency

    @property
    def metres_per_tick(self) -> float:
        """Track travel per encoder count."""
        return 2 * math.pi * self.sprocket_radius / (self.encoder_ticks_per_rev * self.track_gear_ratio)

    @property
    def radians_per_flipper_tick(self) -> float:
        """Flipper-arm rotation per encoder count."""
        return 2 * math.pi / (self.encoder_ticks_per_rev * self.flipper_gear_ratio)


@dataclass(frozen=True, kw_only=True)
class Motor:
    """One of the six DC motors and the slave board channel that drives it."""

    name: MotorName
    slave: int = param(ge=1, le=15, doc="slave board id")
    channel: int = param(ge=0, le=1, doc="motor channel on that slave")
    inverted: bool = False
    max_current: float = param(unit="A", gt=0.0, le=100.0)


@dataclass(frozen=True, kw_only=True)
class Slave:
    """A slave board on the CAN bus."""

    id: int = param(ge=1, le=15)
    name: str = param(min_len=1, max_len=32)


@dataclass(frozen=True, kw_only=True)
class TiltSensor:
    mount: Mount
    noise_std: float = param(unit="rad", ge=0.0, le=0.5)


@dataclass(frozen=True, kw_only=True)
class RangeSensor:
    mount: Mount
    min_range: float = param(unit="m", ge=0.0, le=10.0)
    max_range: float = param(unit="m", gt=0.0, le=100.0)
    noise_std: float = param(unit="m", ge=0.0, le=1.0)

    def validate(self, fail) -> None:
        if self.min_range >= self.max_range:
            fail("min_range", f"a value below max_range ({self.max_range:g} m)", f"{self.min_range:g} m")


@dataclass(frozen=True, kw_only=True)
class Sensors:
    kinect: Mount
    tilt: TiltSensor
    range: RangeSensor


@dataclass(frozen=True, kw_only=True)
class CameraIntrinsics:
    """Pinhole camera with Brown-Conrady distortion (OpenCV's k1 k2 p1 p2 k3 order)."""

    width: int = param(ge=16, le=8192, unit="px")
    height: int = param(ge=16, le=8192, unit="px")
    fx: float = param(gt=1.0, le=1e5, unit="px")
    fy: float = param(gt=1.0, le=1e5, unit="px")
    cx: float = param(ge=0.0, le=8192.0, unit="px")
    cy: float = param(ge=0.0, le=8192.0, unit="px")
    k1: float = param(default=0.0, ge=-10.0, le=10.0)
    k2: float = param(default=0.0, ge=-10.0, le=10.0)
    p1: float = param(default=0.0, ge=-1.0, le=1.0)
    p2: float = param(default=0.0, ge=-1.0, le=1.0)
    k3: float = param(default=0.0, ge=-10.0, le=10.0)

    def validate(self, fail) -> None:
        if self.cx >= self.width:
            fail("cx", f"a principal point inside the image (< width {self.width})", f"{self.cx:g}")
        if self.cy >= self.height:
            fail("cy", f"a principal point inside the image (< height {self.height})", f"{self.cy:g}")

    def matrix(self) -> np.ndarray:
        """3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> tuple[float, float, float, float, float]:
        """OpenCV-ordered distortion coefficients (k1, k2, p1, p2, k3)."""
        return (self.k1, self.k2, self.p1, self.p2, self.k3)


@dataclass(frozen=True, kw_only=True)
class KinectCalibration:
    """Kinect v2 calibration: depth (IR) and color cameras and the color-to-depth extrinsics.

    ``R_depth_color`` and ``t_depth_color`` map points from the color optical frame into
    the depth optical frame (``p_depth = R p_color + t``). A rotation that is not
    orthonormal within 1e-3 is refused: a typed-in table should be re-orthonormalized
    (the shipped default says how it was).
    """

    depth: CameraIntrinsics
    color: CameraIntrinsics
    R_depth_color: tuple[float, float, float, float, float, float, float, float, float] = param(ge=-1.0, le=1.0)
    t_depth_color: tuple[float, float, float] = param(unit="m", ge=-1.0, le=1.0)
    depth_shift: float = param(default=0.0, unit="m", ge=-0.5, le=0.5, doc="added to every depth reading")
    depth_min: float = param(default=0.5, unit="m", ge=0.0, le=10.0)
    depth_max: float = param(default=4.5, unit="m", gt=0.0, le=20.0)
    source: str = param(default="", doc="where these numbers came from")

    def validate(self, fail) -> None:
        rot = np.asarray(self.R_depth_color).reshape(3, 3)
        err = float(np.abs(rot @ rot.T - np.eye(3)).max())
        if err > 1e-3 or np.linalg.det(rot) < 0:
            fail(
                "R_depth_color",
                "an orthonormal rotation matrix (R R^T = I within 1e-3, det +1)",
                f"a matrix off by {err:.3g}",
            )
        if self.depth_min >= self.depth_max:
            fail("depth_min", f"a value below depth_max ({self.depth_max:g} m)", f"{self.depth_min:g} m")

    def T_depth_color(self) -> np.ndarray:
        """4x4 transform from the color optical frame into the depth optical frame."""
        out = np.eye(4)
        out[:3, :3] = np.asarray(self.R_depth_color).reshape(3, 3)
        out[:3, 3] = self.t_depth_color
        return out


@dataclass(frozen=True, kw_only=True)
class Devices:
    """Device addresses, opened as URL-like strings (a real port and a twin differ only here).

    Their form is checked here with the drivers' own grammar (:mod:`..drivers.addresses`), so
    ``config check`` refuses an address no driver could open; whether the device is there is
    found out when it is opened.
    """

    host_serial: str = param(min_len=1, doc="serial port path or pyserial URL of the host board")
    baudrate: int = param(ge=1200, le=12_000_000, unit="bit/s")
    can_channel: str = param(min_len=1, doc="python-can channel as INTERFACE:CHANNEL, e.g. socketcan:can0")
    can_bitrate: int = param(ge=10_000, le=1_000_000, unit="bit/s")
    kinect: str = param(min_len=1, doc="camera address: freenect2://[serial], sim://HOST:PORT, replay://PATH")

    def validate(self, fail: FailFn) -> None:
        for key, check in (
            ("host_serial", parse_serial_address),
            ("can_channel", parse_can_channel),
            ("kinect", parse_camera_address),
        ):
            try:
                check(getattr(self, key))
            except AddressError as err:
                fail(key, err.expected, f"{getattr(self, key)!r} ({err.why})")


@dataclass(frozen=True, kw_only=True)
class Limits:
    """Motion and safety limits."""

    max_track_speed: float = param(unit="m/s", gt=0.0, le=10.0)
    max_linear_speed: float = param(unit="m/s", gt=0.0, le=10.0)
    max_angular_speed: float = param(unit="rad/s", gt=0.0, le=20.0)
    max_linear_accel: float = param(unit="m/s^2", gt=0.0, le=50.0)
    max_angular_accel: float = param(unit="rad/s^2", gt=0.0, le=100.0)
    max_flipper_speed: float = param(unit="rad/s", gt=0.0, le=20.0)
    min_stop_distance: float = param(unit="m", ge=0.0, le=10.0, doc="stop when an obstacle is this close, at rest")
    braking_decel: float = param(unit="m/s^2", gt=0.0, le=50.0, doc="used to scale the stop distance with speed")
    reaction_time: float = param(unit="s", ge=0.0, le=5.0)
    max_pitch: float = param(unit="rad", gt=0.0, le=math.pi / 2)
    max_roll: float = param(unit="rad", gt=0.0, le=math.pi / 2)
    watchdog_timeout: float = param(unit="s", gt=0.005, le=10.0, doc="board stops the motors without a heartbeat")
    heartbeat_period: float = param(unit="s", gt=0.001, le=5.0)
    link_timeout: float = param(unit="s", gt=0.005, le=30.0, doc="PC declares the link lost without telemetry")

    def validate(self, fail) -> None:
        if self.heartbeat_period >= self.watchdog_timeout:
            fail(
                "heartbeat_period",
                f"a period shorter than watchdog_timeout ({self.watchdog_timeout:g} s)",
                f"{self.heartbeat_period:g} s",
            )
        if self.max_linear_speed > self.max_track_speed:
            fail(
                "max_linear_speed",
                f"at most max_track_speed ({self.max_track_speed:g} m/s)",
                f"{self.max_linear_speed:g} m/s",
            )

    def stop_distance(self, speed: float) -> float:
        """Distance (m) to keep clear ahead at ``speed`` (m/s): margin + reaction + braking."""
        v = abs(speed)
        return self.min_stop_distance + v * self.reaction_time + v * v / (2 * self.braking_decel)


@dataclass(frozen=True, kw_only=True)
class Telemetry:
    rate: float = param(unit="Hz", ge=1.0, le=1000.0)


@dataclass(frozen=True, kw_only=True)
class Config:
    """A whole robot: the typed form of one ``tunnelbot.yaml``."""

    name: str = param(min_len=1, max_len=64)
    geometry: Geometry
    slaves: tuple[Slave, ...] = param(min_len=1, max_len=15)
    motors: tuple[Motor, ...] = param(min_len=6, max_len=6)
    sensors: Sensors
    kinect_calibration: KinectCalibration
    devices: Devices
    limits: Limits
    telemetry: Telemetry

    def validate(self, fail) -> None:
        ids = [s.id for s in self.slaves]
        for i, sid in enumerate(ids):
            if sid in ids[:i]:
                fail(f"slaves[{i}].id", "a slave id not used by another slave", f"duplicate id {sid}")
        seen_names: dict[str, int] = {}
        seen_channels: dict[tuple[int, int], int] = {}
        for i, m in enumerate(self.motors):
            if m.slave not in ids:
                fail(f"motors[{i}].slave", f"the id of a configured slave ({ids})", f"slave {m.slave}")
            if m.name in seen_names:
                fail(
                    f"motors[{i}].name",
                    "each motor named once",
                    f"{m.name!r} again (also motors[{seen_names[m.name]}])",
                )
            seen_names[m.name] = i
            if (m.slave, m.channel) in seen_channels:
                j = seen_channels[(m.slave, m.channel)]
                fail(
                    f"motors[{i}].channel",
                    "a slave channel not driving another motor",
                    f"slave {m.slave} channel {m.channel}, already motors[{j}]",
                )
            seen_channels[(m.slave, m.channel)] = i
        if self.limits.heartbeat_period * 2 > self.limits.link_timeout:
            fail(
                "limits.link_timeout",
                f"at least two heartbeat periods ({2 * self.limits.heartbeat_period:g} s)",
                f"{self.limits.link_timeout:g} s",
            )
        if self.limits.link_timeout * self.telemetry.rate < 2:
            fail(
                "telemetry.rate",
                f"at least two frames per link_timeout ({2 / self.limits.link_timeout:g} Hz)",
                f"{self.telemetry.rate:g} Hz",
            )

    def motor(self, name: str) -> Motor:
        """The motor called ``name`` (one of :data:`MOTOR_NAMES`)."""
        for m in self.motors:
            if m.name == name:
                return m
        raise KeyError(name)

    def with_devices(self, **changes: str | int) -> Config:
        """A copy with some device addresses replaced (command-line overrides)."""
        return replace(self, devices=replace(self.devices, **changes))

    def to_dict(self) -> dict:
        """Plain data, as it would be written back to YAML."""
        return to_mapping(self)


def default_config_path() -> Path:
    """The shipped default configuration (``configs/tunnelbot.yaml``)."""
    env = os.environ.get("TUNNELBOT_CONFIG")
    if env:
        return Path(env)
    return Path(str(resources.files("tunnelbot.configs").joinpath("tunnelbot.yaml")))


def parse_config(data: object, source: str = "<config>") -> Config:
    """Validate already-parsed YAML data."""
    try:
        return from_mapping(Config, data, source=source)
    except SchemaError as err:
        raise ConfigError(err.source, err.key, err.expected, err.found) from None


def load_config(path: str | os.PathLike[str] | None = None) -> Config:
    """Load and validate a robot configuration file (the shipped default when ``None``)."""
    p = Path(path) if path is not None else default_config_path()
    try:
        data = read_yaml(p)
    except SchemaError as err:
        raise ConfigError(err.source, err.key, err.expected, err.found) from None
    return parse_config(data, str(p))
