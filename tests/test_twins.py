"""The board twins driven through firmware_protocol + pyserial on the real pty + python-can (no drivers)."""

from __future__ import annotations

import itertools
import math
import statistics
import time

import can
import numpy as np
import pytest
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks import can_bus
from tunnelbot.hil_mocks.faults import Fault
from tunnelbot.hil_mocks.pytest_plugin import ProtocolClient
from waiting import run_for, run_until, wait_for

S = m.Status
P = m.ParamId


def test_boot_hello_carries_the_spec_hash(make_sim):
    s = make_sim(start=False)  # ports exist, clock not running: we can listen before the boot HELLO
    with ProtocolClient(s.serial_port) as client:
        s.run()
        _, hello = client.wait_for(m.Hello, timeout=3.0, since=0)
        codec.check_hello(hello)  # raises on a spec or version mismatch
        assert hello.spec_hash == m.SPEC_HASH
        assert hello.board_kind == m.BoardKind.SIMULATOR and hello.board_id == 0
        assert hello.uptime < 0.5
        # and a PC HELLO is answered
        answer = client.hello()
        assert answer.spec_hash == m.SPEC_HASH and answer.uptime >= hello.uptime


def test_pc_with_another_spec_hash_is_answered_but_ignored(sim):
    run_until(sim, 0.2, "booted")
    with ProtocolClient(sim.serial_port) as client:
        mark = client.mark()
        other = (m.SPEC_HASH ^ 0x1234) & 0xFFFFFFFF
        client.send(m.Hello(spec_hash=other, board_kind=m.BoardKind.SIMULATOR, board_id=0, firmware_version="x",
                            uptime=0.0))  # fmt: skip
        _, hello = client.wait_for(m.Hello, since=mark)
        with pytest.raises(codec.SpecMismatchError, match="spec mismatch"):
            codec.check_hello(hello, local_hash=other)
        _, line = client.wait_for(lambda x: isinstance(x, m.Log) and x.level == m.LogLevel.ERROR, since=mark)
        assert f"spec mismatch: PC {other:08x}" in line.text
        # a frame CRC-seeded with the other hash never reaches the firmware
        before = sim.host.decoder.stats.crc_errors
        client._ser.write(codec.encode_frame(m.GetParam(param=P.TELEMETRY_RATE), 7, spec_hash=other))
        wait_for(lambda: sim.host.decoder.stats.crc_errors > before, 2.0, "the twin to count the CRC error", clock=sim)
        assert sim.host.decoder.stats.crc_errors == before + 1


def test_motors_need_a_live_heartbeat(sim):
    with ProtocolClient(sim.serial_port) as client:
        client.hello()
        reply = client.drive(0.3, 0.3)
        assert isinstance(reply, m.Nack) and reply.code == m.NackCode.NOT_READY
        client.heartbeats(True)
        run_for(sim, 0.05, "the board hears the heartbeats")
        assert isinstance(client.drive(0.3, 0.3), m.Ack)


@pytest.mark.hil
def test_watchdog_stops_in_real_time(pc, sim):
    """The real-time path: heartbeats stop on the wall clock, the board stops about a timeout later.

    Bounds for a loaded machine (both cores busy): the stop cannot come early, since the twin's
    clock never runs ahead of the wall clock; it may come late by what the twin slipped
    meanwhile and by the pty and this process's reader being scheduled late. The exact timing is
    test_watchdog_stops_a_timeout_after_the_last_heartbeat, on the simulation clock.
    """
    timeout = sim.config.watchdog_timeout
    assert isinstance(pc.drive(0.4, 0.4), m.Ack)
    run_for(sim, 0.2, "the robot gets going")
    mark = pc.mark()
    slipped0 = sim.slipped
    last = pc.heartbeats(False)
    t_stop, _ = pc.wait_for(lambda x: isinstance(x, m.Telemetry) and x.status & S.WATCHDOG_STOP, since=mark)
    elapsed = t_stop - last
    late = sim.slipped - slipped0 + 0.3  # 0.3 s: scheduling latency on a busy 2-core machine
    assert timeout - 0.02 <= elapsed <= timeout + late, (
        f"watchdog stop {elapsed * 1000:.1f} ms after the last heartbeat"
    )


