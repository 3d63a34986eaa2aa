"""SIGTERM (systemd, docker, ``kill``) winds a command down as Ctrl-C does: motors to zero, recording closed."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT
from tunnelbot.drivers.recording import RecordingReader
from tunnelbot.robot.demo_twins import Twins, demo_world
from waiting import wait_for

ROUTE = "levelling: {enabled: false}\ncapture: continuous\nspeed: 0.2\nwaypoints:\n  - [0.0, 0.0]\n  - [4.0, 0.0]\n"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    work = tmp_path_factory.mktemp("twins")
    with Twins(demo_world(12.0, seed=7), seed=7, workdir=work, color=False) as tw:
        yield tw


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tunnelbot.robot.cli", *args], text=True, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)  # fmt: skip


def _truth_rows(path) -> list[tuple[float, float]]:
    """(simulation time s, true forward speed m/s) of every ground-truth row flushed so far."""
    rows = []
    cols = None
    for line in path.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        parts = line.split(",")
        if cols is None:
            cols = {name: i for i, name in enumerate(parts)}
            continue
        try:
            rows.append((float(parts[cols["t"]]), float(parts[cols["v"]])))
        except (IndexError, ValueError):
            continue  # the row being written
    return rows


def _speeds_after(path, t_sim: float, span: float, timeout: float = 60.0) -> list[float]:
    """The true speeds over ``span`` s of simulated time from ``t_sim`` (waits for the twin to write them;
    a loaded machine runs the twins slower than real time, and the file is flushed in blocks)."""
    rows = wait_for(
        lambda: (rows := _truth_rows(path)) and rows[-1][0] >= t_sim + span and rows,
        timeout,
        f"ground truth up to t = {t_sim + span:.1f} s",
        poll=0.2,
    )
    return [abs(v) for t, v in rows if t_sim <= t <= t_sim + span]


def _wait_until_driving(path, timeout: float = 90.0) -> None:
    """Until the twin truly moves at more than 0.1 m/s."""
    wait_for(
        lambda: (rows := _truth_rows(path)) and abs(rows[-1][1]) > 0.1,
        timeout,
        "the twin to drive at more than 0.1 m/s (its ground truth)",
        poll=0.2,
    )


def _now_sim(path) -> float:
    rows = _truth_rows(path)
    return rows[-1][0] if rows else 0.0


def _scan(twins, tmp_path, name: str):
    """``tunnelbot scan`` of the test route on the twins, as a process; its recording directory."""
    route = tmp_path / "route.yaml"
    route.write_text(ROUTE)
    rec = tmp_path / name
    proc = _cli("scan", "--robot", twins.serial_port, "--kinect", twins.kinect_address, "--route", str(route),
                "--out", str(rec), "--clear-faults", "3")  # fmt: skip
    return proc, rec


def test_sigterm_mid_scan_stops_the_robot_and_closes_the_recording(twins, tmp_path):
    proc, rec = _scan(twins, tmp_path, "terminated")
    shown = 0
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and shown < 4:  # progress lines every 2 s: "... frames N ..."
            line = proc.stderr.readline()
            if not line:
                break
            if m := re.search(r"frames (\d+)", line):
                shown = int(m.group(1))
        assert shown >= 4, "capture did not get going"
        _wait_until_driving(twins.ground_truth_path)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "terminated (SIGTERM)" in err.splitlines()[-1] and "Traceback" not in err
    assert max(_speeds_after(twins.ground_truth_path, _now_sim(twins.ground_truth_path) + 1.0, 1.0)) < 0.01
    with RecordingReader(rec, repair=False) as r:  # closed by us, not recovered
        s = r.summary()
        assert s["closed_cleanly"] and s["frames"] >= shown
        aborted = [e for e in r.events() if e["kind"] == "capture_aborted"]
        assert aborted and "Terminated" in aborted[-1]["message"]


def test_sigterm_while_driving_from_the_keyboard_stops_the_motors(twins):
    proc = _cli("drive", "--robot", twins.serial_port, stdin=subprocess.PIPE)
    try:
        assert "driving" in proc.stdout.readline()
        proc.stdin.write("www")  # 0.3 m/s forward (sticky)
        proc.stdin.flush()
        _wait_until_driving(twins.ground_truth_path)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert out.rstrip().endswith("stopped") and "terminated (SIGTERM)" in err and "Traceback" not in err
    assert max(_speeds_after(twins.ground_truth_path, _now_sim(twins.ground_truth_path) + 1.0, 1.0)) < 0.01


def test_a_second_sigterm_does_not_cut_the_clean_up_short(twins, tmp_path):
    proc, rec = _scan(twins, tmp_path, "twice")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line or re.search(r"frames [1-9]", line):
                break
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    with RecordingReader(rec, repair=False) as r:
        assert r.summary()["closed_cleanly"]


def test_sigterm_stops_the_sim_as_ctrl_c_does_and_leaves_nothing_behind():
    """systemd or docker stopping ``tunnelbot sim``: the same clean stop as Ctrl-C (exit 0), the pty
    link and the ground-truth temp file it made removed."""
    import os

    from conftest import start_sim

    proc, info = start_sim("--seed", "2")
    try:
        assert os.path.exists(info["serial"]) and os.path.exists(info["ground_truth"])
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "stopped after" in err.splitlines()[-1] and "Traceback" not in err
    assert not os.path.exists(info["serial"]) and not os.path.exists(info["ground_truth"])


@pytest.mark.slow
def test_sigterm_during_the_demo_closes_its_recording_and_its_twins(tmp_path):
    import os

    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "tunnelbot.robot.cli", "demo", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # into the scan: twins up, recording open
            line = proc.stdout.readline()
            if not line or line.startswith("scan:"):
                break
        proc.send_signal(signal.SIGTERM)
        text, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, text
    assert "terminated (SIGTERM)" in text.splitlines()[-1] and "Traceback" not in text
    with RecordingReader(out / "recording", repair=False) as r:
        assert r.summary()["closed_cleanly"]
    leftovers = [p for p in os.listdir("/proc") if p.isdigit() and _cmdline(p).count(str(out))]
    assert not leftovers, "processes of the demo outlived it"


def _cmdline(pid: str) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().decode(errors="replace")
    except OSError:
        return ""
