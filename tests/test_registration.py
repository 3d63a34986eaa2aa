"""Fused point-to-plane ICP: degeneracy found where it is, prior used where geometry is blind."""

from __future__ import annotations

import numpy as np
import pytest
from test_recon_scenes import T_BASE_CAMERA, Renderer, corner, corridor, pose_x
from tunnelbot.recon.pointcloud import CloudConfig, depth_to_cloud, depth_to_points, ray_table, voxel_downsample
from tunnelbot.recon.priors import ConstantVelocityPrior, NoPrior, OdometryNoise, OdometryPrior, PriorIncrement
from tunnelbot.recon.registration import LocalMap, RegistrationConfig, register
from tunnelbot.recon.trajectory import Trajectory, se3_exp

CFG = RegistrationConfig()


def _setup(mesh, T_ref, T_cur, noise_mm=1.0, seed=0):
    rng = np.random.default_rng(seed)
    r = Renderer(mesh)
    rays = ray_table(r.intr)
    cc = CloudConfig(pixel_stride=1, source_stride=2)
    ref = depth_to_cloud(r.depth(T_ref, noise_mm, rng), rays, cc, T_BASE_CAMERA)
    m = LocalMap(CFG.map_voxel, CFG.map_radius)
    m.add(ref.transformed(T_ref), T_ref[:3, 3])
    src = voxel_downsample(depth_to_points(r.depth(T_cur, noise_mm, rng), rays, cc, T_BASE_CAMERA), CFG.source_voxel)
    return m, src


def test_corridor_axis_is_the_one_unconstrained_direction():
    m, src = _setup(corridor(), pose_x(5.0), pose_x(5.05))
    res = register(src, m, pose_x(5.0), PriorIncrement(se3_exp([0.05, 0, 0, 0, 0, 0]), np.eye(6) * 1e-4), CFG)
    rep = res.degeneracy
    assert rep is not None and rep.n_unconstrained == 1
    d = rep.unconstrained_directions()[0]
    assert abs(d[0]) > 0.98  # body x translation: along the corridor
    # no borderline call: the axis is far below the threshold, every other direction far above
    ev = np.sort(rep.eigenvalues)
    assert ev[0] < CFG.degeneracy.min_eigenvalue / 4
    assert ev[1] > 3 * CFG.degeneracy.min_eigenvalue


def test_corner_constrains_every_direction_and_icp_recovers_the_motion():
    T_ref, T_cur = pose_x(0.0), pose_x(0.06, 0.03, 0.04)
    m, src = _setup(corner(), T_ref, T_cur)
    res = register(src, m, T_ref, NoPrior().increment(0, 1), CFG)
    assert res.degeneracy is not None and res.degeneracy.n_unconstrained == 0
    err = np.linalg.norm(res.T_world_base[:3, 3] - T_cur[:3, 3])
    assert err < 0.004
    assert not res.gated


def test_fused_estimate_takes_along_axis_motion_from_the_prior_and_the_rest_from_geometry():
    T_ref, T_cur = pose_x(5.0), pose_x(5.10)
    m, src = _setup(corridor(), T_ref, T_cur)
    # odometry says 0.12 m forward (slip: 2 cm too far) and 3 cm to the left, 0.02 rad of yaw: all wrong
    odo_inc = pose_x(0.12, 0.03, 0.02)
    prior = PriorIncrement(odo_inc, OdometryNoise(lateral=0.2).covariance(odo_inc))
    res = register(src, m, T_ref, prior, CFG)
    T = res.T_world_base
    assert T[0, 3] == pytest.approx(5.12, abs=0.005)  # along the axis: the prior's word
    assert abs(T[1, 3]) < 0.005  # across: the walls'
    yaw = np.arctan2(T[1, 0], T[0, 0])
    assert abs(yaw) < 0.003
    # the covariance says the same: along the axis the prior's std is all there is, across it the walls shrink it
    sd, sd_prior = np.sqrt(np.diag(res.covariance)), np.sqrt(np.diag(prior.covariance))
    assert sd[0] == pytest.approx(sd_prior[0], rel=0.1)
    assert sd[1] < sd_prior[1] / 3


