"""The tilt sensor's bias, found from the places the robot stood on facing two ways."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from test_recon_scenes import INTR, T_BASE_CAMERA, Renderer, corridor
from tunnelbot.recon.pipeline import ReconConfig, RGBDFrame, Sensor, reconstruct
from tunnelbot.recon.pointcloud import CloudConfig
from tunnelbot.recon.tilt_bias import TiltBiasConfig, _spots, _stands, estimate_tilt_bias
from tunnelbot.recon.trajectory import Trajectory

RATE = 100.0  # Hz, the odometry stream


def _gradient(x: float, y: float) -> np.ndarray:
    """The floor's slope (dh/dx, dh/dy) at (x, y): a rolling floor with a cross-fall."""
    return np.array([0.04 * np.cos(1.3 * x) + 0.01, 0.03 + 0.01 * np.sin(0.7 * x + y)])


def _attitude(x: float, y: float, yaw: float) -> tuple[float, float]:
    """True (pitch, roll) of a body at (x, y) heading ``yaw`` (REP-103: pitch nose down, roll left up)."""
    s = _gradient(x, y)
    u, v = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    return float(-np.arctan(s @ u)), float(np.arctan(s @ v))


def _pose(x, y, z, yaw, pitch, roll) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    T[:3, 3] = (x, y, z)
    return T


def _run(bias, *, turns=(np.pi,), stations=(0.0, 1.5, 3.0, 4.5), yaw_slip=0.0, noise=0.0005, seed=0):
    """A stop-and-scan run's odometry (100 Hz): at each station stand 1.5 s, pivot by each of ``turns``
    (standing 1.5 s after each; the wheels' yaw is off by ``yaw_slip`` per pivot) and back, then drive on.
    Returns (measured odometry with ``bias`` added to its pitch and roll, true trajectory)."""
    rng = np.random.default_rng(seed)
    t, meas, true = [], [], []
    state = {"t": 0.0, "x": 0.0, "yaw": 0.0, "yaw_odo": 0.0}
    p_true, p_odo = np.zeros(3), np.zeros(3)  # each integrates the travel along its own attitude

    def emit(duration, x1, yaw1, yaw_odo1):
        nonlocal p_true, p_odo
        n = max(int(duration * RATE), 1)
        x0, y0, o0 = state["x"], state["yaw"], state["yaw_odo"]
        d = (x1 - x0) / n  # travel per step
        for k in range(1, n + 1):
            f = k / n
            x, yaw, yaw_o = x0 + f * (x1 - x0), y0 + f * (yaw1 - y0), o0 + f * (yaw_odo1 - o0)
            p, r = _attitude(x, 0.0, yaw)
            state["t"] += 1.0 / RATE
            t.append(state["t"])
            Tt = _pose(*p_true, yaw, p, r)
            p_true = p_true + Tt[:3, :3] @ (d, 0.0, 0.0)
            Tt[:3, 3] = p_true
            true.append(Tt)
            pm, rm = p + bias[0] + rng.normal(0, noise), r + bias[1] + rng.normal(0, noise)
            Tm = _pose(*p_odo, yaw_o, pm, rm)
            p_odo = p_odo + Tm[:3, :3] @ (d, 0.0, 0.0)
            Tm[:3, 3] = p_odo
            meas.append(Tm)
        state.update(x=x1, yaw=yaw1, yaw_odo=yaw_odo1)

    emit(1.5, 0.0, 0.0, 0.0)
    for s in stations:
        emit(max(s - state["x"], 0.01) / 0.5, s, 0.0, state["yaw_odo"])  # drive at 0.5 m/s
        emit(1.5, s, 0.0, state["yaw_odo"])
        for turn in turns:
            emit(3.0, s, turn, state["yaw_odo"] + turn * (1 + yaw_slip))
            emit(1.5, s, turn, state["yaw_odo"])
            emit(3.0, s, 0.0, state["yaw_odo"] - turn * (1 + yaw_slip))
            emit(1.5, s, 0.0, state["yaw_odo"])
    return Trajectory.from_lists(t, meas), Trajectory.from_lists(t, true)


@pytest.mark.parametrize("bias", [(0.009, -0.006), (-0.004, 0.011), (0.0, 0.0)])
def test_bias_found_from_look_back_pivots_on_a_sloping_floor(bias):
    odo, _ = _run(bias)
    est = estimate_tilt_bias(odo)
    assert est is not None and est.spots == 4  # one per station, stood on facing both ways
    # the floor pitches and rolls by 20-50 mrad at the stands; the bias comes out within 0.5 mrad
    assert est.pitch == pytest.approx(bias[0], abs=5e-4) and est.roll == pytest.approx(bias[1], abs=5e-4)


