"""The PC end of the host-board serial link: handshake, reader thread, heartbeats, ACKs, reconnection.

Opened from an address string: a device path (``/dev/ttyUSB0``, a twin's pty link) or any
pyserial URL (``serial_for_url``: ``loop://``, ``socket://HOST:PORT``, ``rfc2217://...``).

Lifecycle. :meth:`SerialLink.open` opens the port and does the handshake: it sends HELLO
and waits for the board's HELLO, whose protocol version and spec hash are checked with
:func:`codec.check_hello` (a board built from another spec is refused with both hashes in
the message). A reader thread then decodes every frame, answers nothing, and dispatches:
ACK/NACK complete :meth:`SerialLink.command` calls, HEARTBEAT echoes give the round-trip
time, everything else goes to the listeners (``add_listener``).

Heartbeats. The board stops the motors ``watchdog_timeout`` (100 ms) after the last HEARTBEAT.
They are sent every ``heartbeat_period`` by a native thread (``_heartbeat.c``, built with the
package from the boards' generated C encoder) that the GIL and the garbage collector cannot
stall: a full collection, or a numpy / open3d call that keeps the GIL, holds every Python
thread, and a Python heartbeat thread held past the watchdog stops the robot. The native
thread beats only while Python *feeds* it (the link's own Python thread does, every period;
with ``auto_feed=False`` the owner calls :meth:`SerialLink.feed`): a program hung for
``feed_timeout`` stops beating, so the board still stops a hung PC, ``feed_timeout`` plus its
watchdog later. Every frame, heartbeat or not, goes out through the native writer, which takes
the sequence number under the lock of the write: one sequence stream, in order on the wire.
A port pyserial does not write straight to a descriptor (``loop://``, ``rfc2217://``,
``spy://``), a build without the extension, or an extension built from another spec falls
back to a Python heartbeat thread with one warning that says why (``stats().heartbeat_thread``).

Faults. A read or write error (cable pulled: the tty vanishes) marks the link down, tells
the state listeners, and the reader thread reopens the same address with exponential
backoff until it answers a HELLO again (``stats.reconnects``). A HELLO that arrives while
the link is up and whose uptime is behind what the previous boot would show is a board
reset (``stats.board_resets``; state event ``"reset"``). Frames lost on the line are counted
by the decoder (CRC errors, sequence gaps, frames missing by sequence number).

Clocks. Every received frame is stamped with ``time.monotonic_ns()`` at the read that
completed it; board times in the messages stay in board microseconds.
"""

from __future__ import annotations

import errno
import logging
import math
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m
from ..firmware_protocol.errors import SpecMismatchError
from .errors import DeviceNotFoundError, DeviceTimeoutError, DriverError, LinkLostError

try:
    from . import _heartbeat as _native
except ImportError as _err:  # built without a C compiler: the Python heartbeat thread stands in
    _native = None
    _NATIVE_MISSING = f"the native heartbeat extension is not built ({_err}); reinstall with a C compiler"
else:
    _NATIVE_MISSING = ""

__all__ = ["CommandRejectedError", "LinkEvent", "LinkStats", "SerialLink", "open_serial_port"]

log = logging.getLogger(__name__)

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

Listener = Callable[[Any, int, int], None]  # (msg, seq, host_rx_ns)


class CommandRejectedError(DriverError):
    """The board answered a command with NACK; ``code`` is the :class:`messages.NackCode`."""

    def __init__(self, message: str, code: Any) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True, kw_only=True)
class LinkEvent:
    """A change of the link: ``kind`` is ``connected``, ``lost``, ``reset`` or ``refused``."""

    kind: str
    detail: str
    host_time_ns: int
    hello: Any = None


@dataclass(frozen=True, kw_only=True)
class LinkStats:
    """A snapshot of the link's counters (times in seconds)."""

    address: str
    connected: bool
    frames_rx: int
    frames_tx: int
    bytes_rx: int
    bytes_tx: int
    crc_errors: int
    dropped: int  # every rejected frame: CRC, COBS, length, unknown id, bad value, version
    seq_gaps: int
    lost_frames: int  # frames missing by sequence number
    reconnects: int
    board_resets: int
    acks: int
    nacks: int
    retries: int
    timeouts: int
    heartbeats_rx: int
    heartbeat_gap_max: float | None  # longest time between two heartbeats sent (s): the PC's own stalls
    heartbeats_late: int  # sent more than HEARTBEAT_LATE_PERIODS after the previous one
    heartbeat_thread: str = "python"  # "native" (GIL-free) or "python" (the fallback)
    heartbeat_realtime: bool = False  # the native thread runs SCHED_FIFO (the scheduler cannot hold it up either)
    heartbeats_starved: int = 0  # times the heartbeats stopped because Python did not feed them for feed_timeout
    rtt_last: float | None  # heartbeat echo age: round trip + up to one PC heartbeat period of waiting
    rtt_median: float | None
    ack_median: float | None  # command write -> ACK receive
    ack_p99: float | None

    def summary(self) -> str:
        def ms(x: float | None) -> str:
            return "-" if x is None else f"{x * 1e3:.2f} ms"

        hb = self.heartbeat_thread + (", realtime" if self.heartbeat_realtime else "")
        return (
            f"{'up' if self.connected else 'DOWN'} rx {self.frames_rx} tx {self.frames_tx} "
            f"crc {self.crc_errors} dropped {self.dropped} gaps {self.seq_gaps} lost {self.lost_frames} "
            f"reconnects {self.reconnects} resets {self.board_resets} retries {self.retries} "
            f"timeouts {self.timeouts} rtt {ms(self.rtt_median)} ack {ms(self.ack_median)}/p99 {ms(self.ack_p99)} "
            f"heartbeat gap max {ms(self.heartbeat_gap_max)} late {self.heartbeats_late} "
            f"starved {self.heartbeats_starved} ({hb})"
        )


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    k = min(len(s) - 1, max(0, round(q * (len(s) - 1))))
    return s[k]


