"""The pivots' real turn against the odometry's count (skid-steer slip at the pivot's rate), and the config hint."""

from __future__ import annotations

import numpy as np
import pytest
from test_tilt_bias import _run
from tunnelbot.recon.pivots import describe_pivot_turn, pivot_turn_ratio, steering_suggestion
from tunnelbot.recon.trajectory import Trajectory
from tunnelbot.robot.hints import word


def steering_hint(info, steering_efficiency=None):
    """recon's suggestion worded by the robot, as `reconstruct` prints it."""
    s = steering_suggestion(info)
    return None if s is None else word(s, steering_efficiency=steering_efficiency)


def _frames_at_stands(true: Trajectory) -> Trajectory:
    """One 'registered' frame in the middle of each stand of :func:`_run` (its truth there)."""
    t, P = true.times, true.poses
    speed = np.r_[0.0, np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)] * 100.0
    yaw = np.unwrap(np.arctan2(P[:, 1, 0], P[:, 0, 0]))
    turn = np.r_[0.0, np.abs(np.diff(yaw))] * 100.0
    still = (speed < 1e-3) & (turn < 1e-3)
    edges = np.flatnonzero(np.diff(np.r_[0, still.astype(np.int8), 0]))
    mids = [(a + b) // 2 for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a > 50]
    return Trajectory(t[mids].copy(), P[mids].copy())


@pytest.mark.parametrize(("true_turn", "slip"), [(np.pi, -0.02), (np.pi, 0.03), (1.018 * np.pi, 1 / 1.018 - 1)])
def test_half_turn_pivots_measured_against_the_odometry_whichever_way_the_angle_wraps(true_turn, slip):
    """Each look-back pivots and back: 4 stations, 8 pivots. The odometry counts (1 + slip) of each turn.
    The frames (the truth at the stands) turn pi, or 183 degrees while the odometry says 180 (as the twin's
    pivots do, 184 where its wheels count 181): a wrapped yaw reads that as -177, the wrong way round."""
    odo, true = _run((0.0, 0.0), turns=(true_turn,), yaw_slip=slip, noise=0.0)
    frames = _frames_at_stands(true)
    turn = pivot_turn_ratio(odo, frames)
    assert turn is not None and turn.pivots == 8
    assert turn.ratio == pytest.approx(1.0 / (1.0 + slip), abs=1e-4)
    assert turn.sigma is not None and turn.sigma < 1e-3


def test_frames_the_geometry_did_not_pin_down_are_left_out():
    """A frame registered from the prior alone turns what the odometry said: no evidence, nor are the
    pivots to and from it (a look-back left at its prior spoils the pivot there and the pivot back)."""
    odo, true = _run((0.0, 0.0), yaw_slip=0.02, noise=0.0)
    frames = _frames_at_stands(true)
    T = frames.poses.copy()
    yaw = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    looking = np.flatnonzero(np.abs(yaw) > 1.0)[:2]  # the first two look-back frames: left at the odometry's pose
    reliable = np.ones(len(T), dtype=bool)
    for k in looking:
        T[k] = odo.interpolate(frames.times[k])
        reliable[k] = False
    fooled = Trajectory(frames.times.copy(), T)
    turn = pivot_turn_ratio(odo, fooled, reliable=reliable)
    assert turn.pivots == 4 and turn.ratio == pytest.approx(1 / 1.02, abs=1e-4)
    # counted, the four pivots touching them pull the median off the slip
    unmasked = pivot_turn_ratio(odo, fooled)
    assert unmasked.pivots == 8 and abs(unmasked.ratio - 1 / 1.02) > 2e-3


def test_a_turn_driven_through_between_two_frames_is_no_pivot():
    """Sparse frames around a junction: the odometry turns 90 degrees on a 1 m radius between them. That
    turn slips at another rate than a pivot on the spot; counted, it would pass for one."""
    t = np.arange(0.0, 20.0, 0.01)
    yaw = np.clip((t - 5.0) / 10.0, 0.0, 1.0) * np.pi / 2  # turning from 5 s to 15 s
    x = np.where(t < 5.0, 0.1 * t, 0.5 + np.sin(yaw))  # 0.1 m/s, then the quarter circle of radius 1 m
    y = np.where(t < 5.0, 0.0, 1.0 - np.cos(yaw))
    P = np.tile(np.eye(4), (len(t), 1, 1))
    P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    P[:, 0, 3], P[:, 1, 3] = x, y
    odo = Trajectory(t, P)
    frames = Trajectory(t[[0, -1]], P[[0, -1]])
    assert pivot_turn_ratio(odo, frames) is None  # 1.57 rad between the two frames, none on the spot
    assert pivot_turn_ratio(odo, frames, on_the_spot=0.0).pivots == 1  # what it would have counted
    with pytest.raises(ValueError, match="3 reliability flags for 2 registered frames"):
        pivot_turn_ratio(odo, frames, reliable=[True, True, True])


def test_a_run_without_pivots_has_no_ratio_and_no_hint():
    odo, true = _run((0.0, 0.0), turns=(), noise=0.0)
    assert pivot_turn_ratio(odo, _frames_at_stands(true)) is None
    assert describe_pivot_turn(None) is None and steering_hint(None) is None
    # a quarter turn is no pivot by default (1 rad), but is one when asked
    odo, true = _run((0.0, 0.0), turns=(np.pi / 2,), yaw_slip=0.05, noise=0.0)
    assert pivot_turn_ratio(odo, _frames_at_stands(true), min_turn=2.0) is None
    assert pivot_turn_ratio(odo, _frames_at_stands(true)).ratio == pytest.approx(1 / 1.05, abs=1e-4)


def test_the_hint_says_what_to_set_and_only_when_the_evidence_says_so():
    info = {"ratio": 1.018, "sigma": 0.0002, "pivots": 11}
    hint = steering_hint(info, 0.8)
    assert "multiply geometry.steering_efficiency by 1.0180" in hint and "0.8000 → 0.8144" in hint
    assert "11 pivots" in hint and "track_gauge" not in hint
    assert "0.8000" not in steering_hint(info)  # no config recorded: by how much, not to what
    # an efficiency over 1 is no track's (the config refuses it): the gauge is what is off
    over = steering_hint(info, 0.99)
    assert "set geometry.steering_efficiency to 1 and divide geometry.track_gauge by 1.0078 in the robot's" in over
    assert steering_hint({**info, "ratio": 1.004}, 0.8) is None  # within 0.5 %: leave the config alone
    assert steering_hint({**info, "sigma": 0.01}, 0.8) is None  # within 3 sigma of 1
    assert steering_hint({"ratio": 1.05, "sigma": None, "pivots": 2}, 0.8) is None  # too few to check
    assert describe_pivot_turn(info) == "1.0180 ± 0.0002 × what the odometry counted (11 pivot(s))"


def test_the_demo_summary_puts_the_twins_ratio_beside_the_measured_one(tmp_path):
    from tunnelbot.robot.demo_summary import format_summary

    summary = {
        "mission": {"distance_driven_m": 19.8, "route_length_m": 22.0, "frames": 96, "stops": 41, "look_backs": 7,
                    "end_message": "route completed", "safety_events": [], "board_faults_cleared": 0, "link": None},
        "accuracy": {"ate_rmse_m": 0.005, "ate_max_m": 0.01, "distance_m": 19.6, "odometry_ate_rmse_m": 0.018,
                     "degenerate_frames": 13, "tilt_bias": None,
                     "pivot_turn": {"ratio": 1.0184, "sigma": 0.0001, "pivots": 8},
                     "pivot_turn_true": {"ratio": 1.0182, "sigma": 0.00005, "pivots": 14}},
        "timings_s": {"total_s": 230, "twins_start_s": 4, "capture_s": 190, "reconstruct_s": 25, "report_s": 9},
        "debris": [],
        "sections": {},
    }  # fmt: skip
    text = format_summary(summary, tmp_path)
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("pivots"))
    assert "turned 1.0184 ± 0.0001 × what the odometry counted (8 pivot(s)); the twin's: 1.0182" in line


def test_the_recorded_robot_config_gives_the_hint_its_value():
    from tunnelbot.drivers.recon_input import _steering_efficiency

    assert _steering_efficiency("name: r\ngeometry:\n  steering_efficiency: 0.8\n") == 0.8
    for text in (None, "", "geometry: 3\n", "geometry:\n  steering_efficiency: true\n", "{: ["):
        assert _steering_efficiency(text) is None, text
