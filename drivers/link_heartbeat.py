"""Who sends the serial link's heartbeats: the native thread (``_heartbeat.c``), or a Python one.

The board stops the motors ``watchdog_timeout`` (100 ms) after the last HEARTBEAT.
They are sent every ``heartbeat_period`` by a native thread (``_heartbeat.c``, built with the
package from the boards' generated C encoder) that the GIL and the garbage collector cannot
stall: a full collection, or a numpy / open3d call that keeps the GIL, holds every Python
thread, and a Python heartbeat thread held past the watchdog stops the robot. The native
thread beats only while Python *feeds* it (the link's own Python thread does, every period;
with ``auto_feed=False`` the owner calls ``SerialLink.feed``): a program hung for
``feed_timeout`` stops beating, so the board still stops a hung PC, ``feed_timeout`` plus its
watchdog later. Every frame, heartbeat or not, goes out through the native writer, which takes
the sequence number under the lock of the write: one sequence stream, in order on the wire.
A port pyserial does not write straight to a descriptor (``loop://``, ``rfc2217://``,
``spy://``), a build without the extension, or an extension built from another spec falls
back to a Python heartbeat thread with one warning that says why (``stats().heartbeat_thread``).

This module keeps that policy, the settings and the counts; the link keeps the port, the
connection and the sequence numbers, and calls :class:`Heartbeats` as it opens, loses,
regains and closes the port.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m
from .errors import DriverError
from .link_handshake import pc_hello
from .realtime import priority_problem
from .serial_port import plain_descriptor

try:
    from . import _heartbeat as _native
except ImportError as _err:  # built without a C compiler: the Python heartbeat thread stands in
    _native = None
    _NATIVE_MISSING = f"the native heartbeat extension is not built ({_err}); reinstall with a C compiler"
else:
    _NATIVE_MISSING = ""

__all__ = ["FEED_TIMEOUT", "HEARTBEAT_LATE_PERIODS", "HEARTBEAT_PRIORITY", "BeatCounts", "Heartbeats"]

# the link's one logger name, which the command line prints and users filter on
log = logging.getLogger(f"{__package__}.serial_link")

#: a heartbeat sent more than this many periods after the previous one counts as late (LinkStats)
HEARTBEAT_LATE_PERIODS = 3.0

#: Default for how long the heartbeats go on without a feed from Python. Long enough to ride out
#: what holds a healthy interpreter for a moment (a collection of what came after the frozen heap,
#: one open3d / numpy call that keeps the GIL), short enough that a hung program stops the robot
#: within about a second plus the board's watchdog: about a metre at the shipped 1 m/s track
#: limit, with the board's own range stop acting meanwhile. A longer hold (a full collection of a
#: large unfrozen heap; open3d allocating a large TSDF volume with the GIL held) is taken for a
#: hang and the robot stops; raise it knowingly (``feed_timeout``), since the PC's safety
#: supervisor cannot run while the GIL is held either.
FEED_TIMEOUT = 1.0

#: SCHED_FIFO priority of the native heartbeat thread, where the OS grants it: above every normal
#: thread, so a machine with every core busy still runs it on time; low among real-time ones
#: (interrupt threads run at 50), as it needs microseconds per beat, not precedence over the kernel.
HEARTBEAT_PRIORITY = 10

_warned: set[str] = set()  # fallback reasons already logged (one warning per reason and process)


def _native_problem(ms: m.MessageSet) -> str:
    """Why the native writer cannot speak ``ms`` ('' when it can): it frames with the generated C
    as built, so a spec changed since the build (or a link given another spec) must not use it."""
    if _native is None:
        return _NATIVE_MISSING
    if (_native.SPEC_HASH, _native.PROTOCOL_VERSION) != (ms.spec_hash, ms.protocol_version):
        return (
            f"the native heartbeat was built from spec {_native.SPEC_HASH:08x} v{_native.PROTOCOL_VERSION}, "
            f"the link speaks {ms.spec_hash:08x} v{ms.protocol_version} (rebuild: pip install -e .)"
        )
    hb = ms.by_name["HEARTBEAT"](sender_time=0x0102030405060708, echo_time=0xF0E0D0C0B0A09080)
    hello = pc_hello(ms)
    for msg in (hb, hello):
        want = codec.encode_frame(msg, 0xA55A, spec_hash=ms.spec_hash)
        if _native.encode_frame(msg.MSG_ID, 0xA55A, codec.encode_payload(msg)) != want:
            return f"the native encoder frames {msg.NAME} differently from the Python codec (rebuild: pip install -e .)"
    return ""


@dataclass(frozen=True, kw_only=True)
class BeatCounts:
    """The heartbeats' counts over every open of one link, both threads together."""

    native_frames: int  # frames the native thread wrote (the Python thread's go through the link's writer)
    native_bytes: int
    late: int  # sent more than HEARTBEAT_LATE_PERIODS after the previous one
    starved: int  # times they stopped because Python did not feed them for feed_timeout
    gap_max: float | None  # longest time between two heartbeats sent (s), None before two


