"""The levelling spin on the twins' vehicle physics, on the simulation clock: the robot's own odometry,
controller and ``robot.levelling.level`` — the same code the capture runs at the start of a route."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tunnelbot.hil_mocks.world import TunnelWorld
from tunnelbot.hil_mocks.world_config import WorldConfig
from tunnelbot.robot.config import load_config
from tunnelbot.robot.demo_twins import demo_world
from tunnelbot.robot.levelling import LEVELLING_TURNS, level, stand_from
from tunnelbot.robot.route import Levelling
from tunnelbot.robot.survey_sim import _Sim
from tunnelbot.typed_yaml import from_mapping

pytestmark = pytest.mark.slow


def _spin(seed: int, options: Levelling = Levelling()):
    world = TunnelWorld(from_mapping(WorldConfig, demo_world(12.0, seed), source="demo world"))
    sim = _Sim(world, seed, load_config())
    sim.settle()
    yaw0 = sim.vehicle.yaw
    out = level(sim.odometry, options, turn=sim.turn, settle=sim.settle, wait=sim.run, clock=sim.clock_ns)
    return sim, out, yaw0


@pytest.mark.parametrize("seed", [4, 6])
def test_the_spin_finds_the_twins_bias_applies_it_and_faces_the_route_again(seed):
    sim, out, yaw0 = _spin(seed)
    assert out.applied and out.station is not None and out.station.stands == len(LEVELLING_TURNS)
    bias = np.array(sim.vehicle.tilt_bias)
    est = np.array([out.station.applied_pitch, out.station.applied_roll])
    # on the twins' rough floors what is left is the floor's higher harmonics: a mrad or two (bench/survey.py)
    assert np.abs(est - bias).max() < 2.5e-3, (est, bias)
    assert sim.odometry.tilt_bias == pytest.approx(tuple(est))  # taken out of every reading from now on
    # the pivots' slip cancels going round and coming back: the robot faces the route again, truly
    assert abs(math.remainder(sim.vehicle.yaw - yaw0, 2 * math.pi)) < math.radians(1.0)
    # and the odometry, levelled, reads the true attitude within what the floor leaves (over a second's stand)
    t0 = sim.clock_ns()
    sim.run(1.0)
    read = stand_from(sim.odometry.between(t0, sim.clock_ns()))
    true = sim.vehicle.T_world_base
    assert (
        abs(read.pitch - math.asin(-true[2, 0])) < 3e-3 and abs(read.roll - math.atan2(true[2, 1], true[2, 2])) < 3e-3
    )


def test_a_spin_that_cannot_finish_is_reported_not_applied(monkeypatch):
    world = TunnelWorld(from_mapping(WorldConfig, demo_world(12.0, 4), source="demo world"))
    sim = _Sim(world, 4, load_config())
    sim.settle()
    turns = iter([None, "pivot held: obstacle"])
    out = level(sim.odometry, Levelling(), turn=lambda a: next(turns), settle=sim.settle, wait=sim.run,
                clock=sim.clock_ns)  # fmt: skip
    assert not out.applied and out.turn_failed and "obstacle" in out.why
    assert sim.odometry.tilt_bias == (0.0, 0.0)
