"""Hardware-in-the-loop: the robot stack against the board twins, through the real pty and CAN bus.

Each test starts a :class:`Simulation` (host board on a pty, three slaves on a fresh
udp_multicast CAN group, motors, tracked vehicle in a tunnel world) and drives it with the
same :class:`Robot` a user runs against the real robot; only the address differs.
"""

from __future__ import annotations

import gc
import math
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import start_sim
from tunnelbot.drivers.can_driver import CanDriver
from tunnelbot.drivers.serial_link import SerialLink
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.firmware_protocol.errors import SpecMismatchError
from tunnelbot.firmware_protocol.spec import replace_message
from tunnelbot.hil_mocks.faults import Fault
from tunnelbot.hil_mocks.sim_config import SimConfig
from tunnelbot.hil_mocks.simulation import Simulation
from tunnelbot.hil_mocks.world_config import Obstacle, default_world_config
from tunnelbot.robot.config import load_config
from tunnelbot.robot.robot import Robot
from tunnelbot.robot.safety import StopReason
from waiting import run_for, wait_for

CFG = load_config()
# An empty, wide roadway: the route test measures odometry, not obstacle avoidance.
OPEN_WORLD = dict(support_kind="none", width=8.0, section="rectangular")


@pytest.fixture
def make_hil_sim():
    sims = []

    def make(*, world=None, realtime=True, faults=None, **cfg):
        cfg.setdefault("start_s", 5.0)
        sim = Simulation(
            SimConfig(**cfg),
            world=default_world_config(**(world or OPEN_WORLD)),
            seed=7,
            realtime=realtime,
            faults=faults,
        )
        sims.append(sim)
        return sim.start()

    yield make
    for s in sims:
        s.stop()


def relative_truth(tr0: dict, tr: dict) -> tuple[float, float, float]:
    """Truth pose (x, y, yaw) in the frame the robot started in (where the odometry starts)."""
    c, s = math.cos(tr0["yaw"]), math.sin(tr0["yaw"])
    dx, dy = tr["x"] - tr0["x"], tr["y"] - tr0["y"]
    dyaw = math.atan2(math.sin(tr["yaw"] - tr0["yaw"]), math.cos(tr["yaw"] - tr0["yaw"]))
    return c * dx + s * dy, -s * dx + c * dy, dyaw


# Error bound implied by the twins' slip model (hil_mocks/vehicle.py, the bounds its own tests hold):
#   straight drive: ground speed / track speed in [0.98, 1.0]    -> distance error <= 2 % of the path
#   in-place turn at the reference rate: turn efficiency 0.80 +- 0.05 -> heading error <= 0.05/0.80 of each turn
# A heading error d_psi made at point p_k moves the end point by d_psi * |p_end - p_k|, so for a route
# that turns by phi_k at corners p_k:   e <= 0.02 * L + (0.05 / 0.80) * sum_k phi_k * |p_end - p_k|.
STRAIGHT_SLIP = 0.02
TURN_EFF_ERR = 0.05 / 0.80


def slip_bound(route) -> float:
    pts = np.asarray(route, float)
    seg = np.diff(pts, axis=0)
    length = float(np.hypot(seg[:, 0], seg[:, 1]).sum())
    bound = STRAIGHT_SLIP * length
    head = np.arctan2(seg[:, 1], seg[:, 0])
    for k in range(1, len(seg)):
        phi = abs(math.atan2(math.sin(head[k] - head[k - 1]), math.cos(head[k] - head[k - 1])))
        bound += TURN_EFF_ERR * phi * float(np.linalg.norm(pts[-1] - pts[k]))
    return bound