class Heartbeats:
    """One link's heartbeats: which thread beats, its settings, feeding, pausing, and the counts.

    The link calls :meth:`start` on open, :meth:`detach` when the port is lost, :meth:`reattach`
    after a reconnect and :meth:`stop` on close (the last three under its state lock, as the
    writer reads :attr:`beater`, :attr:`port` and :attr:`fd` without one), and runs :meth:`run`
    in its Python heartbeat thread.
    """

    def __init__(
        self,
        address: str,
        ms: m.MessageSet,
        *,
        period: float,
        feed_timeout: float,
        auto_feed: bool,
        use_native: bool | None,
        priority: int,
    ) -> None:
        """The settings are SerialLink's (``heartbeat_period``, ...); a bad one is a DriverError naming ``address``."""
        for name, v in (("heartbeat_period", period), ("feed_timeout", feed_timeout)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not 0 < v <= 3600:
                raise DriverError(f"{address}: {name} {v!r}: expected a finite number of seconds in (0, 3600]")
        if problem := priority_problem("heartbeat_priority", priority):
            raise DriverError(f"{address}: {problem}")
        if feed_timeout < 2 * period:
            raise DriverError(
                f"{address}: feed_timeout {feed_timeout:g} s: expected at least two heartbeat periods "
                f"({2 * period:g} s), or the heartbeats stop between two feeds"
            )
        self.address = address
        self.period = period
        self.feed_timeout = float(feed_timeout)
        self.auto_feed = auto_feed
        self.use_native = use_native
        self.priority = priority
        self._ms = ms
        self.beater: Any = None  # the native Beater while the link is open, when it is used
        self.port: serial.SerialBase | None = None  # the port it writes on (None: detached)
        self.fd = -1
        self.fallback = ""  # why the Python heartbeat thread is in use ('' when native)
        self.kind = "python"  # the heartbeat thread of the last open: "native" or "python"
        self.realtime = False  # it got its SCHED_FIFO priority
        self._enabled = True
        self._fed_ns = 0  # the Python thread's feed (the native one keeps its own)
        self._gap_max: float | None = None  # the Python thread's counts
        self._late = 0
        self._starved = 0
        self._native_base = dict(sent=0, bytes=0, late=0, starved=0, gap_max=0.0)  # closed Beaters' counts
        self._starved_seen = 0

    # -- the link's lifecycle --------------------------------------------------------------
    def start(self, port: serial.SerialBase, seq: int, echo: int) -> None:
        """Beat from the native thread on ``port`` when it can, numbering from ``seq`` and echoing the
        board time ``echo``; else say once why not (a DriverError when the native thread is required)."""
        self.beater = None
        self.kind = "python"
        self.realtime = False
        self._fed_ns = time.monotonic_ns()  # opening is the first feed
        why = "native_heartbeat=False" if self.use_native is False else _native_problem(self._ms)
        fd = None
        if not why:
            fd, why = plain_descriptor(port)
        if why:
            self.fallback = why
            if self.use_native:
                raise DriverError(f"{self.address}: native heartbeats required, but {why}")
            if self.use_native is None and why not in _warned:
                _warned.add(why)
                log.warning(
                    "%s: heartbeats from a Python thread, which the GIL and the garbage collector can hold up "
                    "past the board's watchdog: %s",
                    self.address,
                    why,
                )
            return
        nb = _native.Beater(self.period, self.feed_timeout, HEARTBEAT_LATE_PERIODS * self.period, seq, self.priority)
        nb.enabled = self._enabled
        nb.set_echo(echo)
        try:
            nb.attach(fd)  # a tty or a socket, else it refuses
            nb.feed()
            nb.start()
        except (OSError, ValueError) as err:
            self.fallback = why = f"the native heartbeat cannot use this port ({err})"
            if self.use_native:
                raise DriverError(f"{self.address}: native heartbeats required, but {why}") from None
            log.warning("%s: heartbeats from a Python thread: %s", self.address, why)
            return
        st = nb.stats()
        self.realtime = st["realtime"]
        if self.priority and not st["realtime"] and "realtime" not in _warned:
            _warned.add("realtime")
            log.info(
                "%s: the native heartbeat thread runs at normal priority (SCHED_FIFO %d refused: %s); it is free "
                "of the GIL, but a machine with every core busy can still delay it",
                self.address,
                self.priority,
                st["realtime_error"],
            )
        self.fallback = ""
        self.kind = "native"
        self.beater, self.port, self.fd = nb, port, fd
        self._starved_seen = 0

    def stop(self) -> int | None:
        """Stop the native thread and keep its counts; returns the sequence number the link's stream
        goes on from (None when there was no native thread: the link kept the numbers)."""
        nb = self.beater
        if nb is None:
            return None
        nb.stop()
        nb.detach()
        st = nb.stats()
        base = self._native_base
        for k in ("sent", "bytes", "late", "starved"):
            base[k] += st[k]
        base["gap_max"] = max(base["gap_max"], st["gap_max"])
        self.beater, self.port, self.fd = None, None, -1
        return nb.seq

    def detach(self) -> None:
        """The port is going: no native write may touch its descriptor, whose number may be reused."""
        if self.beater is not None:
            self.beater.detach()
            self.port, self.fd = None, -1

    def reattach(self, port: serial.SerialBase) -> int | None:
        """After a reconnect, beat natively on ``port``; a port it cannot write on (a custom opener's)
        stops the native thread for good: returns the stream's next sequence number then, else None."""
        nb = self.beater
        if nb is None:
            return None
        fd, why = plain_descriptor(port)
        if fd is None:  # a custom opener gave another kind of port: beat from Python from now on
            seq = self.stop()
            self.fallback, self.kind, self.realtime = why, "python", False
            log.warning("%s: reconnected, heartbeats from a Python thread from now on: %s", self.address, why)
            return seq
        nb.attach(fd)
        self.port, self.fd = port, fd
        return None

    # -- the owner's controls --------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._enabled

    @enabled.setter
    def enabled(self, on: bool) -> None:
        self._enabled = bool(on)
        nb = self.beater
        if nb is not None:
            nb.enabled = bool(on)

    def feed(self) -> None:
        """This program is alive: the heartbeats go on for another ``feed_timeout``."""
        nb = self.beater
        if nb is not None:
            nb.feed()
        self._fed_ns = time.monotonic_ns()

    # -- the Python thread -----------------------------------------------------------------
    def run(self, stop: threading.Event, connected: threading.Event, beat: Callable[[], bool]) -> None:
        """Every period until ``stop``: feed the native thread, or (the fallback) ``beat()`` from here
        while ``connected``.

        The Python beat times its own gaps, because a PC too busy to run this thread for the
        board's watchdog time stops the robot, and the board alone cannot tell that from a bad
        line; the native thread keeps the same counts where it writes.
        """
        nxt = time.monotonic()
        last_sent: float | None = None
        while not stop.is_set():
            nxt += self.period
            delay = nxt - time.monotonic()
            if delay < -self.period:  # fell behind (machine busy): do not burst
                nxt = time.monotonic()
                delay = 0
            if stop.wait(max(0.0, delay)):
                return
            nb = self.beater
            if nb is not None:
                if self.auto_feed:
                    nb.feed()
                self._report_starving(nb)
                continue
            if self.auto_feed:
                self._fed_ns = time.monotonic_ns()
            fed = (time.monotonic_ns() - self._fed_ns) * 1e-9 <= self.feed_timeout
            if not self._enabled or not connected.is_set():
                last_sent = None  # a pause or an outage is not a stall
                continue
            if not fed:
                if last_sent is not None:
                    self._starved += 1
                    log.warning("%s: heartbeats stopped: not fed for %g s", self.address, self.feed_timeout)
                    last_sent = None
                continue
            if beat():
                now = time.monotonic()
                if last_sent is not None:
                    gap = now - last_sent
                    self._gap_max = max(self._gap_max or 0.0, gap)
                    if gap > HEARTBEAT_LATE_PERIODS * self.period:
                        self._late += 1
                        log.debug("%s: heartbeat sent %.0f ms after the previous one", self.address, gap * 1e3)
                last_sent = now

    def _report_starving(self, nb: Any) -> None:
        """Say (once each time) that the native heartbeats stopped because nobody fed them."""
        n = nb.stats()["starved"]
        if n > self._starved_seen:
            self._starved_seen = n
            log.warning(
                "%s: heartbeats stopped for want of a feed from Python for over %g s (the board's watchdog stops "
                "the motors); they resumed when fed again",
                self.address,
                self.feed_timeout,
            )

    # -- counts ----------------------------------------------------------------------------
    def counts(self) -> BeatCounts:
        """Both threads' counts, the closed native threads' included."""
        nat = dict(self._native_base)
        nb = self.beater
        if nb is not None:
            st = nb.stats()
            for k in ("sent", "bytes", "late", "starved"):
                nat[k] += st[k]
            nat["gap_max"] = max(nat["gap_max"], st["gap_max"])
        gaps = [g for g in (self._gap_max, nat["gap_max"] or None) if g is not None]
        return BeatCounts(
            native_frames=nat["sent"],
            native_bytes=nat["bytes"],
            late=self._late + nat["late"],
            starved=self._starved + nat["starved"],
            gap_max=max(gaps) if gaps else None,
        )

    def diagnostics(self) -> dict[str, Any]:
        """The native thread's own counters (empty for the Python thread); see SerialLink.heartbeat_diagnostics."""
        nb = self.beater
        return dict(nb.stats()) if nb is not None else {}
