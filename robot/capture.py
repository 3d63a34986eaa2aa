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

Everything goes into one :class:`~drivers.recording.RecordingWriter` from one thread (the
capture thread): frames with their odometry pose and covariance (``/kinect/odom``), the
raw telemetry (``/robot/telemetry``) and the odometry stream (``/odom``, ``/tf``) at the
telemetry rate, safety, link and mission events (``/robot/events``), link and camera
health once a second (``/diagnostics``) and — from the twins — ground truth
(``/ground_truth/odom`` from ``truth_source``; true frame poses come with ``sim://``
frames). The robot configuration and calibration are latched topics of the writer. The
writer checks free space before every frame and stops cleanly (``RecordingFullError``)
before the disk fills; the capture then stops the robot and re-raises.

The route is driven by the capture's own loop around the robot's pieces
(:class:`~robot.drive.RouteFollower` → ``robot.controller`` with the safety supervisor
in the loop) so it can stop at stations. When the supervisor holds the robot for
``stop_timeout`` seconds, the route ends there: an obstacle ahead ends it with a final
scan of the obstacle (``ended_by="obstacle"``); any other stop (link lost, tilt, e-stop)
ends it without (``ended_by="safety"``); a pivot that does not finish ends it too
(``ended_by="turn"``). All are events in the recording and in the
:class:`CaptureResult`.
"""

from __future__ import annotations

import bisect
import collections
import contextlib
import dataclasses
import logging
import math
import queue
import shutil
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from ..drivers.camera import Camera, EndOfStream, KinectFrame
from ..drivers.errors import DeviceTimeoutError, DriverError
from ..drivers.link_heartbeat import HEARTBEAT_LATE_PERIODS
from ..drivers.recording import MIB, RecordingError, RecordingWriter, check_recording_path
from ..recon.levelling import LevelStation
from ..typed_yaml import to_mapping
from .drive import RouteFollower, wrap_angle
from .errors import RobotError
from .levelling import LEVELLING_TURNS, level
from .odometry import BoardClock, PoseUnavailableError, matrix_to_quat, quat_to_matrix, slerp
from .route import Levelling, Route
from .safety import SafetyEvent, StopReason

__all__ = [
    "Capture",
    "CaptureError",
    "CaptureOptions",
    "CaptureProgress",
    "CaptureResult",
    "FrameClock",
    "TruthSample",
    "check_recording_path",
    "format_progress",
    "open_writer",
    "slow_on_the_same_arc",
]

log = logging.getLogger(__name__)

TruthSample = tuple[int, np.ndarray]  # (host monotonic ns, T_world_base)


#: m of route before the first look-back. The forward view reaches a 4 m roadway's walls only 3.5-4.5 m
#: ahead, so the walls a look-back sees (1-4.5 m behind) have been mapped once the robot is ~6 m in;
#: earlier, the look-back frame has only floor (or the end wall, never seen) to register against
LOOK_BACK_MIN = 6.0
#: m/s: the slowest approach to a station (the last millimetres are crept, not braked)
STATION_CREEP = 0.05

#: s a frame waits for the odometry sample after it, so its pose is interpolated, not held. Telemetry
#: comes every 20 ms, but on a loaded PC the reader thread (or the board twin) stalls for 0.1 s and more;
#: the wait ends as soon as the sample arrives, so it costs time only when telemetry is late
ODOMETRY_WAIT = 0.5


class CaptureError(RobotError):
    """Capture could not go on (no frames, robot lost); the recording so far is closed cleanly."""


@dataclass(frozen=True, kw_only=True)
class CaptureOptions:
    """How to scan; :meth:`from_route` takes the route file's choices."""

    mode: Literal["continuous", "stop-and-scan"] = "stop-and-scan"
    scan_spacing: float = 1.0  # m of route between stations (stop-and-scan)
    frames_per_scan: int = 1
    skip_frames: int = 1  # frames after the stop that are dropped: they may have been exposed while moving
    settle_time: float = 0.3  # s the odometry must report standstill before a scan
    settle_timeout: float = 5.0  # s
    stride: int = 1  # continuous: record every n-th frame
    look_back_every: float | None = None  # m of route between look-back scans (stop-and-scan); None: never
    look_back_angle: float = math.pi  # rad the robot pivots (left) to look back
    turn_speed: float = 0.6  # rad/s of a pivot on the spot (slower pivots slip less)
    turn_tolerance: float = 0.01  # rad, a pivot is done within this of its angle (by the odometry)
    latency: float = 0.0  # s, continuous: exposure-to-receive latency subtracted from the frame stamp
    frame_clock: Literal["receive", "device"] = "receive"  # continuous: how a frame's capture time is found
    speed: float | None = None  # m/s cruise; None: limits.max_linear_speed
    lookahead: float = 0.5  # m, pure pursuit
    tolerance: float = 0.15  # m, goal reached
    stop_timeout: float = 2.0  # s held by the supervisor before the route ends there
    fault_retries: int = 0  # board faults (only) the capture may clear and drive on after (each an event)
    frame_timeout: float = 10.0  # s without a frame before the camera is declared gone
    route_timeout: float | None = None  # s; None: from the route length and speed
    diagnostics_period: float = 1.0  # s
    progress_period: float = 0.5  # s
    levelling: Levelling | None = None  # a levelling spin at the start and every levelling.every m; None: none

    def __post_init__(self) -> None:
        if self.mode not in ("continuous", "stop-and-scan"):
            raise RobotError(f"capture mode: expected 'continuous' or 'stop-and-scan', found {self.mode!r}")
        for name in ("scan_spacing", "settle_timeout", "frame_timeout", "stop_timeout"):
            if not getattr(self, name) > 0:
                raise RobotError(f"capture option {name}: expected a positive number, found {getattr(self, name)}")
        if self.frames_per_scan < 1 or self.skip_frames < 0 or self.stride < 1 or self.fault_retries < 0:
            raise RobotError(
                "capture options: expected frames_per_scan >= 1, skip_frames >= 0, stride >= 1; found"
                f" {self.frames_per_scan}, {self.skip_frames}, {self.stride}"
            )
        if self.frame_clock not in ("receive", "device"):
            raise RobotError(f"capture frame_clock: expected 'receive' or 'device', found {self.frame_clock!r}")
        if self.speed is not None and not self.speed > 0:
            raise RobotError(f"capture speed: expected a positive speed in m/s, found {self.speed}")
        if self.look_back_every is not None and (self.mode != "stop-and-scan" or not self.look_back_every > 0):
            raise RobotError(
                f"capture look_back_every: expected a positive distance in m with stop-and-scan, found"
                f" {self.look_back_every} with {self.mode}"
            )
        if not (0 < self.look_back_angle <= math.pi and self.turn_speed > 0 and self.turn_tolerance > 0):
            raise RobotError(
                f"capture options: expected 0 < look_back_angle <= pi, turn_speed > 0, turn_tolerance > 0; found"
                f" {self.look_back_angle}, {self.turn_speed}, {self.turn_tolerance}"
            )

    @classmethod
    def from_route(cls, route: Route, **overrides: Any) -> CaptureOptions:
        base = {"mode": route.capture, "scan_spacing": route.scan_spacing, "stride": route.stride, "speed": route.speed,
                "look_back_every": route.look_back_every, "look_back_angle": route.look_back_angle,
                "levelling": route.levelling if route.levelling.enabled else None}  # fmt: skip
        base.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**base)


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


