"""The twins' CAN bus: python-can, on a bus that other processes can join.

SocketCAN (``vcan``) is not available everywhere, so by default the twins use python-can's
``udp_multicast`` interface on a fresh, random IPv4 multicast group per simulation: any
process that opens ``can.Bus(interface="udp_multicast", channel=GROUP, fd=False)`` is on the
same bus, like plugging a USB-CAN adapter into the robot. When the configuration names a
SocketCAN channel that exists on this machine (``socketcan:can0``), it is used instead.

One Linux detail matters on a shared machine: a UDP socket bound to the wildcard address
receives datagrams for *every* multicast group any socket on the host joined on that port
(``IP_MULTICAST_ALL`` defaults to 1), so two simulations on different groups would hear each
other. :func:`open_bus` turns that off, so a bus hears only its own group. Listeners opened
elsewhere should do the same (:func:`isolate`).
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from pathlib import Path

import can

from .errors import SimError

__all__ = [
    "BusOpenError",
    "channel_exists",
    "isolate",
    "new_multicast_channel",
    "open_bus",
    "parse_channel",
    "resolve",
    "waiting_frames",
]

#: Linux's IP_MULTICAST_ALL (not exported by every Python build).
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


class BusOpenError(SimError):
    """A CAN channel could not be opened."""


def new_multicast_channel() -> str:
    """A fresh ``udp_multicast:239.a.b.c`` channel (administratively scoped, never the python-can default).

    Drawn from the OS's entropy, not the simulation seed: two simulations with the same seed
    running at once must still get different buses.
    """
    a, b, c = os.urandom(3)
    a = 1 + a % 254
    c = 1 + c % 254
    if (a, b, c) == (74, 163, 2):  # python-can's default group: other programs use it
        c = 3
    return f"udp_multicast:239.{a}.{b}.{c}"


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


def resolve(requested: str | None) -> str:
    """The channel a simulation uses: ``requested`` when it is a SocketCAN channel that exists
    (or an explicit udp_multicast/virtual channel), else a fresh multicast group."""
    if requested:
        interface, _ = parse_channel(requested)
        if interface in ("udp_multicast", "virtual") or (interface == "socketcan" and channel_exists(requested)):
            return requested
    return new_multicast_channel()


def isolate(bus: can.BusABC) -> can.BusABC:
    """Make a ``udp_multicast`` bus deaf to other multicast groups on this host (see module doc)."""
    mc = getattr(bus, "_multicast", None)
    sock = getattr(mc, "_socket", None)
    if sock is not None and getattr(mc, "ip_version", 4) == 4:
        try:
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
        except OSError:  # not Linux: groups are already filtered by the kernel
            pass
    return bus


def open_bus(channel: str, **kwargs) -> can.BusABC:
    """Open ``INTERFACE:CHANNEL`` with python-can (classic CAN frames only)."""
    interface, name = parse_channel(channel)
    if interface == "socketcan" and not channel_exists(channel):
        raise BusOpenError(f"CAN channel {channel}: no network interface {name!r} (ip link show); expected e.g. can0")
    if interface == "udp_multicast":
        kwargs.setdefault("fd", False)
    try:
        bus = can.Bus(interface=interface, channel=name, **kwargs)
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