@pytest.mark.slow
def test_closed_route_odometry_within_slip_bound(make_hil_sim):
    """Drive a ~20 m closed rectangle, faster than real time; odometry vs the twins' ground truth."""
    sim = make_hil_sim(realtime=False, watchdog_timeout=0.5)  # sim runs faster than the PC's wall clock
    route = [(0, 0), (8.5, 0), (8.5, 1.5), (0, 1.5), (0, 0)]  # 20.0 m
    with Robot.open(CFG, sim.serial_port) as robot, CanDriver(sim.can_channel) as can:
        tr0 = sim.truth()
        leg = {}

        def on_step(pose, follower):
            if "first" not in leg and follower.progress >= 7.5:  # on the first straight, before the corner
                leg["first"] = (pose.position.copy(), relative_truth(tr0, sim.truth()))

        robot.follow_route(route, max_v=0.5, max_omega=0.6, lookahead=1.0, timeout=240, on_step=on_step)
        wait_for(lambda: abs(sim.truth()["v"]) < 0.02, 5.0, "the robot to stand still", clock=sim)
        run_for(sim, 0.1, "the odometry takes the last telemetry")
        pose = robot.pose()
        x, y, yaw = relative_truth(tr0, sim.truth())
        err = math.hypot(pose.position[0] - x, pose.position[1] - y)
        bound = slip_bound(route)
        print(f"closed route: odometry error {err:.3f} m, slip-model bound {bound:.2f} m, "
              f"heading error {abs(pose.yaw - yaw):.3f} rad, distance {pose.distance:.2f} m")  # fmt: skip
        assert pose.distance == pytest.approx(20.0, rel=0.15)
        assert err <= bound
        # on a straight the odometry is within the straight-drive slip
        (ox, oy, _), (tx, ty, _) = leg["first"]
        assert abs(ox - tx) <= STRAIGHT_SLIP * tx + 0.02 and abs(oy - ty) < 0.05
        # the covariance says so too: the error is within 3 sigma of what the odometry reports
        sigma = math.sqrt(pose.covariance[0, 0] + pose.covariance[1, 1])
        assert err <= 3 * sigma
        # the link was clean, and the slaves were heard on CAN the whole time
        st = robot.link.stats()
        assert st.crc_errors == 0 and st.lost_frames == 0 and st.reconnects == 0
        assert robot.supervisor.ok
        for sid in (1, 2, 3):
            f = can.last("SLAVE_STATUS", sid)
            assert f is not None and f.msg.state in (m.SlaveState.READY, m.SlaveState.RUNNING)
        assert can.stats()["decoded"] > 100


@pytest.mark.slow
def test_unplug_replug_and_board_reset_recover(make_hil_sim):
    sim = make_hil_sim()
    with Robot.open(CFG, sim.serial_port) as robot:
        events = []
        robot.link.add_state_listener(events.append)
        robot.drive(0.2, 0.0)
        wait_for(lambda: sim.truth()["v"] > 0.1, 5.0, "the robot to drive forward", clock=sim)
        sim.inject(Fault(kind="pty_hangup", duration=0.5))
        wait_for(lambda: any(e.kind == "lost" for e in events), 5.0, "the link to report the hang-up", clock=sim)
        wait_for(
            lambda: StopReason.LINK_LOST in robot.supervisor.active,
            2.0,
            "the supervisor to stop for LINK_LOST",
            clock=sim,
        )
        # the board's watchdog stops the motors while the cable is out
        wait_for(lambda: abs(sim.truth()["v"]) < 0.02, 3.0, "the robot to stand still", clock=sim)
        wait_for(lambda: robot.link.connected, 8.0, "the link to reconnect", clock=sim)
        wait_for(
            lambda: robot.supervisor.ok,
            3.0,
            lambda: f"the supervisor to clear: {robot.supervisor.describe()}",
            clock=sim,
        )
        assert robot.link.stats().reconnects == 1
        # the board kept sending while the cable was out (~0.5 s at 100 Hz): those frames are counted lost
        assert robot.link.stats().lost_frames >= 25, robot.link.stats()
        assert robot.controller.requested == (0.0, 0.0)  # no drive-off by itself after the stop
        before = robot.pose()
        sim.inject(Fault(kind="board_reset", duration=0.2))
        wait_for(lambda: any(e.kind == "reset" for e in events), 5.0, "the link to report the board reset", clock=sim)
        wait_for(lambda: robot.odometry.stats.resets == 1, 3.0, "the odometry to take the reset", clock=sim)
        robot.drive(0.2, 0.0)  # same program, same Robot: drives again
        wait_for(lambda: sim.truth()["v"] > 0.1, 5.0, "the robot to drive forward", clock=sim)
        robot.stop()
        after = robot.pose()
        assert after.distance >= before.distance
        assert robot.link.stats().board_resets == 1
        # the pose carried on across the reset (counts restarted at 0, no jump back)
        assert after.position[0] >= before.position[0] - 0.05


