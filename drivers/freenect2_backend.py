"""``freenect2://[SERIAL][?pipeline=cpu|opengl|opencl|cuda]`` — the real Kinect v2.

Reads the sensor through our own binding to libfreenect2, ``drivers/_freenect2*.so``, built
with libfreenect2 by ``scripts/install-kinect.sh`` (source: ``drivers/_freenect2_src/``).
pylibfreenect2 is no longer used, not even as a fallback: its failed open hands back a null
device that segfaults on first use, it takes the serial as bytes, its ``start()`` result is
lost, and its last release does not build any more; a fallback would keep those crashes
reachable. What the binding guarantees instead (see the C++ file's header): a failed open is
an exception naming the serial and the reason, start/stop return their results, waits have
a real timeout (libfreenect2 built with ``-DENABLE_CXX11=ON``), and libfreenect2's log lines
come here through :func:`pump_log` into :mod:`logging` (never to stdout).

* The pipeline is the one named (``cpu`` when none is): no silent substitution. One that
  libfreenect2 was built without, or ``opengl`` with no display (libfreenect2 would call
  ``exit(-1)``), is one :class:`DriverError` line.
* Depth frames are float32 millimetres; IR float32 amplitude; color BGRX uint8.
  Timestamps count 0.125 ms. All images come out mirrored: we flip them, and report
  intrinsics for the flipped images (cx → W-1-cx, p2 → -p2). The factory color
  registration parameters stay as the device gives them (for the raw, mirrored
  images; ``recon.kinect_geometry`` un-mirrors around them).
* ``replay=`` (a :class:`Freenect2ReplaySource`) opens libfreenect2's ``Freenect2Replay``
  device instead of a USB one, through the same listener, reader and conversion: how the
  tests drive this path with frames the simulated Kinect rendered.
"""

from __future__ import annotations

import importlib
import logging
import os
import queue
import re
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from .addresses import FREENECT2_PIPELINES, check_freenect2_query
from .camera import (
    DEPTH_SHAPE,
    FREENECT2_TICK,
    Camera,
    CameraCalibration,
    CameraModel,
    FrameQueue,
    Freenect2ColorParams,
    KinectFrame,
)
from .errors import DeviceNotFoundError, DeviceTimeoutError, DriverError

__all__ = [
    "DEFAULT_PIPELINE",
    "LIBFREENECT2_VERSION",
    "PIPELINE_ORDER",
    "Freenect2Camera",
    "Freenect2ReplaySource",
    "import_binding",
    "pump_log",
    "replay_frame_name",
]

log = logging.getLogger(__name__)
#: libfreenect2's own log lines, one level lower than it rates them (its errors repeat in ours)
lib_log = logging.getLogger("tunnelbot.drivers.libfreenect2")

#: The pipelines libfreenect2 may offer, fastest first.
PIPELINE_ORDER = FREENECT2_PIPELINES
DEFAULT_PIPELINE = "cpu"
#: The libfreenect2 release the binding is written for (the pinned commit fd64c5d reports 0.2.0).
LIBFREENECT2_VERSION = "0.2.0"
INSTALL_HINT = "run `bash scripts/install-kinect.sh` (README, 'Real Kinect v2')"
_COLOR_FIELDS = list(Freenect2ColorParams.__dataclass_fields__)
_LEVELS = {1: logging.WARNING, 2: logging.INFO, 3: logging.DEBUG, 4: logging.DEBUG}


