"""``sim://`` — the simulated Kinect v2 served by ``tunnelbot sim`` over a local socket.

The simulator runs in another process (or thread) and streams frames in the
``firmware_protocol.camera_stream`` format; this backend is an ordinary socket client
with its own reader thread, so the code above it cannot tell it from a USB camera except
that frames carry the true ``T_world_base`` the simulator rendered them at.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import socket
import threading
import time

import numpy as np

from ..firmware_protocol import camera_stream as cs
from ..firmware_protocol.errors import ProtocolError
from .camera import Camera, CameraCalibration, CameraModel, EndOfStream, FrameQueue, KinectFrame
from .errors import DeviceNotFoundError, DeviceTimeoutError, DriverError, LinkLostError

__all__ = ["SimCamera"]

log = logging.getLogger(__name__)


def _model(d: dict, where: str) -> CameraModel:
    try:
        return CameraModel(
            **{k: d[k] for k in ("width", "height", "fx", "fy", "cx", "cy")},
            **{k: float(d.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3")},
        )
    except (KeyError, TypeError) as err:
        raise DriverError(f"{where}: the server's HELLO has incomplete intrinsics ({err})") from None


class SimCamera(Camera):
    """Client of a ``hil_mocks.kinect_server.KinectServer``.

    ``queue_size`` frames are buffered; when the consumer is slower, the oldest frame is
    dropped and counted in ``dropped`` (a real Kinect drops frames the same way).
    """

    def __init__(
        self,
        address: str,
        *,
        rest: str,
        query: dict[str, str] | None = None,
        connect_timeout: float = 5.0,
        queue_size: int = 4,
    ) -> None:
        self.address = address
        self._target = rest
        self.connect_timeout = connect_timeout
        self._frames = FrameQueue(queue_size, sticky_errors=True)  # every read after the end reports it
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._closing = threading.Event()
        self._calibration: CameraCalibration | None = None
        self.info: dict = {}
        self.received = 0
        self.sequence_gaps = 0

    # -- lifecycle --------------------------------------------------------------------
    def open(self) -> None:
        if self._sock is not None:
            return
        sock = self._connect()
        try:
            sock.settimeout(self.connect_timeout)
            header, payload = cs.read_message(sock)
            if header.kind != cs.HELLO:
                raise DriverError(f"{self.address}: expected the server's HELLO first, got message kind {header.kind}")
            self.info = cs.decode_hello(payload)
            sock.settimeout(None)
        except (ProtocolError, TimeoutError, OSError) as err:
            sock.close()
            raise DriverError(f"{self.address}: no valid HELLO from the simulated Kinect ({err})") from None
        except DriverError:
            sock.close()
            raise
        self._calibration = self._parse_calibration(self.info.get("calibration") or {})
        self._sock = sock
        self._closing.clear()
        self._thread = threading.Thread(target=self._reader, name=f"sim-camera-{self._target}", daemon=True)
        self._thread.start()

    def _connect(self) -> socket.socket:
        if self._target.startswith("/"):
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            target: object = self._target
        else:
            host, _, port = self._target.rpartition(":")
            host = host.strip("[]")
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            sock = socket.socket(family, socket.SOCK_STREAM)
            target = (host, int(port))
        sock.settimeout(self.connect_timeout)
        try:
            sock.connect(target)  # type: ignore[arg-type]
        except (FileNotFoundError, ConnectionRefusedError) as err:
            sock.close()
            raise DeviceNotFoundError(
                f"{self.address}: no simulated Kinect listening ({err.strerror}); start `tunnelbot sim` and use"
                " the sim:// address it prints"
            ) from None
        except OSError as err:
            sock.close()
            raise DeviceNotFoundError(f"{self.address}: cannot connect ({err})") from None
        return sock

    def _parse_calibration(self, cal: dict) -> CameraCalibration:
        if "depth" not in cal:
            # the server did not say: the Kinect v2's nominal geometry
            depth = CameraModel(width=512, height=424, fx=365.0, fy=365.0, cx=255.5, cy=211.5)
        else:
            depth = _model(cal["depth"], self.address)
        color = _model(cal["color"], self.address) if "color" in cal else None
        T = np.asarray(cal["T_depth_color"], dtype=float).reshape(4, 4) if "T_depth_color" in cal else None
        return CameraCalibration(depth=depth, color=color, T_depth_color=T, source=str(cal.get("source", "sim")))

    def start(self) -> None:
        self.open()
        self._running.set()

    def stop(self) -> None:
        self._running.clear()

    def close(self) -> None:
        self._running.clear()
        self._closing.set()
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    # -- reading ----------------------------------------------------------------------
    def _reader(self) -> None:
        sock = self._sock
        assert sock is not None
        last_seq: int | None = None
        try:
            while not self._closing.is_set():
                header, payload = cs.read_message(sock)
                host_ns = time.monotonic_ns()
                if header.kind == cs.BYE:
                    self._frames.put(EndOfStream(f"{self.address}: the simulator shut down"))
                    return
                if header.kind != cs.FRAME:
                    continue
                self.received += 1
                if last_seq is not None and header.sequence != (last_seq + 1) & 0xFFFFFFFF:
                    self.sequence_gaps += 1
                last_seq = header.sequence
                if not self._running.is_set():
                    continue  # open but not started: drain, like a device not yet streaming
                f = cs.decode_frame(header, payload)
                self._frames.put(
                    KinectFrame(
                        depth=f.depth,
                        ir=f.ir,
                        color=f.color,
                        device_timestamp=header.device_timestamp,
                        sequence=header.sequence,
                        host_time_ns=host_ns,
                        timestamp_unit=cs.TICK,
                        T_world_base=None if f.T_world_base is None else f.T_world_base.copy(),
                    )
                )
        except cs.StreamClosedError as err:
            if not self._closing.is_set():
                self._frames.put(LinkLostError(f"{self.address}: {err}"))
        except ProtocolError as err:
            self._frames.put(DriverError(f"{self.address}: {err}"))
        except OSError as err:
            if not self._closing.is_set():
                self._frames.put(LinkLostError(f"{self.address}: connection lost ({err})"))

    @property
    def dropped(self) -> int:
        """Frames dropped because the consumer read slower than the server sent."""
        return self._frames.dropped

    def read(self, timeout: float | None = 2.0) -> KinectFrame:
        if self._sock is None and self._frames.empty():
            raise DriverError(f"{self.address}: camera is not open (use `with open_camera(...)` or call start())")
        if not self._running.is_set() and self._frames.empty():
            raise DriverError(f"{self.address}: camera is not started (call start())")
        try:
            return self._frames.get(timeout)
        except queue.Empty:
            raise DeviceTimeoutError(f"{self.address}: no frame within {timeout:g} s") from None

    @property
    def calibration(self) -> CameraCalibration:
        if self._calibration is None:
            raise DriverError(f"{self.address}: calibration is known once the camera is open")
        return self._calibration
