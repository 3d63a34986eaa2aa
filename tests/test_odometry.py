"""Odometry: geometry of straight lines, arcs and slopes; wrap-around; resets; gaps; interpolation."""

from __future__ import annotations

import gc
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from tunnelbot.robot.kinematics import TrackKinematics
from tunnelbot.robot.odometry import BoardClock, Odometry, rpy_to_matrix, wrap_i32_delta
from tunnelbot.robot.pose import PoseUnavailableError, interpolate_rotation
from tunnelbot.robot.tilt_filter import G

MPT = 1e-4  # metres per tick, easy numbers
KIN = TrackKinematics(track_gauge=0.5, steering_efficiency=0.8)
I32 = st.integers(-(1 << 31), (1 << 31) - 1)


def to_i32(x: int) -> int:
    return ((x + (1 << 31)) % (1 << 32)) - (1 << 31)


def feed(odo, n, vl, vr, *, dt_us=10_000, start_ticks=(0, 0), t0_us=1_000_000, pitch=0.0, roll=0.0, skip=()):
    """Drive n samples at constant track speeds (m/s); returns the final tick counts.

    The tilt readings are an accelerometer's, as on the robot: at constant track speeds the
    only specific force besides gravity is the centripetal ``v * omega`` (read as roll).
    """
    v, w = KIN.to_body(vl, vr)
    roll_read = roll + math.atan2(v * w, G)
    lt, rt = start_ticks
    fl = fr = 0.0  # travel in ticks, rounded before the start count is added: the same ticks from any start
    for k in range(n + 1):
        if k not in skip:
            odo.update(
                board_time_us=t0_us + k * dt_us,
                host_rx_ns=(t0_us + k * dt_us) * 1000 + 500_000,
                left_ticks=to_i32(lt + round(fl)),
                right_ticks=to_i32(rt + round(fr)),
                pitch=pitch,
                roll=roll_read,
            )
        fl += vl * dt_us * 1e-6 / MPT
        fr += vr * dt_us * 1e-6 / MPT
    return lt + round(fl), rt + round(fr)


@given(a=I32, b=I32)
def test_wrap_delta(a, b):
    d = wrap_i32_delta(a, b)
    assert -(1 << 31) <= d < (1 << 31)
    assert to_i32(b + d) == a


def test_straight_line():
    odo = Odometry(KIN, MPT)
    feed(odo, 200, 0.5, 0.5)  # 2 s at 0.5 m/s
    p = odo.latest()
    assert p.position == pytest.approx([1.0, 0.0, 0.0], abs=2e-3)
    assert p.distance == pytest.approx(1.0, abs=2e-3)
    assert p.v == pytest.approx(0.5, abs=0.02)


@settings(deadline=None, max_examples=30)
@given(v=st.floats(0.1, 1.0), w=st.floats(-1.0, 1.0).filter(lambda w: abs(w) > 0.05))
def test_arc_matches_circle(v, w):
    vl, vr = KIN.to_tracks(v, w)
    odo = Odometry(KIN, MPT)
    n = 150
    feed(odo, n, vl, vr)
    t = n * 0.01
    R = v / w
    expect = [R * math.sin(w * t), R * (1 - math.cos(w * t)), 0.0]
    p = odo.latest()
    assert p.position == pytest.approx(expect, abs=5e-3)
    assert p.yaw == pytest.approx(math.atan2(math.sin(w * t), math.cos(w * t)), abs=3e-3)


@settings(deadline=None, max_examples=25)
@given(offset=I32, v=st.floats(-1.0, 1.0), w=st.floats(-1.0, 1.0))
def test_wraparound_invariance(offset, v, w):
    """The pose does not depend on where the i32 counters started (they may wrap mid-run)."""
    vl, vr = KIN.to_tracks(v, w)
    a, b = Odometry(KIN, MPT), Odometry(KIN, MPT)
    feed(a, 60, vl, vr)
    feed(b, 60, vl, vr, start_ticks=(offset, to_i32(-offset)))
    np.testing.assert_allclose(a.latest().T_world_base, b.latest().T_world_base, atol=2e-4)  # one tick of rounding


