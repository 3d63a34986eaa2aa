"""Real-time scheduling for the few threads that must answer on time.

The link's reader (ACKs, telemetry, the board's faults) and the robot's control loop wait for
a core like any thread; with every core busy (a reconstruction beside the drive) the scheduler
holds a normal thread up for tens of milliseconds. SCHED_FIFO runs them as soon as they wake.
They sleep between frames and need microseconds of CPU per wake, so a priority below the
native heartbeat thread's (``link_heartbeat.HEARTBEAT_PRIORITY``) and far below the kernel's
interrupt threads (50) takes nothing from anyone. The OS grants it to root, to CAP_SYS_NICE, or
within an RLIMIT_RTPRIO (``LimitRTPRIO=`` in a systemd unit); elsewhere the thread stays at
normal priority and the caller says so once.
"""

from __future__ import annotations

import logging
import os
import sys

__all__ = [
    "CONTROL_PRIORITY",
    "READER_PRIORITY",
    "SWITCH_INTERVAL",
    "limit_switch_interval",
    "make_this_thread_realtime",
    "priority_problem",
    "run_realtime",
]

log = logging.getLogger(__name__)
_refused: set[str] = set()  # threads already said to run at normal priority (once per name and process)

#: The serial link's reader thread: below the heartbeat thread (10), above the control loop.
READER_PRIORITY = 9
#: The robot's control loop (drive commands, safety checks at 50 Hz).
CONTROL_PRIORITY = 8


def priority_problem(name: str, priority: object) -> str:
    """'' when ``priority`` is 0 or a SCHED_FIFO priority, else the one line that says so."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
        return f"{name} {priority!r}: expected 0 (normal scheduling) or a SCHED_FIFO priority 1..99"
    return ""


def make_this_thread_realtime(priority: int) -> str:
    """Run the calling thread SCHED_FIFO at ``priority`` (1..99); '' when granted, else why not.
    0 asks for nothing and returns ''."""
    if problem := priority_problem("priority", priority):
        raise ValueError(problem)
    if priority == 0:
        return ""
    if not hasattr(os, "sched_setscheduler"):
        return "this OS has no SCHED_FIFO"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: the calling thread on Linux
    except OSError as err:
        return err.strerror or str(err)
    return ""


def run_realtime(priority: int, thread: str) -> bool:
    """:func:`make_this_thread_realtime`, saying once per ``thread`` name when the OS refuses;
    True when the calling thread now runs SCHED_FIFO."""
    why = make_this_thread_realtime(priority)
    if why and thread not in _refused:
        _refused.add(thread)
        log.info("%s runs at normal priority (SCHED_FIFO %d refused: %s)", thread, priority, why)
    return priority > 0 and not why


#: The longest the interpreter lets one thread hold the GIL while another waits for it, with a
#: link open (Python's default is 5 ms): the reader thread, woken at once by SCHED_FIFO, still
#: needs the GIL to stamp and hand over an ACK, and a busy Python thread would hold it that long.
SWITCH_INTERVAL = 0.001


def limit_switch_interval(interval: float = SWITCH_INTERVAL) -> None:
    """Lower ``sys.setswitchinterval`` to ``interval`` (s) if it is longer; never raises it."""
    if sys.getswitchinterval() > interval:
        sys.setswitchinterval(interval)
