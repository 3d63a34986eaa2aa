"""Levelling: the two-face solve, the bias a recorded odometry still carries, and taking it out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from tunnelbot.recon.errors import InputDataError
from tunnelbot.recon.levelling import (
    LevelStation,
    Stand,
    level_odometry,
    repeatability,
    solve_station,
    tilt_still_carried,
)
from tunnelbot.recon.metrics import survey_errors
from tunnelbot.recon.trajectory import Trajectory

HEADINGS = tuple(k * math.pi / 4 for k in range(8))  # what the robot's spin stands at (and at 0 once more)


def _reading(yaw: float, slope: np.ndarray, bias: np.ndarray, curve=(0.0, 0.0, 0.0, 0.0)) -> tuple[float, float]:
    """What a biased tilt sensor reads standing at ``yaw`` on a floor of world gradient ``slope`` whose
    curvature and the footprint add second harmonics (``curve``: pitch cos, sin; roll cos, sin)."""
    u, v = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    c2, s2 = math.cos(2 * yaw), math.sin(2 * yaw)
    pitch = -u @ slope + bias[0] + curve[0] * c2 + curve[1] * s2
    roll = v @ slope + bias[1] + curve[2] * c2 + curve[3] * s2
    return float(pitch), float(roll)


@settings(max_examples=60, deadline=None)
@given(
    slope=st.tuples(st.floats(-0.15, 0.15), st.floats(-0.15, 0.15)),
    bias=st.tuples(st.floats(-0.03, 0.03), st.floats(-0.03, 0.03)),
    curve=st.tuples(*[st.floats(-0.02, 0.02)] * 4),
    yaw0=st.floats(-math.pi, math.pi),
    noise=st.floats(0.0, 0.0005),
    seed=st.integers(0, 100),
)
def test_the_spin_separates_the_bias_from_the_floor_whatever_its_slope_and_curvature(
    slope, bias, curve, yaw0, noise, seed
):
    rng = np.random.default_rng(seed)
    s, b = np.array(slope), np.array(bias)
    stands = []
    for h in HEADINGS:
        yaw = yaw0 + h + rng.normal(0, 0.02)  # the wheels' heading after each pivot is a little off
        p, r = _reading(yaw, s, b, curve)
        stands.append(Stand(yaw=yaw, pitch=p + rng.normal(0, noise), roll=r + rng.normal(0, noise)))
    st_ = solve_station(stands, t=12.0)
    tol = 3e-4 + 3 * noise
    assert st_.pitch == pytest.approx(b[0], abs=tol) and st_.roll == pytest.approx(b[1], abs=tol)
    assert st_.slope_x == pytest.approx(s[0], abs=2e-3 + 3 * noise) and st_.residual <= 5 * noise + 1e-6
    assert st_.t == 12.0 and st_.stands == 8


def test_two_opposite_headings_alone_cancel_a_plane_floor():
    s, b = np.array([0.03, -0.02]), np.array([0.004, -0.003])
    st_ = solve_station([Stand(h, *_reading(h, s, b)) for h in (0.3, 0.3 + math.pi)])
    assert st_.pitch == pytest.approx(b[0], abs=1e-9) and st_.roll == pytest.approx(b[1], abs=1e-9)


def test_a_stand_repeated_facing_the_same_way_says_how_repeatably_the_chassis_rests():
    s, b = np.array([0.02, -0.01]), np.array([0.004, -0.003])
    stands = [Stand(h, *_reading(h, s, b)) for h in (*HEADINGS, 0.0)]
    assert repeatability(stands) == pytest.approx(0.0, abs=1e-12)
    moved = Stand(0.01, stands[-1].pitch + 0.006, stands[-1].roll)  # it slipped onto a stone on the way round
    assert repeatability([*stands[:-1], moved]) == pytest.approx(0.006)
    assert repeatability(stands[:-1]) is None  # no heading stood at twice


@pytest.mark.parametrize("yaws", [(0.0, 0.3, 0.6), (0.0,), ()])
def test_headings_that_cannot_tell_bias_from_slope_are_refused(yaws):
    with pytest.raises(InputDataError, match="levelling"):
        solve_station([Stand(y, 0.01, 0.0) for y in yaws])


def _sloped_run(bias: tuple[float, float], n: int = 400, length: float = 40.0) -> tuple[Trajectory, Trajectory]:
    """(truth, odometry) of a straight drive down a 2 % slope with a bumpy floor: the odometry's
    attitude reads ``bias`` high and its path was integrated along it."""
    s = np.linspace(0, length, n)
    pitch = 0.02 + 0.01 * np.sin(s / 3.0)
    step = np.diff(s, prepend=0.0)
    fwd = np.stack([np.cos(pitch), 0 * s, -np.sin(pitch)], 1)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = Rotation.from_euler("ZYX", np.stack([0 * s, pitch, 0 * s], 1)).as_matrix()
    P[:, :3, 3] = np.cumsum(fwd * step[:, None], axis=0)
    pb = pitch + bias[0]
    Q = P.copy()
    Q[:, :3, :3] = Rotation.from_euler("ZYX", np.stack([0 * s, pb, bias[1] + 0 * s], 1)).as_matrix()
    fb = np.stack([np.cos(pb), 0 * s, -np.sin(pb)], 1)
    Q[:, :3, 3] = np.cumsum(fb * step[:, None], axis=0)
    t = np.linspace(0, 100, n)
    return Trajectory(t, P), Trajectory(t.copy(), Q)


def test_a_station_not_applied_live_is_taken_out_of_the_whole_run():
    truth, odo = _sloped_run((0.008, -0.004))
    station = LevelStation(t=0.0, pitch=0.008, roll=-0.004, slope_x=0.0, slope_y=0.0, residual=0.0, stands=5)
    before = survey_errors(odo, truth)
    after = survey_errors(level_odometry(odo, [station]), truth)
    assert abs(before.end_height_error_m) > 0.3  # 8 mrad over 40 m
    assert abs(after.end_height_error_m) < 0.005 and abs(after.gradient_error_mm_per_m) < 0.1


def test_what_the_robot_applied_live_is_not_taken_out_twice_and_a_drift_is_interpolated():
    times = np.array([0.0, 10.0, 50.0, 100.0, 150.0])
    # start: 5 mrad measured and applied; at t=100 a second spin finds 2 mrad more (the sensor warmed up)
    a = LevelStation(t=10.0, pitch=0.005, roll=0.0, slope_x=0, slope_y=0, residual=0, stands=5,
                     applied_pitch=0.005, applied_roll=0.0)  # fmt: skip
    b = LevelStation(t=100.0, pitch=0.002, roll=0.0, slope_x=0, slope_y=0, residual=0, stands=5,
                     applied_pitch=0.007, applied_roll=0.0)  # fmt: skip
    carried = tilt_still_carried(times, [a, b])
    # before the first spin the whole 5 mrad; then nothing; drifting up to 2 mrad by the second; after it, nothing
    assert carried[:, 0] == pytest.approx([0.005, 0.0, 0.002 * 40 / 90, 0.0, 0.0], abs=1e-12)
    assert np.allclose(carried[:, 1], 0.0)
