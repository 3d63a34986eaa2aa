"""HostBoard's typed API against the host-board twin (real pty, real CAN slaves behind it)."""

from __future__ import annotations

import math

import pytest
from tunnelbot.drivers.errors import CommandRejectedError, DriverError
from tunnelbot.drivers.host_board import HostBoard
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks.sim_config import SimConfig
from tunnelbot.hil_mocks.simulation import Simulation
from tunnelbot.hil_mocks.world_config import default_world_config
from tunnelbot.robot.config import load_config
from waiting import wait_for

CFG = load_config()


@pytest.fixture(scope="module")
def twin():
    with Simulation(
        SimConfig(start_s=5.0), world=default_world_config(support_kind="none", width=8.0), seed=3, realtime=True
    ) as sim:
        yield sim


def board_for(sim, **kw):
    g = CFG.geometry
    return HostBoard(
        sim.serial_port,
        metres_per_tick=g.metres_per_tick,
        radians_per_flipper_tick=g.radians_per_flipper_tick,
        inverted=tuple(mo.inverted for mo in CFG.motors),
        **kw,
    )


def test_tracks_flippers_in_si_with_both_clocks(twin):
    with board_for(twin) as b:
        s = b.read_telemetry(2.0)
        assert s.board_time_us > 0 and s.host_time_ns > 0
        b.set_tracks(0.3, 0.3, wait=True)
        # the right motor is wired inverted: the driver still reports both tracks positive forward
        wait_for(lambda: min(b.latest.track_velocity) > 0.25, 5.0, "both tracks above 0.25 m/s", clock=twin)
        assert b.latest.encoder[1] < 0 < b.latest.encoder[0]
        assert abs(b.latest.track_velocity[0] - twin.truth()["track_speed"][0]) < 0.05
        b.set_flipper_positions([0.5, 0.5, -0.3, -0.3], wait=True)
        wait_for(
            lambda: abs(b.latest.flipper_angle[0] - 0.5) < 0.05 and abs(b.latest.flipper_angle[3] + 0.3) < 0.05,
            5.0,
            "the flippers at 0.5 and -0.3 rad",
            clock=twin,
        )
        assert math.isclose(twin.truth()["flipper_fl"], b.latest.flipper_angle[0], abs_tol=0.05)
        b.stop_motors(wait=True)
        wait_for(lambda: max(abs(v) for v in b.latest.track_velocity) < 0.02, 5.0, "the tracks to stop", clock=twin)
        with pytest.raises(DriverError, match="4 flipper angles expected"):
            b.set_flipper_positions([0.1])


def test_estop_nack_and_clear(twin):
    with board_for(twin) as b:
        b.estop()
        wait_for(lambda: b.latest is not None and b.latest.estop, 5.0, "telemetry saying ESTOP", clock=twin)
        with pytest.raises(CommandRejectedError, match="refused MOTOR_TARGETS: estopped") as e:
            b.set_tracks(0.2, 0.2, wait=True)
        assert e.value.code == m.NackCode.ESTOPPED
        b.clear_estop()
        wait_for(lambda: not b.latest.estop, 5.0, "telemetry without ESTOP", clock=twin)
        b.set_tracks(0.0, 0.0, wait=True)


def test_params_and_bounded_queue(twin):
    with board_for(twin, queue_size=5) as b:
        assert b.get_param("telemetry_rate") == pytest.approx(100.0)
        assert b.set_param("max_track_speed", 0.9) == pytest.approx(0.9)
        assert b.params[m.ParamId.MAX_TRACK_SPEED] == pytest.approx(0.9)
        wait_for(lambda: b.stats["queue_dropped"] > 0, 2.0, "the 5-sample queue to overflow", clock=twin)
        q = b.drain_telemetry()
        assert len(q) == 5 and b.stats["queue_dropped"] > 0
        times = [s.board_time_us for s in q]
        assert times == sorted(times) and q[-1].board_time_us <= b.latest.board_time_us


def test_a_clamped_target_is_warned_once_with_the_limit_and_counted(twin, caplog):
    with board_for(twin) as b:
        assert b.set_param("max_track_speed", 1.0) == 1.0
        with caplog.at_level("WARNING", logger="tunnelbot.drivers.host_board"):
            b.set_tracks(3.0, 3.0, wait=True)  # 3 m/s is inside the message's ±5 m/s but beyond the board's limit
            b.set_tracks(2.0, 2.0, wait=True)
            b.set_flipper_positions([2.0, 2.0, 0.0, 0.0], wait=True)
            b.set_tracks(0.5, 0.5, wait=True)  # within every limit: nothing to say
        warnings = [r.getMessage() for r in caplog.records if "the board limited" in r.getMessage()]
        assert len(warnings) == 2, warnings
        assert "track speed to ±1 m/s (max_track_speed); asked 3, 3 m/s" in warnings[0]
        assert "flipper angle to [-1.5708, 1.5708] rad (flipper_min_angle / flipper_max_angle)" in warnings[1]
        assert b.limited == {"track_speed_limited": 3, "flipper_angle_limited": 2}
        wait_for(lambda: twin.truth()["track_speed"][0] > 0.3, 5.0, "the left track above 0.3 m/s", clock=twin)
        b.stop_motors(wait=True)


def test_read_only_and_unknown_parameters_are_refused_by_name(twin):
    with board_for(twin) as b:
        assert b.get_param("flipper_max_angle") == pytest.approx(twin.config.flipper_max_angle, abs=1e-6)
        with pytest.raises(CommandRejectedError, match="refused SET_PARAM: read_only_param"):
            b.set_param("flipper_max_angle", 0.1)
        assert b.get_param("flipper_max_angle") == pytest.approx(twin.config.flipper_max_angle, abs=1e-6)