def test_lost_heartbeat_stops_motors_and_says_why(make_hil_sim):
    sim = make_hil_sim()
    with Robot.open(CFG, sim.serial_port) as robot:
        robot.drive(0.3, 0.0)
        wait_for(lambda: sim.truth()["v"] > 0.2, 5.0, "the robot to drive forward at 0.2 m/s", clock=sim)
        robot.link.heartbeats_enabled = False  # the PC "hangs": targets still flow, heartbeats do not
        wait_for(
            lambda: StopReason.HEARTBEAT_LOST in robot.supervisor.active,
            2.0,
            "the supervisor to stop for HEARTBEAT_LOST",
            clock=sim,
        )
        wait_for(lambda: abs(sim.truth()["v"]) < 0.02, 3.0, "the robot to stand still", clock=sim)
        ev = next(e for e in robot.supervisor.events if e.reason is StopReason.HEARTBEAT_LOST)
        assert "no PC heartbeat" in ev.message
        assert robot.board.latest.watchdog_stop
        robot.link.heartbeats_enabled = True
        wait_for(
            lambda: robot.supervisor.ok,
            3.0,
            lambda: f"the supervisor to clear: {robot.supervisor.describe()}",
            clock=sim,
        )
        run_for(sim, 0.3, "a quiet window: nothing may drive it")
        assert abs(sim.truth()["v"]) < 0.02  # stays stopped until commanded again


@pytest.mark.slow
def test_a_board_left_in_its_watchdog_stop_is_released_at_start_and_not_replayed(make_hil_sim):
    """A PC session that died (heartbeats gone, no final stop) leaves the board holding its watchdog
    stop until fresh targets arrive. The next start() sends them and waits the stop out: it is that
    board's past, so a recorder replaying from the start's mark does not get it."""
    sim = make_hil_sim()
    dead = Robot.open(CFG, sim.serial_port)
    dead.drive(0.2, 0.0)
    wait_for(lambda: sim.truth()["v"] > 0.1, 5.0, "the robot to drive forward", clock=sim)
    dead.link.heartbeats_enabled = False
    wait_for(
        lambda: dead.board.latest is not None and dead.board.latest.watchdog_stop,
        3.0,
        "the board to report its watchdog stop",
        clock=sim,
    )
    dead.control = False  # it dies: no final stop on close
    dead.close()
    with Robot.open(CFG, sim.serial_port) as robot:
        assert robot.supervisor.ok, robot.supervisor.describe()
        assert not robot.board.latest.watchdog_stop
        assert any(e.reason is StopReason.HEARTBEAT_LOST and e.active for e in robot.supervisor.events)
        replayed = []
        robot.on_safety(replayed.append, replay_from=robot.safety_recorded)
        assert replayed == []
        robot.drive(0.2, 0.0)
        wait_for(lambda: sim.truth()["v"] > 0.1, 5.0, "the robot to drive forward", clock=sim)


@pytest.mark.slow
def test_a_stop_in_force_when_the_robot_has_started_is_replayed_with_its_clear(make_hil_sim):
    """Started facing a box 0.25 m ahead: the stop is this session's, so a recorder gets it."""
    world = dict(OPEN_WORLD, obstacles=[Obstacle(s=5.85, kind="box", length=0.4, width=1.0, height=0.6)])
    sim = make_hil_sim(world=world)
    with Robot.open(CFG, sim.serial_port) as robot:
        assert StopReason.OBSTACLE in robot.supervisor.active
        replayed = []
        robot.on_safety(replayed.append, replay_from=robot.safety_recorded)
        assert [(e.reason, e.active) for e in replayed] == [(StopReason.OBSTACLE, True)]
        robot.drive(-0.2, 0.0)  # backing away is allowed, and clears it
        wait_for(
            lambda: StopReason.OBSTACLE not in robot.supervisor.active, 10.0, "the obstacle stop to clear", clock=sim
        )
        assert (replayed[-1].reason, replayed[-1].active) == (StopReason.OBSTACLE, False)


