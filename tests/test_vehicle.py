"""Tracked-vehicle physics: track kinematics within the slip model's bounds, pose on the floor, sensors.

Bounds (from the hil_mocks.vehicle docstring, default parameters, flat floor):
straight drive v/(r·ω) in [0.98, 1.0] and |yaw rate| < 1e-3 rad/s; in-place turn at an ideal
1 rad/s: yaw rate / ideal in [0.75, 0.85]; turn efficiency falls as the turn rate rises; arcs
(0.1–1 m/s, |ideal| 0.05–0.8 rad/s): yaw rate / ideal in [0.5, 1], never reversed;
climbing a 0.2 rad grade slips more than on the flat, and less than 0.1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.hil_mocks.errors import SimError
from tunnelbot.hil_mocks.vehicle import TrackedVehicle, VehicleParams
from tunnelbot.hil_mocks.world import TunnelWorld
from tunnelbot.hil_mocks.world_config import Obstacle, default_world_config
from tunnelbot.typed_yaml import SchemaError, from_mapping

P = VehicleParams()
R = P.sprocket_radius


def flat(**kw) -> TunnelWorld:
    base = dict(length=30.0, support_kind="none", undulation=0.0, floor_roughness=0.0, wall_roughness=0.0,
                wall_resolution=0.3, floor_resolution=0.2)  # fmt: skip
    return TunnelWorld(default_world_config(**{**base, **kw}))


@pytest.fixture(scope="module")
def flat_world() -> TunnelWorld:
    return flat()


def run(veh: TrackedVehicle, seconds: float, wl: float, wr: float, flippers=(0.0, 0.0, 0.0, 0.0)) -> None:
    for _ in range(round(seconds / 0.001)):
        veh.step(0.001, wl, wr, flippers)


def test_straight_drive_kinematics_within_slip_bounds(flat_world):
    veh = TrackedVehicle(P, flat_world, seed=1, start_s=3.0)
    x0 = veh.T_world_base[:3, 3].copy()
    w = 0.8 / R
    run(veh, 0.5, w, w)  # settle
    xa, da, sa = veh.T_world_base[:3, 3].copy(), veh.distance_travelled, list(veh.sprocket_angle)
    run(veh, 2.0, w, w)
    xb = veh.T_world_base[:3, 3]
    ratio = veh.v / (R * w)
    assert 0.98 <= ratio <= 1.0
    assert abs(veh.omega) < 1e-3
    assert 0.0 <= veh.slip[0] <= 0.02 and veh.slip[0] == pytest.approx(veh.slip[1])
    # encoder truth: sprocket angle x radius x (1 - slip) = distance over ground
    dist = np.linalg.norm(xb - xa)
    assert dist == pytest.approx(veh.distance_travelled - da, rel=1e-6)
    assert dist == pytest.approx((veh.sprocket_angle[0] - sa[0]) * R * (1 - veh.slip[0]), rel=1e-4)
    assert abs(xb[1] - x0[1]) < 1e-6  # no lateral drift
    # rolling resistance is friction on each track (half the weight on the flat), breaking away at more
    rolling, breakaway = veh.rolling_friction()
    assert rolling[0] == pytest.approx(P.rolling_resistance * P.mass * 9.80665 / 2 * R, rel=1e-6)
    assert rolling[1] == pytest.approx(rolling[0]) and breakaway[0] > rolling[0]


def test_in_place_turn_kinematics_within_slip_bounds(flat_world):
    veh = TrackedVehicle(P, flat_world, seed=1, start_s=10.0)
    ideal = 1.0  # rad/s
    w = ideal * P.track_gauge / 2 / R
    run(veh, 0.3, -w, w)
    yaw0 = veh.yaw
    run(veh, 1.0, -w, w)
    eff = veh.omega / ideal
    assert 0.75 <= eff <= 0.85
    assert eff == pytest.approx(P.steering_efficiency, abs=0.01)  # calibrated to the robot config
    assert (veh.yaw - yaw0) == pytest.approx(veh.omega * 1.0, rel=1e-3)
    assert abs(veh.v) < 1e-9
    assert np.linalg.norm(veh.T_world_base[:2, 3] - flat_world.centerline(10.0)[:2, 3]) < 1e-6
    # both tracks slip by the same amount, consistent with the yaw rate
    assert veh.slip[0] == pytest.approx(1 - eff, abs=1e-6) and veh.slip[1] == pytest.approx(1 - eff, abs=1e-6)
    tl, tr = veh.load_torque()
    assert tl < 0 < tr  # turning resistance opposes each track's motion


def test_turn_efficiency_falls_with_turn_rate(flat_world):
    effs = []
    for ideal in (0.3, 1.0, 2.0):
        veh = TrackedVehicle(P, flat_world, seed=1, start_s=10.0)
        w = ideal * P.track_gauge / 2 / R
        run(veh, 0.3, -w, w)
        effs.append(veh.omega / ideal)
    assert effs[0] > effs[1] > effs[2] >= P.min_steering_efficiency


@settings(max_examples=15, deadline=None)
@given(v=st.floats(0.1, 1.0), turn=st.floats(-0.8, 0.8))
def test_arc_drive_has_yaw_rate_between_ideal_and_slip_bound(flat_world, v, turn):
    veh = TrackedVehicle(P, flat_world, seed=2, start_s=10.0)
    wl, wr = (v - turn * P.track_gauge / 2) / R, (v + turn * P.track_gauge / 2) / R
    run(veh, 0.1, wl, wr)
    ideal = (wr - wl) * R / P.track_gauge
    if abs(ideal) >= 0.05:
        assert 0.5 <= veh.omega / ideal <= 1.0
    else:
        assert veh.omega * ideal >= 0 and abs(veh.omega) <= abs(ideal)
    assert 0.9 * v <= veh.v <= v + 1e-12


def test_climbing_slips_more_than_flat_and_pitches_with_the_grade():
    slope = 0.2
    up = flat(slope=slope)
    veh_up = TrackedVehicle(P, up, seed=0, start_s=3.0)
    veh_flat = TrackedVehicle(P, flat(), seed=0, start_s=3.0)
    w = 0.5 / R
    run(veh_up, 1.0, w, w)
    run(veh_flat, 1.0, w, w)
    assert veh_flat.slip[0] < veh_up.slip[0] < 0.1
    assert veh_up.load_torque()[0] > veh_flat.load_torque()[0]
    # pitch > 0 is nose down: climbing a grade gives pitch = -slope
    assert veh_up.pitch == pytest.approx(-slope, abs=2e-3)
    assert abs(veh_up.roll) < 1e-3
    # the base origin stays on the floor
    T = veh_up.T_world_base
    assert T[2, 3] == pytest.approx(float(up.floor_height(T[0, 3], T[1, 3])), abs=5e-3)


def test_cross_slope_rolls_the_body():
    w = flat(cross_slope=0.1)
    veh = TrackedVehicle(P, w, seed=0, start_s=5.0)
    run(veh, 0.1, 0.0, 0.0)
    assert veh.roll == pytest.approx(0.1, abs=2e-3)  # left side up
    tl, tr = veh.load_torque()
    assert tl == pytest.approx(0.0, abs=1e-9) and tr == pytest.approx(0.0, abs=1e-9)


def test_flippers_down_lift_the_body_and_respect_limits(flat_world):
    veh = TrackedVehicle(P, flat_world, seed=0, start_s=5.0)
    run(veh, 0.2, 0.0, 0.0, (-1.2, -1.2, -1.2, -1.2))
    lift = -(P.sprocket_radius + P.flipper_length * math.sin(-1.2) - P.flipper_tip_radius)
    z_floor = float(flat_world.floor_height(*veh.T_world_base[:2, 3]))
    assert veh.T_world_base[2, 3] - z_floor == pytest.approx(lift, abs=2e-3)
    assert all(t < 0 for t in veh.flipper_load_torque())  # the floor pushes the arms up
    # only the front arms down: the nose rises (pitch < 0)
    veh2 = TrackedVehicle(P, flat_world, seed=0, start_s=5.0)
    run(veh2, 0.2, 0.0, 0.0, (-1.0, -1.0, 0.5, 0.5))
    assert veh2.pitch < -0.05
    # commanded beyond the mechanical stops: clamped and flagged
    veh.step(0.001, 0.0, 0.0, (-3.0, 0.0, 3.0, 0.0))
    assert veh.flipper_angles[0] == P.flipper_min_angle and veh.flipper_angles[2] == P.flipper_max_angle
    assert veh.flipper_at_limit == (True, False, True, False)


def test_obstacle_blocks_the_vehicle_and_loads_the_tracks():
    w = flat(obstacles=[Obstacle(s=6.0, offset=0.0, length=0.4, width=1.0, height=0.5)])
    veh = TrackedVehicle(P, w, seed=0, start_s=4.0)
    rng = np.random.default_rng(0)
    w_ = 0.5 / R
    run(veh, 3.0, w_, w_)
    front = veh.T_world_base[0, 3] + P.body_length / 2
    assert 5.7 <= front <= 5.81  # stopped at the obstacle face (6.0 - 0.2)
    assert veh.blocked and veh.v == 0.0
    assert veh.slip[0] == pytest.approx(1.0)
    assert veh.load_torque()[0] == pytest.approx(P.traction * P.mass * 9.80665 / 2 * R, rel=0.02)
    r = veh.range_reading(rng)
    assert r is not None and r == pytest.approx(5.8 - (veh.T_world_base[0, 3] + P.range_xyz[0]), abs=0.05)
    # backing off frees it
    run(veh, 0.5, -w_, -w_)
    assert not veh.blocked and veh.v < 0


def test_range_and_tilt_sensors_have_their_noise_and_limits(flat_world):
    veh = TrackedVehicle(P, flat_world, seed=5, start_s=24.0)
    rng = np.random.default_rng(1)
    true = veh.range_true()
    expect = flat_world.length - (24.0 + P.range_xyz[0])
    assert true == pytest.approx(expect, abs=0.01)
    readings = np.array([veh.range_reading(rng) for _ in range(2000)])
    assert readings.mean() == pytest.approx(true, abs=0.002)
    assert readings.std() == pytest.approx(P.range_noise_std, rel=0.1)
    far = TrackedVehicle(P, flat_world, seed=5, start_s=2.0)
    assert far.range_true() is None and far.range_reading(rng) is None  # beyond max range
    tilts = np.array([veh.tilt_reading(rng) for _ in range(2000)])
    assert tilts.mean(axis=0) == pytest.approx(veh.tilt_bias, abs=3e-4)
    assert tilts.std(axis=0) == pytest.approx([P.tilt_noise_std] * 2, rel=0.1)
    other = TrackedVehicle(P, flat_world, seed=6, start_s=24.0)
    assert other.tilt_bias != veh.tilt_bias


def test_deterministic_for_a_seed():
    w = TunnelWorld(default_world_config(length=12.0, curvature=0.05, floor_roughness=0.02, support_kind="none"))

    def trace(seed):
        veh = TrackedVehicle(P, w, seed=seed, start_s=2.0)
        rng = np.random.default_rng(seed)
        out = []
        for k in range(1500):
            veh.step(0.001, 6.0 + 2 * math.sin(k / 200), 7.0, (0.1, 0.1, -0.2, -0.2))
            if k % 100 == 0:
                out.append((*veh.T_world_base.ravel(), *veh.tilt_reading(rng), veh.range_reading(rng) or -1))
        return np.array(out)

    a, b = trace(3), trace(3)
    assert np.array_equal(a, b)


def test_start_outside_the_tunnel_and_bad_step_fail_clearly(flat_world):
    with pytest.raises(SimError, match="start_s"):
        TrackedVehicle(P, flat_world, seed=0, start_s=99.0)
    veh = TrackedVehicle(P, flat_world, seed=0, start_s=5.0)
    with pytest.raises(SimError, match="dt"):
        veh.step(0.0, 1.0, 1.0)


def test_params_load_from_mapping_and_from_a_config_like_object():
    with pytest.raises(SchemaError, match="flipper_min_angle"):
        from_mapping(VehicleParams, {"flipper_min_angle": 1.0, "flipper_max_angle": 0.5})

    class Geometry:  # the attributes the robot config's geometry has
        track_gauge = 0.55
        sprocket_radius = 0.09
        mass = 70.0
        encoder_ticks_per_rev = 2048  # not a vehicle field: ignored

    p = VehicleParams.from_config(Geometry, range_max=5.0)
    assert (p.track_gauge, p.sprocket_radius, p.mass, p.range_max) == (0.55, 0.09, 70.0, 5.0)
