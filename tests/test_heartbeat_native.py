"""The serial link's native heartbeat thread (drivers/_heartbeat.c) and its Python fallback.

What must hold: the extension is built from the generated C of the spec in the tree; a held
GIL does not stop the heartbeats (and does stop the Python thread's, so the test can see a
stall); heartbeats stop when Python stops feeding them, so the board still stops a hung
program; close() ends the thread; Python's frames and the heartbeats are one sequence stream,
in order on the wire; ports without a plain descriptor fall back with one warning.

The GIL is held deterministically: a ``ctypes.PyDLL`` call keeps it for the whole C call
(``usleep``). Where the board must judge the gap, the twins run in a process of their own
(``tunnelbot sim``), as a real board does: a twin in this process would stall with us. The
twin's own watchdog, on its simulation clock, is the gap meter: set to 50 ms, a stop means a
heartbeat gap over 50 ms at the board's end of the line.
"""

from __future__ import annotations

import ctypes
import json
import logging
import math
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from cobs import cobs
from conftest import start_sim
from hypothesis import given, settings
from hypothesis import strategies as st
from test_host_board import board_for
from test_serial_link import Peer, targets
from tunnelbot.drivers import link_heartbeat, serial_link
from tunnelbot.drivers.errors import DriverError
from tunnelbot.drivers.host_board import HostBoard
from tunnelbot.drivers.serial_link import SerialLink
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.robot.config import load_config
from waiting import wait_for

native = link_heartbeat._native
GENERATED = Path(codec.__file__).parent / "generated"
CFG = load_config()


def hold_gil(seconds: float) -> None:
    """Keep the GIL for ``seconds``: a PyDLL function is called without releasing it."""
    ctypes.PyDLL(None).usleep(int(seconds * 1e6))


def native_tids() -> list[int]:
    """Threads of this process named by the extension (pthread_setname_np)."""
    tids = []
    for task in Path("/proc/self/task").iterdir():
        try:
            if (task / "comm").read_text().strip() == "tb-heartbeat":
                tids.append(int(task.name))
        except OSError:  # the thread ended while we looked
            pass
    return tids


def native_threads() -> int:
    return len(native_tids())


# -- the build ---------------------------------------------------------------------------------
def test_the_extension_is_built_from_the_generated_spec_in_the_tree():
    assert native is not None, link_heartbeat._NATIVE_MISSING  # pip install -e . builds it (scripts/install.sh)
    header = (GENERATED / "tunnelbot_protocol.h").read_text()
    assert f"#define TB_SPEC_HASH 0x{native.SPEC_HASH:08x}UL" in header
    assert native.SPEC_HASH == m.SPEC_HASH and native.PROTOCOL_VERSION == m.PROTOCOL_VERSION
    assert link_heartbeat._native_problem(m.DEFAULT) == ""


def test_the_native_framer_reproduces_every_generated_test_vector():
    vectors = json.loads((GENERATED / "test_vectors.json").read_text())["serial"]
    assert vectors
    for v in vectors:
        frame = bytes.fromhex(v["frame"])
        payload = cobs.decode(frame[1:-1])[5:-4]
        assert native.encode_frame(v["msg_id"], v["seq"], payload) == frame, v["message"]


@settings(max_examples=200, deadline=None)
@given(
    seq=st.integers(0, 0xFFFF),
    sender=st.integers(0, 2**64 - 1),
    echo=st.integers(0, 2**64 - 1),
)
def test_native_heartbeat_frames_equal_the_python_codec(seq, sender, echo):
    hb = m.Heartbeat(sender_time=sender, echo_time=echo)
    assert native.encode_frame(hb.MSG_ID, seq, codec.encode_payload(hb)) == codec.encode_frame(hb, seq)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1.0, 0.0, 1e9])
def test_nonsense_timings_are_refused_in_one_line(bad):
    with pytest.raises(DriverError, match="feed_timeout") as e:
        SerialLink("/dev/null", feed_timeout=bad)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="period"):
        native.Beater(bad, 1.0, 0.06)
    with pytest.raises(DriverError, match="two heartbeat periods"):
        SerialLink("/dev/null", heartbeat_period=0.02, feed_timeout=0.03)


