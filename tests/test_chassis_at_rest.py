"""A chassis at rest stays at rest: static friction, self-locking flipper worms, stalls that hold.

The twins once crept downhill at ~5 mm/s with no command, their flipper arms sagged under their
own weight (encoders drifting, 0.3-1 A of back-EMF current at rest), and an arm stalled at its
8 A limit against the floor swung thousands of ticks back and forth. All of it is stepped on the
simulation clock (``realtime=False``, ``tick()`` by hand), so the machine's load cannot matter.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import serial
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks.motor import MotorBank, flipper_motor, track_motor
from tunnelbot.hil_mocks.sim_config import SimConfig
from tunnelbot.hil_mocks.simulation import Simulation
from tunnelbot.hil_mocks.world import TunnelWorld
from tunnelbot.hil_mocks.world_config import default_world_config
from waiting import wait_for

_POS, _VEL = m.ControlMode.POSITION, m.ControlMode.VELOCITY
_FLIPPERS = slice(2, 6)


def _world(**kw) -> TunnelWorld:
    base = dict(length=14.0, support_kind="none", wall_resolution=0.3, floor_resolution=0.2)
    return TunnelWorld(default_world_config(**{**base, **kw}))


class _Pc:
    """The PC's side for a hand-stepped simulation: frames written to the pty are read by the next tick."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self.ser = serial.Serial(sim.serial_port, sim.config.baudrate, timeout=0)
        self.seq = 0

    def send(self, msg: object) -> None:
        port, before = self.sim.port, self.sim.port.stats.rx_bytes
        self.ser.write(codec.encode_frame(msg, self.seq))
        self.seq += 1
        wait_for(  # the bytes cross the pty before the tick reads them
            lambda: port.stats.rx_bytes > before and not port.rx_pending(), 2.0, "the twin's pty to take the frame"
        )

    def ticks(self, n: int, *, beat: bool) -> None:
        for i in range(n):
            if beat and i % 5 == 0:
                self.send(m.Heartbeat(sender_time=1, echo_time=0))
            self.sim.tick()
            self.ser.reset_input_buffer()  # nobody reads the telemetry: keep the pty from filling

    def close(self) -> None:
        self.ser.close()


def _sim(world: TunnelWorld, tmp_path, **cfg) -> Simulation:
    config = dataclasses.replace(SimConfig(), watchdog_timeout=10.0, **cfg)
    return Simulation(config, world=world, realtime=False, ground_truth_path=tmp_path / "gt.csv").open()


#: each example steps seconds of simulation: no shrinking (it would take minutes); a failure prints its example
_SLOW = dict(deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate],
             suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip


@pytest.mark.slow
@settings(max_examples=6, **_SLOW)
@given(
    seed=st.integers(0, 2**16),
    slope=st.floats(-0.02, 0.02),
    cross_slope=st.floats(-0.1, 0.1),
    undulation=st.floats(0.0, 0.05),
    start_s=st.floats(2.0, 11.0),
    mass=st.floats(20.0, 400.0),
    track_gear_ratio=st.floats(10.0, 60.0),
    flipper_gear_ratio=st.floats(60.0, 400.0),
    sprocket_radius=st.floats(0.05, 0.15),
    ticks=st.sampled_from([512, 2048, 4096]),
    arms=st.tuples(*[st.floats(0.0, 1.5)] * 4),  # raised arms: held by their worms, touching nothing
    commanded=st.booleans(),
)
def test_a_chassis_given_no_motion_does_not_move_or_draw_current(
    tmp_path, seed, slope, cross_slope, undulation, start_s, mass, track_gear_ratio, flipper_gear_ratio,
    sprocket_radius, ticks, arms, commanded,
):  # fmt: skip
    """On any floor of the default worlds' kind (grades below the tracks' breakaway), for any chassis in
    range: no PC at all, or a PC commanding zero speed to all six motors -> for 2 s of simulated
    time no encoder count changes, no current flows, and the body does not move."""
    world = _world(seed=seed, slope=slope, cross_slope=cross_slope, undulation=undulation, floor_roughness=0.005)
    sim = _sim(world, tmp_path, start_s=start_s, mass=mass, track_gear_ratio=track_gear_ratio,
               flipper_gear_ratio=flipper_gear_ratio, sprocket_radius=sprocket_radius,
               encoder_ticks_per_rev=ticks)  # fmt: skip
    pc = _Pc(sim)
    try:
        for i, a in enumerate(arms):  # the arms homed where they are; the inverted ones count the other way
            sim.bank.set_output_angle(2 + i, a * sim.sign[2 + i])
        pc.ticks(20, beat=commanded)  # the boards boot
        if commanded:
            pc.send(m.Hello(board_kind=m.BoardKind.SIMULATOR, board_id=0, firmware_version="t", uptime=0.0))
            pc.ticks(5, beat=True)
            pc.send(m.MotorTargets(track_mode=(_VEL, _VEL), track_velocity=(0.0, 0.0), flipper_mode=(_VEL,) * 4,
                                   flipper_target=(0.0,) * 4))  # fmt: skip
        pc.ticks(20, beat=commanded)  # the targets reach the slaves; the pose settles onto the floor
        if commanded:
            assert all(ch.mode == _VEL for s in sim.slaves for ch in s.channels)  # the slaves run their loops
        counts0 = sim.bank.encoder_counts.copy()
        truth0 = sim.truth()
        peak_current = 0.0
        for _ in range(20):
            pc.ticks(10, beat=commanded)
            assert (sim.bank.encoder_counts == counts0).all(), sim.bank.encoder_counts - counts0
            peak_current = max(peak_current, float(np.abs(sim.bank.current).max()))
        truth = sim.truth()
        assert peak_current < 0.01
        assert truth["sprocket_left"] == truth0["sprocket_left"] and truth["sprocket_right"] == truth0["sprocket_right"]
        assert (truth["x"], truth["y"], truth["yaw"]) == (truth0["x"], truth0["y"], truth0["yaw"])
        assert sim.time >= 2.4
    finally:
        pc.close()
        sim.stop()