def import_binding() -> ModuleType:
    """Our ``_freenect2`` module, or one DriverError line saying what is wrong and what to run."""
    try:
        fn2 = importlib.import_module(f"{__package__}._freenect2")
    except ModuleNotFoundError as err:
        if err.name and not err.name.endswith("_freenect2"):
            raise DriverError(f"freenect2://: the Kinect v2 binding is incomplete ({err}); {INSTALL_HINT}") from None
        raise DriverError(f"freenect2://: the Kinect v2 binding is not built; {INSTALL_HINT}") from None
    except ImportError as err:  # the .so is there but cannot load its libfreenect2
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        if "undefined symbol" in text:
            why = f"the libfreenect2 it loads is not the one it was built against ({text})"
        else:
            why = f"cannot load libfreenect2 ({text})"
        raise DriverError(f"freenect2://: {why}; {INSTALL_HINT}") from None
    if getattr(fn2, "LIBFREENECT2_VERSION", None) != LIBFREENECT2_VERSION:
        raise DriverError(
            f"freenect2://: the binding was built against libfreenect2 {getattr(fn2, 'LIBFREENECT2_VERSION', '?')},"
            f" tunnelbot needs {LIBFREENECT2_VERSION}; {INSTALL_HINT}"
        )
    return fn2


def pump_log(fn2: ModuleType, *, level: int | None = None) -> None:
    """Forward libfreenect2's queued log lines into :data:`lib_log` (``level`` overrides theirs)."""
    for lib_level, text in fn2.drain_log():
        lib_log.log(level or _LEVELS.get(int(lib_level), logging.DEBUG), "%s", text)


_NAME = re.compile(r"^(\d+)_.*_(\d+)\.(depth|jpe?g)$")


def replay_frame_name(timestamp: int, sequence: int, kind: str = "jpg") -> str:
    """A frame file name libfreenect2's replay parses: ``<timestamp>_<anything>_<sequence>.<kind>``."""
    return f"{int(timestamp)}_frame_{int(sequence)}.{kind}"


@dataclass(frozen=True)
class Freenect2ReplaySource:
    """Stored frames for libfreenect2's replay device, and the camera parameters to give it.

    ``files``: ``.jpg`` color frames named as :func:`replay_frame_name` writes them.
    libfreenect2's replay device (at the pinned commit) reads only ``.depth`` raw packets; the
    binding feeds the ``.jpg`` ones, one per ``interval`` seconds, into the same JPEG processor
    a USB device's stream feeds. ``.depth`` files are refused: libfreenect2 decodes one, then
    its replay thread blocks in the packet pool and its ``stop()`` hangs joining it (found
    here; it also wants paths that start with the timestamp, i.e. relative to the cwd). ``ir_params``/``color_params``
    are libfreenect2's ``IrCameraParams``/``ColorCameraParams`` fields.
    """

    files: tuple[str, ...]
    ir_params: Mapping[str, float]
    color_params: Mapping[str, float]
    interval: float = 1 / 30

    def split(self) -> tuple[list[str], list[tuple[str, int, int]]]:
        depth, jpegs = [], []
        for f in self.files:
            m = _NAME.match(os.path.basename(f))
            if m is None:
                raise DriverError(f"freenect2 replay: {f}: expected <timestamp>_<name>_<sequence>.depth|.jpg")
            if m.group(3) == "depth":
                depth.append(f)
            else:
                jpegs.append((str(f), int(m.group(1)), int(m.group(2))))
        return depth, jpegs


