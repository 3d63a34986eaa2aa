"""The twins' CAN bus: python-can, on a bus that other processes can join, and no other simulation's.

SocketCAN (``vcan``) is not available everywhere, so by default the twins use python-can's
``udp_multicast`` interface on a fresh IPv4 multicast group *and a fresh UDP port* per
simulation. The channel string names both: ``udp_multicast:239.a.b.c:PORT`` (IPv6:
``udp_multicast:[ff15::1]:PORT``; without ``:PORT``, python-can's default port 43113). Any
process that opens ``can.Bus(interface="udp_multicast", channel="239.a.b.c", port=PORT, fd=False)``
(:func:`bus_kwargs` gives exactly these) is on the same bus, like plugging a USB-CAN adapter
into the robot. When the configuration names a SocketCAN channel that exists on this machine
(``socketcan:can0``), it is used instead.

Why a port of its own: Linux delivers a datagram to *every* socket bound to its port whose host
joined the datagram's group (``IP_MULTICAST_ALL`` defaults to 1), and python-can binds the
wildcard address. Two simulations on different groups but one port would each reach a plain
python-can listener on the other's group. With a port per simulation they cannot; the twins'
own sockets also turn ``IP_MULTICAST_ALL`` off (:func:`isolate`), which separates groups that
do share a port.

One channel, one simulation: :func:`claim` takes the channel for this process (an abstract
Unix socket named after it, released by the kernel however the process ends), and
:func:`ensure_quiet` listens briefly before a named channel is used, so a simulation refuses a
bus where another simulation or a real board is already talking instead of mixing with it.
"""

from __future__ import annotations

import errno
import ipaddress
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import can

from ..firmware_protocol.can_channel import split_udp_multicast
from .errors import SimError

__all__ = [
    "DEFAULT_UDP_PORT",
    "BusBusyError",
    "BusOpenError",
    "bus_kwargs",
    "channel_exists",
    "claim",
    "ensure_quiet",
    "isolate",
    "new_multicast_channel",
    "open_bus",
    "parse_channel",
    "resolve",
    "split_udp",
    "waiting_frames",
]

#: Linux's IP_MULTICAST_ALL (not exported by every Python build).
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


class BusOpenError(SimError):
    """A CAN channel could not be opened."""


class BusBusyError(BusOpenError):
    """A CAN channel is already in use by another simulation (or a real board is talking on it)."""


#: python-can's udp_multicast port, used when a channel names no port
DEFAULT_UDP_PORT = 43113
#: fresh ports are drawn below Linux's default ephemeral range (32768-60999), where outgoing
#: sockets would otherwise take them
_FRESH_PORTS = (20000, 32767)
#: python-can's default groups: other programs use them, a fresh channel never does
_PYTHON_CAN_GROUPS = ("239.74.163.2", "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173")


def split_udp(name: str, channel: str | None = None) -> tuple[str, int | None]:
    """``GROUP[:PORT]`` -> (group, port or None), checked (``firmware_protocol.can_channel``)."""
    try:
        return split_udp_multicast(name)
    except ValueError as err:
        raise BusOpenError(f"CAN channel {channel or 'udp_multicast:' + name}: {err}") from None


def bus_kwargs(channel: str) -> dict[str, object]:
    """The ``can.Bus(**kwargs)`` that opens ``INTERFACE:CHANNEL`` (classic CAN frames only on udp_multicast)."""
    interface, name = parse_channel(channel)
    kwargs: dict[str, object] = {"interface": interface, "channel": name}
    if interface == "udp_multicast":
        group, port = split_udp(name, channel)
        kwargs.update(channel=group, port=port if port is not None else DEFAULT_UDP_PORT, fd=False)
    return kwargs


