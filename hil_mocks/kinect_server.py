"""Serves a simulated Kinect v2 over a local socket, as a USB camera would deliver frames.

The renderer (``hil_mocks.kinect_sim.KinectSim`` or anything with
``render(T_world_base, t)`` returning an object with ``depth``, ``ir``, ``color`` and
optionally ``time``) draws what the camera sees; this server asks a pose source for the
robot's true pose, renders, and streams the frames to every connected ``sim://`` client
in the ``firmware_protocol.camera_stream`` format. Frames cross a process boundary, so
the driver is exercised exactly as with a real device: its own reader thread, its own
clock, frames that arrive late or get dropped.

Two ways to pace it:

* ``pacing="wall"``: a worker renders at ``rate`` Hz of wall-clock time (``tunnelbot sim``).
* ``pacing="sim"``: the simulation calls :meth:`KinectServer.tick` with its clock on every
  step; a frame is rendered whenever the sim clock crosses the next 1/rate boundary. A
  faster- or slower-than-real-time simulation then still yields 30 frames per simulated
  second.

Rendering runs on the server's own worker thread so a slow ray-cast never stalls the
caller's physics loop; a request that arrives while the previous frame is still being
rendered replaces the waiting one (counted in ``stats.requests_replaced``). A client that
reads too slowly loses its oldest queued frames (``stats.frames_dropped``), never the
others' frames.
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..firmware_protocol import camera_stream as cs
from .errors import SimError

__all__ = ["KinectServer", "ServerStats", "calibration_info"]

log = logging.getLogger(__name__)

PoseSource = Callable[[], tuple[np.ndarray, float]]  # -> (T_world_base 4x4, sim time s)

_INTRINSIC_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def _intrinsics(obj: Any, where: str) -> dict[str, float]:
    """Plain numbers from a dict, a dataclass or any object with fx/fy/cx/cy (+w/h, distortion)."""

    def get(name: str, alt: str | None = None, default: float | None = None) -> float:
        for key in (name, alt):
            if key is None:
                continue
            if isinstance(obj, dict) and key in obj:
                return obj[key]
            if not isinstance(obj, dict) and hasattr(obj, key):
                return getattr(obj, key)
        if default is None:
            raise SimError(f"kinect server: {where} intrinsics have no {name!r}")
        return default

    out = {
        "width": int(get("width", "w")),
        "height": int(get("height", "h")),
        "fx": float(get("fx")),
        "fy": float(get("fy")),
        "cx": float(get("cx")),
        "cy": float(get("cy")),
    }
    for k in ("k1", "k2", "p1", "p2", "k3"):
        out[k] = float(get(k, default=0.0))
    return out


def calibration_info(renderer: Any) -> dict:
    """The renderer's optics as JSON-ready numbers (sent in HELLO so the driver can report them)."""
    info: dict[str, Any] = {"source": f"simulated Kinect ({type(renderer).__name__})"}
    for key, attr in (("depth", "depth_intrinsics"), ("color", "color_intrinsics")):
        obj = getattr(renderer, attr, None)
        if obj is not None:
            info[key] = _intrinsics(obj, key)
    T = getattr(renderer, "T_depth_color", None)
    if T is not None:
        info["T_depth_color"] = np.asarray(T, dtype=float).reshape(4, 4).ravel().tolist()
    return info


@dataclass
class ServerStats:
    frames_rendered: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0
    requests_replaced: int = 0
    clients_connected: int = 0
    render_seconds: float = 0.0


class _Client:
    """One connected driver: a queue of encoded frames and the thread that sends them."""

    def __init__(self, sock: socket.socket, peer: str, stats: ServerStats, depth: int) -> None:
        self.sock = sock
        self.peer = peer
        self.stats = stats
        self.queue: collections.deque[list] = collections.deque()
        self.depth = depth
        self.cond = threading.Condition()
        self.alive = True
        self.thread = threading.Thread(target=self._run, name=f"kinect-server-send-{peer}", daemon=True)

    def push(self, parts: list) -> None:
        with self.cond:
            if len(self.queue) >= self.depth:
                self.queue.popleft()
                self.stats.frames_dropped += 1
            self.queue.append(parts)
            self.cond.notify()

    def _run(self) -> None:
        try:
            while True:
                with self.cond:
                    while self.alive and not self.queue:
                        self.cond.wait(0.5)
                    if not self.alive and not self.queue:
                        break
                    parts = self.queue.popleft()
                for p in parts:
                    self.sock.sendall(p)
                self.stats.frames_sent += 1
        except OSError as err:
            log.info("kinect server: client %s went away (%s)", self.peer, err)
        finally:
            self.alive = False

    def close(self, bye: bool) -> None:
        with self.cond:
            self.alive = False
            self.cond.notify()
        self.thread.join(timeout=2.0)
        if bye:
            with contextlib.suppress(OSError):
                self.sock.sendall(cs.encode_bye())
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()


