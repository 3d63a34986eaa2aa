"""Safety supervisor: each stop happens for its reason, is reported, and clears (or latches) correctly."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from tunnelbot.robot.config import load_config
from tunnelbot.robot.safety import SafetyInput, StopReason, Supervisor

LIM = load_config().limits


class Clock:
    def __init__(self):
        self.t = 10**9

    def __call__(self):
        return self.t


def make():
    clock = Clock()
    stops = []
    sup = Supervisor(LIM, clock=clock, on_stop=stops.append)
    return sup, clock, stops


def sample(clock, **kw):
    base = dict(host_time_ns=clock.t, speed=0.0, range_m=None, pitch=0.0, roll=0.0)
    base.update(kw)
    return SafetyInput(**base)


def test_quiet_is_ok():
    sup, clock, stops = make()
    sup.update(sample(clock, range_m=5.0))
    assert sup.ok and sup.describe() == "ok" and not stops
    assert sup.filter(0.5, 0.3) == (0.5, 0.3)


@given(speed=st.floats(0.0, 1.0), margin=st.floats(0.01, 2.0))
def test_obstacle_distance_scales_with_speed(speed, margin):
    need = LIM.stop_distance(speed)
    inside, _, _ = make()
    inside.update(sample(Clock(), speed=speed, range_m=max(need - margin, 0.0)))
    assert StopReason.OBSTACLE in inside.active
    outside, _, _ = make()
    outside.update(sample(Clock(), speed=speed, range_m=need + margin + 0.06))
    assert StopReason.OBSTACLE not in outside.active


def test_obstacle_blocks_forward_only_and_clears():
    sup, clock, stops = make()
    sup.update(sample(clock, speed=0.5, range_m=0.5))
    assert [e.reason for e in stops] == [StopReason.OBSTACLE]
    assert "0.50 m ahead" in stops[0].message
    assert sup.filter(0.4, 0.2) == (0.0, 0.2)
    assert sup.filter(-0.2, 0.0) == (-0.2, 0.0)
    sup.update(sample(clock, speed=0.0, range_m=3.0))
    assert sup.ok
    assert [(e.reason, e.active) for e in sup.events] == [(StopReason.OBSTACLE, True), (StopReason.OBSTACLE, False)]


def test_filter_refuses_fast_approach_before_telemetry_says_so():
    """At rest 0.6 m is clear, but commanding 0.8 m/s needs 0.79 m: refused at the gate."""
    sup, clock, _ = make()
    sup.update(sample(clock, range_m=0.6))
    assert sup.ok
    assert sup.filter(0.8, 0.0) == (0.0, 0.0)
    assert StopReason.OBSTACLE in sup.active


def test_link_timeout():
    sup, clock, stops = make()
    sup.update(sample(clock))
    clock.t += int(LIM.link_timeout * 0.8e9)
    sup.check_timeouts()
    assert sup.ok
    clock.t += int(LIM.link_timeout * 0.5e9)
    sup.check_timeouts()
    assert StopReason.LINK_LOST in sup.active
    assert "no telemetry for" in stops[-1].message
    assert sup.filter(0.3, 0.3) == (0.0, 0.0)
    sup.update(sample(clock))
    assert sup.ok


def test_link_down_event():
    sup, _, stops = make()
    sup.link_changed(False, "/dev/ttyUSB0: device disappeared")
    assert "/dev/ttyUSB0" in sup.describe()
    sup.link_changed(True)
    assert sup.ok and len(stops) == 1


def test_heartbeat_watchdog_reported():
    sup, clock, stops = make()
    sup.update(sample(clock, board_watchdog_stop=True))
    assert stops[-1].reason is StopReason.HEARTBEAT_LOST
    assert "heartbeat" in str(stops[-1])
    sup.update(sample(clock))
    assert sup.ok


@pytest.mark.parametrize("pitch,roll", [(0.6, 0.0), (-0.6, 0.0), (0.0, 0.4), (0.0, -0.4)])
def test_tilt_latches_until_cleared(pitch, roll):
    sup, clock, stops = make()
    sup.update(sample(clock, pitch=pitch, roll=roll))
    assert not stops  # one sample over the limit is a bump (the sensor is an accelerometer)
    clock.t += 150_000_000
    sup.update(sample(clock, pitch=pitch, roll=roll))
    assert stops[-1].reason is StopReason.TILT
    sup.update(sample(clock))  # level again: still latched
    assert StopReason.TILT in sup.active
    assert sup.filter(0.1, 0.0) == (0.0, 0.0)
    assert sup.clear() == []
    assert sup.ok


def test_tilt_spike_ignored():
    sup, clock, _ = make()
    for k in range(20):
        clock.t += 10_000_000
        sup.update(sample(clock, pitch=0.7 if k % 5 == 0 else 0.0))
    assert sup.ok


def test_clear_keeps_tilt_while_still_tilted():
    sup, clock, _ = make()
    sup.update(sample(clock, pitch=0.7))
    clock.t += 200_000_000
    sup.update(sample(clock, pitch=0.7))
    assert sup.clear() == [StopReason.TILT]


def test_estop_and_board_bits():
    sup, clock, stops = make()
    sup.update(sample(clock, board_estop=True, board_range_stop=True))
    reasons = {e.reason for e in stops}
    assert reasons == {StopReason.ESTOP, StopReason.BOARD_RANGE_STOP}
    assert set(sup.clear()) == {StopReason.ESTOP, StopReason.BOARD_RANGE_STOP}  # causes still present
    sup.update(sample(clock))
    sup.clear()
    assert sup.ok


def test_failing_stop_action_does_not_break_supervisor():
    def boom(ev):
        raise RuntimeError("port gone")

    clock = Clock()
    sup = Supervisor(LIM, clock=clock, on_stop=boom, tilt_persistence_s=0.0)
    sup.update(sample(clock, pitch=1.0))
    assert StopReason.TILT in sup.active


def test_a_late_subscriber_gets_the_stops_after_its_mark_then_the_new_ones():
    """What a recorder that starts after the robot relies on: kept events after the mark replayed,
    then every new one, none twice."""
    sup, clock, _ = make()
    sup.update(sample(clock, range_m=0.1))  # before the mark
    sup.update(sample(clock, range_m=3.0))
    clock.t += 10**6
    mark = sup.mark()
    sup.update(sample(clock, board_watchdog_stop=True))  # after it
    seen = []
    sup.subscribe(seen.append, replay_from=mark)
    sup.update(sample(clock, range_m=3.0))  # heartbeats again
    assert [(e.reason, e.active) for e in seen] == [
        (StopReason.HEARTBEAT_LOST, True),
        (StopReason.HEARTBEAT_LOST, False),
    ]
    plain = []
    sup.subscribe(plain.append)  # no replay: only what comes next
    assert plain == []


def test_a_stop_stamped_before_the_mark_but_handled_after_it_is_replayed():
    """A sample received before the mark and handled after it (a stalled reader thread): its stop
    is stamped earlier than the mark yet came after it; a mark by time lost it."""
    sup, clock, _ = make()
    received = clock.t
    clock.t += 50 * 10**6
    mark = sup.mark()
    sup.update(sample(clock, host_time_ns=received, range_m=0.1))
    seen = []
    sup.subscribe(seen.append, replay_from=mark)
    assert [(e.reason, e.active, e.host_time_ns) for e in seen] == [(StopReason.OBSTACLE, True, received)]


def test_a_mark_keeps_the_stops_still_in_force_and_recorders_hand_over_without_gaps():
    sup, clock, _ = make()
    sup.update(sample(clock, range_m=0.1))  # an obstacle that went away: history, not replayed
    sup.update(sample(clock, range_m=3.0))
    sup.update(sample(clock, range_m=0.1))  # an obstacle ahead, still there at the mark
    sup.update(sample(clock, range_m=0.1, pitch=1.0))  # and a tilt, latched once it persists
    clock.t += 2 * 10**8
    sup.update(sample(clock, range_m=0.1, pitch=1.0))
    assert sup.mark(with_active=False) == 4
    first = []
    sup.subscribe(first.append, replay_from=sup.mark())
    assert [(e.reason, e.active) for e in first] == [(StopReason.OBSTACLE, True), (StopReason.TILT, True)]
    sup.update(sample(clock, range_m=3.0, pitch=0.0))  # the obstacle clears: the first recorder pairs it
    handed = sup.unsubscribe(first.append)
    sup.update(sample(clock, range_m=0.1))  # between the two recorders
    second = []
    sup.subscribe(second.append, replay_from=handed)
    sup.update(sample(clock, range_m=3.0))
    assert [(e.reason, e.active) for e in first] == [
        (StopReason.OBSTACLE, True),
        (StopReason.TILT, True),
        (StopReason.OBSTACLE, False),
    ]
    assert [(e.reason, e.active) for e in second] == [(StopReason.OBSTACLE, True), (StopReason.OBSTACLE, False)]


def test_a_mark_older_than_the_kept_events_replays_what_is_kept():
    clock = Clock()
    sup = Supervisor(LIM, clock=clock, max_events=3)
    for _ in range(3):
        sup.update(sample(clock, range_m=0.1))
        sup.update(sample(clock, range_m=3.0))
    seen = []
    sup.subscribe(seen.append, replay_from=0)  # 6 emitted, 3 kept
    assert [e.active for e in seen] == [False, True, False]
