"""Tilt compensation against the twins: a sloped drive through the real pty, pitch and z vs ground truth.

The twins' tilt sensor (``TrackedVehicle.tilt_reading``) is accelerometer-type: it reads the
filtered track acceleration as pitch (``- accel / g``) and ``v * omega / g`` as roll. The
robot's odometry (compensated, the default :class:`TiltFilter`) and a second odometry fed the
same telemetry with :meth:`TiltFilter.raw` (the readings taken straight) are compared
with the ground truth on the same run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tunnelbot.hil_mocks.world_config import default_world_config
from tunnelbot.robot.config import load_config
from tunnelbot.robot.kinematics import TrackKinematics
from tunnelbot.robot.odometry import Odometry, OdometryNoise
from tunnelbot.robot.robot import Robot
from tunnelbot.robot.tilt_filter import TiltFilter
from waiting import run_for

CFG = load_config()
SLOPE = 0.1  # rad, climbing


@pytest.mark.slow
def test_sloped_drive_z_error_shrinks_with_compensation(make_sim):
    world = default_world_config(
        support_kind="none", width=8.0, section="rectangular", slope=SLOPE, undulation=0.0, floor_roughness=0.0
    )
    sim = make_sim(start_s=5.0, world=world, seed=7)
    geo = CFG.geometry
    raw = Odometry(
        TrackKinematics.from_geometry(geo),
        geo.metres_per_tick,
        noise=OdometryNoise(tilt_noise=CFG.sensors.tilt.noise_std),
        tilt=TiltFilter.raw(),
    )
    rows = []
    with Robot.open(CFG, sim.serial_port) as robot:

        def on_telemetry(s):
            p_raw = raw.update(
                board_time_us=s.board_time_us,
                host_rx_ns=s.host_time_ns,
                left_ticks=s.track_ticks[0],
                right_ticks=s.track_ticks[1],
                pitch=s.pitch,
                roll=s.roll,
            )
            rows.append((robot.odometry.latest(), p_raw, sim.truth()))

        robot.board.add_telemetry_callback(on_telemetry)  # after the robot's own: its pose is this sample's
        run_for(sim, 0.3, "standing")
        robot.drive(0.6, 0.0)
        run_for(sim, 2.5, "up the slope")
        robot.stop()
        run_for(sim, 1.0, "stopping")
    rows = [r for r in rows if r[0] is not None and r[1] is not None]
    comp, rw, tr = zip(*rows, strict=True)
    c0, r0, t0 = comp[0], rw[0], tr[0]
    true_pitch = np.array([t["pitch"] for t in tr])
    true_z = np.array([t["z"] - t0["z"] for t in tr])
    moving = np.array([abs(t["v"]) > 0.02 for t in tr])
    pitch_err = {
        "comp": np.array([p.pitch for p in comp]) - true_pitch,
        "raw": np.array([p.pitch for p in rw]) - true_pitch,
    }
    z_err = {
        "comp": np.array([p.position[2] - c0.position[2] for p in comp]) - true_z,
        "raw": np.array([p.position[2] - r0.position[2] for p in rw]) - true_z,
    }
    rms = {k: float(np.sqrt(np.mean(v[moving] ** 2))) for k, v in pitch_err.items()}
    zmax = {k: float(np.abs(v[moving]).max()) for k, v in z_err.items()}
    climbed = float(true_z[-1])
    print(
        f"sloped drive: climbed {climbed:.3f} m; pitch rms error while moving raw {rms['raw']:.4f} "
        f"compensated {rms['comp']:.4f} rad; max |z error| raw {zmax['raw']:.4f} compensated {zmax['comp']:.4f} m"
    )
    assert climbed > 0.7 * math.sin(SLOPE)  # it really drove up the slope
    assert rms["raw"] > 0.03  # the readings carry a/g: what the test is about
    assert rms["comp"] < rms["raw"] / 3
    assert zmax["comp"] < 0.6 * zmax["raw"]
    assert robot.odometry.stats.tilt_rejected <= 0.05 * len(rows)  # the gate is not fighting normal driving


@pytest.mark.slow
def test_the_configured_tilt_mount_takes_the_twins_sensor_bias_out_of_the_live_odometry(make_sim):
    """The twin's tilt sensor of seed 3 reads 10.0 mrad pitch and 9.2 mrad roll high. A robot whose
    config gives that as the sensor's mount (``sensors.tilt.mount.rpy``, as ``reconstruct``
    suggests) has the floor's pitch and roll in its live odometry; one fed the same telemetry
    without it carries the bias."""
    from dataclasses import replace

    world = default_world_config(support_kind="none", width=8.0, section="rectangular", slope=0.0,
                                 cross_slope=0.0, undulation=0.0, floor_roughness=0.0)  # fmt: skip
    sim = make_sim(start_s=5.0, world=world, seed=3)
    bias_p, bias_r = sim.vehicle.tilt_bias
    assert abs(bias_p) > 0.008 and abs(bias_r) > 0.008  # the seed's bias, big enough to see
    t = CFG.sensors.tilt
    cfg = replace(CFG, sensors=replace(CFG.sensors, tilt=replace(t, mount=replace(t.mount, rpy=(bias_r, bias_p, 0.0)))))
    geo = CFG.geometry
    plain = Odometry(TrackKinematics.from_geometry(geo), geo.metres_per_tick,
                     noise=OdometryNoise(tilt_noise=t.noise_std))  # fmt: skip
    rows = []
    with Robot.open(cfg, sim.serial_port) as robot:

        def on_telemetry(s):
            p = plain.update(board_time_us=s.board_time_us, host_rx_ns=s.host_time_ns, left_ticks=s.track_ticks[0],
                             right_ticks=s.track_ticks[1], pitch=s.pitch, roll=s.roll)  # fmt: skip
            rows.append((robot.odometry.latest(), p, sim.truth()))

        robot.board.add_telemetry_callback(on_telemetry)
        run_for(sim, 4.0, "standing: the tilt filters settle")
    late = [r for r in rows[len(rows) // 2 :] if r[0] is not None and r[1] is not None]
    assert len(late) > 50
    err = {
        name: (
            np.median([r[k].pitch - r[2]["pitch"] for r in late]),
            np.median([r[k].roll - r[2]["roll"] for r in late]),
        )
        for k, name in ((0, "mounted"), (1, "plain"))
    }
    assert err["plain"] == pytest.approx((bias_p, bias_r), abs=0.002)
    assert np.abs(err["mounted"]).max() < 0.002, err
