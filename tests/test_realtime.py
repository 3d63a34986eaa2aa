"""drivers/realtime.py: the threads that must answer on time ask for SCHED_FIFO, and say when refused."""

from __future__ import annotations

import logging
import os
import sys
import threading

import pytest
from tunnelbot.drivers import realtime


def _in_a_thread(fn):
    out: list = []
    t = threading.Thread(target=lambda: out.append((fn(), os.sched_getscheduler(0))))
    t.start()
    t.join()
    return out[0]


def _granted() -> bool:
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return os.geteuid() == 0 or soft >= 3


def test_a_thread_asks_for_fifo_and_gets_it_where_the_os_grants_it(caplog):
    caplog.set_level(logging.INFO, "tunnelbot.drivers.realtime")
    granted, policy = _in_a_thread(lambda: realtime.run_realtime(3, "the test's thread"))
    assert granted == _granted()
    assert policy == (os.SCHED_FIFO if granted else os.SCHED_OTHER)
    assert ("normal priority" in caplog.text) == (not granted)
    # the asking thread only: this one is as it was
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_priority_zero_asks_for_nothing():
    granted, policy = _in_a_thread(lambda: realtime.run_realtime(0, "zero"))
    assert (granted, policy) == (False, os.SCHED_OTHER)


@pytest.mark.parametrize("bad", [-1, 100, 2.5, True, "9", None])
def test_a_priority_outside_0_99_is_refused_with_its_name(bad):
    assert "reader_priority" in realtime.priority_problem("reader_priority", bad)
    with pytest.raises(ValueError, match=r"1\.\.99"):
        realtime.make_this_thread_realtime(bad)


def test_a_bad_reader_priority_is_refused_before_any_port_opens():
    from tunnelbot.drivers.errors import DriverError
    from tunnelbot.drivers.serial_link import SerialLink

    with pytest.raises(DriverError, match=r"/dev/ttyX: reader_priority -3: expected 0"):
        SerialLink("/dev/ttyX", reader_priority=-3)


def test_the_switch_interval_is_lowered_never_raised():
    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.005)
        realtime.limit_switch_interval(0.001)
        assert sys.getswitchinterval() == pytest.approx(0.001)
        sys.setswitchinterval(0.0005)
        realtime.limit_switch_interval(0.001)
        assert sys.getswitchinterval() == pytest.approx(0.0005)
    finally:
        sys.setswitchinterval(before)