def open_serial_port(address: str, baudrate: int, *, timeout: float = 0.02) -> serial.SerialBase:
    """Open ``address`` (path or pyserial URL), turning every failure into one line naming it."""
    is_url = "://" in address
    try:
        port = serial.serial_for_url(address, baudrate=baudrate, timeout=timeout, write_timeout=1.0, do_not_open=True)
        if not is_url:
            port.exclusive = True
        port.open()
        return port
    except ValueError as err:  # unknown URL scheme, bad settings
        raise DriverError(f"{address}: not a usable serial address ({err})") from None
    except (serial.SerialException, OSError) as err:
        code = getattr(err, "errno", None)
        text = str(err)
        if code is None and isinstance(err.args[0] if err.args else None, int):
            code = err.args[0]
        if code == errno.ENOENT or "No such file" in text:
            raise DeviceNotFoundError(
                f"{address}: no such serial port (is the robot connected? check the address)"
            ) from None
        if code == errno.EACCES or "Permission denied" in text:
            raise DriverError(
                f"{address}: permission denied opening the serial port (add the user to the 'dialout' group)"
            ) from None
        if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text:
            raise DriverError(f"{address}: serial port in use by another program") from None
        if code == errno.ENOTTY or "Inappropriate ioctl" in text:
            raise DriverError(f"{address}: not a serial port (a tty was expected)") from None
        raise DriverError(f"{address}: cannot open the serial port: {text}") from None


def _plain_descriptor(port: serial.SerialBase) -> tuple[int | None, str]:
    """The descriptor ``port.write()`` puts its bytes on unchanged (a tty or a socket), or None and why not.

    Only then may the native thread write beside pyserial: ``spy://`` logs in its ``write``,
    ``rfc2217://`` escapes bytes, ``loop://`` has no descriptor at all.
    """
    try:
        from serial import serialposix
        from serial.urlhandler import protocol_socket
    except ImportError as err:  # not a POSIX system
        return None, f"pyserial has no POSIX backend here ({err})"
    cls = type(port)
    if cls.write not in (serialposix.Serial.write, protocol_socket.Serial.write):
        return None, f"a {cls.__module__}.{cls.__qualname__} port does not write straight to a file descriptor"
    try:
        return port.fileno(), ""
    except Exception as err:
        return None, f"the port has no file descriptor ({err})"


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
    hello = SerialLink._hello_of(ms)
    for msg in (hb, hello):
        want = codec.encode_frame(msg, 0xA55A, spec_hash=ms.spec_hash)
        if _native.encode_frame(msg.MSG_ID, 0xA55A, codec.encode_payload(msg)) != want:
            return f"the native encoder frames {msg.NAME} differently from the Python codec (rebuild: pip install -e .)"
    return ""