def _stepped_watchdog(make_sim, timeout: float | None) -> None:
    """Drive a hand-stepped twin, stop the heartbeats and time the stop on the board's clock."""
    s = make_sim(start=False)
    modes = {"track_mode": (m.ControlMode.VELOCITY,) * 2, "flipper_mode": (m.ControlMode.POSITION,) * 4}
    go = m.MotorTargets(track_velocity=(0.4, 0.4), flipper_target=(0.0,) * 4, **modes)
    with ProtocolClient(s.serial_port) as pc:
        _run_for(s, pc, 0.2)  # boot
        _send_landed(s, pc, PC_HELLO)
        if timeout is not None:
            mark = pc.mark()
            _send_landed(s, pc, m.SetParam(param=P.WATCHDOG_TIMEOUT, value=timeout))
            _run_for(s, pc, 0.02)
            _, value = pc.wait_for(m.ParamValue, since=mark)
            assert value.param == P.WATCHDOG_TIMEOUT and value.value == pytest.approx(timeout)
        timeout = s.host.params[P.WATCHDOG_TIMEOUT]
        _send_landed(s, pc, go)
        _run_for(s, pc, 0.4)
        tel = _latest_telemetry(s, pc)
        assert tel.status & S.MOTORS_ENABLED and not tel.status & S.WATCHDOG_STOP
        assert s.truth()["v"] > 0.2
        mark = pc.mark()
        _send_landed(s, pc, m.Heartbeat(sender_time=1, echo_time=0))
        t_last = s.time  # the next tick reads it: its arrival on the board's clock
        for _ in range(round(2 * timeout / 0.01) + 5):
            s.tick()
        _, fault = pc.wait_for(m.Fault, since=mark)
        assert fault.code == m.FaultCode.WATCHDOG_STOP
        t_stop = s.host.boot_t + fault.board_time * 1e-6
        assert timeout < t_stop - t_last <= timeout + 0.002  # the firmware's 1 ms step
        _, tel = pc.wait_for(lambda x: isinstance(x, m.Telemetry) and x.status & S.WATCHDOG_STOP, since=mark)
        assert not tel.status & S.MOTORS_ENABLED
        # heartbeats back: still stopped until a fresh MOTOR_TARGETS
        _run_for(s, pc, 0.6)
        tel = _latest_telemetry(s, pc)
        assert tel.status & S.WATCHDOG_STOP and not tel.status & S.MOTORS_ENABLED
        assert abs(s.truth()["v"]) < 0.02
        _send_landed(s, pc, go)
        _run_for(s, pc, 0.05)
        tel = _latest_telemetry(s, pc)
        assert tel.status & S.MOTORS_ENABLED and not tel.status & S.WATCHDOG_STOP


def test_watchdog_stops_a_timeout_after_the_last_heartbeat_and_needs_fresh_targets(make_sim):
    """On the simulation clock (stepped by hand): exact to the firmware's step however busy the machine."""
    _stepped_watchdog(make_sim, None)


def test_watchdog_timeout_is_a_parameter(make_sim):
    _stepped_watchdog(make_sim, 0.3)  # SET_PARAM, then the board times 0.3 s


def test_estop_latch_is_cleared_only_by_clear_estop(pc, sim):
    assert isinstance(pc.drive(0.3, 0.3), m.Ack)
    assert isinstance(pc.command(m.Estop(source=m.EstopSource.OPERATOR_BUTTON)), m.Ack)
    tel = pc.telemetry()
    assert tel.status & S.ESTOP and not tel.status & S.MOTORS_ENABLED
    reply = pc.drive(0.3, 0.3)
    assert isinstance(reply, m.Nack) and reply.code == m.NackCode.ESTOPPED
    run_for(sim, 0.8, "heartbeats keep flowing; the latch holds")
    assert pc.telemetry().status & S.ESTOP
    assert abs(sim.truth()["v"]) < 0.02
    assert isinstance(pc.command(m.ClearEstop()), m.Ack)
    tel = pc.telemetry()
    assert not tel.status & S.ESTOP and not tel.status & S.MOTORS_ENABLED  # zero until fresh targets
    assert isinstance(pc.drive(0.3, 0.3), m.Ack)
    assert pc.telemetry().status & S.MOTORS_ENABLED


