"""Trajectory accuracy: ATE after rigid (Umeyama, no scale) alignment and RPE.

The definitions follow Sturm et al. (TUM RGB-D benchmark) and evo's ``ape``/``rpe``: the
estimate is associated with the reference by timestamp, aligned by the least-squares
rotation + translation, and the translation error's RMSE is the ATE.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputDataError
from .trajectory import Trajectory, invert

__all__ = ["TrajectoryErrors", "associate", "compare", "umeyama"]


def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = False) -> np.ndarray:
    """4x4 ``T`` minimising sum |dst - T src|^2 over rotations and translations (Umeyama 1991)."""
    if len(src) != len(dst) or len(src) < 3:
        raise InputDataError(f"alignment: expected at least 3 matched positions, found {min(len(src), len(dst))}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    C = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(C)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = 1.0
    if with_scale:
        s = float(np.trace(np.diag(D) @ S) / (xs**2).sum(1).mean())
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = mu_d - s * R @ mu_s
    return T


def associate(est: Trajectory, ref: Trajectory, max_dt: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_est, i_ref) of poses whose timestamps match within ``max_dt`` seconds."""
    j = np.searchsorted(ref.times, est.times)
    j = np.clip(j, 1, max(1, len(ref) - 1))
    cand = np.stack([j - 1, np.minimum(j, len(ref) - 1)], 1)
    dt = np.abs(ref.times[cand] - est.times[:, None])
    best = cand[np.arange(len(est)), dt.argmin(1)]
    ok = np.abs(ref.times[best] - est.times) <= max_dt
    return np.nonzero(ok)[0], best[ok]


@dataclass(frozen=True, kw_only=True)
class TrajectoryErrors:
    """Errors of an estimate against a reference (m, rad)."""

    matched: int
    ate_rmse_m: float
    ate_median_m: float
    ate_max_m: float
    rpe_trans_m: float  # RMSE of the per-step relative translation error
    rpe_rot_rad: float  # RMSE of the per-step relative rotation error
    distance_m: float  # reference path length over the matched poses
    T_ref_est: np.ndarray  # the alignment applied

    def as_dict(self) -> dict:
        return {
            "matched": self.matched,
            "ate_rmse_m": self.ate_rmse_m,
            "ate_median_m": self.ate_median_m,
            "ate_max_m": self.ate_max_m,
            "rpe_trans_m": self.rpe_trans_m,
            "rpe_rot_rad": self.rpe_rot_rad,
            "distance_m": self.distance_m,
            "ate_percent_of_distance": 100.0 * self.ate_rmse_m / self.distance_m if self.distance_m > 0 else None,
        }


def compare(est: Trajectory, ref: Trajectory, *, max_dt: float = 0.02, align: bool = True) -> TrajectoryErrors:
    """ATE (after rigid alignment unless ``align=False``) and frame-to-frame RPE."""
    ie, ir = associate(est, ref, max_dt)
    if len(ie) < 3:
        raise InputDataError(
            f"metrics: expected at least 3 estimate poses within {max_dt} s of a reference pose, found {len(ie)}"
        )
    P, Q = est.poses[ie], ref.poses[ir]
    T = umeyama(P[:, :3, 3], Q[:, :3, 3]) if align else np.eye(4)
    aligned = P[:, :3, 3] @ T[:3, :3].T + T[:3, 3]
    err = np.linalg.norm(aligned - Q[:, :3, 3], axis=1)
    dt_err, dr_err = [], []
    for k in range(len(ie) - 1):
        d_est = invert(P[k]) @ P[k + 1]
        d_ref = invert(Q[k]) @ Q[k + 1]
        E = invert(d_ref) @ d_est
        dt_err.append(np.linalg.norm(E[:3, 3]))
        # via scipy's projection onto SO(3): arccos of the trace is blind to ~1e-4 non-orthonormality
        dr_err.append(Rotation.from_matrix(E[:3, :3]).magnitude())
    dist = float(np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1).sum())
    return TrajectoryErrors(
        matched=len(ie),
        ate_rmse_m=float(np.sqrt(np.mean(err**2))),
        ate_median_m=float(np.median(err)),
        ate_max_m=float(err.max()),
        rpe_trans_m=float(np.sqrt(np.mean(np.square(dt_err)))) if dt_err else 0.0,
        rpe_rot_rad=float(np.sqrt(np.mean(np.square(dr_err)))) if dr_err else 0.0,
        distance_m=dist,
        T_ref_est=T,
    )