def test_a_forward_only_run_says_not_observable():
    odo, _ = _run((0.01, 0.01), turns=())
    assert estimate_tilt_bias(odo) is None


def test_a_quarter_turn_is_not_a_reversal_unless_allowed_and_then_still_separates_slope_from_bias():
    odo, _ = _run((0.008, -0.005), turns=(np.pi / 2,))
    assert estimate_tilt_bias(odo) is None  # default min_turn 2 rad
    est = estimate_tilt_bias(odo, TiltBiasConfig(min_turn=1.4))
    assert est is not None
    assert est.pitch == pytest.approx(0.008, abs=1e-3) and est.roll == pytest.approx(-0.005, abs=1e-3)


def test_stands_apart_are_not_one_spot():
    """Two stands facing opposite ways on different floor say nothing about the bias."""
    odo, _ = _run((0.01, 0.0), turns=(np.pi,), stations=(0.0,))
    assert estimate_tilt_bias(odo) is not None
    P = odo.poses.copy()
    yaw = Rotation.from_matrix(P[:, :3, :3]).as_euler("ZYX")[:, 0]
    P[np.abs(yaw) > 2.0, 0, 3] += 0.5  # it stood 0.5 m further on when it faced back
    moved = Trajectory(odo.times, P)
    assert estimate_tilt_bias(moved) is None
    assert estimate_tilt_bias(moved, TiltBiasConfig(max_distance=0.6)) is not None


def test_a_stand_where_the_body_still_rocks_is_left_out():
    """After a pivot the tracks hunt and the chassis rocks by several mrad while the wheels barely turn:
    such a stand would pull its spot off by as much, so it is not used."""
    bias = (0.006, -0.004)
    odo, _ = _run(bias, stations=(0.0, 1.5, 3.0), noise=0.0)
    P = odo.poses.copy()
    ypr = Rotation.from_matrix(P[:, :3, :3]).as_euler("ZYX")
    back = np.flatnonzero(np.abs(ypr[:, 0]) > 3.0)
    first = back[back < back[0] + 150]  # the first look-back's stand
    rock = 0.012 * np.sin(np.arange(len(first)) * 0.7) + 0.008  # ±12 mrad and a lean of 8 mrad
    ypr[first, 1] += rock
    P[first, :3, :3] = Rotation.from_euler("ZYX", ypr[first]).as_matrix()
    rocking = Trajectory(odo.times, P)
    est = estimate_tilt_bias(rocking)
    assert est.spots == estimate_tilt_bias(odo).spots - 1  # its spot was no longer faced back
    assert est.pitch == pytest.approx(bias[0], abs=5e-4)
    kept = estimate_tilt_bias(rocking, TiltBiasConfig(max_rocking=1.0))
    assert abs(kept.pitch - bias[0]) > abs(est.pitch - bias[0])


def test_one_look_back_gives_an_estimate_that_is_shown_but_not_applied():
    """One spot faced both ways has nothing to be checked against: its estimate is refused with the
    count, so the report shows the numbers and why they were not used; min_spots 1 accepts it."""
    bias = (0.006, -0.004)
    odo, _ = _run(bias, stations=(0.0,), noise=0.0)
    est = estimate_tilt_bias(odo)
    assert est.spots == 1 and est.pitch == pytest.approx(bias[0], abs=5e-4)
    why = est.refusal(TiltBiasConfig())
    assert why.startswith("1 spot(s) faced both ways, 2 needed"), why
    assert est.refusal(TiltBiasConfig(min_spots=1)) is None


def test_spots_that_disagree_are_refused_not_averaged():
    """Two stations, one of them on a stand that settled 30 mrad off: the median of two spots is
    no bias but a coin toss, and the spread says so."""
    odo, _ = _run((0.006, -0.004), stations=(0.0, 1.5), noise=0.0)
    P = odo.poses.copy()
    ypr = Rotation.from_matrix(P[:, :3, :3]).as_euler("ZYX")
    back = np.flatnonzero(np.abs(ypr[:, 0]) > 3.0)
    first = back[back < back[0] + 150]
    ypr[first, 1] += 0.03  # settled on a stone: steady, so no rocking to drop it by
    P[first, :3, :3] = Rotation.from_euler("ZYX", ypr[first]).as_matrix()
    est = estimate_tilt_bias(Trajectory(odo.times, P))
    assert est.spots == 2 and est.spread > TiltBiasConfig().max_spread
    assert "disagree" in est.refusal(TiltBiasConfig())
    assert estimate_tilt_bias(odo).refusal(TiltBiasConfig()) is None


