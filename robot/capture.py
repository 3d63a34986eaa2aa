"""Scan capture: drive a route and record every Kinect frame with its odometry pose.

Two ways to scan:

* ``continuous``: the robot drives the route without stopping and every ``stride``-th
  frame the Kinect delivers is recorded, stamped with its capture time on the host clock:
  the receive time minus a fixed ``latency`` (``frame_clock="receive"``), or the device
  timestamp mapped by :class:`FrameClock` (``frame_clock="device"``, which also takes out
  the delivery jitter). This is the mode for the real sensor at 30 Hz.
* ``stop-and-scan``: the robot stops every ``scan_spacing`` metres of route, waits until
  the odometry says it is still for ``settle_time``, drops ``skip_frames`` frames (they
  may have been exposed while it was moving) and records ``frames_per_scan`` frames.
  The pose is exact in time (the robot is not moving), there is no motion blur, and it
  works with any frame rate — the simulated Kinect renders about one colour frame a
  second on a 2-core machine, so the demo uses this mode. With ``look_back_every`` the
  robot also pivots on the spot (``look_back_angle``, left) at a station that often, scans
  what lies behind it — the far side of a debris pile, which a forward camera never sees —
  and pivots back before it drives on. Not within ``LOOK_BACK_MIN`` of the route start:
  the registration needs the forward frames to have mapped what the look-back sees.
  Raise the flippers clear of the floor for it (the route's ``flippers``; the demo does):
  its stands facing both ways are what ``reconstruct`` finds the tilt sensor's bias from,
  and an arm resting on the floor props the chassis differently facing each way.

Clocks. The recording is stamped on one clock, the host's ``time.monotonic_ns()``:
frames at their (receive) time, telemetry and the odometry stream at the time each
telemetry frame was received, and each frame's pose is interpolated (slerp) between the
odometry poses received around it. The odometry's own board-clock mapping
(:class:`~robot.odometry.BoardClock`, used by ``Odometry.pose_at``) is not used here: it
assumes crystal-grade drift, while the twins' board clock runs slow whenever the
simulation falls behind real time on a loaded machine, which put frames outside the
odometry's time span. Receive-time stamps cost a few milliseconds of serial/USB jitter.

A capture is two objects joined here. The :class:`~robot.recorder.Recorder` owns the
recording: one :class:`~drivers.recording.RecordingWriter` written from one thread (the
capture thread) with the frames and their poses, the telemetry, the odometry stream, the
events, the diagnostics and — from the twins — ground truth (``/ground_truth/odom`` from
``truth_source``; true frame poses come with ``sim://`` frames). The robot configuration and
calibration are latched topics of the writer (:func:`open_writer`). The writer checks free
space before every frame and stops cleanly (``RecordingFullError``) before the disk fills; the
capture then stops the robot and re-raises.

The :class:`~robot.mission.Mission` drives: the state machine :meth:`Robot.follow_route` runs
too (:class:`~robot.drive.RouteFollower` → ``robot.controller`` with the safety supervisor in
the loop), here with its stops at stations, its levelling spins and look-backs. When the
supervisor holds the robot for ``stop_timeout`` seconds, the route ends there: an obstacle
ahead ends it with a final scan of the obstacle (``ended_by="obstacle"``); any other stop
(link lost, tilt, e-stop) ends it without (``ended_by="safety"``); a pivot that does not
finish ends it too (``ended_by="turn"``). All are events in the recording and in the
:class:`CaptureResult`. The mission's state is the progress line's phase.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from ..drivers.camera import Camera
from ..drivers.errors import DriverError
from ..drivers.link_heartbeat import HEARTBEAT_LATE_PERIODS
from ..drivers.recording import MIB, RecordingWriter
from ..typed_yaml import to_mapping
from .capture_options import CaptureOptions
from .mission import Mission, MissionState
from .recorder import Recorder, TruthSample
from .route import Route

__all__ = [
    "Capture",
    "CaptureOptions",
    "CaptureProgress",
    "CaptureResult",
    "describe_link",
    "format_progress",
    "open_writer",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class CaptureProgress:
    """A snapshot for progress displays (called about every ``progress_period`` s)."""

    elapsed_s: float
    phase: str  # starting, driving, settling, scanning, turning, blocked, done
    route_length_m: float
    progress_m: float  # along the route
    distance_m: float  # odometry path length since the start
    frames: int
    stations_done: int
    stations_total: int
    bytes: int
    disk_free_bytes: int
    link_connected: bool
    link_rx: int
    link_lost: int
    link_errors: int
    link_rtt_ms: float | None
    camera_received: int | None
    camera_dropped: int | None
    safety: str


@dataclass(frozen=True, kw_only=True)
class CaptureResult:
    """What a capture did."""

    path: Path
    mode: str
    frames: int
    stations: int
    route_length_m: float
    progress_m: float
    distance_m: float
    completed: bool
    ended_by: str | None  # None (completed), "obstacle", "safety", "timeout", "turn"
    end_message: str
    duration_s: float
    bytes: int
    safety_events: list[str] = field(default_factory=list)
    frames_without_pose: int = 0
    camera_dropped: int | None = None
    truth_samples: int = 0
    faults_cleared: int = 0
    look_backs: int = 0  # scans looking back (stop-and-scan with look_back_every)
    link: dict | None = None  # the serial link's LinkStats at the end, with watchdog_timeout_s and heartbeat_period_s
    levellings: list[dict] = field(default_factory=list)  # LevelStation.as_dict() of each levelling applied

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["path"] = str(self.path)
        return d


def describe_link(link: dict | None) -> str | None:
    """A run's serial link in words: the PC's longest gap between heartbeats sent (its own
    stalls) against the board's watchdog, and what the line lost.

    The board times the heartbeats as they arrive, so a gap near the watchdog may or may not
    have stopped it: the safety stops (``heartbeat_lost``) say whether it did.
    """
    if not link or link.get("heartbeat_gap_max") is None:
        return None
    gap, wd, period = link["heartbeat_gap_max"], link.get("watchdog_timeout_s"), link.get("heartbeat_period_s")
    text = f"heartbeats: longest gap {1e3 * gap:.0f} ms"
    if wd:
        text += f" against the board's {1e3 * wd:.0f} ms watchdog" + (": LONGER" if gap >= wd else "")
    late = link.get("heartbeats_late", 0)
    late_ms = 1e3 * HEARTBEAT_LATE_PERIODS * period if period else None
    text += f", {late} sent more than {late_ms:.0f} ms apart" if late_ms else f", {late} sent late"
    return text + f"; {link.get('lost_frames', 0)} frame(s) lost, {link.get('crc_errors', 0)} CRC error(s)"


def format_progress(p: CaptureProgress) -> str:
    """One status line: distance, frames, disk, link health, safety."""
    rtt = "-" if p.link_rtt_ms is None else f"{p.link_rtt_ms:.1f} ms"
    link = "up" if p.link_connected else "DOWN"
    stations = f" ({p.stations_done}/{p.stations_total} stops)" if p.stations_total else ""
    cam = "" if p.camera_dropped is None else f" cam-drop {p.camera_dropped}"
    return (
        f"{p.elapsed_s:6.1f} s {p.phase:<9} {p.progress_m:5.1f}/{p.route_length_m:.1f} m"
        f" (odo {p.distance_m:.1f} m)  frames {p.frames}{stations}  disk {p.bytes / 1e6:.1f} MB"
        f" (free {p.disk_free_bytes / 1e9:.1f} GB)  link {link} rx {p.link_rx} lost {p.link_lost}"
        f" err {p.link_errors} rtt {rtt}{cam}  safety {p.safety}"
    )


def _calibration_of(camera: Camera, config) -> Any:
    """What the device reports about its optics, else the robot configuration's calibration."""
    try:
        return camera.calibration
    except DriverError:
        return config.kinect_calibration


