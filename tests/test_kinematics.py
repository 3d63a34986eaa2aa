"""Track kinematics: the two directions invert each other, saturation keeps the curvature."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from tunnelbot.robot.config import load_config
from tunnelbot.robot.kinematics import TrackKinematics

speeds = st.floats(-3.0, 3.0, allow_nan=False)
rates = st.floats(-5.0, 5.0, allow_nan=False)
gauges = st.floats(0.1, 2.0)
effs = st.floats(0.2, 1.0)


@given(v=speeds, w=rates, g=gauges, e=effs)
def test_round_trip(v, w, g, e):
    kin = TrackKinematics(track_gauge=g, steering_efficiency=e)
    lt, rt = kin.to_tracks(v, w)
    v2, w2 = kin.to_body(lt, rt)
    assert v2 == pytest.approx(v, abs=1e-9)
    assert w2 == pytest.approx(w, abs=1e-9)


def test_config_effective_gauge():
    cfg = load_config()
    kin = TrackKinematics.from_geometry(cfg.geometry)
    assert kin.effective_gauge == pytest.approx(cfg.geometry.effective_gauge)
    # turning on the spot at 1 rad/s: tracks run at +-effective_gauge/2
    lt, rt = kin.to_tracks(0.0, 1.0)
    assert rt == pytest.approx(-lt) == pytest.approx(0.5 * 0.5 / 0.8)


def test_efficiency_slows_turn():
    ideal = TrackKinematics(track_gauge=0.5, steering_efficiency=1.0)
    real = TrackKinematics(track_gauge=0.5, steering_efficiency=0.8)
    assert real.to_body(-0.2, 0.2)[1] == pytest.approx(0.8 * ideal.to_body(-0.2, 0.2)[1])


@given(v=speeds, w=rates, m=st.floats(0.1, 2.0))
def test_saturate_keeps_curvature_and_limit(v, w, m):
    kin = TrackKinematics(track_gauge=0.5, steering_efficiency=0.8)
    vs, ws = kin.saturate(v, w, m)
    lt, rt = kin.to_tracks(vs, ws)
    assert max(abs(lt), abs(rt)) <= m + 1e-9
    # same direction of motion, same curvature
    if abs(vs) > 1e-6 and abs(v) > 1e-6:
        assert vs * v > 0
        assert ws / vs == pytest.approx(w / v, rel=1e-9, abs=1e-9)
    if max(abs(x) for x in kin.to_tracks(v, w)) <= m:
        assert (vs, ws) == (v, w)


def test_bad_values():
    with pytest.raises(ValueError, match="track_gauge"):
        TrackKinematics(track_gauge=0.0)
    with pytest.raises(ValueError, match="steering_efficiency"):
        TrackKinematics(track_gauge=0.5, steering_efficiency=1.5)
    assert math.isinf(TrackKinematics(track_gauge=0.5).turn_radius(1.0, 0.0))