@pytest.mark.slow
def test_range_stop_before_an_obstacle_and_reverse_allowed(make_sim):
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import Obstacle, default_world_config

    world = TunnelWorld(
        default_world_config(length=8.0, support_kind="none", obstacles=(Obstacle(s=3.2, height=0.6, width=1.0),))
    )
    s = make_sim(world=world, range_stop_distance=0.8, watchdog_timeout=0.5)
    with ProtocolClient(s.serial_port) as client:
        client.hello()
        client.heartbeats(True)
        tel = client.telemetry()
        assert tel.status & S.RANGE_VALID and tel.range > 1.0
        mark = client.mark()
        assert isinstance(client.drive(0.5, 0.5), m.Ack)
        _, fault = client.wait_for(m.Fault, since=mark, timeout=8.0)
        assert fault.code == m.FaultCode.RANGE_STOP and fault.detail < 800
        run_for(s, 0.8, "the robot stops")
        tel = client.telemetry()
        assert tel.status & S.RANGE_STOP
        truth = s.truth()
        assert abs(truth["v"]) < 0.02 and not truth["blocked"]
        assert 0.5 < tel.range < 0.8
        # forward again is held, reverse drives away
        client.drive(0.3, 0.3)
        run_for(s, 0.3, "forward is held")
        assert abs(s.truth()["v"]) < 0.02
        assert isinstance(client.drive(-0.3, -0.3), m.Ack)
        run_for(s, 0.6, "reversing")
        assert s.truth()["v"] < -0.2
        assert not client.telemetry().status & S.RANGE_STOP


def test_reset_sends_hello_again_and_loses_state(pc, sim):
    assert isinstance(pc.command(m.SetParam(param=P.TELEMETRY_RATE, value=50.0)), m.Ack)
    mark = pc.mark()
    sim.inject(Fault(kind="board_reset", duration=0.2))
    _, hello = pc.wait_for(m.Hello, since=mark, timeout=3.0)
    assert hello.uptime < 0.2 and hello.spec_hash == m.SPEC_HASH
    _, fault = pc.wait_for(m.Fault, since=mark)
    assert fault.code == m.FaultCode.BOARD_RESET
    mark = pc.mark()
    assert isinstance(pc.command(m.GetParam(param=P.TELEMETRY_RATE)), m.Ack)
    _, value = pc.wait_for(m.ParamValue, since=mark)
    assert value.value == pytest.approx(sim.config.telemetry_rate)  # the parameter reverted


def test_telemetry_rate_default_and_set(pc, sim):
    def board_times(n: int) -> list[float]:
        mark = pc.mark()
        wait_for(lambda: len(pc.messages(m.Telemetry, since=mark)) >= n, n * 0.04 + 2.0, f"{n} TELEMETRY", clock=sim)
        return [msg.board_time * 1e-6 for _, msg in pc.messages(m.Telemetry, since=mark)]

    def periods(n: int) -> list[float]:
        return [b - a for a, b in itertools.pairwise(board_times(n))]

    assert statistics.median(periods(40)) == pytest.approx(0.01, abs=1e-4)
    # 100 Hz on the board's clock: a second of it holds 100 frames (the PC's wall clock does not enter)
    stamps = board_times(130)
    in_first_second = [t for t in stamps if stamps[0] <= t < stamps[0] + 1.0]
    assert 99 <= len(in_first_second) <= 101
    assert isinstance(pc.command(m.SetParam(param=P.TELEMETRY_RATE, value=25.0)), m.Ack)
    run_for(sim, 0.1, "the new rate takes over")
    assert statistics.median(periods(15)) == pytest.approx(0.04, abs=1e-3)