def open_writer(
    path: str | Path,
    *,
    config,
    camera: Camera,
    route: Route,
    options: CaptureOptions,
    color: Literal["raw", "jpeg", "none"] = "jpeg",
    ir: bool = True,
    world_truth: dict | None = None,
    max_bytes: int | None = None,
    reserve_bytes: int = 256 * MIB,
    info: dict | None = None,
    split_bytes: int | None = None,
    split_seconds: float | None = None,
) -> RecordingWriter:
    """A started :class:`RecordingWriter` with the robot config, calibration and mount latched
    (``split_bytes``/``split_seconds``: a recording in several files, see RecordingWriter)."""
    text = yaml.safe_dump(config.to_dict(), sort_keys=False)
    extra = {
        "robot": config.name,
        "camera": getattr(camera, "address", ""),
        "capture": dataclasses.asdict(options),
        "route": to_mapping(route),
        **(info or {}),
    }
    writer = RecordingWriter(
        path,
        config_yaml=text,
        calibration=_calibration_of(camera, config),
        T_base_kinect=config.sensors.kinect.matrix(),
        world_truth=world_truth,
        color=color,
        ir=ir,
        max_bytes=max_bytes,
        reserve_bytes=reserve_bytes,
        split_bytes=split_bytes,
        split_seconds=split_seconds,
        info=extra,
    )
    writer.open()
    return writer


