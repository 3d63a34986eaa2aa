"""A pseudo-terminal that stands in for the host board's USB-serial cable.

The driver opens the slave side by path, exactly as it would open ``/dev/ttyUSB0``; pyserial
sets it up like any tty. Three things make it behave like a serial line rather than a pipe:

* **Line rate.** A pty delivers bytes instantly, so output is paced: a frame occupies the
  line for ``10 · len / baudrate`` seconds (8N1 = 10 bits a byte) after the previous one, and
  reaches the reader when its last byte would have. Optional fixed ``latency`` (a USB-serial
  adapter's polling interval) is added per frame. The board's transmit buffer is bounded:
  frames that do not fit are dropped and counted, as firmware ring buffers do.
* **A stable path.** :attr:`path` is a symlink (like ``/dev/serial/by-id/...``) to the current
  ``/dev/pts/N``, so the device can disappear and come back. It lives in a run directory named
  after this process (:mod:`.rundir`): a port killed before it could remove its link leaves a
  directory the next port sweeps away, and any other simulation's link that still points at
  the ``/dev/pts/N`` this port was given is removed when the port takes it, so a stale path says
  "no such file" instead of opening the wrong simulation.
* **Hang-up and reappearance.** :meth:`hangup` closes the master: the tty vanishes, the
  driver's reads fail as with a pulled cable. :meth:`replug` (or the ``duration`` given to
  :meth:`hangup`) creates a new pty and points the symlink at it.

Byte-level faults plug in through ``tx_hook`` (board → PC: returns the mangled bytes and an
extra delay) and ``rx_hook`` (PC → board).

**Receiving.** The port's thread blocks in ``select`` on the master, so bytes from the PC are
read the moment they arrive. With ``on_receive`` set (the board's UART interrupt) each chunk is
handed to it at once, on the port's thread, after ``rx_hook``; without it chunks queue for
:meth:`read` (a board that polls its UART from its main loop, e.g. a hand-stepped simulation).
"""

from __future__ import annotations

import collections
import errno
import logging
import os
import pty
import select
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .errors import SimError
from .rundir import PREFIX, RunDir

__all__ = ["PtyPort", "PtyStats"]

log = logging.getLogger(__name__)

TxHook = Callable[[bytes], tuple[bytes, float]]
RxHook = Callable[[bytes], bytes]
RxHandler = Callable[[float, bytes], None]


@dataclass
class PtyStats:
    """Counters a test or bench can read (plain ints, updated by the port's thread)."""

    tx_frames: int = 0
    tx_bytes: int = 0
    tx_dropped_frames: int = 0  # board transmit buffer full, peer not reading, or hung up
    rx_bytes: int = 0
    hangups: int = 0