class Freenect2Camera(Camera):
    """A Kinect v2 through libfreenect2; frames flipped to the true (un-mirrored) view."""

    def __init__(
        self,
        address: str,
        *,
        rest: str,
        query: dict[str, str] | None = None,
        queue_size: int = 4,
        wait_ms: int = 200,
        replay: Freenect2ReplaySource | None = None,
    ) -> None:
        self.address = address
        self.serial = rest.strip("/") or None
        check_freenect2_query(address, query or {})
        self.requested_pipeline = (query or {}).get("pipeline")
        self.pipeline: str | None = None  # the one actually used
        self.wait_ms = int(wait_ms)  # how long the reader waits in libfreenect2 before checking for stop
        self.replay = replay
        self._fn2: ModuleType | None = None
        self._device: Any = None
        self._streams: tuple[bool, bool] = (True, True)  # color, depth
        self._calibration: CameraCalibration | None = None
        self._frames = FrameQueue(queue_size)
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._started = False

    # -- lifecycle --------------------------------------------------------------------
    def open(self) -> None:
        if self._device is not None:
            return
        fn2 = import_binding()
        name = self.requested_pipeline or DEFAULT_PIPELINE
        try:
            fn2.check_pipeline(name)  # before the device: a wrong address fails the same with or without one
            device = self._open_replay(fn2, name) if self.replay is not None else self._open_usb(fn2, name)
        except fn2.PipelineError as err:
            pump_log(fn2)
            raise DriverError(f"{self.address}: {err}") from None
        except fn2.OpenError as err:
            pump_log(fn2, level=logging.DEBUG)  # the reason is in the message
            raise DeviceNotFoundError(f"{self.address}: {err}") from None
        pump_log(fn2)
        self._fn2, self._device = fn2, device
        self.serial, self.pipeline = device.serial, device.pipeline
        log.info("%s: opened Kinect v2 %s with the %s pipeline", self.address, self.serial, self.pipeline)

    def _open_usb(self, fn2: ModuleType, pipeline: str) -> Any:
        ctx = fn2.Context()
        serials = list(ctx.enumerate())
        if not serials:
            pump_log(fn2, level=logging.DEBUG)
            raise DeviceNotFoundError(
                f"{self.address}: no Kinect v2 found (libfreenect2 enumerated 0 devices); check the USB 3"
                " port, the sensor's power supply and libfreenect2's udev rules"
            )
        serial = self.serial or serials[0]
        if serial not in serials:
            pump_log(fn2, level=logging.DEBUG)
            raise DeviceNotFoundError(f"{self.address}: no Kinect v2 with serial {serial}; found {', '.join(serials)}")
        return fn2.open_device(ctx, serial, pipeline)

    def _open_replay(self, fn2: ModuleType, pipeline: str) -> Any:
        src = self.replay
        assert src is not None
        depth, jpegs = src.split()
        if depth:
            raise DriverError(
                f"{self.address}: depth replay is not supported: libfreenect2's replay device (fd64c5d) decodes a"
                " .depth packet, then blocks in its packet pool, and its stop() would hang on that thread"
            )
        if jpegs and not fn2.REPLAY_COLOR:
            raise DriverError(f"{self.address}: this binding was built without JPEG replay; {INSTALL_HINT}")
        device = fn2.open_replay(depth, jpegs, pipeline, float(src.interval))
        device.set_ir_params(dict(src.ir_params))
        device.set_color_params(dict(src.color_params))
        self._streams = (bool(jpegs) or not depth, bool(depth))  # an empty replay: a silent color stream
        return device

    def start(self) -> None:
        self.open()
        if self._started:
            return
        color, depth = self._streams
        ok = self._device.start(color=color, depth=depth)
        pump_log(self._fn2)
        if not ok:
            raise DriverError(f"{self.address}: libfreenect2 could not start streaming from Kinect v2 {self.serial}")
        self._started = True
        # the device reports its parameters only once it streams
        self._calibration = self._read_calibration()
        self._running.set()
        self._thread = threading.Thread(target=self._reader, name=f"freenect2-{self.serial}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if not self._started:
            return
        self._running.clear()
        if self._thread is not None:  # it leaves its wait within wait_ms: no second reader after a restart
            self._thread.join(timeout=self.wait_ms / 1000 + 5.0)
            if self._thread.is_alive():
                log.warning("%s: reader thread still waiting in libfreenect2 after stop", self.address)
            self._thread = None
        ok = self._device.stop()
        self._started = False
        pump_log(self._fn2)
        if not ok:
            log.warning("%s: libfreenect2 reported a failed stop of Kinect v2 %s", self.address, self.serial)

    def close(self) -> None:
        if self._device is None:
            return
        try:
            self.stop()
        finally:
            ok = self._device.close()
            self._device = None
            pump_log(self._fn2)
        if not ok:
            log.warning("%s: libfreenect2 reported a failed close of Kinect v2 %s", self.address, self.serial)

    # -- frames -----------------------------------------------------------------------
    def _reader(self) -> None:
        fn2, device = self._fn2, self._device
        while self._running.is_set():
            try:
                frames = device.wait(self.wait_ms)  # returns None after wait_ms without a frame
            except Exception as err:
                if self._running.is_set():
                    self._frames.put(DriverError(f"{self.address}: libfreenect2 frame wait failed: {err}"))
                return
            finally:
                pump_log(fn2)
            if frames is not None and self._running.is_set():
                self._frames.put(self.convert(frames))

    @staticmethod
    def convert(frames: Mapping[str, tuple]) -> KinectFrame:
        """The binding's frames ({name: (array, timestamp, sequence, status)}) as a KinectFrame:
        un-mirrored, BGRX → BGR. Clocks from the depth frame when there is one, else the color's."""
        host_ns = time.monotonic_ns()
        depth_t, ir_t, color_t = frames.get("depth"), frames.get("ir"), frames.get("color")
        if depth_t is not None:
            depth = np.ascontiguousarray(np.asarray(depth_t[0], dtype=np.float32)[:, ::-1])
        else:  # a color-only replay: no depth measured (0 = invalid)
            depth = np.zeros(DEPTH_SHAPE, np.float32)
        ir = None if ir_t is None else np.ascontiguousarray(np.asarray(ir_t[0], dtype=np.float32)[:, ::-1])
        color = None
        if color_t is not None:
            bgrx = np.asarray(color_t[0], dtype=np.uint8)
            color = np.ascontiguousarray(bgrx.reshape(bgrx.shape[0], bgrx.shape[1], -1)[:, ::-1, :3])
        clock = depth_t if depth_t is not None else color_t
        assert clock is not None, "libfreenect2 returned an empty frame set"
        return KinectFrame(
            depth=depth,
            ir=ir,
            color=color,
            device_timestamp=int(clock[1]),
            sequence=int(clock[2]),
            host_time_ns=host_ns,
            timestamp_unit=FREENECT2_TICK,
        )

    @property
    def dropped(self) -> int:
        """Frames dropped because the consumer read slower than the device streamed."""
        return self._frames.dropped

    def read(self, timeout: float | None = 2.0) -> KinectFrame:
        if not self._started and self._frames.empty():
            raise DriverError(f"{self.address}: camera is not started (use `with open_camera(...)` or call start())")
        try:
            return self._frames.get(timeout)
        except queue.Empty:
            raise DeviceTimeoutError(
                f"{self.address}: no frame from Kinect v2 {self.serial} within {timeout:g} s"
            ) from None

    # -- calibration ------------------------------------------------------------------
    def _read_calibration(self) -> CameraCalibration:
        ir = self._device.ir_params()
        col = self._device.color_params()
        depth = CameraModel(
            width=512,
            height=424,
            fx=float(ir["fx"]),
            fy=float(ir["fy"]),
            cx=511.0 - float(ir["cx"]),
            cy=float(ir["cy"]),
            k1=float(ir["k1"]),
            k2=float(ir["k2"]),
            p1=float(ir["p1"]),
            p2=-float(ir["p2"]),
            k3=float(ir["k3"]),
        )
        color = CameraModel(
            width=1920,
            height=1080,
            fx=float(col["fx"]),
            fy=float(col["fy"]),
            cx=1919.0 - float(col["cx"]),
            cy=float(col["cy"]),
        )
        return CameraCalibration(
            depth=depth,
            color=color,
            factory_color=Freenect2ColorParams(**{k: float(col[k]) for k in _COLOR_FIELDS}),
            mirrored_factory=True,
            source=f"Kinect v2 {self.serial} factory parameters (libfreenect2)",
        )

    @property
    def calibration(self) -> CameraCalibration:
        if self._calibration is None:
            raise DriverError(f"{self.address}: the device reports its calibration once streaming (call start())")
        return self._calibration
