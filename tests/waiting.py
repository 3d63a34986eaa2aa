"""Waiting in tests: one ``wait_for`` for conditions, and waits measured on the simulation clock.

A fixed ``time.sleep`` is a guess at how long something takes on this machine today; on a loaded
machine the guess is wrong and the test flakes. So a test waits *for* something (``wait_for``),
and a test that wants the robot to have driven for a while waits for the simulation's clock to
move (``run_for``): a twin that is held up by the machine slips its clock, so simulation seconds
are the same work however busy the cores are. Timeouts given with ``clock=sim`` count simulation
seconds too, with a wall-clock backstop so a stalled twin still fails the test instead of hanging it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol, TypeVar

T = TypeVar("T")

#: a wait on the simulation clock gives up after this many wall seconds per simulation second
#: (plus ``BACKSTOP_S``): far beyond any load, short of a hung test run
BACKSTOP_FACTOR = 10.0
BACKSTOP_S = 10.0


class SimClock(Protocol):
    """What a wait needs of a simulation: its clock and whether it still runs."""

    @property
    def time(self) -> float: ...

    @property
    def running(self) -> bool: ...


class WaitTimeout(AssertionError):
    """A wait ran out; the message says what was awaited and for how long."""


def wait_for(
    predicate: Callable[[], T],
    timeout: float,
    what: str | Callable[[], str],
    *,
    clock: SimClock | None = None,
    poll: float = 0.005,  # the longest pause between two looks
) -> T:
    """Poll ``predicate`` until it returns something truthy and return that; fail saying ``what``.

    ``timeout`` is in wall seconds, or in simulation seconds of ``clock`` when one is given (then a
    loaded machine that slows the twin does not shorten the wait). Exceptions from the predicate
    are not swallowed: a wait is for a state, not for an error to go away. ``what`` may be a
    callable, read only when the wait fails (to say the state it was left in).
    """
    start = time.monotonic()
    if clock is None:
        deadline, sim_deadline = start + timeout, None
    else:
        deadline = start + BACKSTOP_FACTOR * timeout + BACKSTOP_S
        sim_deadline = clock.time + timeout
    nap = min(poll, 0.0005)  # short at first: most waits end within a millisecond or two
    while True:
        got = predicate()
        if got:
            return got
        now = time.monotonic()
        failed = None
        if sim_deadline is not None and clock.time >= sim_deadline:
            failed = f"timed out after {timeout:g} s of simulation time"
        elif clock is not None and not clock.running:
            failed = "the simulation stopped"
        elif now >= deadline:
            hint = " (the simulation clock hardly moved)" if clock is not None else ""
            failed = f"timed out after {now - start:.3g} s{hint}"
        if failed:
            raise WaitTimeout(f"{failed} waiting for {what() if callable(what) else what}")
        time.sleep(nap)
        nap = min(poll, 2 * nap)


def run_for(sim: SimClock, seconds: float, what: str = "") -> float:
    """Let a running simulation's clock advance by ``seconds``; returns the simulation time reached.

    The wait a test means by "drive for 0.4 s": simulation seconds, however busy the machine is.
    """
    return run_until(sim, sim.time + seconds, what)


def run_until(sim: SimClock, sim_time: float, what: str = "") -> float:
    """Wait until a running simulation's clock reaches ``sim_time``; fail if it stops or stalls."""
    purpose = f" ({what})" if what else ""
    backstop = time.monotonic() + BACKSTOP_FACTOR * max(0.0, sim_time - sim.time) + BACKSTOP_S
    while sim.time < sim_time:
        if not sim.running:
            raise WaitTimeout(f"the simulation stopped before its clock reached {sim_time:.3f} s{purpose}")
        if time.monotonic() > backstop:
            raise WaitTimeout(f"the simulation clock did not reach {sim_time:.3f} s (at {sim.time:.3f} s){purpose}")
        time.sleep(0.002)
    return sim.time