class SerialLink:
    """One serial connection to the host board; a context manager that owns its threads."""

    def __init__(
        self,
        address: str,
        *,
        baudrate: int = 1_000_000,
        heartbeat_period: float = 0.02,
        handshake_timeout: float = 1.0,
        ack_timeout: float = 0.1,
        retries: int = 3,
        reconnect: bool = True,
        reconnect_max_backoff: float = 1.0,
        messages: m.MessageSet | None = None,
        opener: Callable[[str, int], serial.SerialBase] | None = None,
        feed_timeout: float = FEED_TIMEOUT,
        auto_feed: bool = True,
        native_heartbeat: bool | None = None,
        heartbeat_priority: int = HEARTBEAT_PRIORITY,
    ) -> None:
        """``feed_timeout``: heartbeats stop when Python has not fed them for this long (s).
        ``auto_feed``: the link's own Python thread feeds them every period (else call :meth:`feed`).
        ``native_heartbeat``: None uses the native thread where the port allows (else the Python
        thread, with a warning); True requires it (DriverError); False uses the Python thread.
        ``heartbeat_priority``: the native thread's SCHED_FIFO priority where the OS grants it
        (CAP_SYS_NICE or an RLIMIT_RTPRIO, as for audio); 0 for normal scheduling."""
        for name, v in (("heartbeat_period", heartbeat_period), ("feed_timeout", feed_timeout)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not 0 < v <= 3600:
                raise DriverError(f"{address}: {name} {v!r}: expected a finite number of seconds in (0, 3600]")
        if (
            isinstance(heartbeat_priority, bool)
            or not isinstance(heartbeat_priority, int)
            or not 0 <= heartbeat_priority <= 99
        ):
            raise DriverError(
                f"{address}: heartbeat_priority {heartbeat_priority!r}: expected 0 (normal scheduling) "
                "or a SCHED_FIFO priority 1..99"
            )
        if feed_timeout < 2 * heartbeat_period:
            raise DriverError(
                f"{address}: feed_timeout {feed_timeout:g} s: expected at least two heartbeat periods "
                f"({2 * heartbeat_period:g} s), or the heartbeats stop between two feeds"
            )
        self.address = address
        self.baudrate = baudrate
        self.heartbeat_period = heartbeat_period
        self.feed_timeout = float(feed_timeout)
        self.auto_feed = auto_feed
        self.native_heartbeat = native_heartbeat
        self.heartbeat_priority = heartbeat_priority
        self.handshake_timeout = handshake_timeout
        self.ack_timeout = ack_timeout
        self.retries = retries
        self.reconnect = reconnect
        self.reconnect_max_backoff = reconnect_max_backoff
        self._ms = messages or m.DEFAULT
        self._opener = opener or (lambda a, b: open_serial_port(a, b))
        self._port: serial.SerialBase | None = None
        self._decoder = codec.FrameDecoder(self._ms.spec_hash, messages=self._ms)
        self._dec_base = codec.DecoderStats()  # counts of decoders replaced at reconnects
        self._write_lock = threading.Lock()
        self._state_lock = threading.RLock()
        self._seq = 0
        self._listeners: list[Listener] = []
        self._frame_listeners: list[Listener] = []
        self._state_listeners: list[Callable[[LinkEvent], None]] = []
        self._pending: dict[int, _Pending] = {}
        self._running = False
        self._connected = threading.Event()
        self._reader: threading.Thread | None = None
        self._beater: threading.Thread | None = None
        self._stop = threading.Event()
        self._heartbeats_enabled = True
        self._fed_ns = 0  # the Python thread's feed (the native one keeps its own)
        self._hb_gap_max: float | None = None
        self._native: Any = None  # the native Beater while the link is open, when it is used
        self._native_port: serial.SerialBase | None = None  # the port it writes on (None: detached)
        self._native_fd = -1
        self._native_base = dict(sent=0, bytes=0, late=0, starved=0, gap_max=0.0)  # closed Beaters' counts
        self._starved_seen = 0
        self.heartbeat_fallback = ""  # why the Python heartbeat thread is in use ('' when native)
        self._hb_kind = "python"  # the heartbeat thread of the last open: "native" or "python"
        self._hb_realtime = False  # it got its SCHED_FIFO priority
        self._unclaimed: dict[int, tuple[Any, int]] = {}  # ACK/NACK by acked seq, not (yet) waited for
        self._repliers: list[_Pending] = []  # commands waiting for a reply message (matched by predicate)
        self.hello: Any = None
        self._hello_host_ns = 0
        self._last_rx_seq: int | None = None  # sequence number of the last frame received
        self._last_board_hb_time = 0
        self._c = dict(
            frames_tx=0,
            bytes_tx=0,
            reconnects=0,
            board_resets=0,
            acks=0,
            nacks=0,
            retries=0,
            timeouts=0,
            hb_rx=0,
            hb_late=0,
            hb_starved=0,
            seq_gaps_away=0,
            lost_away=0,
        )
        self._rtts: deque[float] = deque(maxlen=2000)
        self._ack_lat: deque[float] = deque(maxlen=20000)
        self.last_error: str = ""

    # -- lifecycle -----------------------------------------------------------------------
    def open(self) -> SerialLink:
        """Open the port and handshake; raises with the address on any failure."""
        if self._running:
            return self
        port = self._opener(self.address, self.baudrate)
        try:
            leftover = self._handshake(port)
        except BaseException:
            port.close()
            raise
        try:
            self._start_native(port)
        except BaseException:
            port.close()
            raise
        self._port = port
        self._running = True
        self._stop.clear()
        self._connected.set()
        self._send_heartbeat()  # at once: the board refuses targets until it has heard one
        self._emit_state("connected", f"{self.address}: {self._describe_hello()}")
        self._reader = threading.Thread(target=self._read_loop, args=(leftover,), name="serial-link-rx", daemon=True)
        self._reader.start()
        self._beater = threading.Thread(target=self._heartbeat_loop, name="serial-link-hb", daemon=True)
        self._beater.start()
        return self

    def _start_native(self, port: serial.SerialBase) -> None:
        """Beat from the native thread on ``port`` when it can; else say once why not."""
        self._native = None
        self._hb_kind = "python"
        self._hb_realtime = False
        self._fed_ns = time.monotonic_ns()  # opening is the first feed
        why = "native_heartbeat=False" if self.native_heartbeat is False else _native_problem(self._ms)
        fd = None
        if not why:
            fd, why = _plain_descriptor(port)
        if why:
            self.heartbeat_fallback = why
            if self.native_heartbeat:
                raise DriverError(f"{self.address}: native heartbeats required, but {why}")
            if self.native_heartbeat is None and why not in _warned:
                _warned.add(why)
                log.warning(
                    "%s: heartbeats from a Python thread, which the GIL and the garbage collector can hold up "
                    "past the board's watchdog: %s",
                    self.address,
                    why,
                )
            return
        nb = _native.Beater(
            self.heartbeat_period,
            self.feed_timeout,
            HEARTBEAT_LATE_PERIODS * self.heartbeat_period,
            self._seq,
            self.heartbeat_priority,
        )
        nb.enabled = self._heartbeats_enabled
        nb.set_echo(self._last_board_hb_time)
        try:
            nb.attach(fd)  # a tty or a socket, else it refuses
            nb.feed()
            nb.start()
        except (OSError, ValueError) as err:
            self.heartbeat_fallback = why = f"the native heartbeat cannot use this port ({err})"
            if self.native_heartbeat:
                raise DriverError(f"{self.address}: native heartbeats required, but {why}") from None
            log.warning("%s: heartbeats from a Python thread: %s", self.address, why)
            return
        st = nb.stats()
        self._hb_realtime = st["realtime"]
        if self.heartbeat_priority and not st["realtime"] and "realtime" not in _warned:
            _warned.add("realtime")
            log.info(
                "%s: the native heartbeat thread runs at normal priority (SCHED_FIFO %d refused: %s); it is free "
                "of the GIL, but a machine with every core busy can still delay it",
                self.address,
                self.heartbeat_priority,
                st["realtime_error"],
            )
        self.heartbeat_fallback = ""
        self._hb_kind = "native"
        self._native, self._native_port, self._native_fd = nb, port, fd
        self._starved_seen = 0

    def _stop_native(self) -> None:
        nb = self._native
        if nb is None:
            return
        nb.stop()
        nb.detach()
        st = nb.stats()
        base = self._native_base
        for k in ("sent", "bytes", "late", "starved"):
            base[k] += st[k]
        base["gap_max"] = max(base["gap_max"], st["gap_max"])
        self._seq = nb.seq  # the stream goes on at the next open
        self._native, self._native_port, self._native_fd = None, None, -1

    def close(self) -> None:
        """Stop the threads and close the port (idempotent)."""
        self._running = False
        self._stop.set()
        for t in (self._reader, self._beater):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._reader = self._beater = None
        with self._state_lock:
            self._stop_native()  # before the port closes: no write may touch a descriptor reused elsewhere
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as err:  # already gone
                log.debug("closing %s: %s", self.address, err)
        self._connected.clear()
        with self._state_lock:
            for p in self._pending.values():
                p.fail(LinkLostError(f"{self.address}: link closed"))
            self._pending.clear()

    def __enter__(self) -> SerialLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    @property
    def heartbeats_enabled(self) -> bool:
        """False silences the heartbeats at once (a test or the supervisor proving the watchdog);
        a pause on purpose is not counted as a stall."""
        return self._heartbeats_enabled

    @heartbeats_enabled.setter
    def heartbeats_enabled(self, on: bool) -> None:
        self._heartbeats_enabled = bool(on)
        nb = self._native
        if nb is not None:
            nb.enabled = bool(on)

    def feed(self) -> None:
        """This program is alive: keep the heartbeats going for another ``feed_timeout``.

        The link's own Python thread calls it every period unless ``auto_feed=False``; then the
        owner (a control loop) must, or the board's watchdog stops the robot.
        """
        nb = self._native
        if nb is not None:
            nb.feed()
        self._fed_ns = time.monotonic_ns()

    def wait_connected(self, timeout: float) -> bool:
        """Block until the link is up (after a reconnect); False on timeout."""
        return self._connected.wait(timeout)

    # -- observers -----------------------------------------------------------------------
    def add_listener(self, fn: Listener) -> None:
        """``fn(msg, seq, host_rx_ns)`` for every received message except ACK/NACK/HEARTBEAT (reader thread)."""
        self._listeners.append(fn)

    def add_frame_listener(self, fn: Listener) -> None:
        """``fn(msg, seq, host_rx_ns)`` for *every* decoded frame, ACKs and heartbeats too (sniffing, benches)."""
        self._frame_listeners.append(fn)

    def add_state_listener(self, fn: Callable[[LinkEvent], None]) -> None:
        """``fn(LinkEvent)`` when the link comes up, goes down, the board resets or is refused."""
        self._state_listeners.append(fn)

    def _emit_state(self, kind: str, detail: str, hello: Any = None) -> None:
        ev = LinkEvent(kind=kind, detail=detail, host_time_ns=time.monotonic_ns(), hello=hello)
        (log.warning if kind in ("lost", "refused", "reset") else log.info)("link %s: %s", kind, detail)
        for fn in list(self._state_listeners):
            try:
                fn(ev)
            except Exception:
                log.exception("link state listener failed")

    # -- handshake -----------------------------------------------------------------------
    @staticmethod
    def _hello_of(ms: m.MessageSet) -> Any:
        return ms.by_name["HELLO"](
            protocol_version=ms.protocol_version,
            spec_hash=ms.spec_hash,
            board_kind=ms.enums["board_kind"]["pc"],
            board_id=0,
            firmware_version="tunnelbot-pc",
            uptime=0.0,
        )

    def _our_hello(self) -> Any:
        return self._hello_of(self._ms)

    def _describe_hello(self) -> str:
        h = self.hello
        if h is None:
            return "no HELLO"
        kind = getattr(h.board_kind, "name", h.board_kind)
        return f"{kind} board, firmware {h.firmware_version}, spec {h.spec_hash:08x}"

    def _handshake(self, port: serial.SerialBase) -> list[tuple[Any, int]]:
        """Send HELLO until the board's HELLO arrives; returns frames decoded after it."""
        self._decoder = self._fresh_decoder()
        deadline = time.monotonic() + self.handshake_timeout
        next_hello = 0.0
        hello_cls = self._ms.by_name["HELLO"]
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise DeviceTimeoutError(
                    f"{self.address}: no HELLO from the host board within {self.handshake_timeout:g} s "
                    f"(is this the robot's serial port, at {self.baudrate} baud?)"
                )
            if now >= next_hello:
                self._write(port, self._our_hello())
                next_hello = now + min(0.25, self.handshake_timeout / 3)
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError) as err:
                raise LinkLostError(f"{self.address}: read failed during the handshake: {err}") from None
            if not data:
                continue
            rx_ns = time.monotonic_ns()
            frames = self._decoder.feed(data)
            for i, d in enumerate(frames):
                if isinstance(d.msg, hello_cls):
                    try:
                        codec.check_hello(d.msg, local_hash=self._ms.spec_hash, local_version=self._ms.protocol_version)
                    except SpecMismatchError as err:
                        raise type(err)(
                            f"{self.address}: {err}: the PC software and the board firmware were built from "
                            "different protocol specs (update one of them)",
                            pc=err.pc,
                            board=err.board,
                        ) from None
                    if d.seq == 0:  # the board's boot HELLO, not an answer: it booted after our HELLO
                        self._write(port, self._our_hello())  # (the HELLO rule: no motion without one)
                    self._count_lost_while_away(d.msg, d.seq, rx_ns)
                    self.hello = d.msg
                    self._hello_host_ns = rx_ns
                    return [(f.msg, f.seq, rx_ns) for f in frames[i + 1 :]]

    def _count_lost_while_away(self, hello: Any, seq: int, rx_ns: int) -> None:
        """A board that kept running while the link was down kept sending: the frames between the
        last one we saw and its HELLO were lost on the line, and the fresh decoder cannot see that
        gap, so it is counted here. (A board that restarted began a new sequence: nothing to count;
        an outage longer than 65536 frames aliases.)"""
        prev, prev_ns, last = self.hello, self._hello_host_ns, self._last_rx_seq
        if prev is None or last is None:
            return
        if hello.uptime + 0.5 < prev.uptime + (rx_ns - prev_ns) * 1e-9:
            return  # restarted: its own reset detection reports it
        gap = (seq - last - 1) & 0xFFFF
        if gap:
            self._c["seq_gaps_away"] += 1
            self._c["lost_away"] += gap

    def _fresh_decoder(self) -> codec.FrameDecoder:
        old = self._decoder.stats
        for name in old.__slots__ if hasattr(old, "__slots__") else ():
            setattr(self._dec_base, name, getattr(self._dec_base, name) + getattr(old, name))
        return codec.FrameDecoder(self._ms.spec_hash, messages=self._ms)

    # -- sending -------------------------------------------------------------------------
    def _write(self, port: serial.SerialBase, msg: Any) -> int:
        """Frame ``msg`` and write it; returns its sequence number, taken as it is written.

        WHY at the write: a number taken earlier lets another thread's frame (a heartbeat)
        overtake it on the wire, and the board counts a sequence gap that never happened.
        """
        nb = self._native
        if nb is not None and port is self._native_port:
            w = codec.wire(msg)
            if w.link != "serial":
                raise codec.EncodeError(f"{w.name} is a CAN message; use can_encode(msg, slave_id)")
            timeout = port.write_timeout if port.write_timeout is not None else 1.0
            seq, n = nb.write_frame(w.key, codec.encode_payload(msg), self._native_fd, timeout)
        else:
            with self._write_lock:
                # a port the native thread does not write on (the fallback, or a handshake before
                # it attaches): the link's numbers, held by the native Beater while there is one
                seq = nb.next_seq() if nb is not None else self._seq
                frame = codec.encode_frame(msg, seq, spec_hash=self._ms.spec_hash)
                if nb is None:
                    self._seq = (seq + 1) & 0xFFFF
                port.write(frame)
            n = len(frame)
        self._c["frames_tx"] += 1
        self._c["bytes_tx"] += n
        return seq

    def send(self, msg: Any) -> int:
        """Send one message without waiting; returns its sequence number. Raises LinkLostError when down."""
        port = self._port
        if port is None or not self._connected.is_set():
            raise LinkLostError(f"{self.address}: link down ({self.last_error or 'not connected'})")
        try:
            return self._write(port, msg)
        except (serial.SerialException, OSError) as err:
            self._lost(f"write failed: {err}")
            raise LinkLostError(f"{self.address}: write failed: {err}") from None

    def command(
        self,
        msg: Any,
        *,
        timeout: float | None = None,
        retries: int | None = None,
        reply: Callable[[Any], bool] | None = None,
    ) -> Any:
        """Send a command and wait for its ACK (or the ``reply`` message the predicate accepts).

        Retransmits up to ``retries`` times, each with a fresh sequence number, after
        ``timeout`` s without an answer. Returns the ACK (or the reply). Raises
        :class:`CommandRejectedError` on NACK, :class:`DeviceTimeoutError` when every try
        timed out, :class:`LinkLostError` when the link is down and does not come back.
        """
        timeout = self.ack_timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        pending = _Pending(reply)
        seqs: list[int] = []
        if reply is not None:
            with self._state_lock:  # before the first write: the reply can beat the write's return
                self._repliers.append(pending)
        try:
            for attempt in range(retries + 1):
                if not self._connected.is_set() and not self._connected.wait(timeout * (retries + 1 - attempt)):
                    raise LinkLostError(f"{self.address}: link down, {msg.NAME} not sent ({self.last_error})")
                port = self._port
                try:
                    if port is None:
                        raise LinkLostError(f"{self.address}: link down")
                    before = time.monotonic_ns()
                    seq = self._write(port, msg)
                    pending.sent_at = time.monotonic_ns()
                except (serial.SerialException, OSError) as err:
                    self._lost(f"write failed: {err}")
                    continue
                with self._state_lock:
                    self._pending[seq] = pending
                    seqs.append(seq)
                    early = self._unclaimed.pop(seq, None)
                if early is not None and early[1] >= before:  # answered before we got here to wait
                    self._settle(pending, early[0], early[1])
                if pending.event.wait(timeout):
                    break
                if attempt < retries:
                    self._c["retries"] += 1
            else:
                self._c["timeouts"] += 1
                raise DeviceTimeoutError(
                    f"{self.address}: no answer to {msg.NAME} after {retries + 1} tries ({timeout * 1e3:.0f} ms each)"
                )
        finally:
            with self._state_lock:
                for s in seqs:
                    self._pending.pop(s, None)
                if reply is not None:
                    self._repliers.remove(pending)
        if pending.error is not None:
            raise pending.error
        return pending.result

    # -- receiving -----------------------------------------------------------------------
    def _read_loop(self, leftover: list[tuple[Any, int, int]]) -> None:
        for msg, seq, rx in leftover:
            self._dispatch(msg, seq, rx)
        backoff = 0.05
        while self._running:
            port = self._port
            if port is None:
                if not self.reconnect:
                    self._stop.wait(0.05)
                    continue
                if self._try_reconnect():
                    backoff = 0.05
                else:
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, self.reconnect_max_backoff)
                continue
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as err:
                if self._running:
                    self._lost(f"read failed: {err}")
                continue
            if not data:
                continue
            rx_ns = time.monotonic_ns()
            for d in self._decoder.feed(data):
                self._dispatch(d.msg, d.seq, rx_ns)

    def _lost(self, why: str) -> None:
        with self._state_lock:
            if not self._connected.is_set() and self._port is None:
                return
            self._connected.clear()
            port, self._port = self._port, None
            self.last_error = why
            if self._native is not None:
                self._native.detach()  # before the close: the descriptor's number may be reused
                self._native_port, self._native_fd = None, -1
        if port is not None:
            try:
                port.close()
            except Exception as err:
                log.debug("closing %s: %s", self.address, err)
        self._emit_state("lost", f"{self.address}: {why}")

    def _try_reconnect(self) -> bool:
        try:
            port = self._opener(self.address, self.baudrate)
        except DriverError as err:
            self.last_error = str(err)
            return False
        try:
            leftover = self._handshake(port)
        except SpecMismatchError as err:
            port.close()
            self.last_error = str(err)
            self._emit_state("refused", str(err))
            return False
        except DriverError as err:
            port.close()
            self.last_error = str(err)
            return False
        with self._state_lock:
            nb = self._native
            if nb is not None:
                fd, why = _plain_descriptor(port)
                if fd is None:  # a custom opener gave another kind of port: beat from Python from now on
                    self._stop_native()
                    self.heartbeat_fallback, self._hb_kind, self._hb_realtime = why, "python", False
                    log.warning("%s: reconnected, heartbeats from a Python thread from now on: %s", self.address, why)
                else:
                    nb.attach(fd)
                    self._native_port, self._native_fd = port, fd
            self._port = port
            self._c["reconnects"] += 1
            self._connected.set()
        self._send_heartbeat()
        self._emit_state("connected", f"{self.address}: reconnected ({self._describe_hello()})", self.hello)
        for msg, seq, rx in leftover:
            self._dispatch(msg, seq, rx)
        return True

    def _dispatch(self, msg: Any, seq: int, rx_ns: int) -> None:
        self._last_rx_seq = seq
        for fn in self._frame_listeners:
            try:
                fn(msg, seq, rx_ns)
            except Exception:
                log.exception("frame listener failed")
        name = msg.NAME
        if (name == "HELLO" and seq == 0) or (name == "NACK" and msg.code == self._ms.enums["nack_code"]["no_hello"]):
            self._send_hello()  # the board (re)booted and forgot our HELLO: it refuses motion until it has one
        if name == "ACK" or name == "NACK":
            self._c["acks" if name == "ACK" else "nacks"] += 1
            with self._state_lock:
                p = self._pending.get(msg.acked_seq)
                if p is None:  # a command whose write has not returned yet, or nobody waits (send())
                    self._unclaimed[msg.acked_seq] = (msg, rx_ns)
                    if len(self._unclaimed) > 256:
                        del self._unclaimed[next(iter(self._unclaimed))]
            if p is not None:
                self._settle(p, msg, rx_ns)
            return
        if name == "HEARTBEAT":
            self._c["hb_rx"] += 1
            self._last_board_hb_time = msg.sender_time
            nb = self._native
            if nb is not None:
                nb.set_echo(msg.sender_time)
            if msg.echo_time:
                rtt = time.monotonic_ns() // 1000 - msg.echo_time
                if 0 <= rtt < 10_000_000:
                    self._rtts.append(rtt * 1e-6)
            return
        if name == "HELLO":
            self._on_hello(msg, rx_ns)
        with self._state_lock:
            waiting = list(self._repliers)
        for p in waiting:
            try:
                if p.reply(msg):
                    p.ack(msg)
            except Exception:
                log.exception("reply predicate failed")
        for fn in list(self._listeners):
            try:
                fn(msg, seq, rx_ns)
            except Exception:
                log.exception("serial link listener failed")

    def _settle(self, p: _Pending, msg: Any, rx_ns: int) -> None:
        """An ACK or NACK for the command ``p`` waits on."""
        if p.sent_at is not None:
            self._ack_lat.append(max(0, rx_ns - p.sent_at) * 1e-9)
        if msg.NAME == "ACK":
            p.ack(msg)
            return
        code = msg.code
        p.fail(
            CommandRejectedError(
                f"{self.address}: board refused {self._name_of(msg.acked_id)}: {getattr(code, 'name', code).lower()}",
                code,
            )
        )

    def _on_hello(self, hello: Any, rx_ns: int) -> None:
        try:
            codec.check_hello(hello, local_hash=self._ms.spec_hash, local_version=self._ms.protocol_version)
        except SpecMismatchError as err:
            self._emit_state("refused", f"{self.address}: {err}")
            self._lost(f"board now reports another spec: {err}")
            return
        prev, prev_ns = self.hello, self._hello_host_ns
        self.hello, self._hello_host_ns = hello, rx_ns
        if prev is not None:
            expected_uptime = prev.uptime + (rx_ns - prev_ns) * 1e-9
            if hello.uptime + 0.5 < expected_uptime:
                self._c["board_resets"] += 1
                self._emit_state("reset", f"{self.address}: board restarted (uptime {hello.uptime:.3f} s)", hello)

    def _send_hello(self) -> None:
        try:
            self.send(self._our_hello())
        except LinkLostError:
            pass  # the reconnect's handshake sends one

    def _name_of(self, msg_id: int) -> str:
        cls = self._ms.by_id.get(msg_id)
        return cls.NAME if cls is not None else f"message {msg_id:#04x}"

    # -- heartbeats ----------------------------------------------------------------------
    def _heartbeat_loop(self) -> None:
        """Every period: feed the native thread, or (the fallback) beat from here.

        The Python beat times its own gaps, because a PC too busy to run this thread for the
        board's watchdog time stops the robot, and the board alone cannot tell that from a bad
        line; the native thread keeps the same counts where it writes.
        """
        nxt = time.monotonic()
        last_sent: float | None = None
        while not self._stop.is_set():
            nxt += self.heartbeat_period
            delay = nxt - time.monotonic()
            if delay < -self.heartbeat_period:  # fell behind (machine busy): do not burst
                nxt = time.monotonic()
                delay = 0
            if self._stop.wait(max(0.0, delay)):
                return
            nb = self._native
            if nb is not None:
                if self.auto_feed:
                    nb.feed()
                self._report_starving(nb)
                continue
            if self.auto_feed:
                self._fed_ns = time.monotonic_ns()
            fed = (time.monotonic_ns() - self._fed_ns) * 1e-9 <= self.feed_timeout
            if not self._heartbeats_enabled or not self._connected.is_set():
                last_sent = None  # a pause or an outage is not a stall
                continue
            if not fed:
                if last_sent is not None:
                    self._c["hb_starved"] += 1
                    log.warning("%s: heartbeats stopped: not fed for %g s", self.address, self.feed_timeout)
                    last_sent = None
                continue
            if self._send_heartbeat():
                now = time.monotonic()
                if last_sent is not None:
                    gap = now - last_sent
                    self._hb_gap_max = max(self._hb_gap_max or 0.0, gap)
                    if gap > HEARTBEAT_LATE_PERIODS * self.heartbeat_period:
                        self._c["hb_late"] += 1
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

    def _send_heartbeat(self) -> bool:
        hb = self._ms.by_name["HEARTBEAT"]
        try:
            self.send(hb(sender_time=time.monotonic_ns() // 1000, echo_time=self._last_board_hb_time))
        except LinkLostError:
            return False
        return True

    # -- statistics ----------------------------------------------------------------------
    def decoder_stats(self) -> codec.DecoderStats:
        """Decoder counters summed over every connection of this link."""
        cur = self._decoder.stats
        out = codec.DecoderStats()
        for name in cur.__slots__:
            setattr(out, name, getattr(cur, name) + getattr(self._dec_base, name))
        return out

    def stats(self) -> LinkStats:
        d = self.decoder_stats()
        rtts = list(self._rtts)
        lat = list(self._ack_lat)
        c = self._c
        nat = dict(self._native_base)
        nb = self._native
        if nb is not None:
            st = nb.stats()
            for k in ("sent", "bytes", "late", "starved"):
                nat[k] += st[k]
            nat["gap_max"] = max(nat["gap_max"], st["gap_max"])
        gaps = [g for g in (self._hb_gap_max, nat["gap_max"] or None) if g is not None]
        return LinkStats(
            address=self.address,
            connected=self.connected,
            frames_rx=d.frames,
            frames_tx=c["frames_tx"] + nat["sent"],
            bytes_rx=d.bytes,
            bytes_tx=c["bytes_tx"] + nat["bytes"],
            crc_errors=d.crc_errors,
            dropped=d.dropped,
            seq_gaps=d.seq_gaps + c["seq_gaps_away"],
            lost_frames=d.lost_frames + c["lost_away"],
            reconnects=c["reconnects"],
            board_resets=c["board_resets"],
            acks=c["acks"],
            nacks=c["nacks"],
            retries=c["retries"],
            timeouts=c["timeouts"],
            heartbeats_rx=c["hb_rx"],
            heartbeat_gap_max=max(gaps) if gaps else None,
            heartbeats_late=c["hb_late"] + nat["late"],
            heartbeat_thread=self._hb_kind,
            heartbeat_realtime=self._hb_realtime,
            heartbeats_starved=c["hb_starved"] + nat["starved"],
            rtt_last=rtts[-1] if rtts else None,
            rtt_median=statistics.median(rtts) if rtts else None,
            ack_median=statistics.median(lat) if lat else None,
            ack_p99=_percentile(lat, 0.99),
        )

    def heartbeat_diagnostics(self) -> dict[str, Any]:
        """The native thread's own counters (empty for the Python thread): beats sent, lines found
        full, write errors, the largest gap, how late it woke at worst and how long it waited at
        worst for the write lock (to tell the scheduler from a slow writer), SCHED_FIFO granted."""
        nb = self._native
        return dict(nb.stats()) if nb is not None else {}

    def ack_latencies(self) -> list[float]:
        """Every command write -> ACK time kept (s), oldest first."""
        return list(self._ack_lat)


class _Pending:
    __slots__ = ("error", "event", "reply", "result", "sent_at")

    def __init__(self, reply: Callable[[Any], bool] | None) -> None:
        self.event = threading.Event()
        self.reply = reply
        self.result: Any = None
        self.error: BaseException | None = None
        self.sent_at: int | None = None  # monotonic ns after the write returned

    def ack(self, msg: Any) -> None:
        if self.event.is_set():
            return
        if self.reply is not None and msg.NAME == "ACK":
            return  # waiting for the reply message itself; its ACK follows or precedes it
        self.result = msg
        self.event.set()

    def fail(self, err: BaseException) -> None:
        if self.event.is_set():
            return
        self.error = err
        self.event.set()