class PtyPort:
    """One pty pair, paced to ``baudrate``; thread-safe :meth:`write`, :meth:`read`."""

    def __init__(
        self,
        *,
        baudrate: int = 1_000_000,
        latency: float = 0.0,
        name: str = "ttyTB0",
        link_dir: str | os.PathLike[str] | None = None,
        tx_buffer: int = 16384,
        tx_hook: TxHook | None = None,
        rx_hook: RxHook | None = None,
        on_receive: RxHandler | None = None,
    ) -> None:
        if baudrate <= 0:
            raise SimError(f"serial baudrate: expected a positive bit rate, found {baudrate!r}")
        if latency < 0:
            raise SimError(f"serial latency: expected >= 0 s, found {latency!r}")
        self.baudrate = baudrate
        self.latency = latency
        self.byte_time = 10.0 / baudrate  # 8N1
        self.tx_buffer = tx_buffer
        self.tx_hook = tx_hook
        self.rx_hook = rx_hook
        #: called as ``on_receive(time.monotonic(), bytes)`` on the port's thread for every chunk
        #: received (after ``rx_hook``); None: chunks queue for :meth:`read`
        self.on_receive = on_receive
        self._run_dir = RunDir() if link_dir is None else None
        self._dir = Path(link_dir) if link_dir is not None else self._run_dir.path
        self._link = self._dir / name
        self.stats = PtyStats()
        self._lock = threading.Lock()
        self._tx: collections.deque[tuple[float, bytes]] = collections.deque()  # (due monotonic, bytes)
        self._tx_pending = 0
        self._line_free = 0.0
        self._last_due = 0.0
        self._rx: collections.deque[tuple[float, bytes]] = collections.deque()
        self._master: int | None = None
        self._poller: select.poll | None = None
        self._device: str | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._running = False
        self._thread: threading.Thread | None = None
        self._replug_at: float | None = None

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> PtyPort:
        """Create the pty and start pacing output."""
        if self._running:
            return self
        self._plug()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="sim-pty", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread, close the pty and remove the symlink."""
        self._running = False
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._unplug()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1
        if self._run_dir is not None:
            self._run_dir.close()

    def __enter__(self) -> PtyPort:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the public face -----------------------------------------------------------------
    @property
    def path(self) -> str:
        """The stable path a driver opens (a symlink to the current ``/dev/pts/N``)."""
        return str(self._link)

    @property
    def device(self) -> str | None:
        """The current ``/dev/pts/N``, or ``None`` while hung up."""
        return self._device

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def write(self, data: bytes) -> bool:
        """Queue ``data`` (one frame) for paced output; ``False`` if it was dropped."""
        extra = 0.0
        if self.tx_hook is not None:
            data, extra = self.tx_hook(data)
        now = time.monotonic()
        with self._lock:
            if self._master is None or self._tx_pending + len(data) > self.tx_buffer:
                self.stats.tx_dropped_frames += 1
                return False
            if not data:
                return True
            # The board's UART sends after the previous frame; the adapter adds its latency
            # (and a spike's extra); a late frame holds up everything behind it (FIFO).
            uart_done = max(now, self._line_free) + len(data) * self.byte_time
            self._line_free = uart_done
            due = max(uart_done + self.latency + extra, self._last_due)
            self._last_due = due
            self._tx.append((due, data))
            self._tx_pending += len(data)
        self._wake()
        return True

    def read(self) -> list[tuple[float, bytes]]:
        """Everything received since the last call, as ``(time.monotonic(), bytes)`` chunks."""
        with self._lock:
            out = list(self._rx)
            self._rx.clear()
        return out

    def io_pending(self) -> bool:
        """True when the port's thread has work waiting: PC bytes unread, or a frame due on the line.

        A simulation thread calls this between physics steps and, when True, yields the
        interpreter for a moment, so the port's thread (the board's UART interrupt) is not
        held off by the Python GIL for a whole switch interval (5 ms) behind the physics.
        """
        with self._lock:
            due = self._tx[0][0] if self._tx else None
        if due is not None and due <= time.monotonic():
            return True
        return self.rx_pending()

    def rx_pending(self) -> bool:
        """True when the PC has sent bytes the port's thread has not read yet."""
        with self._lock:
            poller = self._poller
        if poller is None:
            return False
        try:
            return any(ev & select.POLLIN for _, ev in poller.poll(0))  # POLLHUP alone: no PC has the tty open
        except (OSError, ValueError):
            return False

    def hangup(self, duration: float | None = None) -> None:
        """Pull the cable: the tty disappears; it comes back after ``duration`` s (never if ``None``)."""
        with self._lock:
            self._replug_at = None if duration is None else time.monotonic() + duration
        self._unplug()
        self.stats.hangups += 1
        self._wake()

    def replug(self) -> None:
        """Plug the cable back in: a fresh pty behind the same :attr:`path`."""
        with self._lock:
            self._replug_at = None
        if self._master is None:
            self._plug()
        self._wake()

    # -- internals -----------------------------------------------------------------------
    def _plug(self) -> None:
        try:
            master, slave = pty.openpty()
        except OSError as err:
            raise SimError(f"serial twin: could not create a pseudo-terminal: {err}") from None
        device = os.ttyname(slave)
        tty.setraw(slave)  # no echo, no CR/LF translation; survives until the master closes
        os.close(slave)
        os.set_blocking(master, False)
        tmp = self._link.with_name(self._link.name + ".new")
        try:
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(device)
            tmp.replace(self._link)
        except OSError as err:
            os.close(master)
            raise SimError(f"serial twin: could not create the device link {self._link}: {err}") from None
        _unlink_stale_links(device, keep=self._link)
        poller = select.poll()
        poller.register(master, select.POLLIN)
        with self._lock:
            self._master = master
            self._poller = poller
            self._device = device
            self._line_free = 0.0
            self._last_due = 0.0
        log.info("serial twin on %s -> %s", self._link, device)

    def _unplug(self) -> None:
        with self._lock:
            master, self._master, self._device = self._master, None, None
            self._poller = None
            self.stats.tx_dropped_frames += len(self._tx)
            self._tx.clear()
            self._tx_pending = 0
        try:
            self._link.unlink(missing_ok=True)
        except OSError:
            pass
        if master is not None:
            try:
                os.close(master)
            except OSError:
                pass

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"\x01")
        except (BlockingIOError, OSError):
            pass

    def _run(self) -> None:
        peerless = False  # no process has the slave side open: the master reports HUP continuously
        while self._running:
            now = time.monotonic()
            with self._lock:
                master = self._master
                replug_at = self._replug_at
                next_due = self._tx[0][0] if self._tx else None
            if master is None:
                if replug_at is not None and now >= replug_at:
                    try:
                        self.replug()
                    except SimError as err:
                        log.error("%s", err)
                        time.sleep(0.1)
                    continue
                timeout = 0.05 if replug_at is None else max(0.0, min(0.05, replug_at - now))
                self._wait([self._wake_r], timeout)
                continue
            self._flush_due(master, now)
            timeout = 0.05 if next_due is None else max(0.0, next_due - time.monotonic())
            if peerless:
                timeout = min(timeout, 0.01)
            readable = self._wait([master, self._wake_r] if not peerless else [self._wake_r], timeout)
            if peerless or master in readable:
                peerless = self._read_from(master)

    def _wait(self, fds: list[int], timeout: float) -> list[int]:
        try:
            readable, _, _ = select.select(fds, [], [], timeout)
        except (OSError, ValueError):
            return []
        if self._wake_r in readable:
            try:
                while os.read(self._wake_r, 512):
                    pass
            except (BlockingIOError, OSError):
                pass
        return readable

    def _read_from(self, master: int) -> bool:
        """Read what the PC sent; returns True when nobody has the slave side open."""
        try:
            data = os.read(master, 4096)
        except BlockingIOError:
            return False
        except OSError as err:
            if err.errno == errno.EIO:  # slave side closed (or never opened)
                return True
            return False
        if not data:
            return True
        if self.rx_hook is not None:
            data = self.rx_hook(data)
        now = time.monotonic()
        handler = self.on_receive
        with self._lock:
            self.stats.rx_bytes += len(data)
            if data and handler is None:
                self._rx.append((now, data))
        if data and handler is not None:
            try:
                handler(now, data)
            except Exception:  # a board bug must not take the cable down with it
                log.exception("serial twin: receive handler failed")
        return False

    def _flush_due(self, master: int, now: float) -> None:
        while True:
            with self._lock:
                if not self._tx or self._tx[0][0] > now or self._master != master:
                    return
                _, data = self._tx.popleft()
                self._tx_pending -= len(data)
            try:
                n = os.write(master, data)
            except (BlockingIOError, OSError):
                n = -1  # the PC is not reading (pty buffer full): the bytes fall on the floor
            if n == len(data):
                self.stats.tx_frames += 1
                self.stats.tx_bytes += n
            else:
                self.stats.tx_dropped_frames += 1


def _unlink_stale_links(device: str, *, keep: Path) -> None:
    """Remove other simulations' links to ``device``: it is this port's now, so any other link to it is stale.

    Covers what :func:`.rundir.remove_stale` cannot: run directories of older versions (no pid
    in the name) and of processes whose death cannot be told.
    """
    root = Path(tempfile.gettempdir())
    try:
        dirs = [e.path for e in os.scandir(root) if e.name.startswith(PREFIX) and e.is_dir(follow_symlinks=False)]
    except OSError:
        return
    for d in dirs:
        try:
            entries = list(os.scandir(d))
        except OSError:
            continue
        for e in entries:
            path = Path(e.path)
            if path == keep or not e.is_symlink():
                continue
            try:
                if os.readlink(path) == device:
                    path.unlink()
                    log.info("removed a stale link to %s: %s", device, path)
            except OSError:
                pass
