"""One camera interface for the Kinect v2, whatever is behind the address.

The user's code opens ``open_camera(address)`` and iterates :class:`KinectFrame` objects;
only the address differs between the real sensor (``freenect2://``), the simulated one
served by ``tunnelbot sim`` (``sim://``) and a recording or RGB-D dataset on disk
(``replay://``) — the way python-can picks a bus from ``interface=`` and pyserial a port
from a URL.

Frames keep the sensor's own units (depth float32 millimetres, 0 = invalid, as
libfreenect2 delivers it) because this is the driver boundary; ``recon`` converts.
Both clocks are kept: the device timestamp in the device's ticks and the host's
``time.monotonic_ns()`` at receive time.
"""

from __future__ import annotations

import abc
import contextlib
import importlib
import queue
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np

from .addresses import CAMERA_FORMS, parse_camera_address
from .errors import DriverError

__all__ = [
    "ADDRESS_FORMS",
    "COLOR_SHAPE",
    "DEPTH_SHAPE",
    "FREENECT2_TICK",
    "Camera",
    "CameraCalibration",
    "CameraModel",
    "EndOfStream",
    "FrameQueue",
    "Freenect2ColorParams",
    "KinectFrame",
    "calibration_T_depth_color",
    "field_getter",
    "open_camera",
    "parse_address",
]

DEPTH_SHAPE = (424, 512)
COLOR_SHAPE = (1080, 1920, 3)
FREENECT2_TICK = 1.25e-4  # s per libfreenect2 timestamp count (0.125 ms)

ADDRESS_FORMS = CAMERA_FORMS


class EndOfStream(DriverError):  # noqa: N818 - an end, not a failure
    """A finite source (replay) has no more frames."""


@dataclass(frozen=True, kw_only=True)
class KinectFrame:
    """One Kinect v2 capture as it leaves the driver.

    ``depth``: (424, 512) float32 mm, 0 = invalid (a replayed dataset keeps its own size).
    ``ir``: (424, 512) float32 amplitude, or None when the source has none.
    ``color``: (1080, 1920, 3) uint8 BGR, or None. ``device_timestamp`` counts
    ``timestamp_unit`` seconds on the device clock; ``host_time_ns`` is ``monotonic_ns``
    when the frame arrived. ``T_world_base`` / ``T_world_camera`` carry the true pose for
    sim and replay sources (None from a real sensor).
    """

    depth: np.ndarray
    ir: np.ndarray | None = None
    color: np.ndarray | None = None
    device_timestamp: int
    sequence: int
    host_time_ns: int
    timestamp_unit: float = FREENECT2_TICK
    T_world_base: np.ndarray | None = None
    T_world_camera: np.ndarray | None = None

    @property
    def device_time(self) -> float:
        """Device timestamp in seconds (device clock, not the host's)."""
        return self.device_timestamp * self.timestamp_unit

    @property
    def host_time(self) -> float:
        """Host receive time in seconds (``time.monotonic`` clock)."""
        return self.host_time_ns * 1e-9


@dataclass(frozen=True, kw_only=True)
class CameraModel:
    """Pinhole camera with Brown-Conrady distortion (OpenCV order k1 k2 p1 p2 k3), pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def matrix(self) -> np.ndarray:
        """3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> tuple[float, float, float, float, float]:
        return (self.k1, self.k2, self.p1, self.p2, self.k3)


