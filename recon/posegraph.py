"""Pose graph over the frames: sequential edges with their information, loop closures, open3d LM.

Nodes are ``T_world_base`` of every registered frame. A sequential edge carries the
fused registration's information (so an increment that came from odometry in a
featureless stretch is as soft as the odometry was); loop-closure edges come from
registering keyframes that are near each other but far apart in time, and are marked
uncertain so open3d's line process can switch off a wrong one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .pointcloud import Cloud
from .priors import PriorIncrement
from .registration import LocalMap, RegistrationConfig, register
from .trajectory import invert, rotation_angle, swap_information

__all__ = ["LoopClosure", "PoseGraphConfig", "find_loop_closures", "optimise"]


@dataclass(frozen=True, kw_only=True)
class PoseGraphConfig:
    """Loop-closure search and the optimiser's robustness."""

    enabled: bool = True
    loop_radius: float = field(default=0.6, metadata={"unit": "m", "gt": 0.0, "doc": "keyframes nearer than this"})
    loop_angle: float = field(default=0.6, metadata={"unit": "rad", "gt": 0.0})
    min_gap_s: float = field(default=5.0, metadata={"unit": "s", "ge": 0.0, "doc": "and further apart in time"})
    max_candidates: int = field(default=40, metadata={"ge": 0, "le": 10000})
    min_overlap: float = field(default=0.5, metadata={"gt": 0.0, "le": 1.0, "doc": "matched fraction to accept"})
    max_rmse: float = field(default=0.02, metadata={"unit": "m", "gt": 0.0})
    edge_prune_threshold: float = field(default=0.25, metadata={"gt": 0.0, "lt": 1.0})
    preference_loop_closure: float = field(default=1.0, metadata={"ge": 0.0})
    max_correspondence_distance: float = field(default=0.05, metadata={"unit": "m", "gt": 0.0})


@dataclass(frozen=True)
class LoopClosure:
    """A relative pose between two frames found by registration (``T_i_j``: frame j into frame i)."""

    i: int
    j: int
    T_i_j: np.ndarray
    information: np.ndarray  # 6x6 (v, w)
    overlap: float
    rmse: float


def find_loop_closures(
    keyframes: list[tuple[int, float, Cloud]],
    poses: np.ndarray,
    registration: RegistrationConfig,
    config: PoseGraphConfig = PoseGraphConfig(),
) -> list[LoopClosure]:
    """Register keyframe pairs that are close in space but not in time.

    ``keyframes`` holds (frame index, time, body-frame cloud); ``poses`` every frame's
    ``T_world_base`` (the current estimate, which seeds each pair's registration).
    """
    found: list[LoopClosure] = []
    if not config.enabled or len(keyframes) < 2:
        return found
    idx = np.array([k[0] for k in keyframes])
    times = np.array([k[1] for k in keyframes])
    pos = poses[idx, :3, 3]
    cands = []
    for a in range(len(keyframes)):
        for b in range(a + 1, len(keyframes)):
            if times[b] - times[a] < config.min_gap_s:
                continue
            d = np.linalg.norm(pos[a] - pos[b])
            if d > config.loop_radius:
                continue
            ang = rotation_angle(poses[idx[a], :3, :3].T @ poses[idx[b], :3, :3])
            if ang <= config.loop_angle:
                cands.append((d + 0.3 * ang, a, b))
    cands.sort()
    # spread the candidates over the route: at most one per keyframe pair neighbourhood
    used: set[int] = set()
    picked = []
    for _, a, b in cands:
        if a in used or b in used:
            continue
        picked.append((a, b))
        used.update({a - 1, a, a + 1, b - 1, b, b + 1})
        if len(picked) >= config.max_candidates:
            break
    for a, b in picked:
        ia, ib = int(idx[a]), int(idx[b])
        target = LocalMap(registration.map_voxel, 1e9)
        target.add(keyframes[a][2], np.zeros(3))
        T_a_b0 = invert(poses[ia]) @ poses[ib]
        src = keyframes[b][2].points
        if len(src) > registration.max_source_points:
            src = src[np.linspace(0, len(src) - 1, registration.max_source_points).astype(int)]
        loop_cfg = RegistrationConfig(
            **{
                **{f: getattr(registration, f) for f in registration.__dataclass_fields__},
                "max_correspondence": max(config.max_correspondence_distance * 3, registration.final_correspondence),
                "final_correspondence": registration.final_correspondence,
                "max_iterations": max(registration.max_iterations, 30),
                "gate_chi2": 0.0,
            }
        )
        res = register(src, target, np.eye(4), PriorIncrement(T_a_b0, None), loop_cfg)
        overlap = res.correspondences / max(1, len(src))
        if overlap < config.min_overlap or not (res.rmse <= config.max_rmse):
            continue
        if res.degeneracy is not None and res.degeneracy.degenerate:
            continue  # a loop closure that slides along a tunnel would pull the graph the wrong way
        found.append(LoopClosure(ia, ib, res.T_world_base, res.information_icp, overlap, res.rmse))
    return found


def optimise(
    poses: np.ndarray,
    informations: list[np.ndarray],
    loops: list[LoopClosure],
    config: PoseGraphConfig = PoseGraphConfig(),
) -> np.ndarray:
    """Optimised ``T_world_base`` (N, 4, 4) from the sequential estimate and loop closures.

    ``informations[k]`` is the (v, w) information of the increment from frame k to k+1.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    n = len(poses)
    if n < 2 or not loops:
        return poses.copy()
    graph = reg.PoseGraph()
    for T in poses:
        graph.nodes.append(reg.PoseGraphNode(T.copy()))
    for k in range(n - 1):
        T_next_k = invert(poses[k + 1]) @ poses[k]
        info = _conditioned(swap_information(informations[k]))
        graph.edges.append(reg.PoseGraphEdge(k, k + 1, T_next_k, info, uncertain=False))
    for lc in loops:
        # open3d edge (s, t) holds T_t_s; our closure maps j into i
        info = _conditioned(swap_information(lc.information))
        graph.edges.append(reg.PoseGraphEdge(lc.j, lc.i, lc.T_i_j, info, uncertain=True))
    option = reg.GlobalOptimizationOption(
        max_correspondence_distance=config.max_correspondence_distance,
        edge_prune_threshold=config.edge_prune_threshold,
        preference_loop_closure=config.preference_loop_closure,
        reference_node=0,
    )
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(
            graph, reg.GlobalOptimizationLevenbergMarquardt(), reg.GlobalOptimizationConvergenceCriteria(), option
        )
    return np.array([np.asarray(node.pose) for node in graph.nodes])


def _conditioned(info: np.ndarray) -> np.ndarray:
    """Symmetric, positive definite, not absurdly stiff (LM fails on 1e12 entries)."""
    info = 0.5 * (info + info.T)
    vals, vecs = np.linalg.eigh(info)
    vals = np.clip(vals, 1e-6, 1e9)
    return vecs @ np.diag(vals) @ vecs.T
