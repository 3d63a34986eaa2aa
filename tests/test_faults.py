"""Each kind of injected fault has its configured effect, seen from the PC side (pty, CAN)."""

from __future__ import annotations

import itertools
import os
import statistics
import time

import can
import pytest
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks import can_bus
from tunnelbot.hil_mocks.faults import Fault, FaultPlan, FaultSchedule, load_faults
from tunnelbot.hil_mocks.pytest_plugin import ProtocolClient
from tunnelbot.typed_yaml import SchemaError
from waiting import run_for, run_until, wait_for

S = m.Status


def _client(s) -> ProtocolClient:
    c = ProtocolClient(s.serial_port).open()
    c.hello(timeout=3.0)
    c.heartbeats(True)
    return c


def _heard_until(c: ProtocolClient, s, t: float) -> None:
    """Wait until the PC has every frame the board sent up to board time ``t`` (the line keeps order)."""
    wait_for(
        lambda: any(msg.board_time * 1e-6 >= t for _, msg in c.messages(m.Telemetry)),
        2.0,
        f"telemetry stamped {t:g} s or later",
        clock=s,
    )


def test_fault_file_round_trip_and_errors(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text(
        "faults:\n"
        "  - {kind: serial_drop, probability: 0.01, direction: both}\n"
        "  - {kind: pty_hangup, start: 5, duration: 1}\n"
        "  - {kind: encoder_noise, motor: left_track, std: 3}\n"
    )
    plan = load_faults(path)
    assert [f.kind for f in plan.faults] == ["serial_drop", "pty_hangup", "encoder_noise"]
    assert plan.faults[2].motor_index == 0 and plan.faults[1].end == 6.0
    path.write_text("faults:\n  - {kind: latency_spike, probability: 0.5}\n")
    with pytest.raises(SchemaError, match=r"faults\[0\]\.latency"):
        load_faults(path)
    with pytest.raises(SchemaError, match="slave"):
        FaultSchedule([Fault(kind="slave_silent")])


def test_byte_faults_are_deterministic_for_a_seed():
    data = bytes(range(256)) * 4
    plan = FaultPlan.of(Fault(kind="serial_flip", probability=0.05), Fault(kind="serial_insert", probability=0.02))
    a = FaultSchedule(plan, seed=5).mangle(data, 0.0, "to_pc")
    b = FaultSchedule(plan, seed=5).mangle(data, 0.0, "to_pc")
    c = FaultSchedule(plan, seed=6).mangle(data, 0.0, "to_pc")
    assert a == b != c and len(a) > len(data)
    assert FaultSchedule(plan, seed=5).mangle(data, 0.0, "to_board") == data  # direction respected


@pytest.mark.parametrize("kind", ["serial_drop", "serial_flip", "serial_insert"])
def test_corrupted_bytes_to_the_pc_cost_frames_not_the_link(make_sim, kind):
    s = make_sim(faults=[Fault(kind=kind, probability=0.004)])
    c = _client(s)
    try:
        run_for(s, 1.0, "about 100 telemetry frames go out")
        wait_for(lambda: c.decoder.stats.frames > 50, 2.0, "more than 50 frames through the faults", clock=s)
        st = c.decoder.stats
        assert st.dropped > 0 or st.lost_frames > 0
        if kind == "serial_drop":
            assert st.lost_frames > 0
    finally:
        c.close()


def test_corrupted_bytes_to_the_board_are_counted_by_the_firmware(make_sim):
    s = make_sim(faults=[Fault(kind="serial_flip", probability=0.05, direction="to_board")])
    c = ProtocolClient(s.serial_port).open()
    try:
        c.heartbeats(True)
        wait_for(
            lambda: s.host.decoder.stats.crc_errors + s.host.decoder.stats.cobs_errors > 0,
            2.0,
            "the firmware to count a corrupted heartbeat",
            clock=s,
        )
    finally:
        c.close()


@pytest.mark.hil
def test_latency_spike_delays_frames(make_sim):
    """Wall clock: the spike delays frames on the line (arrival minus board time), the real-time path."""
    s = make_sim(faults=[Fault(kind="latency_spike", start=1.0, duration=0.4, probability=1.0, latency=0.15)])
    c = _client(s)
    try:
        run_until(s, 2.0)
        _heard_until(c, s, 2.0)
        tel = c.messages(m.Telemetry)
        # arrival time minus board time: constant without spikes, 150 ms more for frames sent in the window
        offsets = [(t - msg.board_time * 1e-6, msg.board_time * 1e-6) for t, msg in tel]
        calm = statistics.median(o for o, bt in offsets if bt < 0.9)
        spiked = statistics.median(o for o, bt in offsets if 1.1 < bt < 1.3)
        # a twin held up by the machine slips its clock behind the wall clock, which only adds to later
        # offsets: the spike's 150 ms must show, and no more than the slip on top of it
        assert 0.1 < spiked - calm < 0.3 + s.slipped, (spiked - calm, s.slipped)
    finally:
        c.close()


@pytest.mark.slow
def test_pty_hangup_and_reappearance(make_sim):
    s = make_sim()
    c = _client(s)
    try:
        assert isinstance(c.drive(0.2, 0.2), m.Ack)
        s.inject(Fault(kind="pty_hangup", start=0.1, duration=0.6))
        wait_for(lambda: not c.connected, 3.0, "the PC's read to fail like a pulled USB cable", clock=s)
        assert not os.path.exists(s.serial_port) or s.serial_device is None
        c.reopen(timeout=5.0)  # waits for the device to come back behind the same path
        assert os.path.exists(s.serial_port)
        c.hello()
        c.heartbeats(True)
        tel = c.telemetry()
        assert tel.status & S.WATCHDOG_STOP  # the board noticed the silence and stopped the motors
        assert isinstance(c.drive(0.2, 0.2), m.Ack)
    finally:
        c.close()


def test_stuck_encoder_freezes_the_count_and_raises_a_fault(make_sim):
    s = make_sim(faults=[Fault(kind="encoder_stuck", motor="left_track", start=0.5)])
    c = _client(s)
    try:
        assert isinstance(c.drive(0.3, 0.3), m.Ack)
        run_until(s, 1.0)
        mark = c.mark()
        a = c.telemetry().encoder
        run_for(s, 0.3, "the right track counts on")
        b = c.telemetry().encoder
        assert a[0] == b[0] and a[1] != b[1]  # left frozen, right counting
        _, fault = c.wait_for(lambda x: isinstance(x, m.Fault) and x.code == m.FaultCode.ENCODER_FAULT, since=0)
        assert fault.source == 1
        assert c.wait_for(lambda x: isinstance(x, m.Telemetry) and x.status & S.ENCODER_FAULT, since=mark)
    finally:
        c.close()


def test_noisy_encoder_jitters(make_sim):
    s = make_sim(faults=[Fault(kind="encoder_noise", motor=2, std=20.0, start=0.3)])
    c = _client(s)
    try:
        assert isinstance(c.drive(0.0, 0.0), m.Ack)  # flippers held at 0 rad by their position loops
        run_for(s, 0.5, "the noise starts at 0.3 s")
        vals = [c.telemetry().encoder for _ in range(30)]

        def jitter(i: int) -> float:
            return statistics.pstdev(b[i] - a[i] for a, b in itertools.pairwise(vals))

        assert jitter(2) > 10  # front-left flipper: noisy counts (std 20 ticks)
        assert jitter(4) < 3  # rear-left: clean (a held position loop moves a count or two)
    finally:
        c.close()


def _frames_by_slave(s, seconds: float) -> dict[int, int]:
    """Slave frames an independent listener hears in ``seconds`` of the simulation's clock."""
    bus = can.Bus(**can_bus.bus_kwargs(s.can_channel))
    counts = {1: 0, 2: 0, 3: 0}
    try:
        end, backstop = s.time + seconds, time.monotonic() + 10 * seconds + 10
        while s.time < end and time.monotonic() < backstop:
            msg = bus.recv(0.02)
            if msg is not None and msg.arbitration_id >= m.SlaveEncoders.BASE_ID:
                sid, _ = codec.can_decode(msg.arbitration_id, bytes(msg.data))
                if msg.arbitration_id & ~0x7F != m.SlaveParamSet.BASE_ID:
                    counts[sid] += 1
    finally:
        bus.shutdown()
    return counts


def test_silent_slave_is_reported_lost_then_back(make_sim):
    s = make_sim(faults=[Fault(kind="slave_silent", slave=2, start=0.5, duration=1.0)])
    c = _client(s)
    try:
        run_until(s, 0.6)
        counts = _frames_by_slave(s, 0.5)
        assert counts[2] == 0 and counts[1] > 20 and counts[3] > 20
        _, fault = c.wait_for(lambda x: isinstance(x, m.Fault) and x.code == m.FaultCode.SLAVE_LOST, since=0)
        assert fault.source == 2
        assert not c.telemetry().status & S.SLAVE2_OK
        run_until(s, 1.6)
        mark = c.mark()
        _, tel = c.wait_for(lambda x: isinstance(x, m.Telemetry) and x.status & S.SLAVE2_OK, since=mark, timeout=3)
        assert tel.status & S.SLAVE1_OK
    finally:
        c.close()


def test_bus_off_slave_goes_quiet_then_reports_why(make_sim):
    s = make_sim(faults=[Fault(kind="slave_bus_off", slave=3, start=0.5, duration=0.4)])
    c = _client(s)
    try:
        run_until(s, 1.5)
        _heard_until(c, s, 1.5)
        codes = [(msg.code, msg.source) for _, msg in c.messages(m.Fault)]
        assert (m.FaultCode.SLAVE_LOST, 3) in codes
        assert (m.FaultCode.CAN_BUS_OFF, 3) in codes
        assert codes.index((m.FaultCode.SLAVE_LOST, 3)) < codes.index((m.FaultCode.CAN_BUS_OFF, 3))
        assert c.telemetry().status & S.SLAVE3_OK
    finally:
        c.close()


def test_sensor_dropout_clears_the_valid_bit(make_sim):
    s = make_sim(faults=[Fault(kind="sensor_dropout", sensor="tilt", probability=1.0, start=0.5, duration=0.5)])
    c = _client(s)
    try:
        run_until(s, 1.3)
        _heard_until(c, s, 1.3)
        tel = [msg for _, msg in c.messages(m.Telemetry)]
        during = [x for x in tel if 0.55 < x.board_time * 1e-6 < 0.95]
        after = [x for x in tel if x.board_time * 1e-6 > 1.05]
        assert during and not any(x.status & S.TILT_VALID for x in during)
        assert after and all(x.status & S.TILT_VALID for x in after)
    finally:
        c.close()