@dataclass(frozen=True, kw_only=True)
class Freenect2ColorParams:
    """libfreenect2's factory color parameters (``Freenect2Device::ColorCameraParams``).

    The polynomial ``mx_*``/``my_*`` maps depth pixels to color pixels at the reference
    depth ``shift_d`` (mm); ``shift_m`` (mm) is the IR-color baseline term. They apply to
    libfreenect2's raw (mirrored) images.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    shift_d: float
    shift_m: float
    mx_x3y0: float
    mx_x0y3: float
    mx_x2y1: float
    mx_x1y2: float
    mx_x2y0: float
    mx_x0y2: float
    mx_x1y1: float
    mx_x1y0: float
    mx_x0y1: float
    mx_x0y0: float
    my_x3y0: float
    my_x0y3: float
    my_x2y1: float
    my_x1y2: float
    my_x2y0: float
    my_x0y2: float
    my_x1y1: float
    my_x1y0: float
    my_x0y1: float
    my_x0y0: float


@dataclass(frozen=True, kw_only=True)
class CameraCalibration:
    """What a source knows about its optics.

    ``T_depth_color`` maps color-frame points into the depth frame (metres), as the robot
    config's ``R_depth_color``/``t_depth_color``. ``factory_color`` is set by the
    libfreenect2 backend (the device's own registration parameters).
    """

    depth: CameraModel
    color: CameraModel | None = None
    T_depth_color: np.ndarray | None = None
    factory_color: Freenect2ColorParams | None = None
    mirrored_factory: bool = field(default=True)
    source: str = ""


def field_getter(obj: Any) -> Callable[..., Any]:
    """``get(key, default=None)`` over a mapping or an object's attributes.

    Calibrations reach the drivers in several shapes (a :class:`CameraCalibration`, the robot
    config's calibration, a mapping read back from JSON); this reads them all alike.
    """
    if isinstance(obj, Mapping):
        return obj.get
    return lambda k, d=None: getattr(obj, k, d)


def calibration_T_depth_color(get: Callable[..., Any]) -> Any:
    """A calibration's ``T_depth_color`` as given (4x4, or what a method of that name returns),
    else built from ``R_depth_color``/``t_depth_color``; None when it has neither."""
    T = get("T_depth_color")
    if callable(T):
        T = T()
    if T is None and get("R_depth_color") is not None:
        T = np.eye(4)
        T[:3, :3] = np.asarray(get("R_depth_color"), dtype=float).reshape(3, 3)
        T[:3, 3] = np.asarray(get("t_depth_color"), dtype=float)
    return T


def parse_address(address: str) -> tuple[str, str, dict[str, str]]:
    """Split ``scheme://rest?query`` into (scheme, rest, query) or raise a one-line DriverError."""
    parsed = parse_camera_address(address)
    return parsed.scheme, parsed.rest, parsed.query


class FrameQueue:
    """Frames from a driver's reader thread to :meth:`Camera.read`: the newest ``size`` are kept.

    A consumer slower than the camera loses the oldest frame (counted in ``dropped``), the way
    a real Kinect drops frames; an error the reader puts is never dropped, and with
    ``sticky_errors`` every later :meth:`get` raises it again (a stream that ended stays ended).
    """

    def __init__(self, size: int, *, sticky_errors: bool = False) -> None:
        self._queue: queue.Queue[KinectFrame | BaseException] = queue.Queue(maxsize=max(1, size))
        self.sticky_errors = sticky_errors
        self.dropped = 0

    def put(self, item: KinectFrame | BaseException) -> None:
        """Queue a frame (or the error that ends the stream), dropping the oldest frame when full."""
        while True:
            try:
                self._queue.put_nowait(item)
                return
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    old = self._queue.get_nowait()
                    if isinstance(old, BaseException):  # never drop an error: keep it at the front
                        self._queue.put_nowait(old)
                        return
                    self.dropped += 1

    def empty(self) -> bool:
        return self._queue.empty()

    def get(self, timeout: float | None) -> KinectFrame:
        """The next frame; raises the reader's error, or ``queue.Empty`` when none came within ``timeout``."""
        item = self._queue.get(timeout=timeout)
        if isinstance(item, BaseException):
            if self.sticky_errors:
                self._queue.put(item)
            raise item
        return item


class Camera(abc.ABC):
    """A Kinect v2 source: ``open`` → ``start`` → ``read``/iterate → ``stop`` → ``close``.

    Used as a context manager it opens and starts on entry and closes on exit. ``read``
    raises :class:`~.errors.DeviceTimeoutError` when no frame arrives in time and
    :class:`EndOfStream` when a finite source is exhausted; iteration ends there.
    """

    address: str = ""

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire the device (idempotent)."""

    @abc.abstractmethod
    def start(self) -> None:
        """Begin streaming (idempotent)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop streaming; the device stays open."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop and release everything, including reader threads (idempotent)."""

    @abc.abstractmethod
    def read(self, timeout: float | None = 2.0) -> KinectFrame:
        """The next frame."""

    @property
    @abc.abstractmethod
    def calibration(self) -> CameraCalibration:
        """Optics of this source (depth camera, and color + extrinsics where known)."""

    @property
    def intrinsics(self) -> CameraModel:
        """The depth camera's intrinsics."""
        return self.calibration.depth

    def __iter__(self) -> Iterator[KinectFrame]:
        while True:
            try:
                yield self.read()
            except EndOfStream:
                return

    def __enter__(self) -> Camera:
        self.open()
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.address!r})"


def open_camera(address: str, **kw) -> Camera:
    """The camera behind ``address`` (not yet opened; use ``with`` or call ``open``/``start``).

    ``freenect2://[SERIAL][?pipeline=...]`` the real sensor through our libfreenect2 binding;
    ``sim://HOST:PORT`` / ``sim:///path.sock`` the simulated Kinect of ``tunnelbot sim``;
    ``replay://PATH`` a recording or a ``frame-N`` RGB-D directory. Extra keyword
    arguments go to the backend.
    """
    scheme, rest, query = parse_address(address)
    module_name, cls_name = {
        "freenect2": ("freenect2_backend", "Freenect2Camera"),
        "sim": ("sim_camera", "SimCamera"),
        "replay": ("replay_camera", "ReplayCamera"),
    }[scheme]
    module = importlib.import_module(f"{__package__}.{module_name}")
    return getattr(module, cls_name)(address, rest=rest, query=query, **kw)