def test_param_get_set_and_nack(pc):
    mark = pc.mark()
    assert isinstance(pc.command(m.GetParam(param=P.WATCHDOG_TIMEOUT)), m.Ack)
    _, value = pc.wait_for(m.ParamValue, since=mark)
    assert value.value == pytest.approx(0.1)
    reply = pc.command(m.SetParam(param=P.TELEMETRY_RATE, value=-5.0))
    assert isinstance(reply, m.Nack) and reply.code == m.NackCode.BAD_VALUE
    reply = pc.command(m.SetParam(param=P.MAX_TRACK_SPEED, value=50.0))  # m/s: beyond the spec range of targets
    assert isinstance(reply, m.Nack) and reply.code == m.NackCode.BAD_VALUE


def _listener(channel: str) -> can.BusABC:
    """A plain python-can bus on the channel, as a user's own code would open it."""
    return can.Bus(**can_bus.bus_kwargs(channel))


def test_slave_reports_seen_by_an_independent_listener(sim):
    bus = _listener(sim.can_channel)
    try:
        counters = codec.CounterTracker()
        seen: dict[tuple[str, int], int] = {}
        status: dict[int, m.SlaveStatus] = {}
        gaps: dict[int, int] = {}
        t_end = sim.time + 1.0  # a second of the boards' clock, however busy the machine is
        backstop = time.monotonic() + 15.0
        while sim.time < t_end and time.monotonic() < backstop:
            msg = bus.recv(0.05)
            if msg is None:
                continue
            sid, decoded = codec.can_decode(msg.arbitration_id, bytes(msg.data))
            if counters.update(msg.arbitration_id, decoded.counter):
                gaps[msg.arbitration_id] = gaps.get(msg.arbitration_id, 0) + 1
            seen[(type(decoded).__name__, sid)] = seen.get((type(decoded).__name__, sid), 0) + 1
            if isinstance(decoded, m.SlaveStatus):
                status[sid] = decoded
        for sid in (1, 2, 3):
            assert 60 <= seen.get(("SlaveEncoders", sid), 0) <= 140  # 100 Hz for ~1 s
            assert 60 <= seen.get(("SlaveCurrents", sid), 0) <= 140
            assert 5 <= seen.get(("SlaveStatus", sid), 0) <= 15  # 10 Hz
            assert seen.get(("SlaveTargets", sid), 0) > 50  # the host commands each slave
            assert status[sid].spec_hash16 == m.SPEC_HASH & 0xFFFF
            assert status[sid].state in (m.SlaveState.READY, m.SlaveState.RUNNING)
        assert counters.lost <= 5 and counters.repeated == 0, {hex(k): v for k, v in gaps.items()}
    finally:
        bus.shutdown()


def test_a_user_can_query_a_slave_directly_on_can(sim, pc):
    bus = _listener(sim.can_channel)
    try:
        aid, data = codec.can_encode(m.SlaveParamSet(param=P.TRACK_KP, value=0.0, get_only=1, counter=0), 1)
        bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False))
        answer = None
        t_end = time.monotonic() + 1.0
        while answer is None and time.monotonic() < t_end:
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == m.SlaveParamValue.BASE_ID + 1:
                answer = codec.can_decode(msg.arbitration_id, bytes(msg.data))[1]
        assert answer is not None and answer.ok == 1
        assert answer.value == pytest.approx(sim.config.track_kp)
        # a host SET_PARAM is forwarded to the slave that drives the tracks
        assert isinstance(pc.command(m.SetParam(param=P.TRACK_KP, value=33.0)), m.Ack)
        forwarded = None
        t_end = time.monotonic() + 1.0
        while forwarded is None and time.monotonic() < t_end:
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == m.SlaveParamValue.BASE_ID + 1:
                forwarded = codec.can_decode(msg.arbitration_id, bytes(msg.data))[1]
        assert forwarded is not None and forwarded.value == pytest.approx(33.0) and forwarded.ok == 1
    finally:
        bus.shutdown()


#: the PC's HELLO: without one since the board's boot, motion is refused (NACK no_hello)
PC_HELLO = m.Hello(board_kind=m.BoardKind.PC, board_id=0, firmware_version="test-pc", uptime=0.0)


def _send_landed(s, client: ProtocolClient, msg) -> None:
    """Send a frame to a hand-stepped twin and wait until its pty has taken it: the next tick reads it."""
    before = s.port.stats.rx_bytes
    client.send(msg)
    wait_for(
        lambda: s.port.stats.rx_bytes > before and not s.port.rx_pending(),
        2.0,
        f"the twin's pty to take {type(msg).__name__}",
    )


