"""Pose graph: a loop closure found where the route comes back, and the drift it removes."""

from __future__ import annotations

import itertools

import numpy as np
from test_recon_cli import _room
from test_recon_scenes import T_BASE_CAMERA, Renderer, pose_x
from tunnelbot.recon.pointcloud import CloudConfig, depth_to_cloud, ray_table, voxel_downsample
from tunnelbot.recon.posegraph import PoseGraphConfig, find_loop_closures, optimise
from tunnelbot.recon.registration import RegistrationConfig
from tunnelbot.recon.trajectory import se3_exp


def test_loop_closure_pulls_a_drifted_return_back_onto_the_start():
    r = Renderer(_room())
    rays = ray_table(r.intr)
    xs = np.r_[np.linspace(0.0, 1.2, 13), np.linspace(1.1, 0.0, 12)]
    truth = [pose_x(x) for x in xs]
    # the estimate drifts: every increment 4 mm to the left and 1.5 mrad of yaw too much
    drift = se3_exp([0.0, 0.004, 0.0, 0.0, 0.0, 0.0015])
    est = [truth[0]]
    for a, b in itertools.pairwise(truth):
        est.append(est[-1] @ (np.linalg.inv(a) @ b) @ drift)
    est = np.array(est)
    reg = RegistrationConfig()
    keyframes = []
    for k, T in enumerate(truth):
        c = depth_to_cloud(r.depth(T), rays, CloudConfig(pixel_stride=1), T_BASE_CAMERA)
        _, idx = voxel_downsample(c.points, 0.03, return_index=True)
        keyframes.append((k, float(k), c.subset(idx)))
    cfg = PoseGraphConfig(min_gap_s=10.0, loop_radius=0.5)
    loops = find_loop_closures(keyframes, est, reg, cfg)
    assert loops, "the return to the start was not found"
    assert all(abs(lc.i - lc.j) >= 10 for lc in loops)
    for lc in loops:  # each closure measured the true relative pose
        true_rel = np.linalg.inv(truth[lc.i]) @ truth[lc.j]
        assert np.linalg.norm(lc.T_i_j[:3, 3] - true_rel[:3, 3]) < 0.01
    infos = [np.eye(6) * 1e4 for _ in range(len(est) - 1)]
    after = optimise(est, infos, loops, cfg)
    end_before = np.linalg.norm(est[-1][:3, 3] - truth[-1][:3, 3])
    end_after = np.linalg.norm(after[-1][:3, 3] - truth[-1][:3, 3])
    assert end_before > 0.04
    assert end_after < 0.3 * end_before
    np.testing.assert_allclose(after[0], est[0], atol=1e-9)  # the first node is the fixed reference
