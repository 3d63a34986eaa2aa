"""Direct access to the slave boards on CAN, with python-can: sniff, decode, drive, set parameters.

The channel is ``INTERFACE:CHANNEL`` as in the robot configuration: ``socketcan:can0`` on
the robot (or a USB-CAN adapter's python-can interface, e.g. ``pcan:PCAN_USBBUS1``), or the
twins' ``udp_multicast:239.a.b.c:PORT`` (each simulation has a port of its own; without
``:PORT``, python-can's default 43113; IPv6 as ``[GROUP]:PORT``). Every frame is decoded with the protocol codec; frames
the spec does not know are kept (``msg`` None, ``error`` says why) so a sniffer shows
everything on the bus. The rolling 8-bit counter of each message stream is checked
(:class:`codec.CounterTracker`): ``stats()['lost']`` counts frames missing on the bus.

Sending targets directly competes with the host board, which also sends SLAVE_TARGETS: use
it on a bench with the host board off, or to test one slave.
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m
from ..firmware_protocol.can_channel import split_udp_multicast
from ..firmware_protocol.errors import ProtocolError
from . import addresses
from .errors import DeviceNotFoundError, DeviceTimeoutError, DriverError
from .host_board import param_id

__all__ = ["CanDriver", "CanFrame", "parse_can_channel"]

log = logging.getLogger(__name__)

_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


def parse_can_channel(channel: str) -> tuple[str, str]:
    """``INTERFACE:CHANNEL`` -> (interface, channel); an AddressError (a DriverError) naming the string otherwise."""
    parsed = addresses.parse_can_channel(channel)
    return parsed.interface, parsed.channel


def _udp_group_port(channel: str, name: str) -> tuple[str, int | None]:
    """udp_multicast ``GROUP[:PORT]`` / ``[GROUP]:PORT`` -> (group, port or None); DriverError naming the channel."""
    try:
        return split_udp_multicast(name)
    except ValueError as err:
        raise DriverError(f"CAN channel {channel}: {err}") from None


@dataclass(frozen=True, kw_only=True)
class CanFrame:
    """One frame seen on the bus, decoded when the spec knows it."""

    host_time_ns: int
    arbitration_id: int
    data: bytes
    slave_id: int | None
    msg: Any  # decoded message, None when not decodable
    error: str | None = None
    lost_before: int = 0  # frames of this stream missing just before this one (counter gap)
    own: bool = False  # sent by this driver (buses echo their own frames)

    def __str__(self) -> str:
        head = f"{self.arbitration_id:03x} [{len(self.data)}] {self.data.hex(' ')}"
        if self.msg is None:
            return f"{head}  ?? {self.error}"
        fields = ", ".join(f"{k}={getattr(self.msg, k)!r}" for k in self.msg.__dataclass_fields__ if k != "counter")
        return f"{head}  slave {self.slave_id} {self.msg.NAME}({fields})"


class CanDriver:
    """A python-can bus with a reader thread; a context manager."""

    def __init__(self, channel: str, *, bitrate: int | None = None, queue_size: int = 8192) -> None:
        self.channel = channel
        self.interface, self.name = parse_can_channel(channel)
        self.bitrate = bitrate
        self.frames: queue.Queue[CanFrame] = queue.Queue(maxsize=queue_size)
        self._bus: can.BusABC | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self._listeners: list[Callable[[CanFrame], None]] = []
        self._tracker = codec.CounterTracker()
        self._counters: dict[int, int] = {}
        self._own: deque[tuple[int, bytes]] = deque(maxlen=256)
        self._lock = threading.Lock()
        self._cond = threading.Condition()
        self._last: dict[tuple[str, int], CanFrame] = {}
        self._stats = {"frames": 0, "decoded": 0, "undecodable": 0, "sent": 0, "queue_dropped": 0}

    # -- lifecycle -----------------------------------------------------------------------
    def open(self) -> CanDriver:
        if self._running:
            return self
        kwargs: dict[str, Any] = {}
        name = self.name
        if self.interface == "udp_multicast":
            kwargs["fd"] = False
            name, port = _udp_group_port(self.channel, self.name)
            if port is not None:
                kwargs["port"] = port
        elif self.bitrate and self.interface not in ("socketcan", "virtual"):
            kwargs["bitrate"] = self.bitrate
        if self.interface == "socketcan":
            if not os.path.exists(f"/sys/class/net/{self.name}"):
                raise DeviceNotFoundError(
                    f"CAN channel {self.channel}: no network interface {self.name!r} (see `ip link`)"
                )
        try:
            bus = can.Bus(interface=self.interface, channel=name, **kwargs)
        except (can.CanError, OSError, ValueError, ImportError, TypeError) as err:
            raise DriverError(f"CAN channel {self.channel}: could not open: {err}") from None
        self._isolate(bus)
        self._bus = bus
        self._running = True
        self._thread = threading.Thread(target=self._read_loop, name="can-rx", daemon=True)
        self._thread.start()
        return self

    @staticmethod
    def _isolate(bus: can.BusABC) -> None:
        """On Linux a wildcard-bound multicast socket hears every group joined on the host: stop that."""
        mc = getattr(bus, "_multicast", None)
        sock = getattr(mc, "_socket", None)
        if sock is not None and getattr(mc, "ip_version", 4) == 4:
            try:
                sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
            except OSError as err:
                log.debug("IP_MULTICAST_ALL not supported: %s", err)
                return
            while True:  # other groups' datagrams may have queued before the option was set: drop them
                try:
                    sock.recv(65536, socket.MSG_DONTWAIT)
                except OSError:
                    break

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def __enter__(self) -> CanDriver:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receiving -----------------------------------------------------------------------
    def add_listener(self, fn: Callable[[CanFrame], None]) -> None:
        """``fn(CanFrame)`` for every frame, on the reader thread."""
        self._listeners.append(fn)

    def _read_loop(self) -> None:
        while self._running:
            bus = self._bus
            if bus is None:
                return
            try:
                raw = bus.recv(timeout=0.05)
            except (can.CanError, OSError) as err:
                if self._running:
                    log.warning("CAN channel %s: receive failed: %s", self.channel, err)
                    time.sleep(0.05)
                continue
            if raw is None or raw.is_error_frame or raw.is_remote_frame:
                continue
            self._handle(raw)

    def _handle(self, raw: can.Message) -> None:
        rx_ns = time.monotonic_ns()
        data = bytes(raw.data)
        aid = raw.arbitration_id
        own = False
        with self._lock:
            key = (aid, data)
            if key in self._own:
                self._own.remove(key)
                own = True
        self._stats["frames"] += 1
        try:
            slave_id, msg = codec.can_decode(aid, data)
            err = None
            self._stats["decoded"] += 1
        except ProtocolError as e:
            slave_id, msg, err = None, None, str(e)
            self._stats["undecodable"] += 1
        lost = 0
        if msg is not None and not own:
            lost = max(0, self._tracker.update(aid, msg.counter))
        frame = CanFrame(
            host_time_ns=rx_ns,
            arbitration_id=aid,
            data=data,
            slave_id=slave_id,
            msg=msg,
            error=err,
            lost_before=lost,
            own=own,
        )
        if msg is not None:
            with self._cond:
                self._last[(msg.NAME, slave_id)] = frame
                self._cond.notify_all()
        q = self.frames
        while True:
            try:
                q.put_nowait(frame)
                break
            except queue.Full:
                try:
                    q.get_nowait()
                    self._stats["queue_dropped"] += 1
                except queue.Empty:
                    pass
        for fn in list(self._listeners):
            try:
                fn(frame)
            except Exception:
                log.exception("CAN listener failed")

    def last(self, name: str, slave_id: int) -> CanFrame | None:
        """The newest frame of message ``name`` (e.g. ``SLAVE_STATUS``) from ``slave_id``."""
        with self._cond:
            return self._last.get((name, slave_id))

    def wait_for(self, predicate: Callable[[CanFrame], bool], timeout: float) -> CanFrame:
        """Block until a frame matching ``predicate`` arrives; DeviceTimeoutError otherwise."""
        got: list[CanFrame] = []
        ev = threading.Event()

        def probe(f: CanFrame) -> None:
            if not ev.is_set() and predicate(f):
                got.append(f)
                ev.set()

        self._listeners.append(probe)
        try:
            if not ev.wait(timeout):
                raise DeviceTimeoutError(f"CAN channel {self.channel}: no matching frame within {timeout:g} s")
            return got[0]
        finally:
            self._listeners.remove(probe)

    def stats(self) -> dict[str, int]:
        """Frames seen, decoded, undecodable, sent, lost and repeated (by the rolling counters)."""
        return {**self._stats, "lost": self._tracker.lost, "repeated": self._tracker.repeated}

    # -- sending -------------------------------------------------------------------------
    def send(self, msg: Any, slave_id: int) -> int:
        """Send one CAN message of the spec to ``slave_id``; the rolling counter is filled in."""
        bus = self._bus
        if bus is None:
            raise DriverError(f"CAN channel {self.channel}: not open")
        base = msg.BASE_ID + slave_id  # one rolling counter per arbitration id
        counter = self._counters.get(base, 0)
        self._counters[base] = (counter + 1) & 0xFF
        msg = type(msg)(**{**{k: getattr(msg, k) for k in msg.__dataclass_fields__}, "counter": counter})
        aid, data = codec.can_encode(msg, slave_id)
        with self._lock:
            self._own.append((aid, bytes(data)))
        try:
            bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False))
        except (can.CanError, OSError) as err:
            raise DriverError(f"CAN channel {self.channel}: send failed: {err}") from None
        self._stats["sent"] += 1
        return counter

    def send_targets(self, slave_id: int, targets: Sequence[float], modes: Sequence[Any] | None = None) -> None:
        """Targets for a slave's two motors (m/s for tracks; rad or rad/s for flippers)."""
        modes = tuple(modes) if modes is not None else (m.ControlMode.VELOCITY,) * 2
        self.send(m.SlaveTargets(mode=modes, target=tuple(float(t) for t in targets)), slave_id)

    def _param(self, slave_id: int, name: str | int, value: float, get_only: bool, timeout: float) -> float:
        pid = param_id(name)
        if pid > 255:
            raise DriverError(f"parameter {pid.name.lower()} does not fit a slave parameter id")
        t0 = time.monotonic_ns()
        # register the wait before sending so a fast answer is not missed
        got: list[CanFrame] = []
        ev = threading.Event()

        def probe(f: CanFrame) -> None:
            if (
                f.msg is not None
                and f.msg.NAME == "SLAVE_PARAM_VALUE"
                and f.slave_id == slave_id
                and int(f.msg.param) == int(pid)
                and f.host_time_ns >= t0
            ):
                got.append(f)
                ev.set()

        self._listeners.append(probe)
        try:
            self.send(m.SlaveParamSet(param=pid, value=float(value), get_only=int(get_only)), slave_id)
            if not ev.wait(timeout):
                raise DeviceTimeoutError(
                    f"CAN channel {self.channel}: slave {slave_id} did not answer parameter "
                    f"{pid.name.lower()} within {timeout:g} s"
                )
        finally:
            self._listeners.remove(probe)
        reply = got[0].msg
        if not reply.ok:
            raise DriverError(f"CAN channel {self.channel}: slave {slave_id} refused parameter {pid.name.lower()}")
        return float(reply.value)

    def get_param(self, slave_id: int, name: str | int, *, timeout: float = 0.5) -> float:
        """Read one of a slave's loop parameters."""
        return self._param(slave_id, name, 0.0, True, timeout)

    def set_param(self, slave_id: int, name: str | int, value: float, *, timeout: float = 0.5) -> float:
        """Set one of a slave's loop parameters; returns the value the slave holds now."""
        return self._param(slave_id, name, value, False, timeout)
