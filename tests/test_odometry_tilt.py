"""Tilt compensation: an accelerometer tilt sensor reads acceleration as pitch; the odometry removes it.

The synthetic robot drives a known profile on a known slope. Its tilt sensor is modelled as
the robot's is (and as ``hil_mocks.vehicle.TrackedVehicle.tilt_reading`` does): true tilt
minus ``atan2(a, g)`` of the forward acceleration (seen through the sensor's own 20 ms
low-pass), plus ``atan2(v*omega, g)`` on roll, plus white noise. The encoder counts reach
the host ``latency`` seconds after the tilt sample.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.robot.kinematics import TrackKinematics
from tunnelbot.robot.odometry import Odometry, OdometryNoise
from tunnelbot.robot.tilt_filter import G, TiltFilter

MPT = 1e-5  # m per tick (the robot's is 9.3e-6)
KIN = TrackKinematics(track_gauge=0.5, steering_efficiency=0.8)
DT = 0.01  # 100 Hz telemetry
SENSOR_TC = 0.02  # s, the accelerometer's own filter
TILT_NOISE = 0.002

# accelerate at 0.8 m/s^2 (the drive controller's limit) to 0.6 m/s, cruise, brake at 2 m/s^2 (a stop)
PROFILE = [(0.5, 0.0), (0.75, 0.8), (2.0, 0.0), (0.3, -2.0), (1.0, 0.0)]  # (duration s, accel m/s^2)


def drive(
    profile,
    slope: float,
    *,
    tilt: TiltFilter | None = None,
    latency: float = 0.0,
    omega: float = 0.0,
    seed: int = 0,
    wall: tuple[float, float, float] | None = None,
):
    """Drive ``profile`` up a slope of ``slope`` rad; returns (odometry, per-sample truth rows).

    ``wall = (t0, duration, jump)``: from ``t0`` the reading jumps by ``jump`` rad for
    ``duration`` s while the tracks keep turning (a wall contact: the body stops, the
    tracks slip, the sensor feels the impact).
    """
    rng = np.random.default_rng(seed)
    odo = Odometry(KIN, MPT, noise=OdometryNoise(tilt_noise=TILT_NOISE), tilt=tilt)
    pitch = -slope  # REP-103: climbing is nose up, negative pitch
    n = sum(round(d / DT) for d, _ in profile)
    accel = np.concatenate([np.full(round(d / DT) * 10, a) for d, a in profile])  # 1 kHz
    v = np.concatenate([[0.0], np.cumsum(accel) * 1e-3])
    s = np.concatenate([[0.0], np.cumsum(v[1:]) * 1e-3])  # path length along the slope
    a_seen = np.zeros_like(accel)  # what the accelerometer's filter passes
    k = 1 - math.exp(-1e-3 / SENSOR_TC)
    for i in range(1, len(accel)):
        a_seen[i] = a_seen[i - 1] + k * (accel[i] - a_seen[i - 1])
    lag = round(latency * 1000)
    rows = []
    for j in range(n):
        i = j * 10
        t = i * 1e-3
        seen = a_seen[min(i, len(a_seen) - 1)]
        p_read = pitch - math.atan2(seen, G) + rng.normal(0, TILT_NOISE)
        r_read = math.atan2(v[i] * omega, G) + rng.normal(0, TILT_NOISE)
        if wall is not None and wall[0] <= t < wall[0] + wall[1]:
            p_read += wall[2]
        dist = s[max(i - lag, 0)]
        yaw_ticks = round(omega * max(t - latency, 0) * KIN.effective_gauge / 2 / MPT)
        ticks = round(dist / MPT)
        pose = odo.update(
            board_time_us=1_000_000 + round(t * 1e6),
            host_rx_ns=round((1.0 + t) * 1e9) + 300_000,
            left_ticks=ticks - yaw_ticks,
            right_ticks=ticks + yaw_ticks,
            pitch=p_read,
            roll=r_read,
        )
        rows.append((t, v[i], accel[min(i, len(accel) - 1)], s[i], pose))
    return odo, rows


@pytest.mark.parametrize("latency", [0.0, 0.01, 0.03])
def test_accelerate_cruise_brake_on_a_slope(latency):
    """Pitch within 0.015 rad of the slope through every speed change; z follows the slope within 2 mm.

    Uncompensated, the same readings are 0.08 rad off while accelerating and 0.2 rad while
    braking; z then runs v^2/(2g) = 18 mm high in the cruise.
    """
    slope = 0.15
    _, rows = drive(PROFILE, slope, tilt=TiltFilter(encoder_latency=latency), latency=latency)
    _, raw = drive(PROFILE, slope, tilt=TiltFilter.raw(), latency=latency)
    err = [abs(p.pitch + slope) for *_, p in rows]
    raw_err = [abs(p.pitch + slope) for *_, p in raw]
    assert max(err) < 0.015, max(err)
    assert max(raw_err) > 0.15  # the readings really carry a/g
    # z follows the slope: z = s sin(slope) of the path the counts saw
    lag = round(latency / DT)
    z_err = [abs(p.position[2] - rows[max(k - lag, 0)][3] * math.sin(slope)) for k, (*_, p) in enumerate(rows)]
    raw_z = [abs(p.position[2] - raw[max(k - lag, 0)][3] * math.sin(slope)) for k, (*_, p) in enumerate(raw)]
    assert max(z_err) < 0.002, max(z_err)
    assert max(raw_z) > 0.015
    last = rows[-1][4]
    assert last.position[0] == pytest.approx(rows[-1 - lag][3] * math.cos(slope), abs=0.005)


def test_covariance_inflated_while_the_compensation_is_large():
    _, rows = drive(PROFILE, 0.1)
    var = {phase: [] for phase in ("still", "accel", "cruise", "brake")}
    for t, v, a, _, p in rows:
        phase = "accel" if a > 0 else "brake" if a < 0 else "cruise" if v > 0.5 else "still" if v == 0 else None
        if phase and t > 0.1:
            var[phase].append(p.covariance[4, 4])
    sig = {k: math.sqrt(np.median(x)) for k, x in var.items()}
    assert sig["still"] == pytest.approx(TILT_NOISE, rel=0.01)  # at rest: the sensor's accuracy
    assert sig["accel"] > 1.25 * sig["cruise"]
    assert sig["brake"] > sig["accel"]
    # ... and the covariance covers the errors it claims to (3 sigma), samples after start-up
    errs = [abs(p.pitch + 0.1) / math.sqrt(p.covariance[4, 4]) for *_, p in rows[10:]]
    assert np.mean(np.array(errs) < 3) > 0.95


def test_wall_contact_is_rejected():
    """A 0.57 rad jump for 80 ms (tracks still turning): refused, the pitch holds, then carries on."""
    slope = 0.1
    profile = [(0.5, 0.0), (0.5, 0.8), (2.0, 0.0)]
    odo, rows = drive(profile, slope, wall=(1.5, 0.08, 0.57))
    during = [p for t, *_, p in rows if 1.5 <= t < 1.6]
    assert all(abs(p.pitch + slope) < 0.02 for p in during)
    assert 6 <= odo.stats.tilt_rejected <= 10 and odo.stats.tilt_reacquired == 0
    # rejected readings leave the variance growing, not shrinking
    assert during[-1].covariance[4, 4] >= during[0].covariance[4, 4]
    after = [p for t, *_, p in rows if t > 1.7]
    assert all(abs(p.pitch + slope) < 0.01 for p in after)
    # z carried on along the slope through the contact
    assert rows[-1][4].position[2] == pytest.approx(rows[-1][3] * math.sin(slope), abs=0.005)
    # raw readings take the spike straight into the pose
    _, raw = drive(profile, slope, tilt=TiltFilter.raw(), wall=(1.5, 0.08, 0.57))
    assert max(abs(p.pitch + slope) for t, *_, p in raw if 1.5 <= t < 1.6) > 0.5


def test_real_tilt_step_is_reacquired():
    """A jump that stays (tipped onto a step) is believed after ``reacquire_s``."""
    tf = TiltFilter()
    odo, rows = drive([(0.5, 0.0), (0.5, 0.5), (1.5, 0.0)], 0.0, tilt=tf, wall=(1.2, 10.0, -0.4))
    assert odo.stats.tilt_reacquired == 1
    settled = [p for t, *_, p in rows if t > 1.2 + tf.reacquire_s + 5 * tf.time_constant + 0.02]
    assert settled and all(abs(p.pitch + 0.4) < 0.01 for p in settled)


def test_centripetal_roll_removed():
    """Turning at v*omega = 0.3 m/s^2 reads as 0.03 rad of roll; the pose stays level."""
    _, rows = drive([(0.5, 0.0), (0.5, 1.0), (2.0, 0.0)], 0.0, omega=0.6)
    _, raw = drive([(0.5, 0.0), (0.5, 1.0), (2.0, 0.0)], 0.0, omega=0.6, tilt=TiltFilter.raw())
    cruise = [p.roll for t, *_, p in rows if t > 1.5]
    assert max(abs(r) for r in cruise) < 0.006
    assert np.median([p.roll for t, *_, p in raw if t > 1.5]) > 0.02


def test_stale_count_is_not_an_acceleration():
    """A telemetry sample with stale counts (delta 0, then double) is not a 60 m/s^2 jolt."""
    odo = Odometry(KIN, MPT, noise=OdometryNoise(tilt_noise=TILT_NOISE))
    step = round(0.6 * DT / MPT)
    ticks = 0
    pitches = []
    for k in range(200):
        if k != 100:  # sample 100 repeats the previous counts
            ticks = (k + (k > 100)) * step if k > 100 else k * step
        pose = odo.update(
            board_time_us=1_000_000 + k * 10_000,
            host_rx_ns=(1_000_000 + k * 10_000) * 1000,
            left_ticks=ticks,
            right_ticks=ticks,
            pitch=-0.1,
            roll=0.0,
        )
        pitches.append(pose.pitch)
    assert max(abs(p + 0.1) for p in pitches) < 1e-9


def test_raw_filter_is_the_reading():
    odo = Odometry(KIN, MPT, tilt=TiltFilter.raw())
    for k, (p, r) in enumerate([(0.1, -0.05), (0.6, 0.2), (-0.3, 0.0)]):
        pose = odo.update(
            board_time_us=1_000_000 + k * 10_000,
            host_rx_ns=1_000_000_000 + k * 10_000_000,
            left_ticks=k * 1000,
            right_ticks=k * 1000,
            pitch=p,
            roll=r,
        )
        assert pose.pitch == pytest.approx(p) and pose.roll == pytest.approx(r)
    assert odo.stats.tilt_rejected == 0


@settings(deadline=None, max_examples=20)
@given(
    slope=st.floats(-0.3, 0.3),
    accels=st.lists(st.tuples(st.floats(0.2, 1.0), st.floats(-1.0, 1.0)), min_size=1, max_size=4),
    seed=st.integers(0, 2**16),
)
def test_any_speed_profile_keeps_pitch_on_the_slope(slope, accels, seed):
    """Any mix of accelerations up to 1 m/s^2 (within 0..1 m/s): pitch within 0.015 rad of the slope."""
    profile, v = [(0.3, 0.0)], 0.0
    for d, a in accels:
        v_new = min(1.0, max(0.0, v + a * d))
        if v_new != v:
            profile.append((round((v_new - v) / a, 2) or 0.01, a))
            v = v_new
        profile.append((0.2, 0.0))
    _, rows = drive(profile, slope, seed=seed, tilt=TiltFilter(encoder_latency=0.0))
    assert max(abs(p.pitch + slope) for *_, p in rows) < 0.015


@settings(max_examples=60, deadline=None)
@given(
    body=st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6)),
    mount=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-math.pi, math.pi)),
    yaw=st.floats(-math.pi, math.pi),
)
def test_a_mounted_sensors_reading_goes_back_to_the_body(body, mount, yaw):
    """What a sensor mounted ``R_base_sensor`` reads of its own frame, taken back through the
    mount, is the body's pitch and roll, whatever the heading and the mount's yaw."""
    from scipy.spatial.transform import Rotation
    from tunnelbot.robot.odometry import rpy_to_matrix
    from tunnelbot.robot.tilt_filter import tilt_in_base

    pitch, roll = body
    R_bs = rpy_to_matrix(*mount)
    R_ws = rpy_to_matrix(roll, pitch, yaw) @ R_bs
    _, p_s, r_s = Rotation.from_matrix(R_ws).as_euler("ZYX")
    got = tilt_in_base(float(p_s), float(r_s), R_bs)
    assert got == pytest.approx((pitch, roll), abs=1e-9)


def test_the_mount_takes_a_misaligned_sensors_bias_out_of_the_pose():
    """A sensor mounted 8 mrad nose down and 5 mrad left up reads a level floor as (8, 5) mrad:
    with its mount given, the odometry's pitch and roll are the floor's."""
    from tunnelbot.robot.odometry import rpy_to_matrix

    bias_p, bias_r = 0.008, 0.005
    poses = {}
    for name, mount in (("none", None), ("given", rpy_to_matrix(bias_r, bias_p, 0.0))):
        odo = Odometry(KIN, MPT, noise=OdometryNoise(tilt_noise=TILT_NOISE), tilt_mount=mount)
        rng = np.random.default_rng(1)
        for j in range(2000):  # 20 s: the tilt filter settles from level
            pose = odo.update(
                board_time_us=1_000_000 + j * 10_000,
                host_rx_ns=(1_000_000 + j * 10_000) * 1000,
                left_ticks=0,
                right_ticks=0,
                pitch=bias_p + rng.normal(0, TILT_NOISE),
                roll=bias_r + rng.normal(0, TILT_NOISE),
            )
        poses[name] = pose
    assert poses["none"].pitch == pytest.approx(bias_p, abs=0.001)
    assert poses["none"].roll == pytest.approx(bias_r, abs=0.001)
    assert poses["given"].pitch == pytest.approx(0.0, abs=0.001)
    assert poses["given"].roll == pytest.approx(0.0, abs=0.001)
    with pytest.raises(ValueError, match="rotation"):
        Odometry(KIN, MPT, tilt_mount=np.diag([1.0, 1.0, 2.0]))