def test_without_a_prior_icp_cannot_see_along_axis_motion():
    T_ref, T_cur = pose_x(5.0), pose_x(5.10)
    m, src = _setup(corridor(), T_ref, T_cur)
    res = register(src, m, T_ref, NoPrior().increment(0, 1), CFG)
    assert res.T_world_base[0, 3] < 5.05  # stayed near its start: ICP alone slid
    assert res.degeneracy.n_unconstrained == 1


def test_gate_rejects_an_icp_result_the_prior_finds_implausible():
    T_ref = pose_x(0.0)
    m, src = _setup(corner(), T_ref, pose_x(0.06))
    # the prior insists on standing still with 5 mm / 5 mrad confidence: ICP's 6 cm is 12 sigma away
    res = register(src, m, T_ref, PriorIncrement(np.eye(4), np.diag([0.005**2] * 3 + [0.005**2] * 3)), CFG)
    assert res.gated
    np.testing.assert_allclose(res.T_world_base, T_ref)


def test_odometry_prior_interpolates_the_increment_and_grows_with_distance():
    traj = Trajectory.from_lists([0.0, 1.0, 2.0], [pose_x(0.0), pose_x(1.0), pose_x(2.0, 0.0, 0.5)])
    prior = OdometryPrior(traj)
    a = prior.increment(0.25, 0.75)
    assert a.T[0, 3] == pytest.approx(0.5)
    b = prior.increment(0.0, 1.0)
    assert b.covariance[0, 0] > a.covariance[0, 0]
    turn = prior.increment(1.0, 2.0)
    assert turn.covariance[5, 5] > b.covariance[5, 5]  # turning makes yaw less certain


def test_constant_velocity_prior_repeats_the_last_increment_scaled_to_the_step():
    last = pose_x(0.1, 0.0, 0.02)
    inc = ConstantVelocityPrior().increment(1.0, 1.2, last, 0.1)
    assert inc.T[0, 3] == pytest.approx(0.2, rel=0.01)
    assert np.arctan2(inc.T[1, 0], inc.T[0, 0]) == pytest.approx(0.04, rel=1e-6)


def _arc(n: int, step: np.ndarray) -> list[np.ndarray]:
    poses = [np.eye(4)]
    for _ in range(n - 1):
        poses.append(poses[-1] @ step)
    return poses


def test_odometry_prior_learns_slip_and_yaw_scale_where_icp_constrains_them_and_not_where_it_does_not():
    """A skid-steer on a soft floor: encoders say 1.05x the travel and 10x the turn ICP sees."""
    t = np.arange(41) * 0.2
    odo = Trajectory.from_lists(t, _arc(41, pose_x(0.105, 0.0, 0.02)))
    prior = OdometryPrior(odo)
    first = prior.increment(t[0], t[1])
    assert first.covariance[5, 5] > (0.4 * 0.02) ** 2  # an untested yaw scale: the turn is barely trusted
    strong = np.diag([1e6, 1e6, 1e6, 1e7, 1e7, 1e7])  # walls in view: ICP pins every direction
    for k in range(20):
        prior.increment(t[k], t[k + 1])
        prior.observe(t[k], t[k + 1], pose_x(0.1, 0.0, 0.002), strong)
    assert prior.scale.x == pytest.approx(1 / 1.05, abs=2e-3)
    assert prior.yaw_scale.x == pytest.approx(0.1, abs=0.01)
    inc = prior.increment(t[20], t[21])
    assert inc.T[0, 3] == pytest.approx(0.1, abs=2e-3)
    assert np.arctan2(inc.T[1, 0], inc.T[0, 0]) == pytest.approx(0.002, abs=3e-4)
    # a blind frame (no along-axis information) teaches nothing about the scale, whatever it reports
    blind = strong.copy()
    blind[0, 0] = 1e-6
    before = prior.scale.x
    prior.observe(t[20], t[21], pose_x(0.3, 0.0, 0.002), blind)
    assert prior.scale.x == pytest.approx(before, abs=1e-4)
    # a wildly inconsistent constrained frame widens the state instead of being followed all the way
    k_before, p_before = prior.yaw_scale.x, prior.yaw_scale.P
    prior.increment(t[21], t[22])
    prior.observe(t[21], t[22], pose_x(0.1, 0.0, 0.04), strong)  # says yaw scale 2.0
    assert k_before < prior.yaw_scale.x < k_before + 0.5 * (2.0 - k_before)
    assert prior.yaw_scale.P > p_before