def test_wrap_counted():
    odo = Odometry(KIN, MPT)
    feed(odo, 20, 1.0, 1.0, start_ticks=((1 << 31) - 500, 0))
    assert odo.stats.wraps == 1
    assert odo.latest().position[0] == pytest.approx(0.2, abs=2e-3)


@settings(deadline=None, max_examples=25)
@given(skip=st.sets(st.integers(1, 99), max_size=60))
def test_missing_samples_lose_nothing(skip):
    """Counts are accumulated on the board: dropped telemetry costs resolution, not distance."""
    vl, vr = KIN.to_tracks(0.5, 0.4)
    full, holes = Odometry(KIN, MPT), Odometry(KIN, MPT)
    feed(full, 100, vl, vr)
    feed(holes, 100, vl, vr, skip=skip)
    np.testing.assert_allclose(holes.latest().position, full.latest().position, atol=5e-3)
    assert holes.latest().distance == pytest.approx(full.latest().distance, abs=1e-6)
    if any(all(k + j in skip for j in range(3)) and {k - 1, k - 2}.isdisjoint(skip) for k in range(2, 97)):
        assert holes.stats.gaps >= 1


def test_late_sample_dropped():
    odo = Odometry(KIN, MPT)
    feed(odo, 10, 0.5, 0.5)
    before = odo.latest()
    assert odo.update(board_time_us=1_050_000, host_rx_ns=2_000_000_000, left_ticks=0, right_ticks=0) is None
    assert odo.stats.late == 1
    assert odo.latest() is before


@pytest.mark.parametrize("notify", [True, False])
def test_board_reset_keeps_pose(notify):
    """After a reset the counts restart at 0: the pose carries on from where it was."""
    odo = Odometry(KIN, MPT)
    feed(odo, 100, 0.5, 0.5)  # 0.5 m
    before = odo.latest()
    if notify:
        odo.notify_reset()
    # board restarted: clock near 0, counts from 0, driving on at 0.5 m/s
    feed(odo, 100, 0.5, 0.5, t0_us=20_000)
    after = odo.latest()
    assert odo.stats.resets == 1
    assert after.position[0] == pytest.approx(1.0, abs=5e-3)
    assert after.covariance[0, 0] > before.covariance[0, 0]
    assert after.t_ns > before.t_ns


def test_discontinuity_rebaselines():
    odo = Odometry(KIN, MPT, max_speed=2.0)
    feed(odo, 10, 0.5, 0.5)
    odo.update(board_time_us=1_110_000, host_rx_ns=1_110_500_000, left_ticks=10_000_000, right_ticks=10_000_000)
    assert odo.stats.discontinuities == 1
    assert odo.latest().position[0] == pytest.approx(0.05, abs=2e-3)


def test_slope_gives_height():
    pitch = -0.2  # nose up (REP-103: positive pitch is nose down)
    odo = Odometry(KIN, MPT)
    feed(odo, 200, 0.5, 0.5, pitch=pitch)
    p = odo.latest()
    assert p.position[0] == pytest.approx(math.cos(pitch), abs=3e-3)
    assert p.position[2] == pytest.approx(-math.sin(pitch), abs=3e-3)  # climbs
    assert p.pitch == pytest.approx(pitch)
    np.testing.assert_allclose(p.T_world_base[:3, :3], rpy_to_matrix(0.0, pitch, 0.0), atol=1e-9)


def test_covariance_grows_with_distance_and_turning():
    straight, turning = Odometry(KIN, MPT), Odometry(KIN, MPT)
    feed(straight, 200, 0.5, 0.5)
    vl, vr = KIN.to_tracks(0.5, 0.8)
    feed(turning, 200, vl, vr)
    covs = [p.covariance for p in straight.history()]
    traces = [np.trace(c[:3, :3]) for c in covs]
    assert all(b >= a for a, b in itertools.pairwise(traces))
    assert traces[-1] > traces[10] > 0
    assert turning.latest().covariance[5, 5] > straight.latest().covariance[5, 5]
    for c in (straight.latest().covariance, turning.latest().covariance):
        assert np.allclose(c, c.T)
        assert np.linalg.eigvalsh(c).min() > -1e-12