def _run_for(s, client: ProtocolClient, seconds: float) -> None:
    """Step the simulation clock by hand (10 ms ticks), keeping the PC's heartbeat alive."""
    for i in range(round(seconds / 0.01)):
        if i % 5 == 0:
            _send_landed(s, client, m.Heartbeat(sender_time=1, echo_time=0))
        s.tick()


def _latest_telemetry(s, client: ProtocolClient) -> m.Telemetry:
    mark = client.mark()
    for _ in range(3):
        s.tick()
    wait_for(lambda: client.messages(m.Telemetry, since=mark), 2.0, "telemetry after stepping the simulation")
    return client.messages(m.Telemetry, since=mark)[-1][1]


@pytest.mark.slow
def test_straight_drive_and_in_place_turn_follow_the_track_kinematics(make_sim):
    # stepped by the simulation clock, so the motion does not depend on how busy the machine is
    sim = make_sim(start=False, watchdog_timeout=10.0)
    cfg = sim.config
    mpt = cfg.metres_per_tick
    sign = [-1 if inv else 1 for inv in cfg.motor_inverted]
    modes = {"track_mode": (m.ControlMode.VELOCITY,) * 2, "flipper_mode": (m.ControlMode.POSITION,) * 4}
    with ProtocolClient(sim.serial_port) as pc:
        _run_for(sim, pc, 0.2)
        pc.send(PC_HELLO)
        start = sim.truth()
        enc0 = _latest_telemetry(sim, pc).encoder
        # straight: 0.5 m/s for 2 s
        pc.send(m.MotorTargets(track_velocity=(0.5, 0.5), flipper_target=(0.0,) * 4, **modes))
        _run_for(sim, pc, 1.0)
        mid = sim.truth()
        assert mid["v"] == pytest.approx(0.5, abs=0.03)
        assert abs(mid["omega"]) < 0.01
        assert 0.0 <= mid["slip_left"] <= 0.02 and 0.0 <= mid["slip_right"] <= 0.02
        _run_for(sim, pc, 1.0)
        pc.send(m.MotorTargets(track_velocity=(0.0, 0.0), flipper_target=(0.0,) * 4, **modes))
        _run_for(sim, pc, 1.0)
        tel = _latest_telemetry(sim, pc)
        end = sim.truth()
        track = [(tel.encoder[i] - enc0[i]) * sign[i] * mpt for i in (0, 1)]  # m of track surface, by the encoders
        moved = math.hypot(end["x"] - start["x"], end["y"] - start["y"])
        assert track[0] == pytest.approx(track[1], rel=0.01)
        assert 0.9 < track[0] < 1.05  # 2 s at 0.5 m/s, less the acceleration ramp
        # encoder counts agree with the true motion: track travel >= ground travel, slip only a few percent
        assert 0.97 * track[0] <= moved <= track[0] * 1.001
        # and with the sprocket truth (the same motion, seen by the model)
        sprocket = (end["sprocket_left"] - start["sprocket_left"]) * cfg.sprocket_radius
        assert track[0] == pytest.approx(sprocket, abs=2 * mpt * 100)
        # in-place turn: ideal yaw rate (vr - vl) / B = 1.2 rad/s, the slip model delivers ~80 % of it
        yaw0 = sim.truth()["yaw"]
        pc.send(m.MotorTargets(track_velocity=(-0.3, 0.3), flipper_target=(0.0,) * 4, **modes))
        _run_for(sim, pc, 1.0)
        turning = sim.truth()
        ideal = 0.6 / cfg.track_gauge
        assert 0.65 * ideal <= turning["omega"] <= 0.9 * ideal
        assert abs(turning["v"]) < 0.02
        pc.send(m.MotorTargets(track_velocity=(0.0, 0.0), flipper_target=(0.0,) * 4, **modes))
        _run_for(sim, pc, 1.0)
        tel2 = _latest_telemetry(sim, pc)
        d_left = (tel2.encoder[0] - tel.encoder[0]) * sign[0] * mpt
        d_right = (tel2.encoder[1] - tel.encoder[1]) * sign[1] * mpt
        assert d_left < -0.2 and d_right > 0.2 and d_left == pytest.approx(-d_right, rel=0.02)
        turned = math.remainder(sim.truth()["yaw"] - yaw0, 2 * math.pi)
        ideal_turn = (d_right - d_left) / cfg.track_gauge
        assert 0.65 * ideal_turn <= turned <= 0.9 * ideal_turn


