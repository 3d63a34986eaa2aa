"""The robot as one object: host-board driver + odometry + safety supervisor + drive controller.

``Robot.open(config, address)`` opens the serial link (handshake and spec check), wires the
telemetry into the odometry and the supervisor, and starts a control thread that sends
MOTOR_TARGETS at ``control_rate`` from the drive controller (with the supervisor in the
loop). Used by ``tunnelbot status|drive|params`` and by scan capture::

    with Robot.open(load_config(), "/dev/ttyUSB0") as robot:
        robot.follow_route([(0, 0), (5, 0), (5, 2)])
        pose = robot.odometry.pose_at(frame.host_time_ns)   # host monotonic ns

Stops. Every stop the supervisor decides or the board reports is a
:class:`~robot.safety.SafetyEvent` (``robot.supervisor.events``, ``robot.on_safety``). On a
stop other than an obstacle ahead, the drive request is dropped, so the robot does not
drive off again by itself when the cause goes away: a new command is needed. An obstacle
only blocks forward motion while it is inside the stop distance.
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ..drivers.errors import DriverError
from ..drivers.host_board import FaultReport, HostBoard, TelemetrySample
from ..drivers.link_stats import LinkStats
from ..drivers.realtime import CONTROL_PRIORITY, run_realtime
from ..drivers.serial_link import LinkEvent
from ..firmware_protocol import messages as m
from .config import MOTOR_NAMES
from .drive import DriveCommand, DriveController, RouteFollower
from .errors import RobotError, SafetyStopError
from .kinematics import TrackKinematics
from .mission import Mission, MissionState
from .odometry import Odometry, OdometryNoise
from .pose import Pose
from .robot_options import add_robot_options, config_from_args
from .safety import SafetyEvent, SafetyInput, StopReason, Supervisor

__all__ = ["Robot", "RobotStatus", "add_robot_options", "config_from_args", "freeze_heap"]

log = logging.getLogger(__name__)

#: Board faults that mean the robot must not move on.
_STOPPING_FAULTS = {"overcurrent", "encoder_fault", "slave_lost", "can_bus_off", "slave_spec_mismatch", "brownout"}


@dataclass(frozen=True, kw_only=True)
class RobotStatus:
    """A snapshot for displays: the last telemetry, link health, pose and safety state."""

    telemetry: TelemetrySample | None
    link: LinkStats
    pose: Pose | None
    safety: str
    safety_ok: bool
    command: DriveCommand | None
    hello: Any
    odometry_stats: dict[str, int]


def freeze_heap() -> None:
    """Take every object alive now out of later garbage collections (:func:`gc.freeze`).

    WHY: CPython's cyclic collector holds the GIL while it walks every tracked object, so no
    other Python thread runs, and a driving process holds some 55 000 of them after its
    imports (numpy, scipy, open3d, rosbags). A full collection took 33 ms on an idle core here
    and up to 150 ms with the twins busy: the heartbeat thread waited it out past the board's
    100 ms watchdog, which stopped the robot (``heartbeat_lost``). Objects made later are
    still collected. A frozen object is freed when its last reference goes, but a frozen
    reference cycle is not collected until :func:`gc.unfreeze`. The ``gc.collect()`` before
    the freeze is itself one full pause, so call this before anything time-critical runs.
    """
    gc.collect()
    gc.freeze()


_heap_lock = threading.Lock()
_heap_holders = 0  # running Robots: the first freezes the heap, the last to close unfreezes it


def _hold_heap() -> None:
    global _heap_holders
    with _heap_lock:
        if _heap_holders == 0:
            freeze_heap()
        _heap_holders += 1


def _release_heap() -> None:
    # WHY unfreeze: a closed Robot is a reference cycle (its board calls back into it), and one
    # still referenced at the next freeze, as in a reconnect loop, would never be collected
    global _heap_holders
    with _heap_lock:
        _heap_holders -= 1
        if _heap_holders == 0:
            gc.unfreeze()


class Robot:
    """One robot on one serial link; a context manager (use :meth:`open`)."""

    def __init__(
        self,
        config,
        address: str | None = None,
        *,
        control_rate: float = 50.0,
        odometry_noise: OdometryNoise | None = None,
        handshake_timeout: float = 1.0,
        control: bool = True,
        **link_options: Any,
    ) -> None:
        """``control=False``: no control thread, no targets sent (a monitor, e.g. ``tunnelbot status``)."""
        self.config = config
        self.control = control
        geo, lim = config.geometry, config.limits
        self.address = address or config.devices.host_serial
        self.kinematics = TrackKinematics.from_geometry(geo)
        self.board = HostBoard(
            self.address,
            metres_per_tick=geo.metres_per_tick,
            radians_per_flipper_tick=geo.radians_per_flipper_tick,
            inverted=tuple(config.motor(n).inverted for n in MOTOR_NAMES),
            baudrate=config.devices.baudrate,
            heartbeat_period=lim.heartbeat_period,
            handshake_timeout=handshake_timeout,
            **link_options,
        )
        self.link = self.board.link
        self.odometry = Odometry(
            self.kinematics,
            geo.metres_per_tick,
            noise=odometry_noise or OdometryNoise(tilt_noise=config.sensors.tilt.noise_std),
            max_speed=max(2 * lim.max_track_speed, 1.0),
            tilt_mount=config.sensors.tilt.mount.matrix()[:3, :3],  # its misalignment is taken out of each reading
        )
        self.supervisor = Supervisor(lim, on_stop=self._on_stop)
        #: a :meth:`Supervisor.mark`: the safety events before it came before start() returned (and
        #: are not in force) or are in a recording already; a Capture replays the later ones
        self.safety_recorded = 0
        self.controller = DriveController(self.kinematics, lim, self.supervisor)
        self.control_rate = control_rate
        self.last_command: DriveCommand | None = None
        self._running = False
        self._thread: threading.Thread | None = None
        self._holds_heap = False  # this robot counts in _heap_holders
        self._stopped_sent = False
        self.board.add_telemetry_callback(self._on_telemetry)
        self.board.add_state_callback(self._on_link)
        self.board.add_fault_callback(self._on_fault)

    # -- lifecycle -----------------------------------------------------------------------
    @classmethod
    def open(cls, config, address: str | None = None, **kw: Any) -> Robot:
        """Open and start a robot; use as ``with Robot.open(cfg, addr) as robot:``."""
        robot = cls(config, address, **kw)
        robot.start()
        return robot

    def start(self) -> Robot:
        """Open the link, wait for telemetry (and for a watchdog stop the board was left in to
        clear), start the control thread.

        The heap is frozen first (:func:`freeze_heap`), so no later collection stalls the
        heartbeats for long; the last running Robot to close unfreezes it.
        """
        _hold_heap()
        self._holds_heap = True
        try:
            self.board.open()
            try:
                self.wait_for_telemetry(max(2.0, 2 * self.link.handshake_timeout))
            except RobotError:
                self.board.close()
                raise
        except BaseException:
            self._let_heap_go()
            raise
        self.supervisor.link_changed(True)
        self._running = True
        if self.control:
            self._thread = threading.Thread(target=self._control_loop, name="robot-control", daemon=True)
            self._thread.start()
            # a board the last PC session left reports its watchdog stop until fresh targets reach it
            # (the zeros the stop itself sends, or the control loop's once our heartbeats are alive):
            # that stop is the board's past, not this session's, so it is waited out and not
            # replayed; one still in force is (see Supervisor.mark)
            deadline = time.monotonic() + max(0.5, 5 * self.config.limits.watchdog_timeout)
            while StopReason.HEARTBEAT_LOST in self.supervisor.active and time.monotonic() < deadline:
                time.sleep(0.01)
        self.safety_recorded = self.supervisor.mark()
        return self

    def close(self) -> None:
        """Stop the motors (best effort), the control thread and the link."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        try:
            if self.control and self.link.connected:
                self.board.stop_motors()
        except DriverError as err:
            log.debug("final stop not sent: %s", err)
        self.board.close()
        self._let_heap_go()

    def _let_heap_go(self) -> None:
        if self._holds_heap:
            self._holds_heap = False
            _release_heap()

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- wiring --------------------------------------------------------------------------
    def on_safety(self, fn: Callable[[SafetyEvent], None], *, replay_from: int | None = None) -> None:
        """Call ``fn(event)`` on every stop and clear (first the kept ones from the mark ``replay_from``)."""
        self.supervisor.subscribe(fn, replay_from=replay_from)

    def _on_telemetry(self, s: TelemetrySample) -> None:
        pose = self.odometry.update(
            board_time_us=s.board_time_us,
            host_rx_ns=s.host_time_ns,
            left_ticks=s.track_ticks[0],
            right_ticks=s.track_ticks[1],
            pitch=s.pitch,
            roll=s.roll,
        )
        speed = pose.v if pose is not None else 0.5 * sum(s.track_velocity)
        # the odometry's tilt is the reading less the body's own acceleration: braking is not a
        # tilt, so the limits judge the compensated attitude; without a pose, the reading through
        # the sensor's mount
        if pose is not None:
            pitch, roll = pose.pitch, pose.roll
        elif s.pitch is not None and s.roll is not None:
            pitch, roll = self.odometry.body_tilt(s.pitch, s.roll)
        else:
            pitch, roll = s.pitch, s.roll
        self.supervisor.update(
            SafetyInput(
                host_time_ns=s.host_time_ns,
                speed=speed,
                range_m=s.range,
                pitch=pitch,
                roll=roll,
                board_estop=s.estop,
                board_watchdog_stop=s.watchdog_stop,
                board_range_stop=s.range_stop,
            )
        )

    def _on_link(self, ev: LinkEvent) -> None:
        if ev.kind == "lost":
            self.supervisor.link_changed(False, ev.detail)
        elif ev.kind == "connected":
            self.supervisor.link_changed(True, ev.detail)
        elif ev.kind == "reset":
            self.odometry.notify_reset()
            self.supervisor.board_fault(f"host board restarted: {ev.detail}", stopping=False)
        elif ev.kind == "refused":
            self.supervisor.link_changed(False, ev.detail)

    def _on_fault(self, f: FaultReport) -> None:
        name = getattr(f.code, "name", str(f.code)).lower()
        self.supervisor.board_fault(f"board fault: {f}", stopping=name in _STOPPING_FAULTS)

    def _on_stop(self, ev: SafetyEvent) -> None:
        if ev.reason is not StopReason.OBSTACLE and ev.reason is not StopReason.BOARD_RANGE_STOP:
            self.controller.stop()  # a new command is needed once the cause is gone
        if self.control and self.link.connected:
            try:
                self.board.stop_motors()
            except DriverError as err:
                log.debug("stop not sent: %s", err)

    def _control_loop(self) -> None:
        run_realtime(CONTROL_PRIORITY, "the robot's control loop")  # on time with every core busy
        period = 1.0 / self.control_rate
        nxt = time.monotonic()
        last = nxt
        while self._running:
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                nxt = time.monotonic()
            now = time.monotonic()
            dt, last = now - last, now
            self.supervisor.check_timeouts()
            cmd = self.controller.step(min(dt, 0.2))
            self.last_command = cmd
            if not self.link.connected:
                continue
            try:
                self.board.set_tracks(cmd.left, cmd.right)
            except DriverError as err:
                log.debug("targets not sent: %s", err)

    # -- commands ------------------------------------------------------------------------
    def drive(self, v: float, omega: float) -> None:
        """Request a body twist (m/s, rad/s); ramped at the accel limits, gated by the supervisor."""
        self.controller.request(v, omega)

    def stop(self) -> None:
        """Zero the request (ramped down by the motor loops, not an e-stop)."""
        self.controller.stop()

    def estop(self) -> None:
        """Latch the e-stop on the board and in the supervisor."""
        self.controller.stop()
        self.supervisor.estop("e-stop requested from the PC")
        self.board.estop(m.EstopSource.PC)

    def clear(self) -> list[StopReason]:
        """Release the board's e-stop and the supervisor's latched stops whose cause is gone."""
        if self.board.latest is not None and self.board.latest.estop:
            self.board.clear_estop()
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline and self.board.latest.estop:
                time.sleep(0.01)
        self.supervisor.clear_fault()
        return self.supervisor.clear()

    def set_flippers(self, angles: Sequence[float]) -> None:
        """Flipper arm angles (rad, FL FR RL RR), clipped to the configured range."""
        g = self.config.geometry
        angles = [float(a) for a in angles]
        if len(angles) != 4 or not all(math.isfinite(a) for a in angles):
            raise RobotError(f"flipper angles {angles}: expected four finite angles in rad (FL FR RL RR)")
        self.board.set_flipper_positions([min(g.flipper_max_angle, max(g.flipper_min_angle, a)) for a in angles])

    def pose(self) -> Pose | None:
        return self.odometry.latest()

    def wait_for_telemetry(self, timeout: float = 2.0) -> Pose:
        """Block until the odometry has a pose (first telemetry)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            p = self.odometry.latest()
            if p is not None:
                return p
            time.sleep(0.01)
        raise RobotError(f"{self.address}: no telemetry within {timeout:g} s after the handshake")

    def status(self) -> RobotStatus:
        return RobotStatus(
            telemetry=self.board.latest,
            link=self.link.stats(),
            pose=self.odometry.latest(),
            safety=self.supervisor.describe(),
            safety_ok=self.supervisor.ok,
            command=self.last_command,
            hello=self.board.hello,
            odometry_stats=dict(self.odometry.stats.__dict__),
        )

    def follow_route(
        self,
        waypoints,
        *,
        max_v: float | None = None,
        max_omega: float | None = None,
        lookahead: float = 0.5,
        tolerance: float = 0.1,
        timeout: float = 300.0,
        stop_timeout: float = 2.0,
        on_step: Callable[[Pose, RouteFollower], None] | None = None,
    ) -> Pose:
        """Drive along waypoints (x, y in the odometry frame) and stop at the last one.

        Raises :class:`SafetyStopError` (with the supervisor's reasons) when the robot is
        held stopped for ``stop_timeout`` s, :class:`RobotError` after ``timeout`` s.
        """
        lim = self.config.limits
        follower = RouteFollower(
            waypoints,
            max_v=min(max_v or lim.max_linear_speed, lim.max_linear_speed),
            max_omega=min(max_omega or lim.max_angular_speed, lim.max_angular_speed),
            lookahead=lookahead,
            tolerance=tolerance,
        )
        mission = Mission(self, route_length=follower.length)  # no stations, levelling or recording
        try:
            end = mission.follow(follower, timeout=timeout, stop_timeout=stop_timeout, on_step=on_step)
            mission.enter(MissionState.DONE)
        finally:
            self.controller.stop()
        if end.completed and end.pose is not None:
            return end.pose
        if end.ended_by == "timeout":
            raise RobotError(
                f"route not finished within {timeout:g} s ({end.progress_m:.1f} of {follower.length:.1f} m)"
            )
        raise SafetyStopError(f"route stopped by the safety supervisor: {end.safety}")

    def drive_to(self, x: float, y: float, **kw: Any) -> Pose:
        """Drive to one point (odometry frame); see :meth:`follow_route` for the options."""
        p = self.wait_for_telemetry()
        return self.follow_route([(p.position[0], p.position[1]), (x, y)], **kw)
