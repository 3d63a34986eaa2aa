"""Point-to-plane ICP against a local map, fused with a motion prior by information.

One Gauss-Newton problem holds both: the ICP residuals ``n . (T p - m)`` with a
Geman-McClure kernel, and the prior as a 6-DoF Gaussian factor on the body-frame
increment. Where the geometry constrains a direction, its information (thousands of
residuals) dominates; where it does not (along a smooth tunnel), the Hessian is near zero
there and the prior's information decides — no switch, no threshold in the estimator. The
degeneracy report only says which case happened. A result the prior finds implausible
(Mahalanobis distance beyond a chi-square gate) is thrown out in favour of the prior.

After a pivot on the spot (the prior's yaw std beyond ``yaw_search_sigma``) the yaw is first
searched by overlap with the map, since a few degrees of wheel error put far walls outside
ICP's match distance. The local map keeps everything near the robot and matches against the
part around where the camera looks, so a look-back finds what the forward frames mapped.

The perturbation is on the right, ``T <- T exp(xi)``, so the Hessian, the covariance and the
degeneracy directions are all in the body frame: ``v_x`` is "along the robot".
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .degeneracy import DegeneracyConfig, DegeneracyReport, analyse
from .pointcloud import Cloud, voxel_downsample
from .priors import PriorIncrement
from .trajectory import hat, invert, se3_exp, se3_log

__all__ = ["LocalMap", "RegistrationConfig", "RegistrationResult", "register"]

_OFF = 1 << 20


@dataclass(frozen=True, kw_only=True)
class RegistrationConfig:
    """Registration and local-map parameters (metres, radians)."""

    source_voxel: float = field(default=0.04, metadata={"unit": "m", "gt": 0.0, "le": 2.0})
    max_source_points: int = field(default=1500, metadata={"ge": 50, "le": 200000})
    map_voxel: float = field(default=0.02, metadata={"unit": "m", "gt": 0.0, "le": 2.0})
    max_correspondence: float = field(
        default=0.10, metadata={"unit": "m", "gt": 0.0, "doc": "first-iteration match distance"}
    )
    final_correspondence: float = field(
        default=0.03, metadata={"unit": "m", "gt": 0.0, "doc": "match distance it shrinks to"}
    )
    kernel: float = field(
        default=0.01, metadata={"unit": "m", "gt": 0.0, "doc": "Geman-McClure scale at the final match distance"}
    )
    max_iterations: int = field(default=10, metadata={"ge": 1, "le": 200})
    convergence: float = field(
        default=5e-4,
        metadata={"unit": "m", "gt": 0.0, "doc": "stop when the step (translation + range x rotation) is below"},
    )
    icp_sigma: float = field(default=0.01, metadata={"unit": "m", "gt": 0.0, "doc": "point-to-plane residual std"})
    information_scale: float = field(
        default=0.02,
        metadata={"gt": 0.0, "le": 1.0, "doc": "ICP information discount for correlated residuals (1 = independent)"},
    )
    gate_chi2: float = field(
        default=50.0, metadata={"ge": 0.0, "doc": "reject ICP when its Mahalanobis^2 to the prior exceeds; 0 = off"}
    )
    min_correspondences: int = field(default=60, metadata={"ge": 6})
    keyframe_distance: float = field(default=0.08, metadata={"unit": "m", "ge": 0.0})
    keyframe_angle: float = field(default=0.10, metadata={"unit": "rad", "ge": 0.0})
    map_radius: float = field(default=5.0, metadata={"unit": "m", "gt": 0.0, "doc": "map kept around the robot"})
    max_map_points: int = field(
        default=120000,
        metadata={"ge": 1000, "le": 10000000, "doc": "matched against: the nearest to the focus (bounds the k-d tree)"},
    )
    map_store_points: int = field(
        default=120000,
        metadata={"ge": 1000, "le": 10000000, "doc": "kept, the nearest to the robot (more: a look-back finds more)"},
    )
    map_focus: float = field(
        default=2.0, metadata={"unit": "m", "ge": 0.0, "le": 50.0, "doc": "the focus: this far along the camera's view"}
    )
    yaw_search_sigma: float = field(
        default=0.05,
        metadata={"unit": "rad", "ge": 0.0, "le": 3.2, "doc": "search the yaw if the prior std exceeds; 0: off"},
    )
    yaw_search_range: float = field(
        default=0.35, metadata={"unit": "rad", "gt": 0.0, "le": 3.2, "doc": "at most this either side of the prior"}
    )
    overlap_sigma: float = field(
        default=0.04, metadata={"unit": "m", "gt": 0.0, "doc": "the yaw search scores overlap with a kernel this wide"}
    )
    overlap_reach: float = field(
        default=0.15, metadata={"unit": "m", "gt": 0.0, "doc": "and counts map points within this"}
    )
    look_back_reach: float = field(
        default=0.5, metadata={"unit": "m", "gt": 0.0, "doc": "pivoted away this near the last keyframe: a look-back"}
    )
    degeneracy: DegeneracyConfig = field(default_factory=DegeneracyConfig)


@dataclass(frozen=True, kw_only=True)
class RegistrationResult:
    """The fused pose of one frame and what went into it."""

    T_world_base: np.ndarray
    covariance: np.ndarray  # 6x6 (v, w) body frame, of the increment from the previous frame
    information_icp: np.ndarray  # 6x6, scaled ICP information at the solution
    degeneracy: DegeneracyReport | None
    correspondences: int
    iterations: int
    rmse: float  # m, point-to-plane residual of the inliers
    gated: bool  # ICP rejected, prior used
    mahalanobis2: float
    seconds: float
    yaw_searched: bool = False  # the prior's yaw was too loose (a pivot): searched before ICP


class LocalMap:
    """World-frame points with normals on a voxel grid (first point per voxel kept), near the robot.

    Keeping the first point makes the map an anchor: new keyframes only fill empty voxels,
    so the registration drifts against old geometry rather than its own recent estimates.

    Two sets: the ``store_points`` within ``radius`` nearest the robot are kept, and ICP matches
    against the ``max_points`` of them nearest a *focus*, the point the camera looks at
    (:meth:`focus_on`). WHY: a robot that pivots to look back sees what its forward frames saw
    minutes ago; a map cut to the points nearest the robot has dropped much of that. By default
    both are equal (the store is what is matched): keeping more also keeps the first, far (noisy)
    sightings of what lies ahead in their voxels, which cost forward-only runs ~1 mm of ATE and
    moved pile volumes by up to 6 % in our demo runs.
    """

    def __init__(self, voxel: float, radius: float, max_points: int = 120000, store_points: int | None = None):
        self.voxel = voxel
        self.radius = radius
        self.max_points = max_points
        self.store_points = max_points if store_points is None else max(store_points, max_points)
        self.points = np.zeros((0, 3))  # the matched set (the k-d tree's points)
        self.normals = np.zeros((0, 3))
        self.tree: cKDTree | None = None
        self.focus: np.ndarray | None = None
        self._points = np.zeros((0, 3))  # everything kept
        self._normals = np.zeros((0, 3))
        self._keys = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def stored(self) -> int:
        """Points kept (matched or not)."""
        return len(self._points)

    def _voxel_keys(self, P: np.ndarray) -> np.ndarray:
        k = np.floor(P / self.voxel).astype(np.int64) + _OFF
        return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]

    def add(self, cloud_world: Cloud, centre: np.ndarray, focus: np.ndarray | None = None) -> None:
        """Add a keyframe's cloud; keep what lies within ``radius`` of ``centre`` (the robot)."""
        P, idx = voxel_downsample(cloud_world.points, self.voxel, return_index=True)
        N = cloud_world.normals[idx]
        keys = self._voxel_keys(P)
        new = ~np.isin(keys, self._keys)
        pts = np.concatenate([self._points, P[new]])
        nrm = np.concatenate([self._normals, N[new]])
        ks = np.concatenate([self._keys, keys[new]])
        dist = np.linalg.norm(pts - centre, axis=1)
        keep = dist < self.radius
        if keep.sum() > self.store_points:
            keep = np.zeros(len(pts), dtype=bool)
            keep[np.argpartition(dist, self.store_points)[: self.store_points]] = True
        self._points, self._normals, self._keys = pts[keep], nrm[keep], ks[keep]
        self._select(np.asarray(centre if focus is None else focus, dtype=float))

    def focus_on(self, point: np.ndarray, refocus: float = 0.5) -> None:
        """Match against the points nearest ``point`` from now on (re-selected when it moved > ``refocus``)."""
        point = np.asarray(point, dtype=float)
        if len(self._points) <= self.max_points:  # everything is matched already: no tree to rebuild
            self.focus = point
        elif self.focus is None or np.linalg.norm(point - self.focus) > refocus:
            self._select(point)

    def _select(self, focus: np.ndarray) -> None:
        self.focus = focus.copy()
        P, N = self._points, self._normals
        if len(P) > self.max_points:
            near = np.argpartition(np.linalg.norm(P - focus, axis=1), self.max_points)[: self.max_points]
            P, N = P[near], N[near]
        self.points, self.normals = P, N
        self.tree = cKDTree(P) if len(P) else None


