"""SE(3) helpers, timestamped trajectories, TUM read/write and pose interpolation.

Tangent vectors are ``xi = (v, w)``: translation part first, rotation second, the order
open3d's pose graph uses for its 6x6 information matrices is (w, v) — see
:func:`swap_information` — so every conversion is named instead of done inline.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .errors import InputDataError

__all__ = [
    "TUM_COLUMNS",
    "Trajectory",
    "adjoint",
    "hat",
    "invert",
    "read_tum",
    "read_tum_with_covariance",
    "rotation_angle",
    "se3_exp",
    "se3_log",
    "swap_information",
    "write_tum",
]


def hat(w: np.ndarray) -> np.ndarray:
    """The skew matrix [w]x with hat(w) @ p == cross(w, p)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform without a general matrix inverse."""
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def _v_matrix(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    W = hat(w)
    if th < 1e-8:
        return np.eye(3) + 0.5 * W
    return np.eye(3) + (1 - math.cos(th)) / th**2 * W + (th - math.sin(th)) / th**3 * (W @ W)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 transform of the tangent vector ``xi = (v, w)``."""
    xi = np.asarray(xi, dtype=float)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(xi[3:]).as_matrix()
    T[:3, 3] = _v_matrix(xi[3:]) @ xi[:3]
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """Tangent vector ``(v, w)`` of a 4x4 rigid transform (inverse of :func:`se3_exp`)."""
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    v = np.linalg.solve(_v_matrix(w), T[:3, 3])
    return np.concatenate([v, w])


def rotation_angle(T: np.ndarray) -> float:
    """Angle (rad, 0..pi) of the rotation of a 3x3 rotation or a 4x4 transform."""
    return float(np.arccos(np.clip((np.trace(np.asarray(T)[:3, :3]) - 1) / 2, -1, 1)))