# -- against the twins in their own process: the board judges the gap -------------------------
def as_hardware(pid: int) -> None:
    """Run the twin's threads SCHED_FIFO where allowed: a real board has a CPU of its own, and a
    busy machine that delays the twin's reader would read as gaps the PC never left."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            os.sched_setscheduler(int(task.name), os.SCHED_FIFO, os.sched_param(5))
        except (PermissionError, ProcessLookupError):
            pass


@pytest.fixture
def twin(tmp_path):
    proc, info = start_sim("--seed", "3", "--ground-truth", str(tmp_path / "sim.gt.csv"))
    as_hardware(proc.pid)
    try:
        yield info
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def open_board(address: str, **link) -> HostBoard:
    return board_for(SimpleNamespace(serial_port=address), heartbeat_period=CFG.limits.heartbeat_period, **link).open()


def watchdog_stops(board: HostBoard, since: int = 0) -> int:
    return sum(1 for f in board.faults[since:] if f.code == m.FaultCode.WATCHDOG_STOP)


@pytest.mark.hil
@pytest.mark.parametrize("use_native", [True, False], ids=["native", "python-thread"])
def test_a_gil_held_for_300_ms_does_not_stop_the_native_heartbeats(twin, use_native):
    """The native thread keeps every gap at the board under 50 ms while this process holds the GIL
    for 300 ms; the Python thread cannot, and the same board stops (the test sees a stall)."""
    board = open_board(twin["serial"], native_heartbeat=use_native)
    try:
        assert board.link.stats().heartbeat_thread == ("native" if use_native else "python")
        board.set_tracks(0.2, 0.2, wait=True)  # the watchdog guards motion: arm it
        wait_for(
            lambda: board.latest is not None and board.latest.motors_enabled, 3.0, "telemetry with the motors enabled"
        )
        assert board.set_param("watchdog_timeout", 0.05) == pytest.approx(0.05)
        board.set_tracks(0.2, 0.2, wait=True)
        time.sleep(0.1)
        mark, gaps_before = len(board.faults), board.link.stats().heartbeats_late
        hold_gil(0.3)
        time.sleep(0.3)  # the reader catches up with what the board said meanwhile
        stopped = watchdog_stops(board, mark) > 0 or board.latest.watchdog_stop
        board.set_param("watchdog_timeout", CFG.limits.watchdog_timeout)
        s = board.link.stats()
        if use_native:
            assert not stopped, f"the board's 50 ms watchdog fired: {board.faults[mark:]}"
            assert s.heartbeat_gap_max < 0.05 and s.heartbeats_late == gaps_before == 0
            assert s.heartbeats_starved == 0
        else:
            assert stopped  # a 300 ms gap at the board
            assert s.heartbeat_gap_max >= 0.25
        board.stop_motors(wait=True)
    finally:
        board.close()


@pytest.mark.hil
def test_a_program_that_stops_feeding_is_stopped_by_the_boards_watchdog(twin):
    """A process frozen (the GIL held) for longer than feed_timeout is a hung PC: the native
    thread stops beating and the board's watchdog (100 ms) stops the motors; fed again, the
    heartbeats resume, and the stop is counted and the gap measured."""
    board = open_board(twin["serial"], feed_timeout=0.3)
    try:
        board.set_tracks(0.2, 0.2, wait=True)
        wait_for(
            lambda: board.latest is not None and board.latest.motors_enabled, 3.0, "telemetry with the motors enabled"
        )
        mark = len(board.faults)
        hold_gil(0.8)
        wait_for(lambda: watchdog_stops(board, mark) == 1, 3.0, "the board's watchdog stop")
        s = board.link.stats()
        assert s.heartbeats_starved == 1
        # beats resumed: the gap is known (the hold less the feed timeout), and told apart from the thread's own
        wait_for(
            lambda: (board.link.stats().heartbeat_gap_max or 0) >= 0.3,
            3.0,
            "the link to measure the 0.3 s heartbeat gap",
        )
        assert board.link.heartbeat_diagnostics()["fed_gap_max"] < 0.3
        board.set_tracks(0.0, 0.0, wait=True)  # heartbeats alive again: the board takes targets
        wait_for(lambda: not board.latest.watchdog_stop, 3.0, "the watchdog stop to clear")
    finally:
        board.close()


# -- against the pty peer in this process ------------------------------------------------------
def heartbeats(peer: Peer) -> int:
    return sum(1 for x in list(peer.received) if x.NAME == "HEARTBEAT")


def test_without_auto_feed_the_owner_must_feed():
    with Peer() as peer, SerialLink(peer.path, heartbeat_period=0.01, feed_timeout=0.2, auto_feed=False) as link:
        assert link.stats().heartbeat_thread == "native"
        # fed once, by open(), 0.2 s of beats and then silence
        wait_for(lambda: link.stats().heartbeats_starved == 1, 3.0, "the thread to starve 0.2 s after the feed")
        time.sleep(0.05)  # the last beat reaches the peer
        n = heartbeats(peer)
        assert 5 <= n
        time.sleep(0.2)  # a quiet window, not a wait: no beat may come in it
        assert heartbeats(peer) == n
        assert link.stats().heartbeats_starved == 1
        for _ in range(20):
            link.feed()
            time.sleep(0.01)
        assert heartbeats(peer) > n + 5
        link.command(targets())


def test_close_ends_the_native_thread_and_a_second_open_continues_the_stream():
    before = native_threads()
    with Peer() as peer:
        link = SerialLink(peer.path, heartbeat_period=0.005)
        for _ in range(2):
            link.open()
            assert native_threads() == before + 1
            wait_for(lambda: heartbeats(peer) > 5, 3.0, "6 heartbeats at the peer")
            link.command(targets())
            link.close()
            assert native_threads() == before
            time.sleep(0.05)  # what was on the line reaches the peer
            n = heartbeats(peer)
            time.sleep(0.1)
            assert heartbeats(peer) == n  # nothing beats for a closed link
        assert peer.dec.stats.seq_gaps == 0  # the second open went on with the first one's numbers


@pytest.mark.parametrize("priority", [0, 10])
def test_the_thread_runs_real_time_where_the_os_grants_it(priority):
    with Peer() as peer, SerialLink(peer.path, heartbeat_priority=priority) as link:
        (tid,) = native_tids()
        policy = os.sched_getscheduler(tid)
        s = link.stats()
        assert s.heartbeat_realtime == (policy == os.SCHED_FIFO)
        if priority == 0:
            assert policy == os.SCHED_OTHER and not s.heartbeat_realtime
        elif s.heartbeat_realtime:  # granted here (root or CAP_SYS_NICE or RLIMIT_RTPRIO)
            assert os.sched_getparam(tid).sched_priority == priority and "realtime" in s.summary()
        else:
            assert link._hb.beater.stats()["realtime_error"]  # refused, and it says why
        link.command(targets())
    for bad in (-1, 100, 2.5, True):
        with pytest.raises(DriverError, match="heartbeat_priority"):
            SerialLink("/dev/null", heartbeat_priority=bad)


def test_a_pulled_cable_detaches_the_thread_and_the_reconnect_beats_natively_again():
    with Peer() as peer, SerialLink(peer.path, heartbeat_period=0.005) as link:
        wait_for(lambda: heartbeats(peer) > 5, 3.0, "6 heartbeats at the peer")
        peer.port.hangup(duration=0.3)
        wait_for(lambda: not link.connected, 3.0, "the link to see the pulled cable")
        assert link._hb.fd == -1  # detached before the port closed: no write on a reused descriptor
        wait_for(lambda: link.connected, 5.0, "the link to reconnect")
        n = heartbeats(peer)
        wait_for(lambda: heartbeats(peer) > n + 10, 3.0, "10 more heartbeats after the reconnect")
        s = link.stats()
        assert s.reconnects == 1 and s.heartbeat_thread == "native" and native_threads() == 1
        link.command(targets())


def test_a_beater_dropped_without_stop_ends_its_thread():
    before = native_threads()
    b = native.Beater(0.01, 1.0, 0.03)
    b.start()
    assert native_threads() == before + 1
    del b
    assert native_threads() == before


@pytest.mark.parametrize("use_native", [True, False], ids=["native", "python-thread"])
def test_commands_and_heartbeats_are_one_stream_in_order(use_native):
    """Four threads of commands beside heartbeats every 2 ms: the board sees every number once, in order
    (a number taken before the write lets another thread's frame overtake it)."""
    with (
        Peer(telemetry_hz=0) as peer,
        SerialLink(peer.path, heartbeat_period=0.002, feed_timeout=0.5, native_heartbeat=use_native) as link,
    ):
        errors: list[BaseException] = []

        def drive() -> None:
            try:
                for _ in range(100):
                    link.command(targets())
            except BaseException as err:
                errors.append(err)

        threads = [threading.Thread(target=drive) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        link.heartbeats_enabled = False
        wait_for(lambda: peer.dec.stats.frames >= link.stats().frames_tx, 3.0, "every frame written to reach the peer")
        s = link.stats()
        assert heartbeats(peer) > 20
        assert peer.dec.stats.frames >= 400 + heartbeats(peer)
        assert peer.dec.stats.seq_gaps == 0 and peer.dec.stats.lost_frames == 0
        assert s.acks >= 400 and s.timeouts == 0 and s.retries == 0
        assert s.frames_tx == peer.dec.stats.frames  # the link counts the native thread's frames too


def test_native_heartbeats_echo_the_boards_time():
    with Peer() as peer, SerialLink(peer.path, heartbeat_period=0.01) as link:
        wait_for(lambda: link.stats().rtt_median is not None, 3.0, "a heartbeat round-trip time")
        assert 0 <= link.stats().rtt_median < 0.5
        # the peer's sender_time, handed over to the native thread by the reader thread
        wait_for(
            lambda: [x.echo_time for x in list(peer.received) if x.NAME == "HEARTBEAT"][-1] != 0,
            3.0,
            "a heartbeat echoing the peer's time",
        )


def test_heartbeats_can_be_paused_at_once():
    with Peer() as peer, SerialLink(peer.path, heartbeat_period=0.005) as link:
        wait_for(lambda: heartbeats(peer) > 3, 3.0, "4 heartbeats at the peer")
        link.heartbeats_enabled = False
        time.sleep(0.03)
        n = heartbeats(peer)
        time.sleep(0.1)
        assert heartbeats(peer) == n
        link.heartbeats_enabled = True
        wait_for(lambda: heartbeats(peer) > n + 5, 3.0, "heartbeats to resume")
        s = link.stats()
        assert s.heartbeat_gap_max < 0.1 and s.heartbeats_late == 0  # a pause is not a stall


# -- ports without a descriptor, and sockets ----------------------------------------------------
def test_loop_falls_back_to_the_python_thread_with_one_warning(caplog, monkeypatch):
    monkeypatch.setattr(link_heartbeat, "_warned", set())
    caplog.set_level(logging.WARNING, logger=serial_link.__name__)
    for _ in range(2):  # loop:// echoes our HELLO: a board that agrees with us
        with SerialLink("loop://", heartbeat_period=0.01) as link:
            wait_for(lambda: link.stats().frames_tx > 3, 3.0, "the Python thread to send heartbeats")
            s = link.stats()
            assert s.heartbeat_thread == "python" and "file descriptor" in link.heartbeat_fallback
            assert s.frames_tx > 3
    warnings = [r for r in caplog.records if "Python thread" in r.getMessage()]
    assert len(warnings) == 1 and "loop" in warnings[0].getMessage()
    with pytest.raises(DriverError, match="native heartbeats required"):
        SerialLink("loop://", native_heartbeat=True).open()


def test_spy_urls_keep_their_own_write():
    with Peer() as peer, SerialLink(f"spy://{peer.path}?file=/dev/null", heartbeat_period=0.01) as link:
        assert link.stats().heartbeat_thread == "python"  # spy:// logs in write(): never bypassed
        link.command(targets())


def test_a_blocking_descriptor_beats_natively_too():
    """pyserial's VTIMESerial clears O_NONBLOCK (the native writer then writes with the GIL released,
    as such a write may block): heartbeats and commands still go out natively, in order."""
    from serial.serialposix import VTIMESerial

    with (
        Peer() as peer,
        SerialLink(peer.path, heartbeat_period=0.005, opener=lambda a, b: VTIMESerial(a, b, timeout=0.1)) as link,
    ):
        assert link.stats().heartbeat_thread == "native"
        for _ in range(20):
            link.command(targets())
        wait_for(lambda: heartbeats(peer) > 10, 3.0, "11 heartbeats at the peer")
        assert peer.dec.stats.seq_gaps == 0


class TcpBoard:
    """A board behind socket://: answers HELLO and commands, counts what arrives."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.dec = codec.FrameDecoder()
        self.heartbeats = 0
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        conn, _ = self.server.accept()
        seq = 0
        with conn:
            while data := conn.recv(4096):
                for d in self.dec.feed(data):
                    reply = None
                    if d.msg.NAME == "HELLO":
                        reply = m.Hello(board_kind=m.BoardKind.SIMULATOR, board_id=0, firmware_version="tcp", uptime=1)
                    elif d.msg.NAME == "HEARTBEAT":
                        self.heartbeats += 1
                    elif d.msg.NAME == "MOTOR_TARGETS":
                        reply = m.Ack(acked_id=d.msg.MSG_ID, acked_seq=d.seq)
                    if reply is not None:
                        conn.sendall(codec.encode_frame(reply, seq))
                        seq += 1


def test_socket_urls_beat_natively():
    board = TcpBoard()
    try:
        with SerialLink(f"socket://127.0.0.1:{board.port}", heartbeat_period=0.005) as link:
            assert link.stats().heartbeat_thread == "native"
            for _ in range(50):
                link.command(targets())
            wait_for(lambda: board.heartbeats > 10, 3.0, "11 heartbeats at the board")
            hold_gil(0.1)
            n = board.heartbeats
            wait_for(lambda: board.heartbeats > n, 3.0, "heartbeats to resume at the board")
        assert board.dec.stats.seq_gaps == 0 and board.dec.stats.crc_errors == 0
    finally:
        board.server.close()


def test_a_forked_child_cannot_write_through_the_parents_thread():
    with Peer() as peer, SerialLink(peer.path, heartbeat_period=0.01) as link:
        pid = os.fork()
        if pid == 0:  # the child: no heartbeat thread here; it must not touch the parent's lock
            try:
                link._hb.beater.write_frame(0x11, b"\x00", link._hb.fd, 0.1)
            except RuntimeError:
                os._exit(0)
            os._exit(1)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
        link.command(targets())  # the parent's link is untouched
