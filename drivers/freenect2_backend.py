"""``freenect2://[SERIAL][?pipeline=cpu|opengl|opencl|cuda]`` — the real Kinect v2.

Reads the sensor through pylibfreenect2 (the optional extra ``tunnelbot[freenect2]``; it
needs libfreenect2 built from source first). What the binding does not protect us from:

* With no device, ``enumerateDevices()`` returns 0 and ``openDevice`` still returns an
  object wrapping a null pointer whose first method call kills the process. We count
  devices first and never touch a handle unless the count says one exists.
* Packet pipelines other than the CPU one exist in the binding only when libfreenect2
  was built with them (importing the class raises ImportError otherwise). A requested
  pipeline falls back along :data:`PIPELINE_ORDER` (cuda → opencl → opengl → cpu), starting
  at the requested one, with a warning naming what was used.
* Depth frames are float32 millimetres; IR float32 amplitude; color BGRX uint8.
  Timestamps count 0.125 ms. All images come out mirrored: we flip them, and report
  intrinsics for the flipped images (cx → W-1-cx, p2 → -p2). The factory color
  registration parameters stay as the device gives them (for the raw, mirrored
  images; ``recon.kinect_geometry`` un-mirrors around them).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from types import ModuleType
from typing import Any

import numpy as np

from .addresses import FREENECT2_PIPELINES, check_freenect2_query
from .camera import (
    FREENECT2_TICK,
    Camera,
    CameraCalibration,
    CameraModel,
    FrameQueue,
    Freenect2ColorParams,
    KinectFrame,
)
from .errors import DeviceNotFoundError, DeviceTimeoutError, DriverError

__all__ = ["PIPELINE_ORDER", "Freenect2Camera", "import_binding"]

log = logging.getLogger(__name__)

#: Fastest first; a requested pipeline falls back to the ones after it.
PIPELINE_ORDER = FREENECT2_PIPELINES
_PIPELINE_CLASS = {
    "cuda": "CudaPacketPipeline",
    "opencl": "OpenCLPacketPipeline",
    "opengl": "OpenGLPacketPipeline",
    "cpu": "CpuPacketPipeline",
}
INSTALL_HINT = (
    "the Kinect v2 backend needs pylibfreenect2: build and install libfreenect2 from source, then"
    " `pip install 'tunnelbot[freenect2]'` (README, 'Real Kinect v2')"
)
_COLOR_FIELDS = [f for f in Freenect2ColorParams.__dataclass_fields__]


def import_binding() -> ModuleType:
    """pylibfreenect2, or one DriverError line saying what to install."""
    try:
        import pylibfreenect2
    except ModuleNotFoundError as err:
        if err.name != "pylibfreenect2":
            raise DriverError(f"freenect2://: pylibfreenect2 is installed but incomplete ({err})") from None
        raise DriverError(f"freenect2://: {INSTALL_HINT}") from None
    except (ImportError, OSError) as err:
        raise DriverError(
            f"freenect2://: pylibfreenect2 cannot load libfreenect2 ({err}); set LD_LIBRARY_PATH to its lib directory"
        ) from None
    return pylibfreenect2


def _text(serial: Any) -> str:
    return serial.decode("ascii", "replace") if isinstance(serial, (bytes, bytearray)) else str(serial)


class Freenect2Camera(Camera):
    """A Kinect v2 through libfreenect2; frames flipped to the true (un-mirrored) view."""

    def __init__(
        self,
        address: str,
        *,
        rest: str,
        query: dict[str, str] | None = None,
        queue_size: int = 4,
        wait_ms: int = 1000,
    ) -> None:
        self.address = address
        self.serial = rest.strip("/") or None
        check_freenect2_query(address, query or {})
        self.requested_pipeline = (query or {}).get("pipeline")
        self.pipeline: str | None = None  # the one actually used
        self.wait_ms = wait_ms
        self._fn2: ModuleType | None = None
        self._ctx: Any = None
        self._device: Any = None
        self._listener: Any = None
        self._calibration: CameraCalibration | None = None
        self._frames = FrameQueue(queue_size)
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._started = False

    # -- lifecycle --------------------------------------------------------------------
    def _make_pipeline(self, fn2: ModuleType) -> tuple[Any, str]:
        order = PIPELINE_ORDER[PIPELINE_ORDER.index(self.requested_pipeline or PIPELINE_ORDER[0]) :]
        missing = []
        for name in order:
            cls = getattr(fn2, _PIPELINE_CLASS[name], None)  # absent unless libfreenect2 was built with it
            if cls is None:
                missing.append(name)
                continue
            if missing and self.requested_pipeline is not None:
                log.warning(
                    "%s: libfreenect2 was built without the %s pipeline; using %s",
                    self.address,
                    "/".join(missing),
                    name,
                )
            return cls(), name
        raise DriverError(f"{self.address}: pylibfreenect2 offers no packet pipeline (tried {', '.join(order)})")

    def open(self) -> None:
        if self._device is not None:
            return
        fn2 = import_binding()
        ctx = fn2.Freenect2()
        count = int(ctx.enumerateDevices())
        if count <= 0:
            # never call openDevice here: it returns a null handle that crashes on first use
            raise DeviceNotFoundError(
                f"{self.address}: no Kinect v2 found (libfreenect2 enumerated 0 devices); check the USB 3"
                " port, the sensor's power supply and libfreenect2's udev rules"
            )
        serials = [_text(ctx.getDeviceSerialNumber(i)) for i in range(count)]
        serial = self.serial or serials[0]
        if serial not in serials:
            raise DeviceNotFoundError(f"{self.address}: no Kinect v2 with serial {serial}; found {', '.join(serials)}")
        pipeline, name = self._make_pipeline(fn2)
        device = ctx.openDevice(serial, pipeline=pipeline)
        if device is None:
            raise DeviceNotFoundError(f"{self.address}: libfreenect2 could not open Kinect v2 {serial}")
        types = fn2.FrameType.Color | fn2.FrameType.Ir | fn2.FrameType.Depth
        listener = fn2.SyncMultiFrameListener(types)
        device.setColorFrameListener(listener)
        device.setIrAndDepthFrameListener(listener)
        self._fn2, self._ctx, self._device, self._listener = fn2, ctx, device, listener
        self.serial, self.pipeline = serial, name
        log.info("%s: opened Kinect v2 %s with the %s pipeline", self.address, serial, name)

    def start(self) -> None:
        self.open()
        if self._started:
            return
        ok = self._device.start()
        if ok is False:
            raise DriverError(f"{self.address}: libfreenect2 could not start streaming from {self.serial}")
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
        self._device.stop()
        self._started = False
        if self._thread is not None:
            self._thread.join(timeout=self.wait_ms / 1000 + 1.0)
            if self._thread.is_alive():
                log.warning("%s: reader thread still waiting in libfreenect2 after stop", self.address)
            self._thread = None

    def close(self) -> None:
        if self._device is None:
            return
        self.stop()
        with contextlib.suppress(Exception):
            self._device.close()
        self._device = self._listener = self._ctx = None

    # -- frames -----------------------------------------------------------------------
    def _wait(self) -> Any:
        """Next FrameMap; the timed overload when the binding has it, else the blocking one."""
        try:
            return self._listener.waitForNewFrame(milliseconds=self.wait_ms)
        except TypeError:
            return self._listener.waitForNewFrame()

    def _reader(self) -> None:
        while self._running.is_set():
            try:
                frames = self._wait()
            except Exception as err:
                if self._running.is_set():
                    self._frames.put(DriverError(f"{self.address}: libfreenect2 frame wait failed: {err}"))
                return
            if frames is None or not self._running.is_set():
                continue
            try:
                frame = self.convert(frames)
            finally:
                self._listener.release(frames)
            self._frames.put(frame)

    @staticmethod
    def convert(frames: Any) -> KinectFrame:
        """A libfreenect2 FrameMap as a KinectFrame: copied out, un-mirrored, BGRX → BGR."""
        host_ns = time.monotonic_ns()
        depth_f = frames["depth"]
        depth = np.ascontiguousarray(np.asarray(depth_f.asarray(np.float32), dtype=np.float32)[:, ::-1])
        ir = np.ascontiguousarray(np.asarray(frames["ir"].asarray(np.float32), dtype=np.float32)[:, ::-1])
        color = None
        with contextlib.suppress(KeyError):
            bgrx = np.asarray(frames["color"].asarray(), dtype=np.uint8)
            color = np.ascontiguousarray(bgrx.reshape(bgrx.shape[0], bgrx.shape[1], -1)[:, ::-1, :3])
        return KinectFrame(
            depth=depth,
            ir=ir,
            color=color,
            device_timestamp=int(depth_f.timestamp),
            sequence=int(depth_f.sequence),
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
        ir = self._device.getIrCameraParams()
        col = self._device.getColorCameraParams()
        depth = CameraModel(
            width=512,
            height=424,
            fx=float(ir.fx),
            fy=float(ir.fy),
            cx=511.0 - float(ir.cx),
            cy=float(ir.cy),
            k1=float(ir.k1),
            k2=float(ir.k2),
            p1=float(ir.p1),
            p2=-float(ir.p2),
            k3=float(ir.k3),
        )
        color = CameraModel(
            width=1920, height=1080, fx=float(col.fx), fy=float(col.fy), cx=1919.0 - float(col.cx), cy=float(col.cy)
        )
        factory = None
        with contextlib.suppress(AttributeError):  # older bindings wrap only fx fy cx cy
            factory = Freenect2ColorParams(**{k: float(getattr(col, k)) for k in _COLOR_FIELDS})
        return CameraCalibration(
            depth=depth,
            color=color,
            factory_color=factory,
            mirrored_factory=True,
            source=f"Kinect v2 {self.serial} factory parameters (libfreenect2)",
        )

    @property
    def calibration(self) -> CameraCalibration:
        if self._calibration is None:
            raise DriverError(f"{self.address}: the device reports its calibration once streaming (call start())")
        return self._calibration
