"""What the twins are built and wired with: :class:`SimConfig` (defaults = configs/tunnelbot.yaml).

Why apart from :mod:`.simulation`: the command line and the robot's configuration turn
into a SimConfig (and fail on a wrong key) without loading the boards, the physics or
python-can; :mod:`.sim_wiring` builds the twins from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..firmware_protocol import messages as m
from ..typed_yaml import from_mapping, param, to_mapping

__all__ = ["TRACK_MOTORS", "SimConfig", "transform_from_xyz_rpy"]

#: which of the six motors (spec order) drive a track; the other four move the flippers
TRACK_MOTORS = (True, True, False, False, False, False)


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Everything the twins are built and wired with (defaults = configs/tunnelbot.yaml)."""

    # geometry and drivetrain
    track_gauge: float = param(default=0.50, unit="m", gt=0.05, le=3.0)
    steering_efficiency: float = param(default=0.80, gt=0.1, le=1.0)
    sprocket_radius: float = param(default=0.085, unit="m", gt=0.005, le=0.5)
    track_gear_ratio: float = param(default=28.0, gt=0.0, le=10000.0)
    flipper_gear_ratio: float = param(default=160.0, gt=0.0, le=100000.0)
    encoder_ticks_per_rev: int = param(default=2048, ge=4, le=1 << 20)
    track_length: float = param(default=0.65, unit="m", gt=0.05, le=5.0)
    flipper_length: float = param(default=0.30, unit="m", gt=0.01, le=2.0)
    flipper_min_angle: float = param(default=-1.5708, unit="rad", ge=-math.pi, le=math.pi)
    flipper_max_angle: float = param(default=1.5708, unit="rad", ge=-math.pi, le=math.pi)
    body_length: float = param(default=0.80, unit="m", gt=0.05, le=5.0)
    body_width: float = param(default=0.60, unit="m", gt=0.05, le=5.0)
    body_height: float = param(default=0.30, unit="m", gt=0.02, le=3.0)
    mass: float = param(default=65.0, unit="kg", gt=0.1, le=5000.0)
    # wiring (six motors in spec order)
    motor_slave: tuple[int, int, int, int, int, int] = param(default=(1, 1, 2, 2, 3, 3), ge=1, le=15)
    motor_channel: tuple[int, int, int, int, int, int] = param(default=(0, 1, 0, 1, 0, 1), ge=0, le=1)
    motor_inverted: tuple[bool, bool, bool, bool, bool, bool] = (False, True, False, True, False, True)
    max_current: tuple[float, float, float, float, float, float] = param(
        default=(20.0, 20.0, 8.0, 8.0, 8.0, 8.0), unit="A", gt=0.0, le=100.0
    )
    slave_ids: tuple[int, ...] = param(default=(1, 2, 3), ge=1, le=15, min_len=1, max_len=15)
    supply_voltage: float = param(default=24.0, unit="V", gt=1.0, le=100.0)
    # serial line
    baudrate: int = param(default=1_000_000, unit="bit/s", ge=1200, le=12_000_000)
    serial_latency: float = param(default=0.0, unit="s", ge=0.0, le=1.0, doc="USB-serial adapter latency")
    # host firmware parameters (the values a reset returns to)
    telemetry_rate: float = param(default=100.0, unit="Hz", ge=1.0, le=1000.0)
    watchdog_timeout: float = param(default=0.10, unit="s", ge=0.005, le=10.0)
    range_stop_distance: float = param(default=0.35, unit="m", ge=0.0, le=10.0)
    max_track_speed: float = param(default=1.0, unit="m/s", ge=0.01, le=5.0)
    max_flipper_speed: float = param(default=1.0, unit="rad/s", ge=0.01, le=20.0)
    slave_report_rate: float = param(default=100.0, unit="Hz", ge=1.0, le=1000.0)
    track_kp: float = param(default=20.0, unit="V/(m/s)", ge=0.0, le=1e4)
    track_ki: float = param(default=150.0, unit="V/m", ge=0.0, le=1e5)
    track_kd: float = param(default=0.0, unit="V/(m/s^2)", ge=0.0, le=1e3)
    flipper_kp: float = param(default=400.0, unit="V/rad", ge=0.0, le=1e5)
    flipper_ki: float = param(default=200.0, unit="V/(rad s)", ge=0.0, le=1e5)
    flipper_kd: float = param(default=5.0, unit="V/(rad/s)", ge=0.0, le=1e3)
    firmware_version: str = param(default="1.0.0-sim", min_len=1, max_len=16)
    slave_host_timeout: float = param(default=0.1, unit="s", gt=0.0, le=10.0, doc="slaves hold without targets")
    slave_status_rate: float = param(default=10.0, unit="Hz", ge=0.1, le=1000.0)
    # sensors
    tilt_noise_std: float = param(default=0.002, unit="rad", ge=0.0, le=0.5)
    range_xyz: tuple[float, float, float] = param(default=(0.40, 0.0, 0.20), unit="m", ge=-5.0, le=5.0)
    range_rpy: tuple[float, float, float] = param(default=(0.0, 0.0, 0.0), unit="rad", ge=-7.0, le=7.0)
    range_min: float = param(default=0.05, unit="m", ge=0.0, le=10.0)
    range_max: float = param(default=8.0, unit="m", gt=0.0, le=100.0)
    range_noise_std: float = param(default=0.01, unit="m", ge=0.0, le=1.0)
    kinect_xyz: tuple[float, float, float] = param(default=(0.30, 0.0, 0.45), unit="m", ge=-5.0, le=5.0)
    # the same mount as configs/tunnelbot.yaml's sensors.kinect (pitched up 12°), which `tunnelbot sim` passes
    kinect_rpy: tuple[float, float, float] = param(default=(-1.3614, 0.0, -1.5708), unit="rad", ge=-7.0, le=7.0)
    # simulation
    physics_rate: float = param(default=1000.0, unit="Hz", ge=100.0, le=10000.0)
    steps_per_tick: int = param(default=10, ge=1, le=100, doc="physics steps per I/O tick")
    realtime_max_lag: float = param(
        default=0.02, unit="s", ge=0.0, le=1.0, doc="real time: catch up at most this much, then let sim time slip"
    )
    contact_period: float = param(default=0.02, unit="s", gt=0.0, le=0.1, doc="vehicle floor-contact solve period")
    ground_truth_rate: float = param(default=100.0, unit="Hz", gt=0.0, le=10000.0)
    start_s: float = param(default=1.0, unit="m", ge=0.0, doc="start position along the tunnel centreline")
    can_channel: str | None = param(default=None, doc="INTERFACE:CHANNEL; a SocketCAN channel is used if it exists")
    can_listen: float = param(
        default=0.25, unit="s", ge=0.0, le=10.0, doc="listen on a named CAN channel before starting: refuse if busy"
    )

    def validate(self, fail) -> None:
        if self.flipper_min_angle >= self.flipper_max_angle:
            fail("flipper_min_angle", f"below flipper_max_angle ({self.flipper_max_angle:g})",
                 f"{self.flipper_min_angle:g}")  # fmt: skip
        pairs = list(zip(self.motor_slave, self.motor_channel, strict=True))
        for i, (sid, ch) in enumerate(pairs):
            if sid not in self.slave_ids:
                fail(f"motor_slave[{i}]", f"one of slave_ids {list(self.slave_ids)}", str(sid))
            if (sid, ch) in pairs[:i]:
                fail(f"motor_channel[{i}]", "a slave channel not used by another motor", f"slave {sid} channel {ch}")
        if self.range_min >= self.range_max:
            fail("range_min", f"below range_max ({self.range_max:g} m)", f"{self.range_min:g} m")
        if self.watchdog_timeout * self.physics_rate < 2:
            fail("watchdog_timeout", "at least two physics steps", f"{self.watchdog_timeout:g} s")

    def checked(self) -> SimConfig:
        """This configuration validated like a YAML file (SchemaError naming the key)."""
        return from_mapping(SimConfig, to_mapping(self), source="simulation config")

    @property
    def metres_per_tick(self) -> float:
        return 2 * math.pi * self.sprocket_radius / (self.encoder_ticks_per_rev * self.track_gear_ratio)

    def host_params(self) -> dict[int, float]:
        P = m.ParamId
        return {
            int(P.TRACK_KP): self.track_kp,
            int(P.TRACK_KI): self.track_ki,
            int(P.TRACK_KD): self.track_kd,
            int(P.FLIPPER_KP): self.flipper_kp,
            int(P.FLIPPER_KI): self.flipper_ki,
            int(P.FLIPPER_KD): self.flipper_kd,
            int(P.WATCHDOG_TIMEOUT): self.watchdog_timeout,
            int(P.TELEMETRY_RATE): self.telemetry_rate,
            int(P.RANGE_STOP_DISTANCE): self.range_stop_distance,
            int(P.MAX_TRACK_SPEED): self.max_track_speed,
            int(P.SLAVE_REPORT_RATE): self.slave_report_rate,
            int(P.MAX_FLIPPER_SPEED): self.max_flipper_speed,
        }


def transform_from_xyz_rpy(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> np.ndarray:
    """4x4 ``T_parent_child`` of a mount given as xyz (m) and roll, pitch, yaw (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    out = np.eye(4)
    out[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    out[:3, 3] = xyz
    return out
