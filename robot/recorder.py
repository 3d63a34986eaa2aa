"""The recording side of a capture: one thread that reads the Kinect and writes everything.

Everything goes into one :class:`~drivers.recording.RecordingWriter` from one thread (the
capture thread): frames with their odometry pose and covariance (``/kinect/odom``), the raw
telemetry (``/robot/telemetry``) and the odometry stream (``/odom``, ``/tf``) at the telemetry
rate, safety, link and mission events (``/robot/events``), link and camera health once a second
(``/diagnostics``) and — from the twins — ground truth (``/ground_truth/odom`` from
``truth_source``). The driver threads' callbacks only enqueue; the mission (another thread)
asks for a scan with :meth:`Recorder.scan` and learns of a failure here through
:meth:`Recorder.check`.

Clocks: frames at their (receive) time, telemetry and the odometry stream at the time each
telemetry frame was received, and each frame's pose interpolated between the odometry poses
received around it (:class:`PoseTrack`); see :mod:`.capture` for why not the board clock.
"""

from __future__ import annotations

import bisect
import collections
import contextlib
import dataclasses
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..drivers.camera import Camera, EndOfStream, KinectFrame
from ..drivers.errors import DeviceTimeoutError
from ..drivers.recording import RecordingError, RecordingWriter
from .capture_options import CaptureOptions
from .errors import CaptureError
from .mission import MissionState
from .odometry import BoardClock
from .pose import PoseUnavailableError, interpolate_rotation
from .safety import SafetyEvent

__all__ = ["ODOMETRY_WAIT", "FrameClock", "PoseTrack", "Recorder", "TruthSample"]

log = logging.getLogger(__name__)

TruthSample = tuple[int, np.ndarray]  # (host monotonic ns, T_world_base)

#: s a frame waits for the odometry sample after it, so its pose is interpolated, not held. Telemetry
#: comes every 20 ms, but on a loaded PC the reader thread (or the board twin) stalls for 0.1 s and more;
#: the wait ends as soon as the sample arrives, so it costs time only when telemetry is late
ODOMETRY_WAIT = 0.5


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


class PoseTrack:
    """The odometry poses received, on the host clock, to give each frame the pose at its stamp."""

    def __init__(self, maxlen: int = 6000) -> None:
        self._track: collections.deque[tuple[int, np.ndarray, np.ndarray]] = collections.deque(maxlen=maxlen)

    def append(self, t_ns: int, T: np.ndarray, covariance: np.ndarray) -> None:
        self._track.append((t_ns, T, covariance))

    @property
    def oldest_ns(self) -> int | None:
        return self._track[0][0] if self._track else None

    @property
    def newest_ns(self) -> int | None:
        return self._track[-1][0] if self._track else None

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
        T[:3, :3] = interpolate_rotation(Ta[:3, :3], Tb[:3, :3], u)
        T[:3, 3] = (1 - u) * Ta[:3, 3] + u * Tb[:3, 3]
        return T, (1 - u) * Ca + u * Cb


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


class Recorder:
    """Owns ``writer`` for one capture: what ``robot`` and ``camera`` deliver goes in from one thread.

    ``state()`` is the mission's (continuous capture records while driving or blocked);
    ``progress()`` is called from the capture thread about every ``options.progress_period`` s
    and once at the end; ``truth_source()`` (twins only) returns new ground-truth samples.
    """

    def __init__(
        self,
        robot,
        camera: Camera,
        writer: RecordingWriter,
        options: CaptureOptions,
        *,
        state: Callable[[], MissionState],
        progress: Callable[[], None],
        truth_source: Callable[[], Iterable[TruthSample]] | None = None,
    ) -> None:
        self.robot = robot
        self.camera = camera
        self.writer = writer
        self.options = options
        self.state = state
        self.progress = progress
        self.truth_source = truth_source
        self.frames = 0
        self.frames_without_pose = 0
        self.truth_samples = 0
        self.safety_events: list[str] = []
        self.track = PoseTrack()
        self._telemetry: queue.SimpleQueue = queue.SimpleQueue()
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._listening = False
        self._failed: BaseException | None = None
        self._scan: _ScanRequest | None = None
        self._scan_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._clock = FrameClock(latency_s=options.latency)
        self._last_frame_mono = time.monotonic()
        self._last_ns = {"odom": -1, "truth": -1, "frame": -1}
        self._frame_index = 0
        self._wired = False

    # -- wiring (callbacks run on driver threads: only enqueue) ------------------------------
    def wire(self) -> None:
        """Subscribe to the robot's telemetry, link, faults and safety events; the frame timeout starts."""
        if not self._wired:
            self._wired = True
            self.robot.board.add_telemetry_callback(self._on_telemetry)
            self.robot.board.add_state_callback(self._on_link)
            self.robot.board.add_fault_callback(self._on_fault)
            # replayed: the stops since the robot started (or since an earlier capture recorded its own),
            # e.g. the board's watchdog while the camera and the recording were being opened
            self.robot.on_safety(self._on_safety, replay_from=self.robot.safety_recorded)
        self._last_frame_mono = time.monotonic()

    def listen(self) -> None:
        """From now on telemetry, link and fault events are recorded, and stops are the route's."""
        self._listening = True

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
    def start(self) -> None:
        """Start the capture thread."""
        self._thread = threading.Thread(target=self._capture_loop, name="capture", daemon=True)
        self._thread.start()

    def check(self) -> None:
        """Raise what stopped the capture thread (a camera gone, a full disk), if anything did."""
        if self._failed is not None:
            raise self._failed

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
                    self.progress()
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
            if self.state() not in (MissionState.DRIVING, MissionState.BLOCKED) or k % self.options.stride:
                return
            if self.options.frame_clock == "device":
                t = self._clock.capture_ns(frame)
            else:
                t = int(frame.host_time_ns) - self._clock.latency_ns
            t = min(t, int(frame.host_time_ns))
            if t <= self._last_ns["frame"]:
                return
            self._drain()
            oldest = self.track.oldest_ns
            if oldest is None or t < oldest:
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
            newest = self.track.newest_ns
            if (newest is not None and newest >= t) or time.monotonic() > deadline:
                break
            time.sleep(0.002)
        pose = cov = None
        try:
            pose, cov = self.track.pose_at(t)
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
                self.track.append(t, pose.T_world_base, pose.covariance)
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

    # -- asked by the mission ---------------------------------------------------------------
    def scan(self, station: int, s: float, look_back: bool = False) -> int:
        """Record ``frames_per_scan`` frames from now (the robot stands); returns the frames recorded."""
        opt = self.options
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
            self.check()
            raise CaptureError(
                f"{getattr(self.camera, 'address', 'camera')}: no frame within {wait:g} s at scan station"
                f" {station} ({s:.1f} m); the Kinect stopped delivering"
            )
        self.check()
        return req.recorded

    def finish(self, error: BaseException | None = None) -> None:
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
            self.progress()
            self.writer.flush()
