"""The serial link's handshake: our HELLO, waiting for the board's, and what a HELLO tells.

Apart from the link so that the HELLO the PC sends is built in one place (the native
heartbeat's self-check frames it too) and the handshake reads as one loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import serial

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m
from ..firmware_protocol.errors import SpecMismatchError
from .errors import DeviceTimeoutError, LinkLostError

__all__ = ["board_restarted", "describe_hello", "handshake", "pc_hello"]


def pc_hello(ms: m.MessageSet) -> Any:
    """The HELLO the PC sends: the protocol version and spec hash of ``ms``."""
    return ms.by_name["HELLO"](
        protocol_version=ms.protocol_version,
        spec_hash=ms.spec_hash,
        board_kind=ms.enums["board_kind"]["pc"],
        board_id=0,
        firmware_version="tunnelbot-pc",
        uptime=0.0,
    )


def describe_hello(hello: Any) -> str:
    """The board a HELLO came from, for the connected event."""
    if hello is None:
        return "no HELLO"
    kind = getattr(hello.board_kind, "name", hello.board_kind)
    return f"{kind} board, firmware {hello.firmware_version}, spec {hello.spec_hash:08x}"


def board_restarted(prev: Any, prev_ns: int, hello: Any, rx_ns: int) -> bool:
    """Whether ``hello`` (received at host time ``rx_ns``) reports an uptime behind what the board of
    ``prev`` (received at ``prev_ns``) would show by now: the board restarted in between."""
    expected_uptime = prev.uptime + (rx_ns - prev_ns) * 1e-9
    return hello.uptime + 0.5 < expected_uptime


def handshake(
    port: serial.SerialBase,
    decoder: codec.FrameDecoder,
    write: Callable[[Any], int],
    ms: m.MessageSet,
    *,
    address: str,
    baudrate: int,
    timeout: float,
) -> tuple[Any, int, int, list[codec.Decoded]]:  # the PC's decoder returns no Rejected
    """Send our HELLO (with ``write``) until the board's arrives on ``port``, checking its spec.

    Returns the board's HELLO, its sequence number, the host time of the read that completed it,
    and the frames decoded after it in that read.
    """
    deadline = time.monotonic() + timeout
    next_hello = 0.0
    hello_cls = ms.by_name["HELLO"]
    while True:
        now = time.monotonic()
        if now >= deadline:
            raise DeviceTimeoutError(
                f"{address}: no HELLO from the host board within {timeout:g} s "
                f"(is this the robot's serial port, at {baudrate} baud?)"
            )
        if now >= next_hello:
            write(pc_hello(ms))
            next_hello = now + min(0.25, timeout / 3)
        try:
            data = port.read(max(1, port.in_waiting))
        except (serial.SerialException, OSError) as err:
            raise LinkLostError(f"{address}: read failed during the handshake: {err}") from None
        if not data:
            continue
        rx_ns = time.monotonic_ns()
        frames = decoder.feed(data)
        for i, d in enumerate(frames):
            if isinstance(d.msg, hello_cls):
                try:
                    codec.check_hello(d.msg, local_hash=ms.spec_hash, local_version=ms.protocol_version)
                except SpecMismatchError as err:
                    raise type(err)(
                        f"{address}: {err}: the PC software and the board firmware were built from "
                        "different protocol specs (update one of them)",
                        pc=err.pc,
                        board=err.board,
                    ) from None
                if d.seq == 0:  # the board's boot HELLO, not an answer: it booted after our HELLO
                    write(pc_hello(ms))  # (the HELLO rule: no motion without one)
                return d.msg, d.seq, rx_ns, frames[i + 1 :]