class KinectServer:
    """Streams ``renderer`` frames at the pose from ``pose_source`` to ``sim://`` clients.

    ``listen``: ``"HOST:PORT"`` on a loopback address (port 0 picks a free one) or an
    absolute Unix socket path. ``address`` gives the ``sim://`` string to hand to
    ``open_camera`` once started.
    """

    def __init__(
        self,
        renderer: Any,
        pose_source: PoseSource,
        *,
        listen: str = "127.0.0.1:0",
        rate: float = 30.0,
        pacing: Literal["wall", "sim"] = "wall",
        calibration: dict | None = None,
        queue_depth: int = 2,
        name: str = "tunnelbot simulated Kinect v2",
    ) -> None:
        if not callable(getattr(renderer, "render", None)):
            raise SimError(f"kinect server: renderer {type(renderer).__name__} has no render(T_world_base, t)")
        if rate <= 0:
            raise SimError(f"kinect server: rate must be > 0 Hz, got {rate}")
        if pacing not in ("wall", "sim"):
            raise SimError(f"kinect server: pacing must be 'wall' or 'sim', got {pacing!r}")
        self.renderer = renderer
        self.pose_source = pose_source
        self.listen = listen
        self.rate = rate
        self.pacing = pacing
        self.queue_depth = max(1, queue_depth)
        self.info = {"name": name, "rate": rate, "calibration": calibration or calibration_info(renderer)}
        self.stats = ServerStats()
        self._sock: socket.socket | None = None
        self._unix_path: Path | None = None
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._request: tuple[np.ndarray, float] | None = None
        self._request_cond = threading.Condition()
        self._threads: list[threading.Thread] = []
        self._sequence = 0
        self._next_due: float | None = None
        self._address = ""

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> KinectServer:
        if self._sock is not None:
            return self
        self._sock = self._bind(self.listen)
        self._sock.settimeout(0.2)
        self._stop.clear()
        names = ["accept", "render"] + (["pace"] if self.pacing == "wall" else [])
        targets = {"accept": self._accept_loop, "render": self._render_loop, "pace": self._pace_loop}
        for n in names:
            t = threading.Thread(target=targets[n], name=f"kinect-server-{n}", daemon=True)
            t.start()
            self._threads.append(t)
        log.info("kinect server listening on %s", self._address)
        return self

    def stop(self) -> None:
        """Stop rendering, say BYE to every client, close the socket (idempotent)."""
        if self._sock is None:
            return
        self._stop.set()
        with self._request_cond:
            self._request_cond.notify_all()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            c.close(bye=True)
        self._sock.close()
        self._sock = None
        if self._unix_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self._unix_path.unlink()

    close = stop

    def __enter__(self) -> KinectServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def address(self) -> str:
        """``sim://HOST:PORT`` or ``sim:///path.sock`` (empty before start)."""
        return self._address

    @property
    def clients(self) -> int:
        with self._lock:
            return sum(1 for c in self._clients if c.alive)

    # -- pacing -----------------------------------------------------------------------
    def tick(self, sim_time: float | None = None) -> bool:
        """Sim-clock pacing: request a frame if ``sim_time`` crossed the next frame boundary.

        Cheap enough to call on every physics step. Returns True when a frame was requested.
        The pose is taken from ``pose_source`` now, so it is the pose at this instant.
        """
        if sim_time is not None and self._next_due is not None and sim_time + 1e-9 < self._next_due:
            return False  # not due: don't even ask for the pose
        pose, t = self.pose_source()
        if sim_time is None:
            sim_time = t
        if self._next_due is None:
            self._next_due = sim_time
        if sim_time + 1e-9 < self._next_due:
            return False
        period = 1.0 / self.rate
        # skip whole missed periods instead of bursting to catch up
        while self._next_due <= sim_time + 1e-9:
            self._next_due += period
        self._submit(np.asarray(pose, dtype=float), float(sim_time))
        return True

    def request(self) -> None:
        """Render one frame now at the pose source's current pose (tests, single shots)."""
        pose, t = self.pose_source()
        self._submit(np.asarray(pose, dtype=float), float(t))

    def _submit(self, pose: np.ndarray, t: float) -> None:
        with self._request_cond:
            if self._request is not None:
                self.stats.requests_replaced += 1
            self._request = (pose, t)
            self._request_cond.notify()

    def _pace_loop(self) -> None:
        period = 1.0 / self.rate
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now < next_t:
                self._stop.wait(next_t - now)
                continue
            next_t += period
            if next_t < now:  # fell behind by more than a period: drop, don't burst
                next_t = now + period
            if self.clients == 0:
                continue
            try:
                self.request()
            except Exception:
                log.exception("kinect server: pose source failed")

    # -- rendering and fan-out --------------------------------------------------------
    def _render_loop(self) -> None:
        while True:
            with self._request_cond:
                while self._request is None and not self._stop.is_set():
                    self._request_cond.wait(0.5)
                if self._stop.is_set():
                    return
                pose, t = self._request
                self._request = None
            try:
                self._render_and_send(pose, t)
            except Exception:
                log.exception("kinect server: rendering failed at t=%.3f s", t)

    def _render_and_send(self, pose: np.ndarray, t: float) -> None:
        if self.clients == 0:  # nobody is watching: an idle camera renders nothing
            return
        t0 = time.perf_counter()
        frame = self.renderer.render(pose, t)
        self.stats.render_seconds += time.perf_counter() - t0
        self.stats.frames_rendered += 1
        frame_time = float(getattr(frame, "time", t))
        self._sequence += 1
        parts = cs.encode_frame(
            sequence=self._sequence,
            device_timestamp=cs.ticks_from_seconds(frame_time),
            server_time_ns=time.monotonic_ns(),
            sim_time=frame_time,
            depth=frame.depth,
            ir=getattr(frame, "ir", None),
            color=getattr(frame, "color", None),
            T_world_base=pose,
        )
        with self._lock:
            self._clients = [c for c in self._clients if c.alive]
            clients = list(self._clients)
        for c in clients:
            c.push(parts)

    # -- sockets ----------------------------------------------------------------------
    def _bind(self, listen: str) -> socket.socket:
        if listen.startswith("/"):
            path = Path(listen)
            if path.exists():
                if not path.is_socket():
                    raise SimError(f"kinect server: {listen} exists and is not a socket; choose another path")
                path.unlink()  # a stale socket from a previous run
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                sock.bind(str(path))
            except OSError as err:
                sock.close()
                raise SimError(f"kinect server: cannot listen on {listen}: {err.strerror}") from None
            os.chmod(path, 0o600)
            self._unix_path = path
            self._address = f"sim://{path}"
        else:
            host, _, port_text = listen.rpartition(":")
            host = host.strip("[]") or "127.0.0.1"
            try:
                port = int(port_text)
                loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
            except ValueError:
                raise SimError(
                    f"kinect server: listen address {listen!r}: expected HOST:PORT (loopback) or /path.sock"
                ) from None
            if not loopback:
                raise SimError(f"kinect server: {host} is not a loopback address; the simulated camera serves locally")
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            sock = socket.socket(family, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind((host, port))
            except OSError as err:
                sock.close()
                raise SimError(f"kinect server: cannot listen on {listen}: {err.strerror}") from None
            bound_port = sock.getsockname()[1]
            shown = f"[{host}]" if family == socket.AF_INET6 else host
            self._address = f"sim://{shown}:{bound_port}"
        sock.listen(4)
        return sock

    def _accept_loop(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                conn, peer = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(None)
            if conn.family != socket.AF_UNIX:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with contextlib.suppress(OSError):
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 << 20)
            name = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else "unix"
            try:
                conn.sendall(cs.encode_hello(self.info))
            except OSError:
                conn.close()
                continue
            client = _Client(conn, name, self.stats, self.queue_depth)
            client.thread.start()
            with self._lock:
                self._clients.append(client)
            self.stats.clients_connected += 1
            log.info("kinect server: client %s connected", name)
