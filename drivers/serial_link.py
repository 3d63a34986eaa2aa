"""The PC end of the host-board serial link: handshake, reader thread, heartbeats, ACKs, reconnection.

Opened from an address string: a device path (``/dev/ttyUSB0``, a twin's pty link) or any
pyserial URL (``serial_for_url``: ``loop://``, ``socket://HOST:PORT``, ``rfc2217://...``).

Lifecycle. :meth:`SerialLink.open` opens the port and does the handshake: it sends HELLO
and waits for the board's HELLO, whose protocol version and spec hash are checked with
:func:`codec.check_hello` (a board built from another spec is refused with both hashes in
the message). A reader thread (SCHED_FIFO where allowed: ``realtime``) then decodes and stamps
every frame (``time.monotonic_ns()`` at the read that completed it; board times stay in board
microseconds) and dispatches: ACK/NACK complete :meth:`SerialLink.command` calls, HEARTBEAT
echoes give the round-trip time, everything else goes to the listeners (``add_listener``).

Heartbeats. The board stops the motors ``watchdog_timeout`` (100 ms) after the last HEARTBEAT;
``link_heartbeat`` sends them, from a native thread the GIL cannot stall where the port allows,
and only while Python feeds them (:meth:`SerialLink.feed`). Every frame, heartbeat or not, takes
its sequence number as it is written: one sequence stream, in order on the wire.

Faults. A read or write error (cable pulled: the tty vanishes) marks the link down, tells
the state listeners, and the reader thread reopens the same address with exponential
backoff until it answers a HELLO again (``stats.reconnects``). A HELLO that arrives while
the link is up and whose uptime is behind what the previous boot would show is a board
reset (``stats.board_resets``; state event ``"reset"``). Frames lost on the line are counted
by the decoder (CRC errors, sequence gaps, frames missing by sequence number).

Parts: ``serial_port`` opens the address, ``link_handshake`` the HELLO exchange, ``link_commands``
matches answers, ``link_heartbeat`` the heartbeats, ``link_stats`` counts, ``realtime`` priorities.
"""

from __future__ import annotations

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
from .errors import DeviceTimeoutError, DriverError, LinkLostError
from .link_commands import CommandBook, Pending
from .link_handshake import board_restarted, describe_hello, handshake, pc_hello
from .link_heartbeat import FEED_TIMEOUT, HEARTBEAT_PRIORITY, Heartbeats
from .link_stats import LinkStats, percentile
from .realtime import READER_PRIORITY, limit_switch_interval, priority_problem, run_realtime
from .serial_port import open_serial_port

__all__ = ["LinkEvent", "SerialLink"]

log = logging.getLogger(__name__)

Listener = Callable[[Any, int, int], None]  # (msg, seq, host_rx_ns)