def test_two_pairs_sharing_one_bad_stand_do_not_outvote_a_good_spot():
    """A look-back stands three times on its spot, so its stand facing back is in two pairs: when that
    stand rested on a stone, both pairs are off alike and agree. Counted as pairs, they outvote a good
    look-back whose first stand was lost (here: still rocking) and the median takes the stone's
    error with no spread to show it. Counted as spots, the two disagree and the estimate is refused."""
    bias = (0.006, -0.004)
    odo, _ = _run(bias, stations=(0.0, 1.5), noise=0.0)
    P = odo.poses.copy()
    ypr = Rotation.from_matrix(P[:, :3, :3]).as_euler("ZYX")
    back = np.flatnonzero(np.abs(ypr[:, 0]) > 3.0)
    first_before = np.flatnonzero(odo.times < odo.times[back[0]] - 3.0)  # stood at the first station
    ypr[first_before, 1] += 0.012 * np.sin(np.arange(len(first_before)) * 0.7)  # still rocking: left out
    second_back = back[back > back[0] + 300]  # the second look-back's stand facing back
    ypr[second_back, 1] += 0.03  # on a stone
    P[:, :3, :3] = Rotation.from_euler("ZYX", ypr).as_matrix()
    est = estimate_tilt_bias(Trajectory(odo.times, P))
    spots = _spots(_stands(Trajectory(odo.times, P), TiltBiasConfig()), TiltBiasConfig())
    assert [len(spot) for spot in spots] == [2, 3]  # the first lost its stand before; the second has all three
    assert est.spots == 2 and "disagree" in est.refusal(TiltBiasConfig())


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(
    bp=st.floats(-0.02, 0.02),
    br=st.floats(-0.02, 0.02),
    turn=st.floats(2.2, np.pi),
    slip=st.floats(-0.05, 0.05),
)
def test_bias_recovered_whatever_the_pivot_angle_and_its_yaw_slip(bp, br, turn, slip):
    odo, _ = _run((bp, br), turns=(turn,), stations=(0.0, 2.0), yaw_slip=slip, noise=0.0)
    est = estimate_tilt_bias(odo)
    assert est is not None
    # the wheels' yaw is off by up to 5 % of the turn: the slope is resolved at a heading that
    # much wrong, which leaves (slip * turn) * slope ~ 0.16 rad * 0.05 of error at worst
    tol = 2e-4 + abs(slip) * turn * 0.06
    assert abs(est.pitch - bp) < tol and abs(est.roll - br) < tol


def test_corrected_odometry_has_the_true_attitude_and_keeps_the_wheels_increments():
    bias = (0.01, -0.007)
    odo, true = _run(bias, noise=0.0)
    est = estimate_tilt_bias(odo)
    fixed = est.corrected(odo)
    e_raw = Rotation.from_matrix(odo.poses[:, :3, :3]).as_euler("ZYX")
    e_fix = Rotation.from_matrix(fixed.poses[:, :3, :3]).as_euler("ZYX")
    e_true = Rotation.from_matrix(true.poses[:, :3, :3]).as_euler("ZYX")
    assert np.abs(e_raw[:, 1:] - e_true[:, 1:]).max() > 0.006
    assert np.abs(e_fix[:, 1:] - e_true[:, 1:]).max() < 5e-4
    # the path re-integrated along the corrected attitude: the bias's z drift is gone
    dz_raw = np.abs(odo.positions[:, 2] - true.positions[:, 2]).max()
    assert dz_raw > 0.02 and np.abs(fixed.positions - true.positions).max() < 0.1 * dz_raw
    # body-frame increments: what the wheels measured where the heading held, and across a pivot
    # (the bias turned with the body, so the raw increment is off by ~2 b d) the true one
    inc = [(np.linalg.inv(T.poses[a]) @ T.poses[b])[:3, 3] for T in (odo, fixed, true) for a, b in [(0, 200)]]
    assert np.abs(inc[1] - inc[0]).max() < 1e-6 and np.abs(inc[1] - inc[2]).max() < 1e-6
    a, b = 700, len(odo) - 1
    inc_raw, inc_fix, inc_true = ((np.linalg.inv(T.poses[a]) @ T.poses[b])[:3, 3] for T in (odo, fixed, true))
    assert np.abs(inc_raw - inc_true).max() > 0.02 > 10 * np.abs(inc_fix - inc_true).max()


def _frames_at_stands(odo: Trajectory, true: Trajectory, every: int = 150):
    r = Renderer(corridor(length=20.0, features=True))
    rng = np.random.default_rng(1)
    idx = np.arange(1, len(odo) - 1, every)
    return [RGBDFrame(float(odo.times[i]), r.depth(true.poses[i], 1.0, rng), None, k) for k, i in enumerate(idx)]