def _tilt_factor(T: np.ndarray, prior: PriorIncrement) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton terms of an absolute roll/pitch measurement (gravity seen in the body frame).

    Residual: the estimated minus the measured gravity direction in the body frame,
    ``R^T z - R_abs^T z``; under ``R <- R exp(w)`` it moves by ``hat(R^T z) w`` (yaw does not enter).
    """
    if prior.T_world_abs is None or not prior.tilt_sigma:
        return np.zeros((6, 6)), np.zeros(6)
    g_est = T[2, :3]  # R^T z: the third row of R
    r = g_est - prior.T_world_abs[2, :3]
    J = np.zeros((3, 6))
    J[:, 3:] = hat(g_est)
    w = 1.0 / prior.tilt_sigma**2
    return w * J.T @ J, w * J.T @ r


def _yaw_search(
    P: np.ndarray, local_map: LocalMap, T: np.ndarray, half_range: float, sigma: float = 0.04, reach: float = 0.15
) -> np.ndarray:
    """``T`` turned about the body's z axis to where the source overlaps the map best.

    WHY: after a pivot on the spot the wheels' yaw is off by degrees (skid-steer slip), which
    moves a wall 3 m away by 20 cm — beyond ICP's first match distance, so ICP settles on a
    wrong wall. Scoring every half degree within the prior's range by a Gaussian-kernel
    overlap (``sigma``, 4 cm at the reference scale) finds the basin; ICP then finishes from there.
    """
    Q0 = P[np.linspace(0, len(P) - 1, min(len(P), 600)).astype(np.int64)]
    steps = np.arange(0.0, half_range + 1e-9, np.radians(0.5))
    best, best_score = T, -1.0
    for a in np.concatenate([[0.0], np.ravel(np.column_stack([steps[1:], -steps[1:]]))]):  # ties: the smaller turn
        Tc = T.copy()
        c, s = np.cos(a), np.sin(a)
        Tc[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        d, _ = local_map.tree.query(Q0 @ Tc[:3, :3].T + Tc[:3, 3], k=1, distance_upper_bound=reach, workers=2)
        score = float(np.exp(-0.5 * (d[np.isfinite(d)] / sigma) ** 2).sum())
        if score > best_score:
            best, best_score = Tc, score
    return best


def _solve(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    d = 1e-9 * max(np.trace(H), 1e-9)
    return -np.linalg.solve(H + d * np.eye(6), g)


def register(
    source: np.ndarray,
    local_map: LocalMap,
    T_prev: np.ndarray,
    prior: PriorIncrement,
    config: RegistrationConfig = RegistrationConfig(),
) -> RegistrationResult:
    """Fused pose of body-frame ``source`` points (N, 3), starting from ``T_prev @ prior.T``."""
    t0 = time.perf_counter()
    T_pred = T_prev @ prior.T
    L_prior = prior.information()
    has_prior = prior.covariance is not None
    T = T_pred.copy()
    if local_map.tree is None or len(source) < config.min_correspondences:
        cov = prior.covariance if has_prior else np.eye(6) * 1e6
        return RegistrationResult(
            T_world_base=T, covariance=cov, information_icp=np.zeros((6, 6)), degeneracy=None, correspondences=0,
            iterations=0, rmse=float("nan"), gated=False, mahalanobis2=0.0, seconds=time.perf_counter() - t0,
        )  # fmt: skip
    P = np.asarray(source, dtype=np.float64)
    searched = False
    if has_prior and config.yaw_search_sigma > 0:
        yaw_sigma = float(np.sqrt(prior.covariance[5, 5]))
        if yaw_sigma > config.yaw_search_sigma:
            searched = True
            T = _yaw_search(P, local_map, T_pred, min(3.0 * yaw_sigma, config.yaw_search_range),
                            config.overlap_sigma, config.overlap_reach)  # fmt: skip
    length0 = float(np.sqrt(np.mean(np.sum(P**2, axis=1)))) if len(P) else 1.0  # m, turns rad into m
    scale = config.information_scale / config.icp_sigma**2
    H_icp = np.zeros((6, 6))
    wsum, n_corr, rmse, it = 0.0, 0, float("nan"), 0
    dmax = config.max_correspondence
    for it in range(1, config.max_iterations + 1):  # noqa: B007 - the count is reported
        k2 = max(config.kernel, dmax / 3) ** 2  # a wide kernel while far off, so the prior cannot drown ICP
        R, t = T[:3, :3], T[:3, 3]
        Q = P @ R.T + t
        dist, idx = local_map.tree.query(Q, k=1, distance_upper_bound=dmax, workers=2)
        ok = np.isfinite(dist)
        n_corr = int(ok.sum())
        if n_corr < config.min_correspondences:
            break
        q, p = Q[ok], P[ok]
        m, n = local_map.points[idx[ok]], local_map.normals[idx[ok]]
        r = np.einsum("ij,ij->i", n, q - m)
        nb = n @ R  # normals in the body frame (R^T n)
        J = np.hstack([nb, np.cross(p, nb)])
        w = (k2 / (k2 + r * r)) ** 2
        Jw = J * w[:, None]
        H_icp = Jw.T @ J
        g_icp = Jw.T @ r
        wsum = float(w.sum())
        rmse = float(np.sqrt(np.sum(w * r * r) / max(wsum, 1e-12)))
        e0 = se3_log(invert(T_pred) @ T) if has_prior else np.zeros(6)
        H_t, g_t = _tilt_factor(T, prior)
        xi = _solve(scale * H_icp + L_prior + H_t, scale * g_icp + L_prior @ e0 + g_t)
        T = T @ se3_exp(xi)
        step = float(np.linalg.norm(xi[:3]) + length0 * np.linalg.norm(xi[3:]))
        if step < config.convergence and dmax <= config.final_correspondence:
            break
        # shrink the match distance only once the estimate has settled at this one: shrinking on a
        # schedule strands a pose whose error is still larger than the final distance (walls become outliers)
        if step < 0.25 * dmax:
            dmax = max(config.final_correspondence, 0.5 * dmax)
    info_icp = scale * H_icp
    L = info_icp + L_prior + _tilt_factor(T, prior)[0]
    cov = np.linalg.inv(L + 1e-9 * max(np.trace(L), 1e-9) * np.eye(6))
    length = float(np.sqrt(np.mean(np.sum(P**2, axis=1)))) if len(P) else 1.0
    report = analyse(H_icp, wsum, length, config.degeneracy) if wsum > 0 else None
    gated, d2 = False, 0.0
    if has_prior:
        e = se3_log(invert(T_pred) @ T)
        d2 = float(e @ L_prior @ e)
        if n_corr < config.min_correspondences or (config.gate_chi2 > 0 and d2 > config.gate_chi2):
            gated, T, cov = True, T_pred, prior.covariance
    return RegistrationResult(
        T_world_base=T, covariance=cov, information_icp=info_icp, degeneracy=report, correspondences=n_corr,
        iterations=it, rmse=rmse, gated=gated, mahalanobis2=d2, seconds=time.perf_counter() - t0,
        yaw_searched=searched,
    )  # fmt: skip
