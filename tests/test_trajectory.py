"""SE(3) helpers, TUM files, interpolation, and the ATE/RPE definitions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from tunnelbot.recon.errors import InputDataError
from tunnelbot.recon.metrics import compare, umeyama
from tunnelbot.recon.trajectory import Trajectory, adjoint, invert, read_tum, se3_exp, se3_log, write_tum

vec6 = st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=6, max_size=6).map(np.array)


@settings(max_examples=60, deadline=None)
@given(vec6)
def test_exp_log_round_trip(xi):
    xi = xi.copy()
    xi[3:] *= 1.4  # rotation angles up to ~2.4*sqrt(3) < pi... keep inside the principal range
    if np.linalg.norm(xi[3:]) >= np.pi - 1e-3:
        xi[3:] *= (np.pi - 0.1) / np.linalg.norm(xi[3:])
    np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=1e-8)


@settings(max_examples=30, deadline=None)
@given(vec6, vec6)
def test_adjoint_moves_a_perturbation_between_frames(a, b):
    T = se3_exp(a * 0.5)
    xi = b * 0.1
    np.testing.assert_allclose(se3_exp(adjoint(T) @ xi), T @ se3_exp(xi) @ invert(T), atol=1e-9)


def _random_traj(n=20, seed=1):
    rng = np.random.default_rng(seed)
    poses = [se3_exp(np.r_[rng.normal(0, 1, 3), rng.normal(0, 0.5, 3)]) for _ in range(n)]
    return Trajectory.from_lists(np.arange(n) * 0.1 + 100.0, poses)


def test_tum_round_trip(tmp_path):
    tr = _random_traj()
    write_tum(tmp_path / "t.tum", tr)
    back = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(back.times, tr.times, atol=1e-9)
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-6)
    # and it is the plain 8-column text evo reads
    rows = np.loadtxt(tmp_path / "t.tum")
    assert rows.shape == (20, 8)


def test_tum_bad_line_names_file_and_line(tmp_path):
    p = tmp_path / "bad.tum"
    p.write_text("# header\n0 1 2 3 0 0 0 1\n1 2 3 x 0 0 0 1\n")
    with pytest.raises(InputDataError, match=r"bad.tum: line 3: expected numbers"):
        read_tum(p)


def test_interpolation_halfway_and_refuses_extrapolation():
    a, b = np.eye(4), se3_exp([1.0, 0, 0, 0, 0, 0.8])
    tr = Trajectory.from_lists([0.0, 1.0], [a, b])
    mid = tr.interpolate(0.5)
    assert mid[0, 3] == pytest.approx(0.5 * b[0, 3])
    assert Rotation.from_matrix(mid[:3, :3]).magnitude() == pytest.approx(0.4)
    with pytest.raises(InputDataError, match="outside the poses' span"):
        tr.interpolate(1.5)


def test_umeyama_recovers_a_rigid_transform():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(50, 3))
    T = se3_exp([0.3, -1.0, 2.0, 0.2, -0.4, 1.0])
    Q = P @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(umeyama(P, Q), T, atol=1e-9)


def test_ate_is_zero_for_a_rigidly_moved_copy_and_sees_drift():
    ref = _random_traj()
    moved = ref.transformed(T_left=se3_exp([5, 1, 0, 0, 0, 1.2]))
    err = compare(moved, ref)
    assert err.ate_rmse_m < 1e-9 and err.rpe_trans_m < 1e-9
    drift = Trajectory(ref.times, ref.poses.copy())
    drift.poses[10:, 0, 3] += 0.1
    e2 = compare(drift, ref)
    assert 0.01 < e2.ate_rmse_m < 0.1
    assert e2.rpe_trans_m == pytest.approx(0.1 / np.sqrt(19), rel=1e-6)  # one step of 0.1 m in 19
