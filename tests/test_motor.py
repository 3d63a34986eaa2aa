"""The DC motor model against its closed-form steady states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.hil_mocks.errors import SimError
from tunnelbot.hil_mocks.motor import MotorBank, MotorParams, flipper_motor, track_motor


def _run(bank: MotorBank, volts: float, seconds: float, load: float = 0.0, dt: float = 0.001) -> None:
    v = np.full(len(bank), volts)
    ld = np.full(len(bank), load)
    for _ in range(round(seconds / dt)):
        bank.step(dt, v, ld)


@pytest.mark.parametrize("params", [track_motor(), flipper_motor()])
def test_no_load_steady_speed_matches_the_formula(params):
    bank = MotorBank([params])
    _run(bank, 12.0, 2.0)
    assert bank.speed[0] == pytest.approx(params.no_load_speed(12.0), rel=1e-3)
    # the current then only overcomes friction
    assert bank.current[0] == pytest.approx(params.steady_current(bank.speed[0]), rel=1e-2)


def test_current_under_load_and_encoder_counts():
    p = track_motor(max_current=100.0)
    bank = MotorBank([p])
    load = 15.0  # N·m at the sprocket
    _run(bank, 24.0, 2.0, load=load)
    w = bank.speed[0]
    # steady state: V = R i + k w with i carrying the reflected load and friction
    i = p.steady_current(w, load)
    assert bank.current[0] == pytest.approx(i, rel=1e-3)
    assert 24.0 == pytest.approx(p.resistance * i + p.torque_constant * w, rel=1e-3)
    assert w < p.no_load_speed(24.0)
    # the encoder counts the motor shaft's turns
    assert bank.counts[0] == math.floor(bank.angle[0] * p.ticks_per_rev / (2 * math.pi))
    assert bank.output_angle[0] == pytest.approx(bank.angle[0] / p.gear_ratio)


def test_current_limit_and_friction_hold_at_rest():
    p = track_motor(max_current=5.0)
    bank = MotorBank([p])
    bank.step(0.001, np.array([24.0]), np.array([0.0]))
    assert abs(bank.current[0]) <= 5.0 + 1e-9  # the driver chops at its limit
    rest = MotorBank([p])
    # below breakaway: a tiny voltage does not turn the shaft against Coulomb friction
    _run(rest, 0.3 * p.coulomb_friction * p.resistance / p.torque_constant, 0.5)
    assert rest.speed[0] == 0.0 and rest.counts[0] == 0


@settings(max_examples=25, deadline=None)
@given(volts=st.floats(min_value=2.0, max_value=24.0))
def test_steady_speed_is_linear_in_voltage_beyond_friction(volts):
    p = flipper_motor(load_inertia=0.0)
    bank = MotorBank([p, p])
    v = np.array([volts, -volts])
    for _ in range(800):
        bank.step(0.001, v)
    assert bank.speed[0] == pytest.approx(p.no_load_speed(volts), rel=2e-3)
    assert bank.speed[1] == pytest.approx(-bank.speed[0], rel=1e-9)


def test_bad_parameters_are_refused():
    with pytest.raises(SimError, match="resistance"):
        MotorParams(resistance=0.0)
    with pytest.raises(SimError, match="gear_efficiency"):
        MotorParams(gear_efficiency=1.5)