def test_pose_at_interpolates_and_refuses_out_of_range():
    odo = Odometry(KIN, MPT)
    vl, vr = KIN.to_tracks(0.5, 0.5)
    feed(odo, 100, vl, vr)
    hist = odo.history()
    a, b = hist[40], hist[41]
    assert odo.pose_at(a.t_ns).T_world_base == pytest.approx(a.T_world_base)
    mid = odo.pose_at((a.t_ns + b.t_ns) // 2)
    assert mid.position == pytest.approx(0.5 * (a.position + b.position), abs=1e-9)
    assert min(a.yaw, b.yaw) <= mid.yaw <= max(a.yaw, b.yaw)
    last = hist[-1]
    ahead = odo.pose_at(last.t_ns + 20_000_000)
    assert ahead.extrapolated and ahead.distance > last.distance
    with pytest.raises(PoseUnavailableError, match="after the newest"):
        odo.pose_at(last.t_ns + 10**9)
    with pytest.raises(PoseUnavailableError, match="before the oldest"):
        odo.pose_at(hist[0].t_ns - 1)
    with pytest.raises(PoseUnavailableError, match="no odometry"):
        Odometry(KIN, MPT).pose_at(0)


@given(
    roll=st.floats(-3, 3), pitch=st.floats(-1.5, 1.5), yaw=st.floats(-3, 3), u=st.floats(0, 1), dyaw=st.floats(-1, 1)
)
def test_rotation_interpolation(roll, pitch, yaw, u, dyaw):
    R = rpy_to_matrix(roll, pitch, yaw)
    np.testing.assert_allclose(Rotation.from_quat(Rotation.from_matrix(R).as_quat()).as_matrix(), R, atol=1e-9)
    np.testing.assert_allclose(interpolate_rotation(R, R, u), R, atol=1e-9)
    Ru = interpolate_rotation(rpy_to_matrix(0, 0, yaw), rpy_to_matrix(0, 0, yaw + dyaw), u)
    np.testing.assert_allclose(Ru, rpy_to_matrix(0, 0, yaw + u * dyaw), atol=1e-6)


@given(delays=st.lists(st.integers(50_000, 5_000_000), min_size=5, max_size=200), true_off=st.integers(0, 10**12))
def test_board_clock_lower_envelope(delays, true_off):
    """Mapped sample times never lie after the receive time and err by at most the least delay seen."""
    clk = BoardClock(window_s=1e6)
    for k, d in enumerate(delays):
        board_us = 1000 + k * 10_000
        true_host = board_us * 1000 + true_off
        mapped = clk.observe(board_us, true_host + d)
        assert mapped <= true_host + d
    least = min(delays)
    for k in range(len(delays)):
        board_us = 1000 + k * 10_000
        assert clk.to_host_ns(board_us) - (board_us * 1000 + true_off) == least


def test_history_adds_nothing_for_the_garbage_collector_to_walk():
    """10 minutes of poses are kept; a full collection must not have to walk them (it holds the
    GIL, and the heartbeat thread waits), yet every kept pose reads back as it was made."""
    odo = Odometry(KIN, MPT)
    vl, vr = KIN.to_tracks(0.5, 0.2)
    gc.collect()
    before = len(gc.get_objects())
    feed(odo, 5000, vl, vr)
    gc.collect()
    grown = len(gc.get_objects()) - before
    assert grown < 500  # one tracked Pose per sample would be 5000
    hist = odo.history()
    assert len(hist) == 5001
    assert hist[-1].t_ns == odo.latest().t_ns
    np.testing.assert_array_equal(hist[-1].T_world_base, odo.latest().T_world_base)
    mid = hist[2500]
    assert odo.pose_at(mid.t_ns).distance == mid.distance
    np.testing.assert_array_equal(odo.pose_at(mid.t_ns).covariance, mid.covariance)
