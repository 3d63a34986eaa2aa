"""Simulations beside each other, as ``tunnelbot sim`` processes: no shared bus, no shared files, no stale paths.

A second simulation on a CAN channel already in use, or on a ground-truth file already being
written, is refused with one line (exit 2); plain python-can listeners hear only their own
simulation; a SIGKILLed simulation's serial link is swept by the next one and its path then
fails as "no such serial port"; the temp ground truth goes with the process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import pytest
from conftest import run_cli, start_sim
from tunnelbot.drivers.can_driver import CanDriver
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks import can_bus, rundir
from tunnelbot.hil_mocks.errors import SimError
from tunnelbot.hil_mocks.groundtruth import GroundTruthWriter, read_ground_truth
from waiting import wait_for

_MARK = 0x7AB  # an id no twin sends


@pytest.fixture
def small_world(tmp_path) -> list[str]:
    """``--world`` of a short, coarse roadway: these tests are about processes, and it starts seconds sooner."""
    path = tmp_path / "world.yaml"
    path.write_text("length: 6.0\nsupport_kind: none\nwall_resolution: 0.5\nfloor_resolution: 0.3\n")
    return ["--world", str(path)]


def _random_group() -> str:
    a, b, c = os.urandom(3)
    return f"239.{1 + a % 254}.{b}.{1 + c % 254}"


def _stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


def _ids(bus: can.BusABC, seconds: float) -> set[int]:
    seen: set[int] = set()
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(min(left, 0.05))
        if msg is not None:
            seen.add(msg.arbitration_id)
    return seen


def _one_line_error(res: subprocess.CompletedProcess, *words: str) -> str:
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert all(w in lines[0] for w in words), lines[0]
    assert "ready" not in res.stdout
    return lines[0]


@pytest.mark.slow
def test_a_second_sim_on_a_channel_or_ground_truth_in_use_is_refused(tmp_path, small_world):
    channel = f"udp_multicast:{_random_group()}"  # no port: python-can's default, as a user would write it
    gt = tmp_path / "run.gt.csv"
    proc, info = start_sim("--can", channel, "--ground-truth", str(gt), *small_world)
    try:
        assert info["can"] == channel
        assert json.loads(info["can_bus"])["port"] == can_bus.DEFAULT_UDP_PORT
        # the same bus, written another way (the port spelt out): refused, before it builds its world
        same = f"{channel}:{can_bus.DEFAULT_UDP_PORT}"
        res = run_cli("sim", "--can", same, *small_world, timeout=120)
        line = _one_line_error(res, same, "another tunnelbot simulation")
        assert "--can" in line
        # another bus, the same ground-truth file: refused, and the file is not touched
        size = gt.stat().st_size
        res = run_cli("sim", "--ground-truth", str(gt), *small_world, timeout=120)
        _one_line_error(res, str(gt), "another simulation")
        assert gt.stat().st_size >= size > 0
        assert proc.poll() is None  # the first one runs on
    finally:
        code, err = _stop(proc)
    assert code == 0, err
    truth = read_ground_truth(gt)  # one run's header and rows, in time order
    t = truth["t"]
    assert len(t) > 10 and (t[1:] > t[:-1]).all()


@pytest.mark.slow
def test_a_sim_refuses_a_channel_where_something_already_talks(small_world):
    """Not another simulation on this machine (nothing claimed the channel): a board, or a sim elsewhere."""
    group, port = _random_group(), 20000 + int.from_bytes(os.urandom(2), "big") % 12000
    channel = f"udp_multicast:{group}:{port}"
    talker = can.Bus(**can_bus.bus_kwargs(channel))
    stop = threading.Event()

    def talk() -> None:
        while not stop.wait(0.01):
            talker.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))

    th = threading.Thread(target=talk, daemon=True)
    th.start()
    try:
        res = run_cli("sim", "--can", channel, *small_world, timeout=120)
    finally:
        stop.set()
        th.join()
        talker.shutdown()
    _one_line_error(res, channel, "already talking", "0x181")


@pytest.mark.slow
def test_plain_python_can_listeners_hear_only_their_own_sim(small_world):
    """Two sims on fresh channels; a plain python-can bus (IP_MULTICAST_ALL left on, as users open it) on
    each printed address hears its own sim's slaves and never what is sent on the other's bus."""
    a, info_a = start_sim(*small_world)
    b, info_b = start_sim(*small_world)
    buses: list[can.BusABC] = []
    try:
        assert info_a["can"] != info_b["can"]
        kw_a, kw_b = json.loads(info_a["can_bus"]), json.loads(info_b["can_bus"])
        assert kw_a["port"] != kw_b["port"]
        listen_a, listen_b, send_b = (can.Bus(**kw) for kw in (kw_a, kw_b, kw_b))
        buses += [listen_a, listen_b, send_b]
        for _ in range(30):
            send_b.send(can.Message(arbitration_id=_MARK, data=b"b", is_extended_id=False))
            time.sleep(0.005)
        heard_a, heard_b = _ids(listen_a, 0.3), _ids(listen_b, 0.3)
        assert _MARK in heard_b and _MARK not in heard_a
        assert m.SlaveEncoders.BASE_ID + 1 in heard_a and m.SlaveEncoders.BASE_ID + 1 in heard_b
        # the PC side's driver works with the printed channel: it reads a slave's parameter over it
        with CanDriver(info_a["can"]) as drv:
            assert drv.get_param(1, "track_kp", timeout=2.0) == pytest.approx(20.0)
    finally:
        for bus in buses:
            bus.shutdown()
        results = [_stop(a), _stop(b)]
    assert all(code == 0 for code, _ in results), results


@pytest.mark.slow
def test_a_killed_sims_stale_path_is_swept_and_fails_as_no_such_port(small_world):
    dead, info = start_sim(*small_world)
    link, gt = Path(info["serial"]), Path(info["ground_truth"])
    os.kill(dead.pid, signal.SIGKILL)
    dead.communicate(timeout=10)
    assert link.is_symlink() and gt.exists()  # SIGKILL gave it no chance to clean up
    live, info2 = start_sim(*small_world)
    try:
        assert not os.path.lexists(link) and not gt.exists() and not link.parent.exists()
        res = run_cli("status", "--robot", str(link), "--duration", "0.5", timeout=60)
        _one_line_error(res, str(link), "no such serial port")
        assert Path(info2["serial"]).is_symlink()  # the new one's own link is there
    finally:
        code, err = _stop(live, signal.SIGTERM)
    assert code == 0, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_the_temp_ground_truth_goes_with_the_process(sig, small_world):
    proc, info = start_sim("--faster", "--speed", "2", *small_world)
    gt = Path(info["ground_truth"])
    wait_for(lambda: gt.read_text().startswith("# format: tunnelbot-groundtruth/1"), 10.0, "the ground truth's header")
    code, err = _stop(proc, sig)
    assert code == 0, err
    assert not gt.exists() and not gt.parent.exists()
    assert not os.path.lexists(info["serial"])


_HOLD_LOCK = (
    "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDONLY); fcntl.flock(fd, fcntl.LOCK_EX); "
    "print('locked', flush=True); time.sleep(30)"
)


def test_stale_run_directories_of_dead_processes_are_swept_and_live_ones_kept(tmp_path):
    gone = subprocess.Popen(["true"])
    gone.wait()  # its pid names no process now (or, reused, one with another start time)
    child = subprocess.Popen(["sleep", "30"])
    try:
        me = os.getpid()
        dirs = {
            "dead": tmp_path / f"{rundir.PREFIX}{gone.pid}-5-aaaa",
            "reused": tmp_path / f"{rundir.PREFIX}{child.pid}-1-bbbb",  # the pid lives, its start time differs
            "live": tmp_path / f"{rundir.PREFIX}{child.pid}-{rundir._start_ticks(child.pid)}-cccc",
            "mine": tmp_path / f"{rundir.PREFIX}{me}-{rundir._start_ticks(me)}-dddd",
            "older_format": tmp_path / f"{rundir.PREFIX}k3j4h5g6",  # no owner to check: not ours to judge
        }
        for d in dirs.values():
            d.mkdir()
            (d / "ttyTB0").symlink_to("/dev/pts/999")
        removed = rundir.remove_stale(tmp_path)
        assert set(removed) == {dirs["dead"], dirs["reused"]}
        assert all(dirs[k].exists() for k in ("live", "mine", "older_format"))
        # a dead pid's directory whose lock is held (a live process in another pid namespace) stays
        held = tmp_path / f"{rundir.PREFIX}{gone.pid}-5-eeee"
        held.mkdir()
        holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(held)], stdout=subprocess.PIPE, text=True)
        try:
            assert holder.stdout.readline().strip() == "locked"
            assert rundir.remove_stale(tmp_path) == [] and held.exists()
        finally:
            holder.kill()
            holder.communicate()
        assert rundir.remove_stale(tmp_path) == [held]
    finally:
        child.kill()
        child.wait()


def test_a_run_directory_goes_with_close_and_keeps_its_lock_while_open(tmp_path):
    with rundir.RunDir(tmp_path) as run:
        assert run.path.name.startswith(f"{rundir.PREFIX}{os.getpid()}-")
        assert rundir._lock(run.path) is None  # held by this process's own open file (flock is per open file)
    assert not run.path.exists()


def test_a_ground_truth_file_has_one_writer(tmp_path):
    path = tmp_path / "gt.csv"
    with GroundTruthWriter(path, meta={"run": 1}):
        with pytest.raises(SimError, match="being written by another simulation"):
            GroundTruthWriter(path, meta={"run": 2})
        assert '"run":1' in path.read_text()  # the refused writer truncated nothing
    with GroundTruthWriter(path, meta={"run": 3}):  # free again once closed
        pass
    assert '"run":3' in path.read_text() and '"run":1' not in path.read_text()


@pytest.mark.parametrize(
    ("channel", "kwargs"),
    [
        ("udp_multicast:239.1.2.3", {"channel": "239.1.2.3", "port": 43113}),
        ("udp_multicast:239.1.2.3:20001", {"channel": "239.1.2.3", "port": 20001}),
        ("udp_multicast:[ff15::1]:20002", {"channel": "ff15::1", "port": 20002}),
        ("udp_multicast:ff15::1", {"channel": "ff15::1", "port": 43113}),
    ],
)
def test_channel_strings_name_the_group_and_port(channel, kwargs):
    assert can_bus.bus_kwargs(channel) == {"interface": "udp_multicast", "fd": False, **kwargs}


@pytest.mark.parametrize(
    ("channel", "says"),
    [
        ("udp_multicast:10.0.0.1", "not a multicast group"),
        ("udp_multicast:239.1.2.3:0", "port '0'"),
        ("udp_multicast:239.1.2.3:99999", "port '99999'"),
        ("udp_multicast:239.1.2.3:x", "port 'x'"),
        ("udp_multicast:[ff15::1", "[IPv6-GROUP]:PORT"),
        ("socketcan:nosuchcan7", "no network interface 'nosuchcan7'"),
    ],
)
def test_bad_channel_strings_fail_with_one_line_naming_them(channel, says):
    """A channel the user named (``--can``) is used as named or refused, never quietly swapped for another."""
    with pytest.raises(can_bus.BusOpenError, match=r"CAN channel .*") as err:
        can_bus.resolve(channel, strict=True)
    assert channel in str(err.value) and says in str(err.value)
    assert "\n" not in str(err.value)


def test_the_configs_socketcan_channel_falls_back_to_a_fresh_bus_where_it_does_not_exist():
    assert can_bus.resolve("socketcan:nosuchcan7").startswith("udp_multicast:239.")


def test_a_fresh_channel_has_a_group_and_a_port_of_its_own():
    seen = {can_bus.new_multicast_channel() for _ in range(20)}
    assert len(seen) == 20
    for ch in seen:
        kw = can_bus.bus_kwargs(ch)
        assert 20000 <= kw["port"] <= 32767 and str(kw["channel"]).startswith("239.")


def test_a_bus_opened_beside_a_busy_group_on_its_port_hears_none_of_it():
    """python-can joins before the twins can switch IP_MULTICAST_ALL off: what another group on the same port
    sent in between must not reach the new bus (a sim once refused its own fresh channel over one such frame)."""
    port = 20000 + int.from_bytes(os.urandom(2), "big") % 12000
    busy, quiet = _random_group(), _random_group()
    talker = can.Bus(**can_bus.bus_kwargs(f"udp_multicast:{busy}:{port}"))
    stop = threading.Event()

    def talk() -> None:
        while not stop.is_set():
            talker.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))

    th = threading.Thread(target=talk, daemon=True)
    th.start()
    heard = 0
    try:
        for _ in range(100):
            bus = can_bus.open_bus(f"udp_multicast:{quiet}:{port}")
            heard += bus.recv(0.005) is not None
            bus.shutdown()
    finally:
        stop.set()
        th.join()
        talker.shutdown()
    assert heard == 0


def test_a_claimed_channel_is_refused_to_a_second_claim_until_released():
    channel = f"udp_multicast:{_random_group()}:21000"
    first = can_bus.claim(channel)
    if first is None:
        pytest.skip("no abstract Unix sockets here")
    try:
        with pytest.raises(can_bus.BusBusyError, match="another tunnelbot simulation"):
            can_bus.claim(channel.replace(":21000", ":021000"))  # the same bus, spelt differently
    finally:
        first.close()
    can_bus.claim(channel).close()


def test_a_port_removes_other_links_to_the_pty_it_was_given(tmp_path, monkeypatch):
    """The kernel hands a dead port's /dev/pts/N to the next pty: whatever link still points there is stale,
    even one in a run directory whose owner cannot be told (an older version's, no pid in its name)."""
    from tunnelbot.hil_mocks import pty_port

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    old = tmp_path / f"{rundir.PREFIX}k3j4h5g6"
    old.mkdir()
    (old / "ttyTB0").symlink_to("/dev/pts/4242")  # left by a killed simulation that had this pty
    (old / "ttyTB1").symlink_to("/dev/pts/4243")  # another device: not ours to judge
    mine = tmp_path / f"{rundir.PREFIX}{os.getpid()}-1-abcd"
    mine.mkdir()
    (mine / "ttyTB0").symlink_to("/dev/pts/4242")
    pty_port._unlink_stale_links("/dev/pts/4242", keep=mine / "ttyTB0")
    assert not os.path.lexists(old / "ttyTB0") and os.path.lexists(old / "ttyTB1")
    assert os.readlink(mine / "ttyTB0") == "/dev/pts/4242"