def test_calibration_off_gives_the_raw_odometry_increment():
    from tunnelbot.recon.priors import SlipCalibration

    t = np.arange(3) * 0.2
    odo = Trajectory.from_lists(t, _arc(3, pose_x(0.105, 0.0, 0.02)))
    prior = OdometryPrior(odo, calibration=SlipCalibration(enabled=False))
    prior.observe(t[0], t[1], pose_x(0.1), np.eye(6) * 1e6)
    np.testing.assert_allclose(prior.increment(t[1], t[2]).T, pose_x(0.105, 0.0, 0.02), atol=1e-9)


def test_after_a_pivot_the_yaw_search_finds_what_plain_icp_misses():
    """The wheels say 0 rad after a pivot with 0.4 rad std; the truth is 0.15 rad (8.6 degrees)."""
    from dataclasses import replace

    T_ref = pose_x(5.0)
    T_cur = T_ref @ pose_x(0.0, 0.0, 0.15)
    m, src = _setup(corridor(features=True), T_ref, T_cur)
    prior = PriorIncrement(np.eye(4), np.diag([0.01**2] * 3 + [0.01**2, 0.01**2, 0.4**2]))

    def yaw_error(cfg) -> float:
        T = register(src, m, T_ref, prior, cfg).T_world_base
        return abs(float(np.arctan2(T[1, 0], T[0, 0])) - 0.15)

    assert yaw_error(CFG) < 0.002
    assert yaw_error(replace(CFG, yaw_search_sigma=0.0)) > 0.05  # ICP alone stays in the wrong basin
    # a confident prior is not searched: the same 0.15 rad stays unfound (and gated against that prior)
    confident = PriorIncrement(np.eye(4), np.diag([0.01**2] * 3 + [0.01**2, 0.01**2, 0.02**2]))
    T = register(src, m, T_ref, confident, CFG).T_world_base
    assert abs(float(np.arctan2(T[1, 0], T[0, 0])) - 0.15) > 0.05


def test_local_map_keeps_what_is_behind_and_matches_where_the_camera_looks():
    """A robot-centred cut would drop the points behind; a look-back needs them (store_points > max_points)."""
    from tunnelbot.recon.pointcloud import Cloud

    x = np.arange(-4.0, 4.0, 0.01) + 0.005  # one point per 1 cm voxel
    pts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    cloud = Cloud(pts, np.tile([0.0, 0.0, 1.0], (len(x), 1)))
    m = LocalMap(0.01, radius=5.0, max_points=200, store_points=1000)
    m.add(cloud, centre=np.zeros(3), focus=np.array([2.0, 0.0, 0.0]))
    assert m.stored == len(x) and len(m) == 200
    assert m.points[:, 0].min() > 0.9  # matched: around the focus ahead
    m.focus_on(np.array([-2.0, 0.0, 0.0]))  # the robot turned round
    assert len(m) == 200 and m.points[:, 0].max() < -0.9
    m.focus_on(np.array([-2.3, 0.0, 0.0]))  # a small move does not rebuild the tree
    assert m.focus[0] == -2.0


def test_local_map_by_default_keeps_what_it_matches_the_nearest_to_the_robot():
    from tunnelbot.recon.pointcloud import Cloud

    x = np.arange(-4.0, 4.0, 0.01) + 0.005
    cloud = Cloud(np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]), np.tile([0.0, 0.0, 1.0], (len(x), 1)))
    m = LocalMap(0.01, radius=5.0, max_points=200)
    m.add(cloud, centre=np.zeros(3), focus=np.array([2.0, 0.0, 0.0]))
    assert m.stored == len(m) == 200 and np.abs(m.points[:, 0]).max() < 1.01