class FrameClock:
    """Device timestamp → host monotonic ns: minimum observed offset over a window, minus a fixed latency.

    The same estimator the odometry uses for the board clock (:class:`BoardClock`): every
    frame is received after it was exposed, so the smallest ``receive - device`` offset
    is the best bound on the clock offset; the window follows crystal drift. What it
    cannot see is the constant part of the delivery latency: give it as ``latency``.
    """

    def __init__(self, *, latency_s: float = 0.0, window_s: float = 10.0) -> None:
        self.latency_ns = round(latency_s * 1e9)
        self._clock = BoardClock(window_s)
        self._last_dev: float | None = None

    def capture_ns(self, frame: KinectFrame) -> int:
        dev = frame.device_time
        if self._last_dev is not None and dev < self._last_dev:
            self._clock.reset()  # the device restarted its clock
        self._last_dev = dev
        return self._clock.observe(round(dev * 1e6), int(frame.host_time_ns)) - self.latency_ns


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


@dataclass
class _ScanRequest:
    station: int
    s: float
    after_ns: int
    skip: int
    n: int
    seen: int = 0
    recorded: int = 0
    done: threading.Event = field(default_factory=threading.Event)


def slow_on_the_same_arc(v: float, w: float, v_max: float) -> tuple[float, float]:
    """(v, w) with forward speed at most ``v_max`` m/s and the turn rate scaled alike.

    WHY: the follower's turn rate is for its own speed; braking to a station with it unscaled
    turned the last 0.2 m before each station up to 10 times tighter than the route.
    """
    if v > v_max >= 0.0:
        return v_max, w * v_max / v
    return v, w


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
        self.truth_source = truth_source
        self.on_progress = on_progress
        self.frames = 0
        self.frames_without_pose = 0
        self.truth_samples = 0
        self.phase = "starting"
        self.stations_done = 0
        self.look_backs_done = 0
        self.levellings: list[LevelStation] = []  # levelling stations applied, in order
        self.stations_total = 0
        self.progress_m = 0.0
        self.safety_events: list[str] = []
        self.faults_cleared = 0
        self._telemetry: queue.SimpleQueue = queue.SimpleQueue()
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._listening = False
        self._failed: BaseException | None = None
        self._scan: _ScanRequest | None = None
        self._scan_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._clock = FrameClock(latency_s=self.options.latency)
        self._t0 = time.monotonic()
        self._last_frame_mono = time.monotonic()
        self._last_ns = {"odom": -1, "truth": -1, "frame": -1}
        self._track: collections.deque[tuple[int, np.ndarray, np.ndarray]] = collections.deque(maxlen=6000)
        self._frame_index = 0
        self._distance0: float | None = None
        self._wired = False

    # -- wiring (callbacks run on driver threads: only enqueue) ------------------------------
    def _wire(self) -> None:
        if self._wired:
            return
        self._wired = True
        self.robot.board.add_telemetry_callback(self._on_telemetry)
        self.robot.board.add_state_callback(self._on_link)
        self.robot.board.add_fault_callback(self._on_fault)
        # replayed: the stops since the robot started (or since an earlier capture recorded its own),
        # e.g. the board's watchdog while the camera and the recording were being opened
        self.robot.on_safety(self._on_safety, replay_from=self.robot.safety_recorded)

    def _on_telemetry(self, s) -> None:
        if self._listening:
            self._telemetry.put((s, self.robot.odometry.latest()))

    def _on_link(self, ev) -> None:
        if self._listening:
            self._events.put((ev.host_time_ns, f"link_{ev.kind}", ev.detail, {}))

    def _on_fault(self, f) -> None:
        if self._listening:
            self._events.put((f.host_time_ns, "board_fault", str(f), {"code": getattr(f.code, "name", str(f.code))}))

    def _on_safety(self, ev: SafetyEvent) -> None:
        """Every stop and clear from wiring to the end of the run: those before the route started
        (replayed, or while the flippers were set) are marked ``before_route``."""
        self.safety_events.append(str(ev))
        kind = "safety_stop" if ev.active else "safety_clear"
        fields = {"reason": ev.reason.value} | ({} if self._listening else {"before_route": True})
        self._events.put((ev.host_time_ns, kind, ev.message, fields))

    def event(self, kind: str, message: str = "", **fields: Any) -> None:
        """A mission event into the recording (any thread)."""
        self._events.put((time.monotonic_ns(), kind, message, fields))

    # -- the capture thread ---------------------------------------------------------------
    def _capture_loop(self) -> None:
        next_diag = next_prog = time.monotonic()
        try:
            while not self._stop.is_set():
                self._drain()
                now = time.monotonic()
                if now >= next_diag:
                    next_diag = now + self.options.diagnostics_period
                    self._diagnostics()
                if now >= next_prog:
                    next_prog = now + self.options.progress_period
                    self._progress()
                try:
                    frame = self.camera.read(timeout=0.1)
                except DeviceTimeoutError:
                    if time.monotonic() - self._last_frame_mono > self.options.frame_timeout:
                        raise CaptureError(
                            f"{getattr(self.camera, 'address', 'camera')}: no frame for"
                            f" {self.options.frame_timeout:g} s; the Kinect stopped delivering"
                        ) from None
                    continue
                except EndOfStream as err:
                    raise CaptureError(f"camera ended the stream: {err}") from None
                self._last_frame_mono = time.monotonic()
                self._on_frame(frame)
            self._drain()
        except BaseException as err:  # handed to the driving thread, which stops the robot
            self._failed = err
            with self._scan_lock:
                if self._scan is not None:
                    self._scan.done.set()

    def _on_frame(self, frame: KinectFrame) -> None:
        if self.options.mode == "continuous":
            k = self._frame_index
            self._frame_index += 1
            if self.phase not in ("driving", "blocked") or k % self.options.stride:
                return
            if self.options.frame_clock == "device":
                t = self._clock.capture_ns(frame)
            else:
                t = int(frame.host_time_ns) - self._clock.latency_ns
            t = min(t, int(frame.host_time_ns))
            if t <= self._last_ns["frame"]:
                return
            self._drain()
            if not self._track or t < self._track[0][0]:
                # taken before the odometry stream began (a frame the camera buffered while the route was
                # starting, or a PC stall delayed the first telemetry): no pose can be given to it
                return
            self._record(dataclasses.replace(frame, host_time_ns=t))
            return
        with self._scan_lock:
            req = self._scan
        if req is None or frame.host_time_ns <= req.after_ns:
            return
        if req.seen < req.skip:
            req.seen += 1
            return
        if frame.host_time_ns <= self._last_ns["frame"]:
            return
        self._record(frame, station=req.station, s=req.s)
        req.recorded += 1
        if req.recorded >= req.n:
            with self._scan_lock:
                self._scan = None
            req.done.set()

    def _record(self, frame: KinectFrame, **meta: Any) -> None:
        t = int(frame.host_time_ns)
        deadline = time.monotonic() + ODOMETRY_WAIT
        while True:  # odometry up to (and just past) the frame goes in first
            self._drain()
            if (self._track and self._track[-1][0] >= t) or time.monotonic() > deadline:
                break
            time.sleep(0.002)
        pose = cov = None
        try:
            pose, cov = self.pose_at(t)
        except PoseUnavailableError as err:
            self.frames_without_pose += 1
            log.warning("frame %d recorded without an odometry pose: %s", frame.sequence, err)
        self.writer.write_frame(frame, pose, cov)
        self._last_ns["frame"] = t
        self.frames += 1

    def _drain(self) -> None:
        w = self.writer
        while True:
            try:
                s, pose = self._telemetry.get_nowait()
            except queue.Empty:
                break
            w.write_telemetry(s.host_time_ns, dataclasses.asdict(s))
            t = int(s.host_time_ns)
            if pose is not None and t > self._last_ns["odom"]:
                twist = (pose.v, 0.0, 0.0, 0.0, 0.0, pose.omega)
                w.write_odometry(t, pose.T_world_base, pose.covariance, twist)
                self._track.append((t, pose.T_world_base, pose.covariance))
                self._last_ns["odom"] = t
        while True:
            try:
                t, kind, message, fields = self._events.get_nowait()
            except queue.Empty:
                break
            w.write_event(t, kind, message, **fields)
        if self.truth_source is not None:
            for t, T in self.truth_source():
                if t > self._last_ns["truth"]:
                    w.write_truth(t, T)
                    self._last_ns["truth"] = t
                    self.truth_samples += 1

    def pose_at(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(T_odom_base, 6x6 covariance) at host time ``t_ns`` between the odometry poses received around it.

        Past the newest pose by at most 0.1 s the newest pose is used (the capture waits up
        to ``ODOMETRY_WAIT`` for the next telemetry first, so this happens only when it is late).
        """
        track = self._track
        if not track:
            raise PoseUnavailableError("no odometry yet: no telemetry received from the host board")
        t_ns = int(t_ns)
        if t_ns >= track[-1][0]:
            ahead = (t_ns - track[-1][0]) * 1e-9
            if ahead > 0.1:
                raise PoseUnavailableError(f"frame is {ahead * 1e3:.0f} ms after the newest telemetry (stalled?)")
            return track[-1][1], track[-1][2]
        if t_ns < track[0][0]:
            raise PoseUnavailableError(f"frame is {(track[0][0] - t_ns) / 1e6:.0f} ms before the oldest odometry kept")
        times = [e[0] for e in track]
        i = bisect.bisect_right(times, t_ns)
        (ta, Ta, Ca), (tb, Tb, Cb) = track[i - 1], track[i]
        u = (t_ns - ta) / (tb - ta)
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(slerp(matrix_to_quat(Ta[:3, :3]), matrix_to_quat(Tb[:3, :3]), u))
        T[:3, 3] = (1 - u) * Ta[:3, 3] + u * Tb[:3, 3]
        return T, (1 - u) * Ca + u * Cb

    def _diagnostics(self) -> None:
        t = time.monotonic_ns()
        st = self.robot.link.stats()
        level = 0 if st.connected else 2
        if st.connected and (st.crc_errors or st.lost_frames):
            level = 1
        values = {k: v for k, v in dataclasses.asdict(st).items() if v is not None}
        self.writer.write_diagnostics(t, "host board serial link", level, st.summary(), values)
        cam = self.camera
        rx, dropped = getattr(cam, "received", None), getattr(cam, "dropped", None)
        if rx is not None or dropped is not None:
            self.writer.write_diagnostics(
                t,
                "kinect",
                0,
                f"{rx} frames received, {dropped} dropped by the driver",
                {"received": rx, "dropped": dropped, "recorded": self.frames},
            )

    def snapshot(self) -> CaptureProgress:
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
            phase=self.phase,
            route_length_m=self.route.length,
            progress_m=self.progress_m,
            distance_m=dist,
            frames=self.frames,
            stations_done=self.stations_done,
            stations_total=self.stations_total,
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

    # -- driving ----------------------------------------------------------------------------
    def _check(self) -> None:
        if self._failed is not None:
            raise self._failed

    def _settle(self) -> None:
        """Wait until the odometry reports standstill for ``settle_time``."""
        self.phase = "settling"
        opt = self.options
        still_since = None
        deadline = time.monotonic() + opt.settle_timeout
        while time.monotonic() < deadline:
            self._check()
            p = self.robot.odometry.latest()
            now = time.monotonic()
            if p is not None and abs(p.v) < 0.01 and abs(p.omega) < 0.02:
                still_since = still_since or now
                if now - still_since >= opt.settle_time:
                    return
            else:
                still_since = None
            time.sleep(0.01)
        self.event("settle_timeout", f"the robot did not come to rest within {opt.settle_timeout:g} s; scanning anyway")

    def _scan_here(self, station: int, s: float, *, look_back: bool = False) -> int:
        """Record ``frames_per_scan`` frames at a standstill; returns the frames recorded."""
        opt = self.options
        self.phase = "scanning"
        # after a pivot one more frame is dropped: a frame rendered before the turn and delivered late would
        # be registered as looking back while it looks ahead (the stamp is the receive time)
        skip = opt.skip_frames + (1 if look_back else 0)
        req = _ScanRequest(station=station, s=s, after_ns=time.monotonic_ns(), skip=skip,
                           n=opt.frames_per_scan)  # fmt: skip
        with self._scan_lock:
            self._scan = req
        wait = opt.frame_timeout * (skip + opt.frames_per_scan)
        if not req.done.wait(wait):
            with self._scan_lock:
                self._scan = None
            self._check()
            raise CaptureError(
                f"{getattr(self.camera, 'address', 'camera')}: no frame within {wait:g} s at scan station"
                f" {station} ({s:.1f} m); the Kinect stopped delivering"
            )
        self._check()
        p = self.robot.odometry.latest()
        xy = (float("nan"), float("nan")) if p is None else (float(p.position[0]), float(p.position[1]))
        what = "looking back" if look_back else "at"
        self.event("scan", f"station {station} {what} {s:.2f} m of the route", station=station, s=s,
                   frames=req.recorded, x=xy[0], y=xy[1], look_back=look_back)  # fmt: skip
        if look_back:
            self.look_backs_done += 1
        else:
            self.stations_done += 1
        return req.recorded

    def _turn(self, angle: float) -> str | None:
        """Pivot on the spot by ``angle`` (rad, + left) as the odometry measures it; why not, when it could not.

        The yaw is summed sample by sample, so a half turn does not wrap. The rate slows near
        the end so the robot does not overshoot; an obstacle or range stop does not hold a pivot
        (the supervisor only blocks forward motion for them), any other stop does.
        """
        robot, opt = self.robot, self.options
        w_max = self._turn_rate()
        period = 1.0 / robot.control_rate
        last = robot.wait_for_telemetry().yaw
        turned = 0.0
        start = time.monotonic()
        deadline = start + self._pivot_allowance(angle)
        held_since: float | None = None
        self.phase = "turning"
        try:
            while True:
                self._check()
                yaw = robot.wait_for_telemetry().yaw
                turned += wrap_angle(yaw - last)
                last = yaw
                err = angle - turned
                if abs(err) <= opt.turn_tolerance:
                    return None
                w = math.copysign(min(w_max, max(0.1, 2.0 * abs(err))), err)
                robot.controller.request(0.0, w)
                now = time.monotonic()
                if set(robot.supervisor.active) - {StopReason.OBSTACLE, StopReason.BOARD_RANGE_STOP}:
                    held_since = held_since or now
                    if now - held_since > opt.stop_timeout:
                        return f"pivot held at {turned:+.2f} of {angle:+.2f} rad: {robot.supervisor.describe()}"
                else:
                    held_since = None
                if now > deadline:
                    return f"pivot of {angle:+.2f} rad reached only {turned:+.2f} rad in {deadline - start:.0f} s"
                time.sleep(period)
        finally:
            robot.stop()

    def _turn_rate(self) -> float:
        """rad/s of a pivot: the option's, within the robot's limit."""
        return min(self.options.turn_speed, self.robot.config.limits.max_angular_speed)

    def _pivot_allowance(self, angle: float) -> float:
        """s a pivot of ``angle`` may take before it is given up (three times its time at the rate, + 10 s)."""
        return 10.0 + 3.0 * abs(angle) / self._turn_rate()

    def _look_back(self, station: int, s: float) -> str | None:
        """Pivot, settle, scan what is behind, pivot back, settle; why not, when a pivot did not finish."""
        angle = self.options.look_back_angle
        why = self._turn(angle)
        if why is None:
            self._settle()
            self._scan_here(station, s, look_back=True)
            why = self._turn(-angle)
        if why is None:
            self._settle()
        return why

    def _levelling_allowance(self) -> float:
        """s a levelling spin may take: its pivots' allowances, a settle and a stand at each heading."""
        lev = self.options.levelling
        stand = 0.0 if lev is None else lev.stand
        return sum(self._pivot_allowance(a) for a in LEVELLING_TURNS if a) + len(LEVELLING_TURNS) * (
            self.options.settle_timeout + stand + 1.0
        )

    def _level(self, s: float) -> str | None:
        """A levelling spin here (see :mod:`.levelling`); the station goes into the recording as an event.
        Returns why the route must end (a pivot that did not finish), else None: a spin whose result is
        refused is reported and the route goes on, not levelled there."""
        lev = self.options.levelling
        assert lev is not None
        self.robot.stop()
        self._settle()
        self.phase = "levelling"
        out = level(self.robot.odometry, lev, turn=self._turn, settle=self._settle)
        self.phase = "driving"
        fields = {"s": s, "applied": out.applied, **({} if out.station is None else out.station.as_dict())}
        if out.applied and out.station is not None:
            st = out.station
            msg = (f"levelled at {s:.1f} m: the tilt sensor reads pitch {1e3 * (st.applied_pitch or 0):+.1f},"
                   f" roll {1e3 * (st.applied_roll or 0):+.1f} mrad high ({st.stands} stands, misfit"
                   f" {1e3 * st.residual:.2f} mrad); taken out of the odometry from here")  # fmt: skip
            self.levellings.append(st)
            self.event("levelling", msg, **fields)
            return None
        log.warning("%s", out.why)
        self.event("levelling_refused", out.why or "not levelled", **fields)
        if out.turn_failed:
            msg = f"route ended at {s:.1f} m of {self.route.length:.1f} m: {out.why}"
            self.event("route_blocked", msg, reason="turn", s=s)
            return msg
        return None

    def _drive(self) -> tuple[bool, str | None, str]:
        robot, opt, route = self.robot, self.options, self.route
        lim = robot.config.limits
        max_v = min(opt.speed or lim.max_linear_speed, lim.max_linear_speed)
        follower = RouteFollower(route.points, max_v=max_v, max_omega=lim.max_angular_speed,
                                 lookahead=opt.lookahead, tolerance=opt.tolerance)  # fmt: skip
        stations = route.stations(opt.scan_spacing) if opt.mode == "stop-and-scan" else np.zeros(0)
        self.stations_total = len(stations)
        next_look = math.inf if opt.look_back_every is None else max(opt.look_back_every, LOOK_BACK_MIN)
        timeout = opt.route_timeout
        if timeout is None:
            timeout = 60.0 + 3.0 * (route.length + 2.0) / max_v + len(stations) * (opt.settle_timeout + 10.0)
            if opt.look_back_every is not None:  # each: two pivots (each with its own deadline), settles, a scan
                pivot = self._pivot_allowance(opt.look_back_angle)
                timeout += math.ceil(route.length / opt.look_back_every) * (2 * pivot + 2 * opt.settle_timeout + 10.0)
        lev = opt.levelling
        next_level = math.inf
        if lev is not None:
            timeout += math.ceil(route.length / (lev.every or math.inf) + 1) * self._levelling_allowance()
            if (why := self._level(0.0)) is not None:
                return False, "turn", why
            next_level = math.inf if lev.every is None else lev.every
        period = 1.0 / robot.control_rate
        k = 0
        if len(stations):
            self._settle()
            self._scan_here(0, 0.0)
            k = 1
        start = time.monotonic()
        blocked_since: float | None = None
        self.phase = "driving"
        while True:
            self._check()
            pose = robot.wait_for_telemetry()
            x, y, _ = pose.position
            v, w, done = follower.command(x, y, pose.yaw)
            self.progress_m = follower.progress if not done else route.length
            if k < len(stations) and (done or follower.progress >= stations[k] - 1e-6):
                robot.stop()
                self._settle()
                self._scan_here(k, float(stations[k]))
                if stations[k] >= next_look - 1e-6:
                    next_look = float(stations[k]) + opt.look_back_every
                    why = self._look_back(k, float(stations[k]))
                    if why is not None:
                        msg = f"route ended at {follower.progress:.1f} m of {route.length:.1f} m: {why}"
                        self.event("route_blocked", msg, reason="turn", s=follower.progress)
                        return False, "turn", msg
                if follower.progress >= next_level - 1e-6 and not done:
                    next_level = follower.progress + (lev.every or math.inf)
                    if (why := self._level(follower.progress)) is not None:
                        return False, "turn", why
                k += 1
                self.phase = "driving"
                continue
            if k >= len(stations) and follower.progress >= next_level - 1e-6 and not done:  # continuous capture
                robot.stop()
                next_level = follower.progress + (lev.every or math.inf)
                if (why := self._level(follower.progress)) is not None:
                    return False, "turn", why
                self.phase = "driving"
                continue
            if done:
                robot.stop()
                return True, None, f"route completed: {route.length:.1f} m"
            if k < len(stations):
                v, w = slow_on_the_same_arc(v, w, self._approach_speed(float(stations[k]) - follower.progress))
            robot.controller.request(v, w)
            now = time.monotonic()
            if not robot.supervisor.ok:
                self.phase = "blocked"
                blocked_since = blocked_since or now
                if now - blocked_since > opt.stop_timeout:
                    robot.stop()
                    if self._clear_fault():
                        blocked_since = None
                        continue
                    return self._blocked(follower)
            else:
                if blocked_since is not None:
                    self.phase = "driving"
                blocked_since = None
            if now - start > timeout:
                robot.stop()
                msg = f"route not finished within {timeout:.0f} s ({follower.progress:.1f} of {route.length:.1f} m)"
                self.event("route_timeout", msg)
                return False, "timeout", msg
            time.sleep(period)

    def _approach_speed(self, to_go: float) -> float:
        """m/s that stops at a station ``to_go`` m ahead, braking at 80 % of the limit: braking only
        once past it left every scan 8 cm beyond its station on the twin (15 cm at the full limit)."""
        decel = 0.8 * self.robot.config.limits.max_linear_accel
        return max(STATION_CREEP, math.sqrt(2.0 * decel * max(0.0, to_go)))

    def _clear_fault(self) -> bool:
        """Clear a stop that is only a board fault, when ``fault_retries`` allows; True when driving may go on."""
        robot = self.robot
        active = robot.supervisor.active
        if not active or set(active) != {StopReason.BOARD_FAULT} or self.faults_cleared >= self.options.fault_retries:
            return False
        what = robot.supervisor.describe()
        robot.clear()
        if not robot.supervisor.ok:
            return False
        self.faults_cleared += 1
        self.event("fault_cleared", f"cleared after {self.options.stop_timeout:g} s stopped: {what}",
                   retries_left=self.options.fault_retries - self.faults_cleared)  # fmt: skip
        if self.route.flippers is not None:
            robot.set_flippers(self.route.flippers)
        return True

    def _blocked(self, follower: RouteFollower) -> tuple[bool, str, str]:
        robot = self.robot
        active = robot.supervisor.active
        where = f"at {follower.progress:.1f} m of {self.route.length:.1f} m"
        if StopReason.OBSTACLE in active or StopReason.BOARD_RANGE_STOP in active:
            tel = robot.board.latest
            rng = "" if tel is None or tel.range is None else f" {tel.range:.2f} m ahead"
            msg = f"route ended {where}: obstacle{rng} (safety stop: {robot.supervisor.describe()})"
            self.event("route_blocked", msg, reason="obstacle", s=follower.progress)
            if self.options.mode == "stop-and-scan":
                self._settle()
                self._scan_here(self.stations_done, follower.progress)
            return False, "obstacle", msg
        msg = f"route ended {where}: {robot.supervisor.describe()}"
        self.event("route_blocked", msg, reason="safety", s=follower.progress)
        return False, "safety", msg

    # -- public -----------------------------------------------------------------------------
    def run(self) -> CaptureResult:
        """Drive the route and record; the writer stays open (the caller closes it)."""
        self._wire()
        self._t0 = time.monotonic()
        self._last_frame_mono = time.monotonic()
        self.robot.wait_for_telemetry()
        T_start = self.route.start_matrix()
        if T_start is not None:  # the route's frame: the map, trajectory and route share it
            self.robot.odometry.set_pose(T_start)
            time.sleep(0.05)  # let a few samples integrate from the new anchor
        if self.route.flippers is not None:  # e.g. raised clear of floor bumps: a stalled arm is a board fault
            self.robot.set_flippers(self.route.flippers)
            time.sleep(max(0.3, max(abs(a) for a in self.route.flippers) / self.robot.config.limits.max_flipper_speed))
        self._listening = True
        lat = self.robot.odometry.latest()
        self._distance0 = None if lat is None else lat.distance
        cautions = self.route.cautions()
        for c in cautions:
            log.warning("%s", c)
        self.event("route_start", f"{self.route.name or 'route'}: {self.route.length:.2f} m, {self.options.mode}",
                   length=self.route.length, mode=self.options.mode, cautions=cautions)  # fmt: skip
        self._thread = threading.Thread(target=self._capture_loop, name="capture", daemon=True)
        self._thread.start()
        try:
            completed, ended_by, msg = self._drive()
            self.phase = "done"
        except BaseException as err:
            self.robot.stop()
            self.phase = "aborted"
            self._finish(error=err)
            raise
        self.event("route_end", msg, completed=completed, ended_by=ended_by, frames=self.frames)
        self._finish()
        return CaptureResult(
            path=self.writer.path,
            mode=self.options.mode,
            frames=self.frames,
            stations=self.stations_done,
            look_backs=self.look_backs_done,
            levellings=[s.as_dict() for s in self.levellings],
            route_length_m=self.route.length,
            progress_m=self.progress_m,
            distance_m=self.snapshot().distance_m,
            completed=completed,
            ended_by=ended_by,
            end_message=msg,
            duration_s=time.monotonic() - self._t0,
            bytes=self.writer.stats.bytes,
            safety_events=list(self.safety_events),
            frames_without_pose=self.frames_without_pose,
            camera_dropped=getattr(self.camera, "dropped", None),
            truth_samples=self.truth_samples,
            faults_cleared=self.faults_cleared,
            link={
                **dataclasses.asdict(self.robot.link.stats()),
                "watchdog_timeout_s": self.robot.config.limits.watchdog_timeout,
                "heartbeat_period_s": self.robot.link.heartbeat_period,
            },
        )

    def _finish(self, error: BaseException | None = None) -> None:
        """Stop the capture thread and flush what is queued (an abort is an event in the recording)."""
        time.sleep(0.05)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        if self._wired and self.robot is not None:
            # atomically: what this recording did not get, the next one replays (before listening
            # ends, so no stop after the route is marked before_route)
            self.robot.safety_recorded = self.robot.supervisor.unsubscribe(self._on_safety)
        self._listening = False
        if self.writer.closed:
            return
        with contextlib.suppress(RecordingError):
            if error is not None:
                self.event("capture_aborted", f"{type(error).__name__}: {error}")
            self._drain()
            self._progress()
            self.writer.flush()
