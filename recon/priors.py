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

from .errors import InputDataError
from .trajectory import Trajectory, invert, se3_exp, se3_log

__all__ = [
    "ConstantVelocityConfig",
    "ConstantVelocityPrior",
    "MotionPrior",
    "NoPrior",
    "OdometryNoise",
    "OdometryPrior",
    "PriorIncrement",
    "PriorKind",
]

PriorKind = Literal["odometry", "constant-velocity", "none"]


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
    """Anything that predicts the body motion between two frame times."""

    kind: str

    def increment(self, t_prev: float, t_cur: float, last_increment: np.ndarray | None, last_dt: float | None):
        """The :class:`PriorIncrement` from ``t_prev`` to ``t_cur``."""
        ...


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
                self.floor_trans + self.along * d,
                self.floor_trans + self.lateral * d,
                self.floor_trans + self.vertical * d,
                self.floor_rot + self.tilt_per_m * d,
                self.floor_rot + self.tilt_per_m * d,
                self.floor_rot + self.yaw_per_rad * th + self.yaw_per_m * d,
            ]
        )
        return np.diag(std**2)


class OdometryPrior:
    """Increments of a timestamped odometry trajectory ``T_odom_base``, interpolated at frame times.

    ``covariances`` (N, 6, 6), when the source recorded them, are cumulative pose
    covariances; the increment's covariance is then their growth between the two times
    (clipped to the model's floor). Without them the :class:`OdometryNoise` model is used.
    """

    kind = "odometry"

    def __init__(self, odometry: Trajectory, noise: OdometryNoise = OdometryNoise(), covariances=None):
        if len(odometry) < 2:
            raise InputDataError(f"odometry prior: expected at least 2 timestamped poses, found {len(odometry)}")
        self.odometry = odometry
        self.noise = noise
        self.covariances = None if covariances is None else np.asarray(covariances, dtype=float)
        if self.covariances is not None and self.covariances.shape != (len(odometry), 6, 6):
            raise InputDataError(
                f"odometry prior: expected {len(odometry)} 6x6 covariances, found shape {self.covariances.shape}"
            )

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        Ta, Tb = self.odometry.interpolate(t_prev), self.odometry.interpolate(t_cur)
        T = invert(Ta) @ Tb
        cov = self.noise.covariance(T)
        if self.covariances is not None:
            flat = self.covariances.reshape(len(self.odometry), -1).T
            ca = np.array([np.interp(t_prev, self.odometry.times, c) for c in flat])
            cb = np.array([np.interp(t_cur, self.odometry.times, c) for c in flat])
            grow = np.diag((cb - ca).reshape(6, 6))
            cov = np.diag(np.maximum(grow, np.diag(self.noise.covariance(np.eye(4)))))
        tilt = self.noise.tilt_sigma or None
        return PriorIncrement(T, cov, T_world_abs=Tb if tilt else None, tilt_sigma=tilt)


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


class NoPrior:
    """No motion information: start from the last pose and let the geometry decide alone."""

    kind = "none"

    def increment(self, t_prev, t_cur, last_increment=None, last_dt=None) -> PriorIncrement:
        return PriorIncrement(np.eye(4), None)