@pytest.mark.slow
def test_obstacle_ahead_stops_before_range_limit(make_hil_sim):
    world = dict(OPEN_WORLD, obstacles=[Obstacle(s=8.0, kind="box", length=0.4, width=1.0, height=0.6)])
    sim = make_hil_sim(world=world)
    with Robot.open(CFG, sim.serial_port) as robot:
        robot.drive(0.6, 0.0)
        wait_for(
            lambda: StopReason.OBSTACLE in robot.supervisor.active,
            15.0,
            "the supervisor to stop for the obstacle",
            clock=sim,
        )
        wait_for(lambda: abs(sim.truth()["v"]) < 0.02, 5.0, "the robot to stand still", clock=sim)
        run_for(sim, 0.3, "the odometry settles")
        t = robot.board.latest
        lim = CFG.limits
        ev = next(e for e in robot.supervisor.events if e.reason is StopReason.OBSTACLE)
        assert "ahead, inside the stop distance" in ev.message
        # stopped by the supervisor, short of the obstacle and of the board's hardware range limit
        assert t.range is not None and t.range > lim.min_stop_distance
        assert not t.range_stop
        assert not sim.truth()["blocked"]
        # backing away is allowed
        robot.drive(-0.2, 0.0)
        wait_for(lambda: sim.truth()["v"] < -0.1, 5.0, "the robot to back away", clock=sim)


@pytest.mark.slow
def test_spec_mismatch_refused_with_clear_error(make_hil_sim):
    sim = make_hil_sim()
    other = m.build_messages(replace_message(m.SPEC, "LOG", description="a PC built from another spec"))
    assert other.spec_hash != m.SPEC_HASH
    with pytest.raises(SpecMismatchError) as e:
        SerialLink(sim.serial_port, messages=other).open()
    text = str(e.value)
    assert sim.serial_port in text
    assert f"spec mismatch: PC {other.spec_hash:08x}, board {m.SPEC_HASH:08x}" in text


@pytest.mark.slow
def test_can_sniffing_and_slave_params(make_hil_sim):
    sim = make_hil_sim()
    with CanDriver(sim.can_channel) as can:
        f = can.wait_for(lambda f: f.msg is not None and f.msg.NAME == "SLAVE_ENCODERS", 3.0)
        assert f.slave_id in (1, 2, 3)
        kp = can.get_param(1, "track_kp")
        assert kp == pytest.approx(SimConfig().track_kp)
        assert can.set_param(1, "track_kp", kp * 1.1) == pytest.approx(kp * 1.1, rel=1e-6)
        run_for(sim, 0.3, "the CAN counters gather")
        s = can.stats()
        # udp_multicast is UDP: on a loaded machine a socket buffer can overflow; the counters must see it
        assert s["undecodable"] == 0 and s["lost"] <= 0.05 * s["decoded"]


@pytest.mark.slow
@pytest.mark.hil
def test_a_full_garbage_collection_does_not_stall_the_heartbeats_past_the_watchdog(tmp_path):
    """The twins in a process of their own, as the real boards are; this process holds a heap the
    size of a large application's (3 M empty lists, about 240 MB), made before the robot starts.
    Robot.start freezes it, so a full collection while driving walks only what came later and
    the board keeps hearing the heartbeats; closing the robot unfreezes it. Unfrozen, the same
    collection holds the GIL long enough that the board stops the motors: where it takes over
    1.5 watchdog periods (it does on this 2-core machine), that shows the test can see a stall.
    The link beats from its Python thread here (the fallback), which the GIL holds up; the native
    thread rides out such stalls (tests/test_heartbeat_native.py)."""
    proc, info = start_sim("--seed", "7", "--ground-truth", str(tmp_path / "sim.gt.csv"))  # not left in /tmp
    ballast = [[] for _ in range(3_000_000)]  # tracked by the collector, as module dicts and functions are
    try:
        with Robot.open(CFG, info["serial"], native_heartbeat=False) as robot:
            assert gc.get_freeze_count() >= len(ballast)
            robot.drive(0.2, 0.0)
            wait_for(lambda: (p := robot.pose()) is not None and p.v > 0.1, 5.0, "the odometry to see the robot drive")
            gc.collect()
            time.sleep(0.3)
            assert robot.supervisor.ok, robot.supervisor.describe()
            assert not any(e.reason is StopReason.HEARTBEAT_LOST for e in robot.supervisor.events)
            gc.unfreeze()
            t0 = time.perf_counter()
            gc.collect()
            took = time.perf_counter() - t0
            if took > 1.5 * CFG.limits.watchdog_timeout:
                wait_for(
                    lambda: any(e.reason is StopReason.HEARTBEAT_LOST for e in robot.supervisor.events),
                    5.0,
                    "a HEARTBEAT_LOST stop after the unfrozen collection",
                )
        assert gc.get_freeze_count() == 0  # the last robot to close lets the heap go
    finally:
        gc.unfreeze()
        del ballast
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