@pytest.mark.slow
def test_reconstruction_takes_the_bias_out_of_the_odometry_and_says_so():
    bias = (0.012, -0.008)
    odo, true = _run(bias, stations=(0.0, 1.0), noise=0.0)
    frames = _frames_at_stands(odo, true, every=300)
    sensor = Sensor(INTR, T_BASE_CAMERA)
    cloud = CloudConfig(pixel_stride=2, source_stride=2)
    on = reconstruct(lambda: iter(frames), sensor, ReconConfig(prior="odometry", cloud=cloud), odometry=odo, fuse=False)
    got = on.metrics["tilt_bias"]
    assert got["status"] == "removed" and got["spots"] == 2
    assert got["pitch_rad"] == pytest.approx(bias[0], abs=5e-4) and got["roll_rad"] == pytest.approx(bias[1], abs=5e-4)
    # the map starts at the corrected attitude, not the biased one
    e0 = Rotation.from_matrix(on.before.poses[0, :3, :3]).as_euler("ZYX")
    t0 = Rotation.from_matrix(true.interpolate(frames[0].timestamp)[:3, :3]).as_euler("ZYX")
    assert np.abs(e0[1:] - t0[1:]).max() < 3e-3
    off_cfg = ReconConfig(prior="odometry", cloud=cloud, tilt_bias=TiltBiasConfig(enabled=False))
    off = reconstruct(lambda: iter(frames), sensor, off_cfg, odometry=odo, fuse=False)
    assert off.metrics["tilt_bias"] is None  # not estimated
    # a bias beyond max_bias is no mounting error (a lifted chassis, a broken sensor): reported, not applied
    tight = ReconConfig(prior="odometry", cloud=cloud, tilt_bias=TiltBiasConfig(max_bias=0.005))
    refused = reconstruct(lambda: iter(frames), sensor, tight, odometry=odo, fuse=False)
    info = refused.metrics["tilt_bias"]
    assert info["status"] == "refused" and "beyond 5 mrad" in info["reason"]
    e_ref = Rotation.from_matrix(refused.before.poses[0, :3, :3]).as_euler("ZYX")
    e_raw = Rotation.from_matrix(odo.interpolate(frames[0].timestamp)[:3, :3]).as_euler("ZYX")
    assert np.abs(e_ref[1:] - e_raw[1:]).max() < 1e-6  # the map starts where the raw odometry says
    # no reversals: said so
    fwd, fwd_true = _run(bias, turns=(), stations=(0.0, 1.0), noise=0.0)
    fwd_frames = _frames_at_stands(fwd, fwd_true, every=300)
    plain = reconstruct(lambda: iter(fwd_frames), sensor, ReconConfig(prior="odometry", cloud=cloud), odometry=fwd,
                        fuse=False)  # fmt: skip
    assert plain.metrics["tilt_bias"] == {"status": "not observable"}


def test_a_removed_estimate_says_what_to_add_to_the_sensors_mount():
    from tunnelbot.recon.tilt_bias import tilt_mount_suggestion
    from tunnelbot.robot.hints import word

    def tilt_mount_hint(info):
        s = tilt_mount_suggestion(info)
        return None if s is None else word(s)

    from tunnelbot.robot.odometry import rpy_to_matrix
    from tunnelbot.robot.tilt_filter import tilt_in_base

    info = {"status": "removed", "pitch_rad": -0.0098, "roll_rad": -0.0090, "spots": 8, "spread_rad": 0.001}
    hint = tilt_mount_hint(info)
    assert "[-0.0090, -0.0098, 0] to sensors.tilt.mount.rpy" in hint
    assert tilt_mount_hint({"status": "not observable"}) is None
    assert tilt_mount_hint({**info, "status": "refused", "reason": "spots disagree"}) is None
    assert tilt_mount_hint(None) is None
    # the mount it names takes the bias out: a level body read through that mount reads the bias
    R = rpy_to_matrix(info["roll_rad"], info["pitch_rad"], 0.0)
    assert tilt_in_base(info["pitch_rad"], info["roll_rad"], R) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_metrics_written_before_spots_still_describe_their_evidence():
    from tunnelbot.recon.tilt_bias import describe_tilt_bias

    old = {"status": "removed", "pitch_rad": 0.0042, "roll_rad": -0.0017, "pairs": 6, "spread_rad": 0.001}
    assert describe_tilt_bias(old) == ("removed", "pitch +4.2, roll -1.7 mrad (6 pairs of stands)")
    new = {**{k: v for k, v in old.items() if k != "pairs"}, "spots": 3}
    assert describe_tilt_bias(new)[1] == "pitch +4.2, roll -1.7 mrad (3 spots faced both ways)"
