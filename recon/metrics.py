"""Trajectory accuracy: as a surveyor reads it (tied at the start station), and the aligned ATE.

A mine surveyor ties a map to its start station — position and heading — and reads chainage,
gradient and height off it. :func:`survey_errors` measures exactly that: the estimate anchored
at its first pose (yaw and position only: pitch and roll are measured against gravity, see
:func:`anchor_at_start`), its end and worst errors, the height error and the gradient it
implies, the chainage error along the route, and KITTI-style segment errors (Geiger et al.
2012; evo's ``rpe`` over path lengths). An aligned ATE (:func:`compare`) fits a 6-DoF
rotation and translation that rotate a steady drift away; it is kept, named as aligned, for
comparison with published figures (Sturm et al., the TUM RGB-D benchmark).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputDataError
from .trajectory import Trajectory, invert

__all__ = [
    "SEGMENT_LENGTHS",
    "SegmentErrors",
    "SurveyErrors",
    "TrajectoryErrors",
    "anchor_at_start",
    "associate",
    "compare",
    "describe_survey",
    "segment_errors",
    "survey_errors",
    "umeyama",
]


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


#: m: the KITTI-style segment lengths reported (those the route is long enough for)
SEGMENT_LENGTHS = (5.0, 10.0, 25.0, 50.0, 100.0)


def anchor_at_start(est_first: np.ndarray, ref_first: np.ndarray) -> np.ndarray:
    """``T_ref_est`` that ties the estimate to the reference at its first pose, as a surveyor ties a
    map to its start station: the position and the heading (yaw about world z) are set to the
    reference's; pitch and roll are not fitted (the tilt sensor measures them against gravity, so
    rotating them away would hide exactly the gradient error a surveyor reads)."""
    yaw = math.atan2(ref_first[1, 0], ref_first[0, 0]) - math.atan2(est_first[1, 0], est_first[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = ref_first[:3, 3] - T[:3, :3] @ est_first[:3, 3]
    return T


@dataclass(frozen=True, kw_only=True)
class SegmentErrors:
    """KITTI-style relative errors over every stretch of one length (the mean over its pairs)."""

    length_m: float
    pairs: int
    translation_percent: float  # mean |translation error| / length, in %
    rotation_deg_per_100m: float  # mean rotation error / length, in deg per 100 m

    def as_dict(self) -> dict:
        return {"length_m": self.length_m, "pairs": self.pairs, "translation_percent": self.translation_percent,
                "rotation_deg_per_100m": self.rotation_deg_per_100m}  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class SurveyErrors:
    """Errors of an estimate tied to the reference at the start station (m unless named).

    Decomposed along the reference's direction of travel at each pose: ``chainage`` is the
    component along it (a feature's distance from the start read off the map), ``offset`` the
    horizontal one across it, ``height`` the vertical one (world z).
    """

    matched: int
    distance_m: float  # reference path length over the matched poses
    end_error_m: float
    end_error_percent: float | None
    worst_error_m: float
    end_height_error_m: float
    worst_height_error_m: float
    gradient_error_mm_per_m: float  # least-squares slope of the height error against the distance travelled
    end_chainage_error_m: float
    worst_chainage_error_m: float
    end_offset_error_m: float
    segments: tuple[SegmentErrors, ...]
    T_ref_est: np.ndarray

    def segment(self, length_m: float) -> SegmentErrors | None:
        return next((s for s in self.segments if s.length_m == length_m), None)

    def as_dict(self) -> dict:
        return {
            "anchored": "start station (position and heading)",
            "matched": self.matched,
            "distance_m": self.distance_m,
            "end_error_m": self.end_error_m,
            "end_error_percent": self.end_error_percent,
            "worst_error_m": self.worst_error_m,
            "end_height_error_m": self.end_height_error_m,
            "worst_height_error_m": self.worst_height_error_m,
            "gradient_error_mm_per_m": self.gradient_error_mm_per_m,
            "end_chainage_error_m": self.end_chainage_error_m,
            "worst_chainage_error_m": self.worst_chainage_error_m,
            "end_offset_error_m": self.end_offset_error_m,
            "segments": [s.as_dict() for s in self.segments],
        }


def _travel_directions(positions: np.ndarray) -> np.ndarray:
    """Unit horizontal direction of travel at each position (central differences; a standing
    pose takes the direction of the nearest pose that moved)."""
    d = np.gradient(positions[:, :2], axis=0) if len(positions) > 1 else np.zeros((len(positions), 2))
    n = np.linalg.norm(d, axis=1)
    moving = n > 1e-6
    if not moving.any():
        return np.tile([1.0, 0.0], (len(positions), 1))
    idx = np.flatnonzero(moving)
    nearest = idx[np.clip(np.searchsorted(idx, np.arange(len(positions))), 0, len(idx) - 1)]
    return d[nearest] / n[nearest][:, None]


def _batch_inv(T: np.ndarray) -> np.ndarray:
    """Inverses of (N, 4, 4) rigid transforms."""
    out = np.tile(np.eye(4), (len(T), 1, 1))
    Rt = np.swapaxes(T[:, :3, :3], 1, 2)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    return out


def _relative(poses: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``inv(poses[a]) @ poses[b]`` for index arrays ``a``, ``b``."""
    return _batch_inv(poses[a]) @ poses[b]


def segment_errors(
    est_poses: np.ndarray, ref_poses: np.ndarray, lengths=SEGMENT_LENGTHS, *, tolerance: float = 0.1
) -> tuple[SegmentErrors, ...]:
    """KITTI-style errors: for every pose ``i``, the pose ``j`` whose reference path distance from
    ``i`` is nearest each length (within ``tolerance`` x length), and the relative error of the
    estimate's ``i -> j`` motion against the reference's — evo's ``rpe`` with ``delta_unit=m``,
    ``all_pairs`` and pairs from the reference, divided by the length. Lengths the route is too
    short for are left out."""
    pos = ref_poses[:, :3, 3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    out = []
    for L in lengths:
        if s[-1] < L * (1 - tolerance):
            continue
        i = np.arange(len(s) - 1)
        hi = np.clip(np.searchsorted(s, s[i] + L), 1, len(s) - 1)
        lo = np.maximum(hi - 1, i + 1)
        j = np.where(np.abs(s[lo] - s[i] - L) <= np.abs(s[hi] - s[i] - L), lo, hi)
        ok = (j > i) & (np.abs(s[j] - s[i] - L) <= tolerance * L)
        a, b = i[ok], j[ok]
        if len(a) == 0:
            continue
        E = _batch_inv(_relative(ref_poses, a, b)) @ _relative(est_poses, a, b)
        t_err = np.linalg.norm(E[:, :3, 3], axis=1)
        r_err = Rotation.from_matrix(E[:, :3, :3]).magnitude()
        out.append(SegmentErrors(length_m=float(L), pairs=len(a),
                                 translation_percent=100.0 * float(np.mean(t_err)) / L,
                                 rotation_deg_per_100m=math.degrees(float(np.mean(r_err))) * 100.0 / L))  # fmt: skip
    return tuple(out)


def survey_errors(
    est: Trajectory, ref: Trajectory, *, max_dt: float = 0.02, segment_lengths=SEGMENT_LENGTHS
) -> SurveyErrors:
    """What a surveyor reads of ``est`` against ``ref``: tied at the start station (see
    :func:`anchor_at_start`), the end error, the worst error, height and gradient, chainage, and
    the segment errors. Both are ``T_world_base`` in a world with z up."""
    ie, ir = associate(est, ref, max_dt)
    if len(ie) < 2:
        raise InputDataError(
            f"metrics: expected at least 2 estimate poses within {max_dt} s of a reference pose, found {len(ie)}"
        )
    P, Q = est.poses[ie], ref.poses[ir]
    T = anchor_at_start(P[0], Q[0])
    Pa = np.einsum("ij,njk->nik", T, P)
    err = Pa[:, :3, 3] - Q[:, :3, 3]
    norm = np.linalg.norm(err, axis=1)
    u = _travel_directions(Q[:, :3, 3])
    along = err[:, 0] * u[:, 0] + err[:, 1] * u[:, 1]
    across = -err[:, 0] * u[:, 1] + err[:, 1] * u[:, 0]
    height = err[:, 2]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1))])
    dist = float(s[-1])
    ss = float(np.dot(s, s))
    gradient = 1e3 * float(np.dot(s, height)) / ss if ss > 0 else 0.0
    return SurveyErrors(
        matched=len(ie),
        distance_m=dist,
        end_error_m=float(norm[-1]),
        end_error_percent=100.0 * float(norm[-1]) / dist if dist > 0 else None,
        worst_error_m=float(norm.max()),
        end_height_error_m=float(height[-1]),
        worst_height_error_m=float(height[np.argmax(np.abs(height))]),
        gradient_error_mm_per_m=gradient,
        end_chainage_error_m=float(along[-1]),
        worst_chainage_error_m=float(along[np.argmax(np.abs(along))]),
        end_offset_error_m=float(across[-1]),
        segments=segment_errors(Pa, Q, segment_lengths),
        T_ref_est=T,
    )


def describe_survey(survey: dict | None, *, segment_m: float = 10.0) -> str | None:
    """One phrase of a ``survey`` entry (metrics.json) for summaries and the report, e.g.
    ``end 9.7 cm after 19.5 m (0.50 %), height -8.9 cm (-4.6 mm/m), chainage +1.2 cm, worst 10.1 cm``."""
    if not survey:
        return None
    pct = survey.get("end_error_percent")
    text = (
        f"end {100 * survey['end_error_m']:.1f} cm after {survey['distance_m']:.1f} m"
        + ("" if pct is None else f" ({pct:.2f} %)")
        + f", height {100 * survey['end_height_error_m']:+.1f} cm ({survey['gradient_error_mm_per_m']:+.2f} mm/m)"
        + f", chainage {100 * survey['end_chainage_error_m']:+.1f} cm, worst {100 * survey['worst_error_m']:.1f} cm"
    )
    seg = next((s for s in survey.get("segments", []) if s["length_m"] == segment_m), None)
    if seg is not None:
        tr, rot = seg["translation_percent"], seg["rotation_deg_per_100m"]
        text += f"; {segment_m:g} m segments {tr:.2f} %, {rot:.2f} deg/100 m"
    return text