@pytest.mark.slow
@settings(max_examples=5, **_SLOW)
@given(limit=st.floats(2.0, 8.0), target=st.floats(-1.5, -0.9), seed=st.integers(0, 2**16))
def test_an_arm_stalled_at_its_current_limit_holds_still(tmp_path, limit, target, seed):
    """Front arms driven down into the floor until they stall at the driver's limit: the encoder of a
    stalled arm stays within a few ticks (it swung ~8,000 ticks every 250 ms against the floor)."""
    world = _world(seed=seed, undulation=0.0, floor_roughness=0.0)
    sim = _sim(world, tmp_path, start_s=5.0, max_current=(20.0, 20.0, limit, limit, limit, limit))
    pc = _Pc(sim)
    try:
        pc.ticks(20, beat=True)  # the boards boot
        pc.send(m.Hello(board_kind=m.BoardKind.SIMULATOR, board_id=0, firmware_version="t", uptime=0.0))
        pc.ticks(5, beat=True)
        pc.send(m.MotorTargets(track_mode=(_VEL, _VEL), track_velocity=(0.0, 0.0), flipper_mode=(_POS,) * 4,
                               flipper_target=(target, target, 0.0, 0.0)))  # fmt: skip
        pc.ticks(250, beat=True)  # 2.5 s: at 1 rad/s the arms reach the floor and push until they stall
        front = [2, 3]
        stalled = [i for i in front if abs(sim.bank.current[i]) >= 0.98 * limit]
        assert stalled, f"no front arm stalled: currents {sim.bank.current[front]}, limit {limit:g} A"
        angle = [sim.truth()["flipper_fl"], sim.truth()["flipper_fr"]]
        assert all(a > target + 0.05 for a in angle)  # stopped short of the target: the floor holds it up
        lo = sim.bank.encoder_counts.copy()
        hi = lo.copy()
        for _ in range(50):  # 0.5 s more at the limit
            pc.ticks(1, beat=True)
            c = sim.bank.encoder_counts
            lo, hi = np.minimum(lo, c), np.maximum(hi, c)
            assert all(abs(sim.bank.current[i]) >= 0.98 * limit for i in stalled)
        assert max(int(hi[i] - lo[i]) for i in stalled) <= 3
    finally:
        pc.close()
        sim.stop()


def test_a_grade_beyond_the_breakaway_rolls_an_unpowered_chassis_back(tmp_path):
    """Static friction is not glue: on a 0.25 rad grade (past the tracks' breakaway and the gearboxes'
    friction) the unpowered chassis rolls back down, while its self-locking arms stay put."""
    sim = _sim(_world(slope=0.25, undulation=0.0, floor_roughness=0.0), tmp_path, start_s=8.0)
    pc = _Pc(sim)
    try:
        counts0 = sim.bank.encoder_counts.copy()
        x0 = sim.truth()["path_s"]
        pc.ticks(100, beat=False)
        assert sim.truth()["path_s"] < x0 - 0.01  # rolled back down the grade
        assert sim.truth()["v"] < 0
        assert (sim.bank.encoder_counts[_FLIPPERS] == counts0[_FLIPPERS]).all()
    finally:
        pc.close()
        sim.stop()


@settings(max_examples=40, deadline=None)
@given(load=st.floats(-200.0, 200.0), volts=st.floats(-0.1, 0.1))
def test_a_self_locking_worm_is_not_turned_by_any_load(load, volts):
    """The flipper drive's worm: no output torque turns the unpowered motor (within a small voltage noise)."""
    bank = MotorBank([flipper_motor()])
    for _ in range(200):
        bank.step(0.001, np.array([volts]), np.array([load]))
    assert bank.speed[0] == 0.0 and bank.counts[0] == 0


@settings(max_examples=40, deadline=None)
@given(load=st.floats(0.1, 50.0), side=st.sampled_from([-1.0, 1.0]))
def test_a_track_gearbox_backdrives_only_beyond_its_breakaway(load, side):
    """The planetary track drive holds an output torque up to its breakaway (static friction through the
    backdriving mesh) and is turned, the load's way, by more."""
    p = track_motor()
    breakaway = p.static_friction * p.gear_ratio / p.backdrive_efficiency  # N·m at the output
    bank = MotorBank([p])
    for _ in range(300):
        bank.step(0.001, np.array([0.0]), np.array([side * load]))
    if load < 0.99 * breakaway:
        assert bank.speed[0] == 0.0 and bank.counts[0] == 0
    elif load > 1.01 * breakaway:
        assert bank.speed[0] * side < 0  # a load opposing + rotation turns the shaft backwards
