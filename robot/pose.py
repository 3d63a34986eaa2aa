"""Odometry poses as values: one pose, the rotation between two, a pose between two and just past one.

Shared by the odometry's history (:meth:`~robot.odometry.Odometry.pose_at`) and the capture's
track of received poses (:class:`~robot.recorder.PoseTrack`), so a frame's pose is interpolated
one way wherever it is asked for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import RobotError

__all__ = ["Pose", "PoseUnavailableError", "extrapolate_pose", "interpolate_pose", "interpolate_rotation"]

#: |q_a . q_b| above which two rotations (within ~3.6 degrees) are interpolated linearly
#: (normalised), not by slerp; consecutive odometry samples always are
NLERP_DOT = 0.9995


class PoseUnavailableError(RobotError):
    """No pose can be given at the requested time (before the first sample, or too far ahead)."""


def interpolate_rotation(R_a: np.ndarray, R_b: np.ndarray, u: float) -> np.ndarray:
    """The 3x3 rotation a fraction ``u`` of the shortest way from ``R_a`` to ``R_b``.

    Slerp, except between rotations within ~3.6 degrees of each other: there the quaternions are
    interpolated linearly and normalised (within 1e-6 rad of slerp), as the odometry always did,
    so the recorded poses do not change.
    """
    a, b = Rotation.from_matrix(R_a), Rotation.from_matrix(R_b)
    qa, qb = a.as_quat(), b.as_quat()
    dot = float(np.dot(qa, qb))
    if abs(dot) > NLERP_DOT:
        qb = qb if dot >= 0 else -qb  # the shorter way round
        return Rotation.from_quat(qa + u * (qb - qa)).as_matrix()
    return (a * Rotation.from_rotvec(u * (a.inv() * b).as_rotvec())).as_matrix()


@dataclass(frozen=True, kw_only=True)
class Pose:
    """One odometry pose; ``t_ns`` is host monotonic ns (see :class:`BoardClock`)."""

    t_ns: int
    T_world_base: np.ndarray
    covariance: np.ndarray  # 6x6 over (x, y, z, roll, pitch, yaw)
    distance: float = 0.0  # m travelled along the path so far
    board_time_us: int | None = None
    v: float = 0.0  # m/s, forward
    omega: float = 0.0  # rad/s, body yaw rate
    extrapolated: bool = False

    @property
    def position(self) -> np.ndarray:
        return self.T_world_base[:3, 3]

    @property
    def yaw(self) -> float:
        R = self.T_world_base
        return math.atan2(R[1, 0], R[0, 0])

    @property
    def pitch(self) -> float:
        return -math.asin(max(-1.0, min(1.0, self.T_world_base[2, 0])))

    @property
    def roll(self) -> float:
        R = self.T_world_base
        return math.atan2(R[2, 1], R[2, 2])


def interpolate_pose(a: Pose, b: Pose, u: float, t_ns: int) -> Pose:
    """The pose a fraction ``u`` of the way from ``a`` to ``b``, stamped ``t_ns``: rotation as
    :func:`interpolate_rotation`, the rest linear."""
    T = np.eye(4)
    T[:3, :3] = interpolate_rotation(a.T_world_base[:3, :3], b.T_world_base[:3, :3], u)
    T[:3, 3] = (1 - u) * a.T_world_base[:3, 3] + u * b.T_world_base[:3, 3]
    bt = None
    if a.board_time_us is not None and b.board_time_us is not None:
        bt = round(a.board_time_us + u * (b.board_time_us - a.board_time_us))
    return Pose(
        t_ns=t_ns,
        T_world_base=T,
        covariance=(1 - u) * a.covariance + u * b.covariance,
        distance=(1 - u) * a.distance + u * b.distance,
        board_time_us=bt,
        v=(1 - u) * a.v + u * b.v,
        omega=(1 - u) * a.omega + u * b.omega,
    )


def extrapolate_pose(last: Pose, dt: float, t_ns: int) -> Pose:
    """``last`` carried on ``dt`` s at its own twist (forward speed and yaw rate), stamped ``t_ns``."""
    R = last.T_world_base[:3, :3]
    dyaw = last.omega * dt
    c, s = math.cos(dyaw), math.sin(dyaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R @ Rz
    T[:3, 3] = last.T_world_base[:3, 3] + R[:, 0] * last.v * dt
    return Pose(
        t_ns=t_ns,
        T_world_base=T,
        covariance=last.covariance,
        distance=last.distance + abs(last.v) * dt,
        board_time_us=None if last.board_time_us is None else last.board_time_us + round(dt * 1e6),
        v=last.v,
        omega=last.omega,
        extrapolated=True,
    )
