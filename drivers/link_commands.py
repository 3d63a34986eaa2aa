"""The serial link's commands in flight: which ACK, NACK or reply answers which command.

``SerialLink.command`` writes a command, tells the book the sequence number it went out
with, and waits on its :class:`Pending`; the reader thread hands every ACK and NACK to
:meth:`CommandBook.answer` and every other message to :meth:`CommandBook.offer`. An answer
can arrive before the write that caused it returns, so answers nobody waits for yet are kept
for a while by sequence number. The tables are guarded by the link's own state lock (passed
in): keeping the book apart adds no lock.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from ..firmware_protocol import messages as m
from .errors import CommandRejectedError, LinkLostError

__all__ = ["CommandBook", "Pending"]

# the link's one logger name, which the command line prints and users filter on
log = logging.getLogger(f"{__package__}.serial_link")

#: answers kept for commands whose write has not returned yet (or that nobody waits for: send())
UNCLAIMED_KEPT = 256


class Pending:
    """One command waiting: set when its ACK (or its reply), or a NACK, or a failure arrives."""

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


class CommandBook:
    """The commands of one link waiting for an answer, and the write -> ACK times measured."""

    def __init__(self, address: str, ms: m.MessageSet, lock: threading.RLock) -> None:
        self.address = address
        self._ms = ms
        self._lock = lock  # the link's state lock
        self._pending: dict[int, Pending] = {}  # by the sequence number a try went out with
        self._unclaimed: dict[int, tuple[Any, int]] = {}  # ACK/NACK by acked seq, not (yet) waited for
        self._repliers: list[Pending] = []  # commands waiting for a reply message (matched by predicate)
        self.ack_latencies: deque[float] = deque(maxlen=20000)  # command write -> ACK receive (s)

    # -- the commanding thread -------------------------------------------------------------
    def expect_reply(self, p: Pending) -> None:
        """``p`` waits for a reply message: called before the first write, as the reply can beat its return."""
        with self._lock:
            self._repliers.append(p)

    def sent(self, seq: int, p: Pending, before_ns: int) -> None:
        """A try of ``p``'s command went out as ``seq``, written after ``before_ns``; an answer that
        came in meanwhile settles it now."""
        with self._lock:
            self._pending[seq] = p
            early = self._unclaimed.pop(seq, None)
        if early is not None and early[1] >= before_ns:  # answered before we got here to wait
            self.settle(p, early[0], early[1])

    def done(self, seqs: list[int], p: Pending) -> None:
        """``p`` stops waiting (answered, timed out or failed); ``seqs``: its tries."""
        with self._lock:
            for s in seqs:
                self._pending.pop(s, None)
            if p.reply is not None:
                self._repliers.remove(p)

    def fail_all(self, why: str) -> None:
        """The link closed: every command still waiting fails with LinkLostError."""
        with self._lock:
            for p in self._pending.values():
                p.fail(LinkLostError(f"{self.address}: {why}"))
            self._pending.clear()

    # -- the reader thread -----------------------------------------------------------------
    def answer(self, msg: Any, rx_ns: int) -> None:
        """An ACK or NACK arrived at host time ``rx_ns``."""
        with self._lock:
            p = self._pending.get(msg.acked_seq)
            if p is None:  # a command whose write has not returned yet, or nobody waits (send())
                self._unclaimed[msg.acked_seq] = (msg, rx_ns)
                if len(self._unclaimed) > UNCLAIMED_KEPT:
                    del self._unclaimed[next(iter(self._unclaimed))]
        if p is not None:
            self.settle(p, msg, rx_ns)

    def offer(self, msg: Any) -> None:
        """Any other message arrived: a command whose reply predicate accepts it is answered."""
        with self._lock:
            waiting = list(self._repliers)
        for p in waiting:
            try:
                if p.reply(msg):
                    p.ack(msg)
            except Exception:
                log.exception("reply predicate failed")

    def settle(self, p: Pending, msg: Any, rx_ns: int) -> None:
        """An ACK or NACK for the command ``p`` waits on."""
        if p.sent_at is not None:
            self.ack_latencies.append(max(0, rx_ns - p.sent_at) * 1e-9)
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

    def _name_of(self, msg_id: int) -> str:
        cls = self._ms.by_id.get(msg_id)
        return cls.NAME if cls is not None else f"message {msg_id:#04x}"