class Capture:
    """Drives ``route`` with ``robot`` and records ``camera`` into ``writer`` (see the module docstring).

    ``truth_source()`` (twins only) returns new ground-truth samples ``(host ns, T_world_base)``
    each time it is called; ``on_progress(CaptureProgress)`` is called from the capture
    thread about every ``options.progress_period`` seconds.
    """

    def __init__(
        self,
        robot,
        camera: Camera,
        writer: RecordingWriter,
        route: Route,
        options: CaptureOptions | None = None,
        *,
        truth_source: Callable[[], Iterable[TruthSample]] | None = None,
        on_progress: Callable[[CaptureProgress], None] | None = None,
    ) -> None:
        self.robot = robot
        self.camera = camera
        self.writer = writer
        self.route = route
        self.options = options or CaptureOptions.from_route(route)
        self.on_progress = on_progress
        self.recorder = Recorder(robot, camera, writer, self.options, state=lambda: self.mission.state,
                                 progress=self._progress, truth_source=truth_source)  # fmt: skip
        rec = self.recorder
        self.mission = Mission(robot, self.options, route_length=route.length, flippers=route.flippers,
                               event=rec.event, scan=rec.scan, check=rec.check)  # fmt: skip
        self._t0 = time.monotonic()
        self._distance0: float | None = None

    def snapshot(self) -> CaptureProgress:
        rec, mission = self.recorder, self.mission
        st = self.robot.link.stats()
        pose = self.robot.odometry.latest()
        dist = 0.0
        if pose is not None:
            if self._distance0 is None:
                self._distance0 = pose.distance
            dist = pose.distance - self._distance0
        try:
            free = shutil.disk_usage(self.writer.path).free
        except OSError:
            free = 0
        rtt = None if st.rtt_median is None else st.rtt_median * 1e3
        return CaptureProgress(
            elapsed_s=time.monotonic() - self._t0,
            phase=mission.state.value,
            route_length_m=self.route.length,
            progress_m=mission.progress_m,
            distance_m=dist,
            frames=rec.frames,
            stations_done=mission.stations_done,
            stations_total=mission.stations_total,
            bytes=self.writer.stats.bytes,
            disk_free_bytes=free,
            link_connected=st.connected,
            link_rx=st.frames_rx,
            link_lost=st.lost_frames,
            link_errors=st.dropped,
            link_rtt_ms=rtt,
            camera_received=getattr(self.camera, "received", None),
            camera_dropped=getattr(self.camera, "dropped", None),
            safety=self.robot.supervisor.describe(),
        )

    def _progress(self) -> None:
        if self.on_progress is not None:
            try:
                self.on_progress(self.snapshot())
            except Exception:  # a display must never stop a capture
                log.exception("progress callback failed")

    def run(self) -> CaptureResult:
        """Drive the route and record; the writer stays open (the caller closes it)."""
        rec, mission = self.recorder, self.mission
        rec.wire()
        self._t0 = time.monotonic()
        self.robot.wait_for_telemetry()
        T_start = self.route.start_matrix()
        if T_start is not None:  # the route's frame: the map, trajectory and route share it
            self.robot.odometry.set_pose(T_start)
            time.sleep(0.05)  # let a few samples integrate from the new anchor
        if self.route.flippers is not None:  # e.g. raised clear of floor bumps: a stalled arm is a board fault
            self.robot.set_flippers(self.route.flippers)
            time.sleep(max(0.3, max(abs(a) for a in self.route.flippers) / self.robot.config.limits.max_flipper_speed))
        rec.listen()
        lat = self.robot.odometry.latest()
        self._distance0 = None if lat is None else lat.distance
        cautions = self.route.cautions()
        for c in cautions:
            log.warning("%s", c)
        rec.event("route_start", f"{self.route.name or 'route'}: {self.route.length:.2f} m, {self.options.mode}",
                  length=self.route.length, mode=self.options.mode, cautions=cautions)  # fmt: skip
        rec.start()
        try:
            end = mission.survey(self.route)
            mission.enter(MissionState.DONE)
        except BaseException as err:
            mission.abort()
            rec.finish(error=err)
            raise
        rec.event("route_end", end.message, completed=end.completed, ended_by=end.ended_by, frames=rec.frames)
        rec.finish()
        return CaptureResult(
            path=self.writer.path,
            mode=self.options.mode,
            frames=rec.frames,
            stations=mission.stations_done,
            look_backs=mission.look_backs_done,
            levellings=[s.as_dict() for s in mission.levellings],
            route_length_m=self.route.length,
            progress_m=mission.progress_m,
            distance_m=self.snapshot().distance_m,
            completed=end.completed,
            ended_by=end.ended_by,
            end_message=end.message,
            duration_s=time.monotonic() - self._t0,
            bytes=self.writer.stats.bytes,
            safety_events=list(rec.safety_events),
            frames_without_pose=rec.frames_without_pose,
            camera_dropped=getattr(self.camera, "dropped", None),
            truth_samples=rec.truth_samples,
            faults_cleared=mission.faults_cleared,
            link={
                **dataclasses.asdict(self.robot.link.stats()),
                "watchdog_timeout_s": self.robot.config.limits.watchdog_timeout,
                "heartbeat_period_s": self.robot.link.heartbeat_period,
            },
        )
