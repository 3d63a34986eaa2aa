"""Motion priors for registration: wheel odometry, constant velocity, or none.

A prior says where the body moved between two frames and how sure it is: a body-frame
increment ``T_prev_cur`` with a 6x6 covariance in ``(v, w)`` order. Registration uses the
increment as its initial guess and the covariance as a Gaussian factor, so the geometry
decides where it constrains the motion and the prior where it does not.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputDataError
from .trajectory import Trajectory, invert, rotation_angle, se3_exp, se3_log

__all__ = [
    "PIVOT",
    "ConstantVelocityConfig",
    "ConstantVelocityPrior",
    "MotionPrior",
    "NoPrior",
    "OdometryNoise",
    "OdometryPrior",
    "PriorIncrement",
    "PriorKind",
    "SlipCalibration",
]

PriorKind = Literal["auto", "odometry", "constant-velocity", "none"]
"""``auto``: the wheel odometry when the input carries it, else constant velocity."""


@dataclass(frozen=True)
class PriorIncrement:
    """A predicted body-frame motion and its covariance (None: no information, guess only)."""

    T: np.ndarray  # 4x4, T_prev_cur
    covariance: np.ndarray | None  # 6x6 (v, w)
    #: absolute attitude at t_cur in the world frame (odometry whose roll/pitch come from a tilt sensor):
    #: gravity is observable, so roll and pitch need not drift with the registration
    T_world_abs: np.ndarray | None = None
    tilt_sigma: float | None = None  # rad

    def information(self) -> np.ndarray:
        if self.covariance is None:
            return np.zeros((6, 6))
        return np.linalg.inv(self.covariance)


class MotionPrior(Protocol):
    """Anything that predicts the body motion between two frame times; every method the pipeline calls."""

    kind: str

    def increment(self, t_prev: float, t_cur: float, last_increment: np.ndarray | None, last_dt: float | None):
        """The :class:`PriorIncrement` from ``t_prev`` to ``t_cur``."""
        ...

    def raw_increment(self, t_prev: float, t_cur: float) -> np.ndarray | None:
        """The motion the source itself measured (uncalibrated ``T_prev_cur``), None for a prior that
        measures nothing (it predicts from the registration's own past)."""
        ...

    def observe(self, t_prev: float, t_cur: float, T_estimated: np.ndarray, information_icp: np.ndarray) -> None:
        """One registered increment and the geometry's information on it: a prior may learn from it."""
        ...


#: rad: an increment that turns more than this is a pivot on the spot; the yaw scale learned on the
#: roadway's curves is neither applied to it nor learned from it (skid-steer slip depends on the turn rate)
PIVOT = 0.5


@dataclass(frozen=True, kw_only=True)
class OdometryNoise:
    """Wheel-odometry error model per increment: grows with distance and with turning.

    Tracks slip mostly along the direction of travel, and skid-steering makes the yaw rate
    the least trustworthy; roll and pitch come from the chassis' contact with the floor.
    """

    along: float = field(default=0.05, metadata={"ge": 0.0, "le": 1.0, "doc": "std per metre travelled (slip)"})
    lateral: float = field(default=0.02, metadata={"ge": 0.0, "le": 1.0, "doc": "std per metre travelled"})
    vertical: float = field(default=0.02, metadata={"ge": 0.0, "le": 1.0, "doc": "std per metre travelled"})
    tilt_per_m: float = field(default=0.01, metadata={"unit": "rad/m", "ge": 0.0, "le": 1.0})
    yaw_per_rad: float = field(default=0.10, metadata={"ge": 0.0, "le": 2.0, "doc": "yaw std per radian turned"})
    yaw_per_m: float = field(default=0.02, metadata={"unit": "rad/m", "ge": 0.0, "le": 1.0})
    trans_per_rad: float = field(
        default=0.02,
        metadata={"unit": "m/rad", "ge": 0.0, "le": 1.0, "doc": "horizontal std per radian turned (a pivot scrubs)"},
    )
    floor_trans: float = field(default=0.002, metadata={"unit": "m", "gt": 0.0, "le": 1.0})
    floor_rot: float = field(default=0.002, metadata={"unit": "rad", "gt": 0.0, "le": 1.0})
    tilt_sigma: float = field(
        default=0.01,
        metadata={"unit": "rad", "ge": 0.0, "le": 1.0, "doc": "absolute roll/pitch std of the odometry (0 = unused)"},
    )

    def covariance(self, T_inc: np.ndarray) -> np.ndarray:
        xi = se3_log(T_inc)
        d = float(np.linalg.norm(xi[:3]))
        th = float(np.linalg.norm(xi[3:]))
        std = np.array(
            [
                self.floor_trans + self.along * d + self.trans_per_rad * th,
                self.floor_trans + self.lateral * d + self.trans_per_rad * th,
                self.floor_trans + self.vertical * d,
                self.floor_rot + self.tilt_per_m * d,
                self.floor_rot + self.tilt_per_m * d,
                self.floor_rot + self.yaw_per_rad * th + self.yaw_per_m * d,
            ]
        )
        return np.diag(std**2)


@dataclass(frozen=True, kw_only=True)
class SlipCalibration:
    """Online calibration of the odometry against ICP where the geometry constrains the motion.

    Tracks slip, so the encoders' travel exceeds the ground travel by a few percent, and a
    skid-steer on a soft floor turns at a fraction of the rate its effective gauge predicts.
    Two scalar Kalman states learn the ratios ``scale = true travel / odometry travel`` and
    ``yaw_scale = true turn / odometry turn`` from frames whose ICP information pins them down.
    """

    enabled: bool = True
    scale_sigma: float = field(default=0.10, metadata={"ge": 0.0, "le": 1.0, "doc": "initial std of the scale"})
    scale_walk: float = field(
        default=0.003, metadata={"unit": "1/sqrt(m)", "ge": 0.0, "le": 1.0, "doc": "scale random walk per metre"}
    )
    yaw_scale_sigma: float = field(default=0.5, metadata={"ge": 0.0, "le": 2.0, "doc": "initial std of the yaw scale"})
    yaw_scale_walk: float = field(
        default=0.05, metadata={"unit": "1/sqrt(rad)", "ge": 0.0, "le": 2.0, "doc": "per radian the odometry turns"}
    )
    gate_sigma: float = field(
        default=4.0, metadata={"gt": 0.0, "doc": "an innovation beyond this inflates the state instead of pulling it"}
    )
    min_scale: float = field(default=0.5, metadata={"gt": 0.0, "le": 1.0})
    max_scale: float = field(default=1.5, metadata={"ge": 1.0})


class _ScalarKalman:
    """``z = x h + noise``: a ratio between two measured increments, with a random walk."""

    def __init__(self, sigma: float, lo: float, hi: float, gate: float):
        self.x, self.P, self.lo, self.hi, self.gate = 1.0, sigma**2, lo, hi, gate
        self.P0 = sigma**2
        self.updates = 0

    def update(self, z: float, h: float, R: float) -> None:
        S = h * h * self.P + R
        y = z - self.x * h
        widen = 0.0
        if y * y > self.gate**2 * S:
            # inconsistent: the state is wrong or the frame is. Weight this frame down (Huber: it moves the
            # state by at most ~gate sigma) and widen the state after it, so consistent frames re-converge fast
            R = max(R, 1e-30) * y * y / (self.gate**2 * S)
            S = h * h * self.P + R
            widen = min((y / h) ** 2 / self.gate**2, self.P0)
        K = self.P * h / S
        self.x = min(self.hi, max(self.lo, self.x + K * y))
        self.P = self.P * (1.0 - K * h) + widen
        self.updates += 1


class OdometryPrior:
    """Increments of a timestamped odometry trajectory ``T_odom_base``, interpolated at frame times.

    ``covariances`` (N, 6, 6), when the source recorded them, are cumulative pose
    covariances; the increment's covariance is then their growth between the two times
    (clipped to the model's floor). Without them the :class:`OdometryNoise` model is used.

    Slip calibration (:class:`SlipCalibration`, on by default). After each registration the
    pipeline calls :meth:`observe` with the estimated increment and the ICP's own information.
    In a frame whose geometry constrains the along-track direction, the ICP marginal variance
    of ``v_x`` is small and the ratio estimated-travel / odometry-travel is a good measurement
    of the slip; in a featureless frame that variance is huge and the state does not move (an
    information-weighted update, not a switch). The prior then hands out the odometry
    increment with its translation multiplied by ``scale`` and its body-z rotation by
    ``yaw_scale``, and its covariance grows by what the two states do not know:
    ``(d * sigma_scale)^2`` along track and ``(theta_z * sigma_yaw_scale)^2`` in yaw. So in the
    featureless span the along-axis motion is slip-corrected odometry; the yaw of an odometry
    that over-turns on a soft floor is trusted only once ICP has confirmed its scale, and a
    yaw innovation beyond ``gate_sigma`` (a prior inconsistent with ICP in a constrained frame)
    widens the state instead of being followed.
    """

    kind = "odometry"

    def __init__(
        self,
        odometry: Trajectory,
        noise: OdometryNoise = OdometryNoise(),
        covariances=None,
        calibration: SlipCalibration | None = SlipCalibration(),
        *,
        gravity: bool = True,
    ):
        """``gravity``: the odometry's roll and pitch are measured against gravity (a tilt sensor, as the
        robot's are), so the registration may hold its attitude to them; a user's odometry from a
        dataset need not be, and its attitude then only seeds the increments."""
        if len(odometry) < 2:
            raise InputDataError(f"odometry prior: expected at least 2 timestamped poses, found {len(odometry)}")
        self.odometry = odometry
        self.gravity = gravity
        self.noise = noise
        self.covariances = None if covariances is None else np.asarray(covariances, dtype=float)
        if self.covariances is not None and self.covariances.shape != (len(odometry), 6, 6):
            raise InputDataError(
                f"odometry prior: expected {len(odometry)} 6x6 covariances, found shape {self.covariances.shape}"
            )
        c = calibration if calibration is not None and calibration.enabled else None
        self.calibration = c
        self.scale = None if c is None else _ScalarKalman(c.scale_sigma, c.min_scale, c.max_scale, c.gate_sigma)
        self.yaw_scale = None if c is None else _ScalarKalman(c.yaw_scale_sigma, 0.0, 2.0, c.gate_sigma)
        self._raw: dict[tuple[float, float], np.ndarray] = {}

    def _at(self, t: float) -> np.ndarray:
        """The odometry pose at ``t`` from its two bracketing samples (100 Hz odometry holds tens of
        thousands of poses: interpolating over all of them costs ~50 ms a call)."""
        times = self.odometry.times
        i = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1))
        if times[0] - 1e-6 <= t <= times[-1] + 1e-6:
            return Trajectory(times[i - 1 : i + 1], self.odometry.poses[i - 1 : i + 1]).interpolate(t)
        return self.odometry.interpolate(t)  # outside the span: its one-line error

    def raw_increment(self, t_prev: float, t_cur: float) -> np.ndarray:
        """The odometry's own ``T_prev_cur`` (uncalibrated)."""
        return invert(self._at(t_prev)) @ self._at(t_cur)

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        T = self.raw_increment(t_prev, t_cur)
        cov = self.noise.covariance(T)
        if self.covariances is not None:
            flat = self.covariances.reshape(len(self.odometry), -1).T
            ca = np.array([np.interp(t_prev, self.odometry.times, c) for c in flat])
            cb = np.array([np.interp(t_cur, self.odometry.times, c) for c in flat])
            grow = np.diag((cb - ca).reshape(6, 6))
            cov = np.diag(np.maximum(grow, np.diag(self.noise.covariance(np.eye(4)))))
            if rotation_angle(T) > PIVOT:  # a pivot: the robot's own model undersells its slip
                cov = np.maximum(cov, self.noise.covariance(T))
        if self.scale is not None and self.yaw_scale is not None:
            self._raw = {(t_prev, t_cur): T}
            xi = se3_log(T)
            d, th = float(np.linalg.norm(xi[:3])), float(xi[5])
            rot = Rotation.from_matrix(T[:3, :3]).as_rotvec()
            if abs(rot[2]) <= PIVOT:  # a pivot's slip is not a curve's, and its angle wraps at pi: left raw
                rot[2] *= self.yaw_scale.x
            Tc = np.eye(4)
            Tc[:3, :3] = Rotation.from_rotvec(rot).as_matrix()
            Tc[:3, 3] = T[:3, 3] * self.scale.x
            # the odometry's own noise is on its (scaled) travel; add what the states do not know
            cov = cov.copy()
            cov[0, 0] = cov[0, 0] * self.scale.x**2 + d**2 * self.scale.P
            cov[5, 5] = cov[5, 5] * max(self.yaw_scale.x, 0.1) ** 2 + th**2 * self.yaw_scale.P
            T = Tc
        tilt = (self.noise.tilt_sigma or None) if self.gravity else None
        Tb = self._at(t_cur) if tilt else None
        return PriorIncrement(T, cov, T_world_abs=Tb, tilt_sigma=tilt)

    def observe(self, t_prev: float, t_cur: float, T_estimated: np.ndarray, information_icp: np.ndarray) -> None:
        """Learn the slip from one registered increment (body frame) and the ICP information at it."""
        if self.scale is None or self.yaw_scale is None or self.calibration is None:
            return
        T_raw = self._raw.get((t_prev, t_cur))
        if T_raw is None:
            T_raw = self.raw_increment(t_prev, t_cur)
        L = np.asarray(information_icp, dtype=float)
        if not np.any(L):
            return
        cov = np.linalg.inv(L + 1e-9 * max(np.trace(L), 1e-9) * np.eye(6) + np.eye(6) * 1e-6)
        c = self.calibration
        d_raw = float(T_raw[0, 3])
        if abs(d_raw) > 1e-4:
            self.scale.P += c.scale_walk**2 * abs(d_raw)
            self.scale.update(float(T_estimated[0, 3]), d_raw, float(cov[0, 0]))
        th_raw = float(Rotation.from_matrix(T_raw[:3, :3]).as_rotvec()[2])
        if 1e-4 < abs(th_raw) <= PIVOT:
            self.yaw_scale.P += c.yaw_scale_walk**2 * abs(th_raw)
            self.yaw_scale.update(float(Rotation.from_matrix(T_estimated[:3, :3]).as_rotvec()[2]), th_raw,
                                  float(cov[5, 5]))  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class ConstantVelocityConfig:
    """How far the motion may depart from the last velocity in one frame (std at 30 Hz)."""

    sigma_trans: float = field(default=0.03, metadata={"unit": "m", "gt": 0.0, "le": 10.0})
    sigma_rot: float = field(default=0.03, metadata={"unit": "rad", "gt": 0.0, "le": 3.2})
    nominal_dt: float = field(default=1 / 30, metadata={"unit": "s", "gt": 0.0})


