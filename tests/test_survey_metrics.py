"""Survey metrics (tied at the start station, segment errors) against evo, which users run on TUM files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from tunnelbot.recon.metrics import anchor_at_start, compare, survey_errors
from tunnelbot.recon.trajectory import Trajectory

evo_metrics = pytest.importorskip("evo.core.metrics", reason="evo (a bench/dev extra) is not installed")
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402
from evo.core.units import Unit  # noqa: E402


def _roadway(n: int = 400, length: float = 60.0, seed: int = 0) -> Trajectory:
    """A reference route: a gentle curve, a slope that changes, and some roll."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, length, n)
    yaw = 0.3 * np.sin(s / 17.0) + rng.normal(0, 0.002, n)
    pitch = -0.03 + 0.02 * np.sin(s / 11.0)
    roll = 0.01 * np.cos(s / 7.0)
    ds = np.diff(s, prepend=0.0)
    fwd = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)], 1)
    p = np.cumsum(fwd * ds[:, None], axis=0)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], 1)).as_matrix()
    P[:, :3, 3] = p
    return Trajectory(np.arange(n) * 0.5, P)


def _drifted(ref: Trajectory, *, pitch_bias: float, yaw_rate: float, scale: float, seed: int) -> Trajectory:
    """The reference re-integrated with a pitch bias, a yaw drift per metre, a scale error and noise,
    started at the same attitude (so that evo's origin alignment is the yaw + position tie)."""
    rng = np.random.default_rng(seed)
    P = ref.poses
    ypr = Rotation.from_matrix(P[:, :3, :3]).as_euler("ZYX")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1))])
    ypr = ypr + np.stack([yaw_rate * s, pitch_bias * np.minimum(s, 1.0), 0 * s], 1)
    R = Rotation.from_euler("ZYX", ypr).as_matrix()
    d = np.diff(P[:, :3, 3], axis=0)
    d_body = np.einsum("nji,nj->ni", P[:-1, :3, :3], d) * scale + rng.normal(0, 0.002, d.shape)
    p = np.vstack([P[:1, :3, 3], P[:1, :3, 3] + np.cumsum(np.einsum("nij,nj->ni", R[:-1], d_body), axis=0)])
    out = np.tile(np.eye(4), (len(P), 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = p
    return Trajectory(ref.times.copy(), out)


def _evo(traj: Trajectory) -> PoseTrajectory3D:
    q = Rotation.from_matrix(traj.poses[:, :3, :3]).as_quat()  # x y z w
    return PoseTrajectory3D(traj.positions.copy(), q[:, [3, 0, 1, 2]], traj.times.copy())


def _moved(traj: Trajectory, yaw: float, t: np.ndarray) -> Trajectory:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T[:3, 3] = t
    return traj.transformed(T_left=T)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_start_anchored_errors_and_segment_errors_agree_with_evo(seed):
    ref = _roadway(seed=seed)
    est = _moved(_drifted(ref, pitch_bias=0.008, yaw_rate=0.0005, scale=1.01, seed=seed), 0.7, np.array([3, -2, 1]))
    ours = survey_errors(est, ref)
    # evo: origin alignment (the first pose onto the reference's), then APE of the translation part
    e_ref, e_est = _evo(ref), _evo(est)
    e_est.align_origin(e_ref)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((e_ref, e_est))
    assert ours.end_error_m == pytest.approx(ape.error[-1], abs=1e-6)
    assert ours.worst_error_m == pytest.approx(ape.error.max(), abs=1e-6)
    for seg in ours.segments:
        for relation, ours_mean in (
            (evo_metrics.PoseRelation.translation_part, seg.translation_percent * seg.length_m / 100),
            (evo_metrics.PoseRelation.rotation_angle_deg, seg.rotation_deg_per_100m * seg.length_m / 100),
        ):
            rpe = evo_metrics.RPE(relation, delta=seg.length_m, delta_unit=Unit.meters, all_pairs=True,
                                  pairs_from_reference=True, rel_delta_tol=0.1)  # fmt: skip
            rpe.process_data((_evo(ref), _evo(est)))
            assert len(rpe.error) == seg.pairs
            assert ours_mean == pytest.approx(float(np.mean(rpe.error)), rel=1e-6, abs=1e-9)
    assert [s.length_m for s in ours.segments] == [5.0, 10.0, 25.0, 50.0]  # a 60 m route: no 100 m segment


def test_a_pitch_bias_is_a_gradient_error_the_aligned_ate_hides():
    ref = _roadway(n=300, length=40.0)
    est = _drifted(ref, pitch_bias=0.01, yaw_rate=0.0, scale=1.0, seed=3)  # the tilt sensor reads 10 mrad high
    ours = survey_errors(est, ref)
    # nose-down pitch is positive (REP-103): reading 10 mrad too nose-down puts the path 10 mm/m too low
    assert ours.gradient_error_mm_per_m == pytest.approx(-10.0, abs=0.6)
    assert ours.end_height_error_m == pytest.approx(-0.01 * 40.0, abs=0.03)
    # along and across the route only the random walk of the noise (2 mm a step): the bias is all height
    assert max(abs(ours.end_chainage_error_m), abs(ours.end_offset_error_m)) < 0.25 * abs(ours.end_height_error_m)
    assert compare(est, ref).ate_rmse_m < 0.25 * ours.end_error_m  # the fitted alignment tilts the drift away


@settings(max_examples=25, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    t=st.tuples(*[st.floats(-100, 100)] * 3),
    seed=st.integers(0, 5),
)
def test_tying_at_the_start_station_ignores_where_the_estimate_started(yaw, t, seed):
    ref = _roadway(n=120, length=25.0, seed=seed)
    est = _drifted(ref, pitch_bias=0.005, yaw_rate=0.001, scale=0.99, seed=seed)
    a = survey_errors(est, ref).as_dict()
    b = survey_errors(_moved(est, yaw, np.array(t)), ref).as_dict()
    for key in (
        "end_error_m",
        "worst_error_m",
        "end_height_error_m",
        "gradient_error_mm_per_m",
        "end_chainage_error_m",
    ):
        assert b[key] == pytest.approx(a[key], abs=1e-6)


def test_the_anchor_sets_position_and_heading_and_leaves_pitch_and_roll():
    first_ref = np.eye(4)
    first_ref[:3, :3] = Rotation.from_euler("ZYX", [0.4, 0.02, 0.0]).as_matrix()
    first_ref[:3, 3] = [1, 2, 3]
    first_est = np.eye(4)
    first_est[:3, :3] = Rotation.from_euler("ZYX", [-1.0, 0.05, 0.01]).as_matrix()
    first_est[:3, 3] = [-5, 0, 7]
    A = anchor_at_start(first_est, first_ref) @ first_est
    assert np.allclose(A[:3, 3], [1, 2, 3])
    ypr = Rotation.from_matrix(A[:3, :3]).as_euler("ZYX")
    assert ypr[0] == pytest.approx(0.4) and ypr[1] == pytest.approx(0.05) and ypr[2] == pytest.approx(0.01)
