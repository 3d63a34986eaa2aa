"""The PC end of the host-board serial link: handshake, reader thread, heartbeats, ACKs, reconnection.

Opened from an address string: a device path (``/dev/ttyUSB0``, a twin's pty link) or any
pyserial URL (``serial_for_url``: ``loop://``, ``socket://HOST:PORT``, ``rfc2217://...``).

Lifecycle. :meth:`SerialLink.open` opens the port and does the handshake: it sends HELLO
and waits for the board's HELLO, whose protocol version and spec hash are checked with
:func:`codec.check_hello` (a board built from another spec is refused with both hashes in
the message). A reader thread then decodes every frame, answers nothing, and dispatches:
ACK/NACK complete :meth:`SerialLink.command` calls, HEARTBEAT echoes give the round-trip
time, everything else goes to the listeners (``add_listener``). A heartbeat thread sends
HEARTBEAT every ``heartbeat_period`` so the board's watchdog stays quiet.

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

__all__ = ["CommandRejectedError", "LinkEvent", "LinkStats", "SerialLink", "open_serial_port"]

log = logging.getLogger(__name__)

#: a heartbeat sent more than this many periods after the previous one counts as late (LinkStats)
HEARTBEAT_LATE_PERIODS = 3.0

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
    rtt_last: float | None  # heartbeat echo age: round trip + up to one PC heartbeat period of waiting
    rtt_median: float | None
    ack_median: float | None  # command write -> ACK receive
    ack_p99: float | None

    def summary(self) -> str:
        def ms(x: float | None) -> str:
            return "-" if x is None else f"{x * 1e3:.2f} ms"

        return (
            f"{'up' if self.connected else 'DOWN'} rx {self.frames_rx} tx {self.frames_tx} "
            f"crc {self.crc_errors} dropped {self.dropped} gaps {self.seq_gaps} lost {self.lost_frames} "
            f"reconnects {self.reconnects} resets {self.board_resets} retries {self.retries} "
            f"timeouts {self.timeouts} rtt {ms(self.rtt_median)} ack {ms(self.ack_median)}/p99 {ms(self.ack_p99)} "
            f"heartbeat gap max {ms(self.heartbeat_gap_max)} late {self.heartbeats_late}"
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


class SerialLink:
    """One serial connection to the host board; a context manager that owns two threads."""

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
    ) -> None:
        self.address = address
        self.baudrate = baudrate
        self.heartbeat_period = heartbeat_period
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
        self.heartbeats_enabled = True  # a test or the supervisor can silence them to prove the watchdog
        self._hb_gap_max: float | None = None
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

    def close(self) -> None:
        """Stop the threads and close the port (idempotent)."""
        self._running = False
        self._stop.set()
        for t in (self._reader, self._beater):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._reader = self._beater = None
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
    def _our_hello(self) -> Any:
        return self._ms.by_name["HELLO"](
            protocol_version=self._ms.protocol_version,
            spec_hash=self._ms.spec_hash,
            board_kind=self._ms.enums["board_kind"]["pc"],
            board_id=0,
            firmware_version="tunnelbot-pc",
            uptime=0.0,
        )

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
    def _next_seq(self) -> int:
        with self._write_lock:
            s = self._seq
            self._seq = (s + 1) & 0xFFFF
            return s

    def _write(self, port: serial.SerialBase, msg: Any, seq: int | None = None) -> int:
        if seq is None:
            seq = self._next_seq()
        frame = codec.encode_frame(msg, seq, spec_hash=self._ms.spec_hash)
        with self._write_lock:
            port.write(frame)
        self._c["frames_tx"] += 1
        self._c["bytes_tx"] += len(frame)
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
        try:
            for attempt in range(retries + 1):
                if not self._connected.is_set() and not self._connected.wait(timeout * (retries + 1 - attempt)):
                    raise LinkLostError(f"{self.address}: link down, {msg.NAME} not sent ({self.last_error})")
                with self._state_lock:
                    seq = self._next_seq()
                    self._pending[seq] = pending
                    seqs.append(seq)
                port = self._port
                try:
                    if port is None:
                        raise LinkLostError(f"{self.address}: link down")
                    self._write(port, msg, seq)
                    pending.sent_at = time.monotonic_ns()
                except (serial.SerialException, OSError) as err:
                    self._lost(f"write failed: {err}")
                    continue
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
            with self._state_lock:
                p = self._pending.get(msg.acked_seq)
            if name == "ACK":
                self._c["acks"] += 1
            else:
                self._c["nacks"] += 1
            if p is not None:
                if p.sent_at is not None:
                    self._ack_lat.append(max(0, rx_ns - p.sent_at) * 1e-9)
                if name == "ACK":
                    p.ack(msg)
                else:
                    code = msg.code
                    p.fail(
                        CommandRejectedError(
                            f"{self.address}: board refused {self._name_of(msg.acked_id)}: "
                            f"{getattr(code, 'name', code).lower()}",
                            code,
                        )
                    )
            return
        if name == "HEARTBEAT":
            self._c["hb_rx"] += 1
            self._last_board_hb_time = msg.sender_time
            if msg.echo_time:
                rtt = time.monotonic_ns() // 1000 - msg.echo_time
                if 0 <= rtt < 10_000_000:
                    self._rtts.append(rtt * 1e-6)
            return
        if name == "HELLO":
            self._on_hello(msg, rx_ns)
        with self._state_lock:
            waiting = [p for p in self._pending.values() if p.reply is not None]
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
        """Beat every period; time the gaps, because a PC too busy to run this thread for the board's
        watchdog time stops the robot, and the board alone cannot tell that from a bad line."""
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
            if not self.heartbeats_enabled or not self._connected.is_set():
                last_sent = None  # a pause or an outage is not a stall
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
        return LinkStats(
            address=self.address,
            connected=self.connected,
            frames_rx=d.frames,
            frames_tx=c["frames_tx"],
            bytes_rx=d.bytes,
            bytes_tx=c["bytes_tx"],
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
            heartbeat_gap_max=self._hb_gap_max,
            heartbeats_late=c["hb_late"],
            rtt_last=rtts[-1] if rtts else None,
            rtt_median=statistics.median(rtts) if rtts else None,
            ack_median=statistics.median(lat) if lat else None,
            ack_p99=_percentile(lat, 0.99),
        )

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