class ConstantVelocityPrior:
    """KISS-ICP's prior: the last estimated increment repeated (scaled to the time step)."""

    kind = "constant-velocity"

    def __init__(self, config: ConstantVelocityConfig = ConstantVelocityConfig()):
        self.config = config

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        dt = max(t_cur - t_prev, 1e-6)
        if last_increment is None or not last_dt:
            T = np.eye(4)
        else:
            T = se3_exp(se3_log(last_increment) * (dt / last_dt))
        k = max(dt / self.config.nominal_dt, 1e-3)
        std = np.r_[[self.config.sigma_trans * k] * 3, [self.config.sigma_rot * k] * 3]
        return PriorIncrement(T, np.diag(std**2))

    def raw_increment(self, t_prev: float, t_cur: float) -> None:
        return None  # it measures nothing: it repeats the registration's last increment

    def observe(self, t_prev, t_cur, T_estimated, information_icp) -> None:
        return None  # the next increment() is given the registered one


class NoPrior:
    """No motion information: start from the last pose and let the geometry decide alone."""

    kind = "none"

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        return PriorIncrement(np.eye(4), None)

    def raw_increment(self, t_prev: float, t_cur: float) -> None:
        return None

    def observe(self, t_prev, t_cur, T_estimated, information_icp) -> None:
        return None
