"""The mission state machine on its own: the transition table, and the route loop ``Robot.follow_route``
shares with capture, on a robot that integrates its own requests (no twins)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from tunnelbot.robot.drive import RouteFollower
from tunnelbot.robot.errors import RobotError, SafetyStopError
from tunnelbot.robot.mission import TRANSITIONS, Mission, MissionState, MissionStateError
from tunnelbot.robot.pose import Pose
from tunnelbot.robot.robot import Robot
from tunnelbot.robot.safety import StopReason

S = MissionState


class _Robot:
    """Drives exactly what is requested, 50 ms per telemetry sample; the supervisor holds it on demand."""

    control_rate = 2000.0

    def __init__(self, *, held: StopReason | None = None) -> None:
        self.p = np.zeros(2)
        self.yaw = 0.0
        self.vw = (0.0, 0.0)
        self.config = SimpleNamespace(
            limits=SimpleNamespace(max_linear_speed=1.0, max_angular_speed=1.0, max_linear_accel=0.5)
        )
        active = [] if held is None else [held]
        self.supervisor = SimpleNamespace(ok=held is None, active=active, describe=lambda: f"held: {held}")
        self.controller = SimpleNamespace(request=self._request, stop=self.stop)
        self.board = SimpleNamespace(latest=None)

    def _request(self, v: float, w: float) -> None:
        self.vw = (v, w) if self.supervisor.ok else (0.0, 0.0)

    def stop(self) -> None:
        self.vw = (0.0, 0.0)

    def wait_for_telemetry(self) -> Pose:
        v, w = self.vw
        self.yaw += 0.05 * w
        self.p += 0.05 * v * np.array([math.cos(self.yaw), math.sin(self.yaw)])
        T = np.eye(4)
        T[:2, :2] = [[math.cos(self.yaw), -math.sin(self.yaw)], [math.sin(self.yaw), math.cos(self.yaw)]]
        T[:2, 3] = self.p
        return Pose(t_ns=0, T_world_base=T, covariance=np.zeros((6, 6)), v=v, omega=w)


class _Watched(Mission):
    """A mission that remembers the states it went through."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.path = [self.state]

    def enter(self, state: MissionState) -> None:
        super().enter(state)
        if state is not self.path[-1]:
            self.path.append(state)


def _follower(length: float = 2.0) -> RouteFollower:
    return RouteFollower([(0.0, 0.0), (length, 0.0)], max_v=1.0, max_omega=1.0, lookahead=0.5, tolerance=0.1)


def test_the_table_names_every_state_and_nothing_leaves_an_end():
    assert set(TRANSITIONS) == set(MissionState)
    assert TRANSITIONS[S.DONE] == TRANSITIONS[S.ABORTED] == frozenset()
    m = Mission(None)
    with pytest.raises(MissionStateError, match="from starting to scanning"):
        m.enter(S.SCANNING)  # a scan needs a standstill first
    for state in (S.SETTLING, S.LEVELLING, S.TURNING, S.SETTLING, S.SCANNING, S.DRIVING, S.BLOCKED, S.DONE):
        m.enter(state)
    with pytest.raises(MissionStateError, match="from done to driving"):
        m.enter(S.DRIVING)
    m.enter(S.ABORTED)  # an error may come at any time, even after the end
    assert m.state == "aborted" and f"{m.state:<9}|" == "aborted  |"  # the progress line's phase


def test_a_route_driven_to_its_end():
    robot = _Robot()
    m = _Watched(robot, route_length=2.0)
    end = m.follow(_follower(), timeout=30.0, stop_timeout=0.1)
    assert end.completed and end.ended_by is None and end.message == "route completed: 2.0 m"
    assert end.pose is not None and end.pose.position[0] > 1.85 and m.progress_m == 2.0
    assert m.path == [S.STARTING, S.DRIVING] and robot.vw == (0.0, 0.0)


@pytest.mark.parametrize("held", [StopReason.ESTOP, StopReason.OBSTACLE])
def test_a_hold_ends_the_route_without_a_scan_when_nothing_records(held):
    events = []
    m = _Watched(_Robot(held=held), route_length=2.0, event=lambda kind, msg, **f: events.append((kind, f)))
    end = m.follow(_follower(), timeout=30.0, stop_timeout=0.05)
    reason = "obstacle" if held is StopReason.OBSTACLE else "safety"
    assert not end.completed and end.ended_by == reason and end.safety == f"held: {held}"
    assert events == [("route_blocked", {"reason": reason, "s": 0.0})]
    assert m.path == [S.STARTING, S.DRIVING, S.BLOCKED]  # no settling: no scan of the obstacle


def test_follow_route_is_the_mission_loop():
    robot = _Robot()
    pose = Robot.follow_route(robot, [(0.0, 0.0), (1.5, 0.0)], timeout=30.0)
    assert pose.position[0] > 1.35
    with pytest.raises(SafetyStopError, match=r"^route stopped by the safety supervisor: held: StopReason.ESTOP$"):
        Robot.follow_route(_Robot(held=StopReason.ESTOP), [(0.0, 0.0), (1.5, 0.0)], stop_timeout=0.05)
    with pytest.raises(RobotError, match=r"^route not finished within 0.01 s \(0.0 of 1.5 m\)$"):
        Robot.follow_route(_Robot(held=StopReason.ESTOP), [(0.0, 0.0), (1.5, 0.0)], timeout=0.01, stop_timeout=10)