@dataclass(frozen=True, kw_only=True)
class LinkEvent:
    """A change of the link: ``kind`` is ``connected``, ``lost``, ``reset`` or ``refused``."""

    kind: str
    detail: str
    host_time_ns: int
    hello: Any = None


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
        reader_priority: int = READER_PRIORITY,
    ) -> None:
        """``feed_timeout``: heartbeats stop when Python has not fed them for this long (s).
        ``auto_feed``: the link's own Python thread feeds them every period (else call :meth:`feed`).
        ``native_heartbeat``: None uses the native thread where the port allows (else the Python
        thread, with a warning); True requires it (DriverError); False uses the Python thread.
        ``heartbeat_priority``: the native thread's SCHED_FIFO priority where the OS grants it
        (CAP_SYS_NICE or an RLIMIT_RTPRIO, as for audio); 0 for normal scheduling.
        ``reader_priority``: the same for the reader thread, whose ACKs commands wait for."""
        if problem := priority_problem("reader_priority", reader_priority):
            raise DriverError(f"{address}: {problem}")
        self.reader_priority, self.reader_realtime = reader_priority, False
        self._hb = Heartbeats(
            address,
            messages or m.DEFAULT,
            period=heartbeat_period,
            feed_timeout=feed_timeout,
            auto_feed=auto_feed,
            use_native=native_heartbeat,
            priority=heartbeat_priority,
        )
        self.address = address
        self.baudrate = baudrate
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
        self._running = False
        self._connected = threading.Event()
        self._reader: threading.Thread | None = None
        self._beater: threading.Thread | None = None
        self._stop = threading.Event()
        self._commands = CommandBook(address, self._ms, self._state_lock)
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
            seq_gaps_away=0,
            lost_away=0,
        )
        self._rtts: deque[float] = deque(maxlen=2000)
        self.last_error: str = ""

    # -- lifecycle -----------------------------------------------------------------------
    def open(self) -> SerialLink:
        """Open the port and handshake; raises with the address on any failure."""
        if self._running:
            return self
        limit_switch_interval()  # for the reader's ACKs (drivers/realtime.py)
        port = self._opener(self.address, self.baudrate)
        try:
            leftover = self._handshake(port)
        except BaseException:
            port.close()
            raise
        try:
            self._hb.start(port, self._seq, self._last_board_hb_time)
        except BaseException:
            port.close()
            raise
        self._port = port
        self._running = True
        self._stop.clear()
        self._connected.set()
        self._send_heartbeat()  # at once: the board refuses targets until it has heard one
        self._emit_state("connected", f"{self.address}: {describe_hello(self.hello)}")
        self._reader = threading.Thread(target=self._read_loop, args=(leftover,), name="serial-link-rx", daemon=True)
        self._reader.start()
        self._beater = threading.Thread(
            target=self._hb.run,
            args=(self._stop, self._connected, self._send_heartbeat),
            name="serial-link-hb",
            daemon=True,
        )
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
        with self._state_lock:
            seq = self._hb.stop()  # before the port closes: no write may touch a descriptor reused elsewhere
            if seq is not None:
                self._seq = seq  # the stream goes on at the next open
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as err:  # already gone
                log.debug("closing %s: %s", self.address, err)
        self._connected.clear()
        self._commands.fail_all("link closed")

    def __enter__(self) -> SerialLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    @property
    def heartbeat_period(self) -> float:
        """Seconds between two heartbeats."""
        return self._hb.period

    @property
    def feed_timeout(self) -> float:
        """Seconds the heartbeats go on without a :meth:`feed`."""
        return self._hb.feed_timeout

    @property
    def heartbeat_fallback(self) -> str:
        """Why the Python heartbeat thread is in use ('' when the native one is)."""
        return self._hb.fallback

    @property
    def heartbeats_enabled(self) -> bool:
        """False silences the heartbeats at once (a test or the supervisor proving the watchdog);
        a pause on purpose is not counted as a stall."""
        return self._hb.enabled

    @heartbeats_enabled.setter
    def heartbeats_enabled(self, on: bool) -> None:
        self._hb.enabled = on

    def feed(self) -> None:
        """This program is alive: keep the heartbeats going for another ``feed_timeout``.

        The link's own Python thread calls it every period unless ``auto_feed=False``; then the
        owner (a control loop) must, or the board's watchdog stops the robot.
        """
        self._hb.feed()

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
    def _handshake(self, port: serial.SerialBase) -> list[tuple[Any, int, int]]:
        """Send HELLO until the board's HELLO arrives; returns frames decoded after it."""
        self._decoder = self._fresh_decoder()
        hello, seq, rx_ns, rest = handshake(
            port,
            self._decoder,
            lambda msg: self._write(port, msg),
            self._ms,
            address=self.address,
            baudrate=self.baudrate,
            timeout=self.handshake_timeout,
        )
        self._count_lost_while_away(hello, seq, rx_ns)
        self.hello = hello
        self._hello_host_ns = rx_ns
        return [(f.msg, f.seq, rx_ns) for f in rest]

    def _count_lost_while_away(self, hello: Any, seq: int, rx_ns: int) -> None:
        """A board that kept running while the link was down kept sending: the frames between the
        last one we saw and its HELLO were lost on the line, and the fresh decoder cannot see that
        gap, so it is counted here. (A board that restarted began a new sequence: nothing to count;
        an outage longer than 65536 frames aliases.)"""
        prev, prev_ns, last = self.hello, self._hello_host_ns, self._last_rx_seq
        if prev is None or last is None:
            return
        if board_restarted(prev, prev_ns, hello, rx_ns):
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
        hb = self._hb
        nb = hb.beater
        if nb is not None and port is hb.port:
            w = codec.wire(msg)
            if w.link != "serial":
                raise codec.EncodeError(f"{w.name} is a CAN message; use can_encode(msg, slave_id)")
            timeout = port.write_timeout if port.write_timeout is not None else 1.0
            seq, n = nb.write_frame(w.key, codec.encode_payload(msg), hb.fd, timeout)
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
        book = self._commands
        pending = Pending(reply)
        seqs: list[int] = []
        if reply is not None:
            book.expect_reply(pending)  # before the first write: the reply can beat the write's return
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
                seqs.append(seq)
                book.sent(seq, pending, before)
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
            book.done(seqs, pending)
        if pending.error is not None:
            raise pending.error
        return pending.result

    # -- receiving -----------------------------------------------------------------------
    def _read_loop(self, leftover: list[tuple[Any, int, int]]) -> None:
        self.reader_realtime = run_realtime(self.reader_priority, "the serial link's reader thread")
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
            self._hb.detach()  # before the close: the descriptor's number may be reused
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
            next_seq = self._hb.reattach(port)
            if next_seq is not None:  # the native thread stopped: the link numbers the frames again
                self._seq = next_seq
            self._port = port
            self._c["reconnects"] += 1
            self._connected.set()
        self._send_heartbeat()
        self._emit_state("connected", f"{self.address}: reconnected ({describe_hello(self.hello)})", self.hello)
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
            self._commands.answer(msg, rx_ns)
            return
        if name == "HEARTBEAT":
            self._c["hb_rx"] += 1
            self._last_board_hb_time = msg.sender_time
            nb = self._hb.beater
            if nb is not None:
                nb.set_echo(msg.sender_time)
            if msg.echo_time:
                rtt = time.monotonic_ns() // 1000 - msg.echo_time
                if 0 <= rtt < 10_000_000:
                    self._rtts.append(rtt * 1e-6)
            return
        if name == "HELLO":
            self._on_hello(msg, rx_ns)
        self._commands.offer(msg)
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
        if prev is not None and board_restarted(prev, prev_ns, hello, rx_ns):
            self._c["board_resets"] += 1
            self._emit_state("reset", f"{self.address}: board restarted (uptime {hello.uptime:.3f} s)", hello)

    def _send_hello(self) -> None:
        try:
            self.send(pc_hello(self._ms))
        except LinkLostError:
            pass  # the reconnect's handshake sends one

    # -- heartbeats ----------------------------------------------------------------------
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
        lat = list(self._commands.ack_latencies)
        c, hb = self._c, self._hb
        beats = hb.counts()
        return LinkStats(
            address=self.address,
            connected=self.connected,
            frames_rx=d.frames,
            frames_tx=c["frames_tx"] + beats.native_frames,
            bytes_rx=d.bytes,
            bytes_tx=c["bytes_tx"] + beats.native_bytes,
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
            heartbeat_gap_max=beats.gap_max,
            heartbeats_late=beats.late,
            heartbeat_thread=hb.kind,
            heartbeat_realtime=hb.realtime,
            reader_realtime=self.reader_realtime,
            heartbeats_starved=beats.starved,
            rtt_last=rtts[-1] if rtts else None,
            rtt_median=statistics.median(rtts) if rtts else None,
            ack_median=statistics.median(lat) if lat else None,
            ack_p99=percentile(lat, 0.99),
        )

    def heartbeat_diagnostics(self) -> dict[str, Any]:
        """The native thread's own counters (empty for the Python thread), as link_heartbeat says."""
        return self._hb.diagnostics()

    def ack_latencies(self) -> list[float]:
        """Every command write -> ACK time kept (s), oldest first."""
        return list(self._commands.ack_latencies)