def adjoint(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint for ``(v, w)`` ordering: exp(Ad_T xi) = T exp(xi) T^-1."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = hat(t) @ R
    A[3:, 3:] = R
    return A


def swap_information(M: np.ndarray) -> np.ndarray:
    """Reorder a 6x6 matrix between (v, w) and (w, v) block order (the swap is its own inverse)."""
    P = np.zeros((6, 6))
    P[:3, 3:] = np.eye(3)
    P[3:, :3] = np.eye(3)
    return P @ M @ P.T


@dataclass(frozen=True)
class Trajectory:
    """Timestamped 4x4 poses (``T_world_x``), sorted by time."""

    times: np.ndarray  # (N,) s
    poses: np.ndarray  # (N, 4, 4) float64

    def __post_init__(self) -> None:
        if self.times.ndim != 1 or self.poses.shape != (len(self.times), 4, 4):
            raise InputDataError(
                f"trajectory: expected N timestamps and N 4x4 poses, found {self.times.shape} and {self.poses.shape}"
            )

    def __len__(self) -> int:
        return len(self.times)

    @classmethod
    def from_lists(cls, times, poses) -> Trajectory:
        t = np.asarray(times, dtype=float)
        P = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        order = np.argsort(t, kind="stable")
        return cls(t[order], P[order])

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    def distance(self) -> float:
        """Path length (m) along the positions."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def interpolate(self, t: float | np.ndarray) -> np.ndarray:
        """Pose(s) at time(s) ``t``: slerp rotation, linear translation.

        Asking outside the time span is an :class:`InputDataError` (extrapolating odometry
        silently would hand registration a wrong prior).
        """
        ts = np.atleast_1d(np.asarray(t, dtype=float))
        lo, hi = self.times[0], self.times[-1]
        eps = 1e-6
        if np.any(ts < lo - eps) or np.any(ts > hi + eps):
            bad = ts[(ts < lo - eps) | (ts > hi + eps)][0]
            raise InputDataError(f"trajectory: time {bad:.6f} s is outside the poses' span [{lo:.6f}, {hi:.6f}] s")
        ts = np.clip(ts, lo, hi)
        if len(self) == 1:
            out = np.repeat(self.poses[:1], len(ts), axis=0)
        else:
            # only the samples around the queries: a 100 Hz odometry track asked for one camera
            # frame's pose must not build a Slerp over its whole history on every call
            idx = np.searchsorted(self.times, ts)
            a, b = max(0, int(idx.min()) - 1), min(len(self), int(idx.max()) + 1)
            if b - a < 2:
                a, b = max(0, b - 2), max(2, b)
            times, poses = self.times[a:b], self.poses[a:b]
            slerp = Slerp(times, Rotation.from_matrix(poses[:, :3, :3]))
            out = np.tile(np.eye(4), (len(ts), 1, 1))
            out[:, :3, :3] = slerp(ts).as_matrix()
            for k in range(3):
                out[:, k, 3] = np.interp(ts, times, poses[:, k, 3])
        return out[0] if np.ndim(t) == 0 else out

    def transformed(self, T_left: np.ndarray | None = None, T_right: np.ndarray | None = None) -> Trajectory:
        """``T_left @ pose @ T_right`` for every pose (change of world or of body frame)."""
        P = self.poses
        if T_left is not None:
            P = np.einsum("ij,njk->nik", T_left, P)
        if T_right is not None:
            P = np.einsum("nij,jk->nik", P, T_right)
        return Trajectory(self.times.copy(), P)


def write_tum(path: str | os.PathLike[str], traj: Trajectory) -> None:
    """TUM RGB-D format ``t x y z qx qy qz qw`` (what evo's ``evo_ape tum`` reads)."""
    q = Rotation.from_matrix(traj.poses[:, :3, :3]).as_quat()  # x y z w
    rows = np.column_stack([traj.times, traj.positions, q])
    with open(path, "w", encoding="utf-8") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for r in rows:
            f.write(" ".join(f"{x:.9f}" if i == 0 else f"{x:.7f}" for i, x in enumerate(r)) + "\n")


#: columns of a TUM line: ``t x y z qx qy qz qw``, optionally followed by the pose's covariance
#: (6 variances, or a 6x6 matrix row by row) in (x, y, z, roll, pitch, yaw) order
TUM_COLUMNS = (8, 14, 44)


def read_tum(path: str | os.PathLike[str]) -> Trajectory:
    """Read a TUM trajectory; a malformed line fails naming the file and line."""
    return read_tum_with_covariance(path)[0]


def read_tum_with_covariance(path: str | os.PathLike[str]) -> tuple[Trajectory, np.ndarray | None]:
    """A TUM trajectory and, when its lines carry one (see :data:`TUM_COLUMNS`), each pose's
    cumulative 6x6 covariance (None otherwise).

    Strict, because a user's odometry seeds the registration: times must increase, every value
    must be finite, every line must have the same columns; a bad line fails naming the file, the
    line and what was expected."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        why = getattr(err, "strerror", None) or err
        raise InputDataError(f"{p}: expected a TUM trajectory file, found {why}") from None
    want = "'t x y z qx qy qz qw' (and optionally 6 variances or a 6x6 covariance)"
    rows: list[list[float]] = []
    width = None
    last_t = -math.inf
    for n, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            raise InputDataError(f"{p}: line {n}: expected numbers {want}, found {s[:40]!r}") from None
        if len(vals) not in TUM_COLUMNS:
            raise InputDataError(f"{p}: line {n}: expected 8, 14 or 44 numbers {want}, found {len(vals)}")
        if width is not None and len(vals) != width:
            raise InputDataError(f"{p}: line {n}: expected {width} numbers like the lines before, found {len(vals)}")
        width = len(vals)
        if not all(math.isfinite(v) for v in vals):
            raise InputDataError(f"{p}: line {n}: expected finite numbers, found {s[:60]!r}")
        if vals[0] <= last_t:
            raise InputDataError(
                f"{p}: line {n}: expected times increasing, found {vals[0]:.6f} s after {last_t:.6f} s"
            )
        last_t = vals[0]
        if np.linalg.norm(vals[4:8]) < 1e-9:
            raise InputDataError(f"{p}: line {n}: expected a unit quaternion, found {vals[4:8]}")
        rows.append(vals)
    if not rows:
        raise InputDataError(f"{p}: expected at least one pose line, found none")
    a = np.array(rows)
    q = a[:, 4:8] / np.linalg.norm(a[:, 4:8], axis=1, keepdims=True)
    P = np.tile(np.eye(4), (len(a), 1, 1))
    P[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    P[:, :3, 3] = a[:, 1:4]
    cov = None
    if width == 14:
        if np.any(a[:, 8:] < 0):
            k = int(np.argmax(np.any(a[:, 8:] < 0, axis=1)))
            raise InputDataError(f"{p}: pose {k + 1}: expected variances >= 0, found {a[k, 8:].tolist()}")
        cov = np.zeros((len(a), 6, 6))
        cov[:, range(6), range(6)] = a[:, 8:]
    elif width == 44:
        cov = a[:, 8:].reshape(-1, 6, 6)
    return Trajectory(a[:, 0].copy(), P), cov
