"""Drive control: accel limits, supervisor gate, waypoint and route following on an ideal unicycle."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.robot.config import load_config
from tunnelbot.robot.drive import DriveController, RouteFollower, waypoint_command
from tunnelbot.robot.kinematics import TrackKinematics
from tunnelbot.robot.safety import SafetyInput, Supervisor

CFG = load_config()
LIM = CFG.limits
KIN = TrackKinematics.from_geometry(CFG.geometry)


@settings(deadline=None, max_examples=40)
@given(v=st.floats(-2, 2), w=st.floats(-3, 3), dt=st.floats(0.005, 0.05))
def test_accel_and_speed_limits(v, w, dt):
    ctl = DriveController(KIN, LIM)
    ctl.request(v, w)
    prev_v = prev_w = 0.0
    for _ in range(200):
        cmd = ctl.step(dt)
        assert abs(ctl.v - prev_v) <= LIM.max_linear_accel * dt + 1e-9
        assert abs(ctl.omega - prev_w) <= LIM.max_angular_accel * dt + 1e-9
        assert max(abs(cmd.left), abs(cmd.right)) <= LIM.max_track_speed + 1e-9
        assert abs(cmd.v) <= LIM.max_linear_speed + 1e-9
        prev_v, prev_w = ctl.v, ctl.omega
    assert ctl.v == pytest.approx(max(-LIM.max_linear_speed, min(LIM.max_linear_speed, v)))


def test_supervisor_stop_is_immediate():
    t = [0]
    sup = Supervisor(LIM, clock=lambda: t[0], tilt_persistence_s=0.0)
    ctl = DriveController(KIN, LIM, sup)
    ctl.request(0.5, 0.0)
    for _ in range(100):
        ctl.step(0.02)
    assert ctl.v == pytest.approx(0.5)
    sup.update(SafetyInput(host_time_ns=0, speed=0.5, range_m=None, pitch=0.7, roll=0.0))
    cmd = ctl.step(0.02)
    assert cmd.blocked and cmd.v == 0.0 and cmd.left == cmd.right == 0.0


def simulate(follower, x, y, yaw, dt=0.05, steps=4000):
    ctl = DriveController(KIN, LIM)
    path = []
    for _ in range(steps):
        v, w, done = follower(x, y, yaw)
        if done:
            return x, y, yaw, path, True
        ctl.request(v, w)
        cmd = ctl.step(dt)
        yaw += cmd.omega * dt
        x += cmd.v * math.cos(yaw) * dt
        y += cmd.v * math.sin(yaw) * dt
        path.append((x, y))
    return x, y, yaw, path, False


@settings(deadline=None, max_examples=25)
@given(gx=st.floats(-4, 4), gy=st.floats(-4, 4), yaw=st.floats(-math.pi, math.pi))
def test_waypoint_reached_from_any_heading(gx, gy, yaw):
    def law(x, y, th):
        return waypoint_command(x, y, th, (gx, gy), max_v=0.6, max_omega=1.0, tolerance=0.1)

    x, y, _, _, done = simulate(law, 0.0, 0.0, yaw)
    assert done
    assert math.hypot(x - gx, y - gy) <= 0.1 + 1e-9


def test_route_closed_loop_tracks_the_polyline():
    square = [(0, 0), (4, 0), (4, 3), (0, 3), (0, 0)]
    f = RouteFollower(square, max_v=0.6, max_omega=1.0, lookahead=0.4, tolerance=0.1)
    x, y, _, path, done = simulate(f.command, 0.0, 0.0, 0.0)
    assert done and math.hypot(x, y) <= 0.1 + 1e-9
    assert f.progress == pytest.approx(f.length, abs=0.5)
    # never far from the route
    pts = np.array(square, float)

    def dist(p):
        best = math.inf
        for a, b in itertools.pairwise(pts):
            u = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
            best = min(best, float(np.linalg.norm(a + u * (b - a) - p)))
        return best

    assert max(dist(np.array(p)) for p in path) < 0.4


def test_route_needs_points():
    with pytest.raises(ValueError, match="waypoint"):
        RouteFollower(np.zeros((0, 2)), max_v=1, max_omega=1)


def test_a_robot_settling_back_after_a_stop_keeps_its_progress():
    """Seen on the twins: stopped 8 cm past a waypoint, the robot settles 1 mm back; the progress
    jumped to the next waypoint, 42 cm on, and the capture scanned the next station where it stood."""
    f = RouteFollower([(1.0, 0.0), (1.5, 0.0), (2.0, 0.0), (2.5, 0.0)], max_v=0.5, max_omega=1.0)
    f.command(1.582, 0.0, 0.0)
    assert f.progress == pytest.approx(0.582)
    f.command(1.581, 0.0, 0.0)
    assert f.progress == pytest.approx(0.582)  # was 1.0
    f.command(1.7, 0.01, 0.0)
    assert f.progress == pytest.approx(0.7)


@settings(deadline=None, max_examples=60)
@given(
    spacing=st.floats(0.2, 3.0),
    bend=st.floats(-0.3, 0.3),
    steps=st.lists(st.tuples(st.floats(-0.05, 0.3), st.floats(-0.05, 0.05)), min_size=1, max_size=60),
)
def test_progress_follows_the_robot_along_the_route(spacing, bend, steps):
    """Whatever the waypoints' spacing, moving back and forth near the route never puts the progress
    ahead of the farthest point the robot came near (nor lets it fall back)."""
    s_way = np.arange(0.0, 20.0 + spacing, spacing)
    heading = bend * s_way / 20.0  # a gentle curve
    pts = np.column_stack([np.cumsum(np.cos(heading)) * spacing, np.cumsum(np.sin(heading)) * spacing])
    f = RouteFollower(pts, max_v=0.5, max_omega=1.0, lookahead=0.5)
    along, reached, last = 0.0, 0.0, 0.0
    for ds, lateral in steps:
        along = min(max(0.0, along + ds), f.length - 1.0)
        a = f._point_at(along)
        b = f._point_at(along + 1e-3)
        t = (b - a) / np.linalg.norm(b - a)
        f.command(*(a + lateral * np.array([-t[1], t[0]])), 0.0)
        reached = max(reached, along)
        assert f.progress >= last - 1e-9
        assert f.progress <= reached + 0.1, (f.progress, reached)
        last = f.progress