def test_physics_is_deterministic_for_a_seed(make_sim):
    def run(seed: int) -> dict:
        s = make_sim(start=False, seed=seed, watchdog_timeout=10.0)
        with ProtocolClient(s.serial_port) as client:
            for _ in range(10):
                s.tick()
            _send_landed(s, client, PC_HELLO)
            _send_landed(s, client, m.Heartbeat(sender_time=1, echo_time=0))
            _send_landed(
                s,
                client,
                m.MotorTargets(
                    track_mode=(m.ControlMode.VELOCITY,) * 2,
                    track_velocity=(0.4, 0.2),
                    flipper_mode=(m.ControlMode.POSITION,) * 4,
                    flipper_target=(0.3,) * 4,
                ),
            )  # the bytes wait in the pty; the clock only moves when we tick
            for _ in range(150):
                s.tick()
                time.sleep(0)  # host -> slave frames are on the loopback bus before the next tick
        truth = s.truth()
        s.stop()
        return {k: v for k, v in truth.items() if k != "host_time_ns"}

    a, b = run(3), run(3)
    assert a == b
    assert a["v"] > 0.1 and a["omega"] < -0.1


def test_commands_are_answered_as_they_arrive_not_on_the_next_tick(make_sim):
    # the clock stands still (stepped by hand), so any answer comes from the UART interrupt path
    s = make_sim(start=False)
    with ProtocolClient(s.serial_port) as client:
        for _ in range(10):
            s.tick()  # boot (HELLO after 50 ms)
        client.wait_for(m.Hello, timeout=2.0, since=0)
        s.host.serve_serial(lambda: s.time)
        ticks, t = s.ticks, s.time
        mark = client.mark()
        assert isinstance(client.command(m.GetParam(param=P.TELEMETRY_RATE), timeout=2.0), m.Ack)
        _, value = client.wait_for(m.ParamValue, since=mark)
        assert value.value == pytest.approx(s.config.telemetry_rate)
        client.hello()
        client.send(m.Heartbeat(sender_time=1, echo_time=0))
        assert isinstance(client.drive(0.3, 0.3), m.Ack)
        assert s.ticks == ticks and s.time == t  # answered without the simulation moving
        assert s.host.targets[:2] == [0.3, 0.3]  # in force; the slaves hear of it on the next step
        s.host.stop_serving()
        mark = client.mark()
        _send_landed(s, client, m.GetParam(param=P.WATCHDOG_TIMEOUT))
        time.sleep(0.1)  # a quiet window, not a wait: no answer may come without a tick
        assert not client.messages(m.ParamValue, since=mark)  # polled again: waits for a tick
        s.tick()
        _, value = client.wait_for(m.ParamValue, since=mark, timeout=2.0)
        assert value.value == pytest.approx(s.config.watchdog_timeout)


@pytest.mark.hil
def test_a_stalled_twin_slips_instead_of_bursting_and_keeps_the_watchdog_quiet(make_sim):
    # A PC that keeps beating must not see watchdog stops because the twin's own thread stalled.
    s = make_sim(watchdog_timeout=0.1)
    with ProtocolClient(s.serial_port) as client:
        client.hello()
        client.heartbeats(True)
        mark = client.mark()
        assert isinstance(client.drive(0.2, 0.2), m.Ack)
        wall0, sim0, slips0, slipped0 = time.monotonic(), s.time, s.overruns, s.slipped
        for _ in range(4):
            with s.host.lock:  # the firmware's main loop stops (as when the machine is busy)
                time.sleep(0.08)
            time.sleep(0.15)
        wall = time.monotonic() - wall0
        faults = [f for _, f in client.messages(m.Fault, since=mark) if f.code == m.FaultCode.WATCHDOG_STOP]
        assert not faults
        assert not any(tel.status & S.WATCHDOG_STOP for _, tel in client.messages(m.Telemetry, since=mark))
        slipped = s.slipped - slipped0
        assert s.overruns - slips0 >= 4 and slipped >= 4 * 0.04
        # paced on one clock: the simulation never runs ahead of the wall clock minus what it gave up
        # (give or take the lag it may have had at the start and the tick it computes ahead)
        assert s.time - sim0 <= wall - slipped + s.config.realtime_max_lag + 2 * s.tick_steps * s.dt