def _port_free(port: int) -> bool:
    """Whether no socket on this host is bound to UDP ``port`` (a bind without SO_REUSE* fails otherwise)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("", port))
        return True
    except OSError:
        return False
    finally:
        probe.close()


def new_multicast_channel() -> str:
    """A fresh ``udp_multicast:239.a.b.c:PORT`` channel: a random administratively scoped group on a free port.

    Drawn from the OS's entropy, not the simulation seed: two simulations with the same seed
    running at once must still get different buses.
    """
    lo, hi = _FRESH_PORTS
    for _ in range(64):
        a, b, c, p0, p1 = os.urandom(5)
        group = f"239.{1 + a % 254}.{b}.{1 + c % 254}"
        port = lo + int.from_bytes(bytes((p0, p1)), "big") % (hi - lo + 1)
        if group not in _PYTHON_CAN_GROUPS and _port_free(port):
            return f"udp_multicast:{group}:{port}"
    raise BusOpenError(f"CAN: no free UDP port found in {lo}-{hi} for a fresh udp_multicast channel")


def parse_channel(channel: str) -> tuple[str, str]:
    """Split ``INTERFACE:CHANNEL`` (the form the robot config and ``tunnelbot sim`` use)."""
    interface, sep, name = channel.partition(":")
    if not sep or not interface or not name:
        raise BusOpenError(
            f"CAN channel {channel!r}: expected INTERFACE:CHANNEL, e.g. socketcan:can0 or udp_multicast:239.74.163.2"
        )
    return interface, name


def channel_exists(channel: str) -> bool:
    """Whether ``channel`` can be opened here without guessing (SocketCAN: the netdev exists)."""
    interface, name = parse_channel(channel)
    if interface == "socketcan":
        return Path("/sys/class/net", name).exists()
    return interface in ("udp_multicast", "virtual")


def resolve(requested: str | None, *, strict: bool = False) -> str:
    """The channel a simulation uses: ``requested`` when it is a SocketCAN channel that exists
    (or an explicit udp_multicast/virtual channel), else a fresh multicast group and port.

    ``strict`` (a channel the user named, not the robot config's default): it is used as it is,
    and a SocketCAN interface that does not exist is an error instead of a quiet fallback.
    """
    if requested:
        interface, name = parse_channel(requested)
        if interface == "udp_multicast":
            bus_kwargs(requested)  # a malformed group or port fails here, naming the channel
            return requested
        if interface == "virtual" or (interface == "socketcan" and channel_exists(requested)):
            return requested
        if strict and interface == "socketcan":
            raise BusOpenError(f"CAN channel {requested}: no network interface {name!r} (ip link show)")
        if strict:
            return requested  # another python-can interface: opening it says whether it exists
    return new_multicast_channel()


def _key(channel: str) -> str:
    """One name per bus, whatever way the channel was written (udp_multicast: group and port, normalized)."""
    kw = bus_kwargs(channel)
    if kw["interface"] == "udp_multicast":
        return f"udp_multicast:{ipaddress.ip_address(str(kw['channel'])).compressed}:{kw['port']}"
    if kw["interface"] == "virtual":  # python-can's virtual bus is private to one process
        return f"virtual:{kw['channel']}:{os.getpid()}"
    return f"{kw['interface']}:{kw['channel']}"


def claim(channel: str) -> socket.socket | None:
    """Take ``channel`` for this process until the returned socket is closed (or the process ends).

    An abstract Unix socket named after the bus: the name is unique per host (network
    namespace) and the kernel frees it when the process dies, even by SIGKILL, so no lock file
    is left behind. BusBusyError when another simulation holds it; None where abstract sockets
    do not exist (not Linux).
    """
    name = "\0tunnelbot-can:" + _key(channel)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(name.encode()[:107])
    except OSError as err:
        sock.close()
        if err.errno == errno.EADDRINUSE:
            raise BusBusyError(
                f"CAN channel {channel}: another tunnelbot simulation on this machine is using it; "
                "give each simulation its own --can channel, or leave --can out for a fresh one"
            ) from None
        return None  # no abstract namespace here
    return sock


def ensure_quiet(channel: str, seconds: float = 0.25) -> None:
    """Listen on ``channel`` for ``seconds``; BusBusyError if anything talks on it (another simulation, a board)."""
    bus = open_bus(channel)
    try:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = bus.recv(left)
            except (can.CanError, OSError):
                msg = None  # a datagram python-can cannot unpack is not a CAN frame: keep listening
            if msg is not None and not msg.is_error_frame:
                raise BusBusyError(
                    f"CAN channel {channel}: something is already talking on it (frame id 0x{msg.arbitration_id:03x}): "
                    "another simulation or a real board; choose another --can channel, or leave --can out for a "
                    "fresh one"
                )
    finally:
        bus.shutdown()


def isolate(bus: can.BusABC) -> can.BusABC:
    """Make a ``udp_multicast`` bus deaf to other multicast groups on its port (see module doc)."""
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    if sock is not None and getattr(mc, "ip_version", 4) == 4:
        try:
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
        except OSError:  # not Linux: groups are already filtered by the kernel
            return bus
        # other groups' datagrams may have queued between python-can's join and the line above: drop them
        while True:
            try:
                sock.recv(65536, socket.MSG_DONTWAIT)
            except OSError:  # BlockingIOError: nothing (more) waiting
                break
    return bus


def open_bus(channel: str, **kwargs) -> can.BusABC:
    """Open ``INTERFACE:CHANNEL`` with python-can (classic CAN frames only)."""
    interface, name = parse_channel(channel)
    if interface == "socketcan" and not channel_exists(channel):
        raise BusOpenError(f"CAN channel {channel}: no network interface {name!r} (ip link show); expected e.g. can0")
    kw = {**bus_kwargs(channel), **kwargs}
    try:
        bus = can.Bus(**kw)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise BusOpenError(f"CAN channel {channel}: could not open: {err}") from None
    return isolate(bus)


def waiting_frames(bus: can.BusABC, stats: dict[str, int], error_key: str) -> Iterator[can.Message]:
    """The frames already waiting on ``bus``, without blocking (a twin's tick drains its bus).

    A receive error ends the batch and counts in ``stats[error_key]``: the twin tries again on
    its next tick, as firmware polling its CAN controller would.
    """
    while True:
        try:
            msg = bus.recv(0)
        except (can.CanError, OSError):
            stats[error_key] += 1
            return
        if msg is None:
            return
        yield msg