def _flipper_slave():
    """A flipper slave board on its own, no bus or motor physics: (slave, its motor bank, its two channels)."""
    from tunnelbot.hil_mocks.motor import MotorBank, flipper_motor
    from tunnelbot.hil_mocks.slave_board import Channel, SlaveBoard

    bank = MotorBank([flipper_motor(), flipper_motor()])
    chans = tuple(Channel(motor=i, kind="flipper", unit_per_rad=1 / 160, ticks_per_unit=52150.0) for i in (0, 1))
    return SlaveBoard(2, chans, bank, None), bank, chans


def test_a_stalled_arm_is_not_an_encoder_fault():
    """An arm pushed against the floor draws stall current with a still encoder; a turning motor with a
    dead encoder draws little. Only the second is an encoder fault (the first tripped demos at random)."""
    slave, bank, (stalled, dead) = _flipper_slave()
    bank.current[:] = [0.95 * bank.i_max[0], 0.2]  # at the current limit vs no-load current
    t = slave.ENCODER_FAULT_TIME + 0.1
    for ch in (stalled, dead):  # driven hard from 0 s, with no tick since
        slave._diagnose(ch, 0.0, 24.0)
        slave._diagnose(ch, t, 24.0)
    enc = int(m.SlaveFaults.ENCODER_FAULT)
    assert not stalled.faults & enc
    assert dead.faults & enc


def test_an_arm_held_still_and_then_driven_is_timed_from_the_drive_not_from_its_last_tick():
    """A flipper that held still for seconds and is then told to rise draws little current on its first
    steps (the current is still rising) and has not ticked yet: no fault until it has been driven hard,
    and still, for ENCODER_FAULT_TIME. Every demo start tripped on this when the flippers were raised."""
    slave, bank, (arm, _) = _flipper_slave()
    bank.current[:] = [1.2, 0.0]  # the first milliseconds of the drive: well below the stall current
    enc = int(m.SlaveFaults.ENCODER_FAULT)
    t0 = 5.0  # the encoder last ticked at 0 s
    slave._diagnose(arm, t0 - 0.5, 3.0)  # held at rest: a small holding voltage
    slave._diagnose(arm, t0, 11.5)  # told to rise
    slave._diagnose(arm, t0 + 0.5 * slave.ENCODER_FAULT_TIME, 11.5)
    assert not arm.faults & enc
    slave._diagnose(arm, t0 + 1.5 * slave.ENCODER_FAULT_TIME, 11.5)  # driven hard, no tick, little current
    assert arm.faults & enc  # a dead encoder is still found


def test_an_arm_switched_off_and_driven_again_is_timed_afresh():
    """Through the control loop: driven hard, switched OFF (as the host does to clear a fault), then
    driven again. Its encoder never ticks (the motors are not stepped here): the second drive must
    run ENCODER_FAULT_TIME before it is a fault, not trip on its first step."""
    slave, _, (arm, _) = _flipper_slave()
    enc, dt, volts = int(m.SlaveFaults.ENCODER_FAULT), 0.001, np.zeros(2)
    t = slave.boot_t + slave.boot_time + 1.0

    def run(until: float) -> None:
        nonlocal t
        while t < until:
            slave.last_targets_t = t  # the host keeps sending targets
            slave.control(t, dt, volts)
            t += dt

    arm.mode, arm.target = m.ControlMode.POSITION, 1.0  # rise: the loop drives it hard
    run(t + 0.5 * slave.ENCODER_FAULT_TIME)
    assert abs(volts[0]) > 0.3 * slave.supply and not arm.faults & enc
    arm.mode = m.ControlMode.OFF
    run(t + 1.0)
    arm.mode = m.ControlMode.POSITION
    run(t + 0.5 * slave.ENCODER_FAULT_TIME)
    assert abs(volts[0]) > 0.3 * slave.supply and not arm.faults & enc
    run(t + slave.ENCODER_FAULT_TIME)
    assert arm.faults & enc  # still no tick after a full ENCODER_FAULT_TIME of drive: a fault


def test_waiting_frames_drains_without_blocking_and_counts_a_receive_error():
    channel = f"twins-drain-{time.monotonic_ns()}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        for i in range(3):
            tx.send(can.Message(arbitration_id=0x200 + i, is_extended_id=False, data=bytes([i])))
        stats = {"rx_errors": 0}
        assert [f.arbitration_id for f in can_bus.waiting_frames(rx, stats, "rx_errors")] == [0x200, 0x201, 0x202]
        assert list(can_bus.waiting_frames(rx, stats, "rx_errors")) == [] and stats["rx_errors"] == 0
        rx.shutdown()  # a dead controller: recv raises, the batch ends and is counted
        assert list(can_bus.waiting_frames(rx, stats, "rx_errors")) == [] and stats["rx_errors"] == 1
    finally:
        tx.shutdown()
        rx.shutdown()


def test_the_ground_truth_temp_file_is_removed_on_stop_and_a_given_path_kept(tmp_path):
    from tunnelbot.hil_mocks.sim_config import SimConfig
    from tunnelbot.hil_mocks.simulation import Simulation

    own = Simulation(SimConfig(), seed=1, realtime=False)
    own.open()
    temp = own.ground_truth_path
    assert temp is not None and temp.is_file()
    own.stop()
    assert not temp.exists()  # no tunnelbot-sim-*.gt.csv left behind in the temp dir
    given = tmp_path / "kept.gt.csv"
    sim = Simulation(SimConfig(), seed=1, realtime=False, ground_truth_path=given)
    sim.open()
    sim.stop()
    assert given.is_file() and given.read_text().startswith("#")


def test_the_twins_and_the_shipped_config_are_built_as_the_spec_says():
    """The spec documents the reference firmware (parameters, timing, wiring): the twins' defaults and
    configs/tunnelbot.yaml, which a user may change for another robot, start from the same values."""
    import dataclasses

    from tunnelbot.hil_mocks.host_board import HostSettings
    from tunnelbot.hil_mocks.sim_config import SimConfig
    from tunnelbot.robot.config import load_config

    spec, cfg = m.SPEC, SimConfig()
    meta = {f.name: f.metadata for f in dataclasses.fields(SimConfig)}
    host_params = cfg.host_params()
    for name, ps in spec.parameters.items():
        assert getattr(cfg, name) == ps.default, name
        assert (meta[name]["ge"], meta[name]["le"]) == ps.range or ps.read_only, name
        if not ps.read_only:
            assert host_params[int(P[name.upper()])] == ps.default
    wiring = [(mo.slave, mo.channel, mo.inverted) for mo in spec.can.motors]
    assert list(zip(cfg.motor_slave, cfg.motor_channel, cfg.motor_inverted, strict=True)) == wiring
    assert (cfg.slave_status_rate, cfg.slave_host_timeout) == (spec.can.slave_status_rate, spec.can.slave_host_timeout)
    hs = HostSettings(params={}, motor_slave=(), motor_channel=(), motor_inverted=(), motor_kind=())
    assert (hs.heartbeat_rate, hs.boot_time) == (spec.serial.board_heartbeat_rate, spec.serial.boot_time)
    assert (hs.slave_command_rate, hs.slave_timeout) == (spec.can.host_command_rate, spec.can.slave_timeout)
    robot = load_config()
    assert [(mo.name, mo.slave, mo.channel, mo.inverted) for mo in robot.motors] == [
        (mo.name, mo.slave, mo.channel, mo.inverted) for mo in spec.can.motors
    ]
    assert robot.limits.watchdog_timeout == spec.parameters["watchdog_timeout"].default
    assert robot.limits.heartbeat_period == spec.serial.pc_heartbeat_period
