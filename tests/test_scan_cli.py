"""``tunnelbot scan``: bad input fails in one line and leaves no recording; SIGKILL and full disk mid-run."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from conftest import ROOT, run_cli
from tunnelbot.drivers.recording import RecordingReader
from tunnelbot.robot.demo_twins import Twins, demo_world

ROUTE = (  # not levelled: the spin has tests of its own (test_levelling_spin.py, test_demo.py)
    "levelling: {{enabled: false}}\ncapture: {mode}\nscan_spacing: 0.4\nspeed: {speed}\n"
    "waypoints:\n  - [0.0, 0.0]\n  - [{length}, 0.0]\n"
)


@pytest.fixture
def route(tmp_path):
    p = tmp_path / "route.yaml"
    p.write_text(ROUTE.format(mode="stop-and-scan", speed=0.4, length=1.0))
    return p


@pytest.fixture
def frames_dir(tmp_path):
    """A two-frame RGB-D directory: a camera that opens without hardware (replay://)."""
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(2):
        cv2.imwrite(str(d / f"frame-{i:06d}.depth.png"), np.full((424, 512), 1500 + i, np.uint16))
    np.savetxt(d / "camera-intrinsics.txt", [[365.0, 0, 256], [0, 365.0, 212], [0, 0, 1]])
    return d


def _one_line_error(res: subprocess.CompletedProcess, *fragments: str) -> str:
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("tunnelbot")]
    assert len(errors) == 1 and lines[-1] == errors[0], res.stderr  # progress lines may come before it
    assert errors[0].startswith("tunnelbot scan: error: ") and "Traceback" not in res.stderr
    for f in fragments:
        assert f in errors[0], errors[0]
    return errors[0]


def test_bad_route_file(tmp_path, frames_dir):
    bad = tmp_path / "bad.yaml"
    bad.write_text("waypoints: [[0, 0], [2, 0]]\nspeed: fast\n")
    rec = tmp_path / "rec"
    res = run_cli("scan", "--robot", "/dev/null", "--kinect", f"replay://{frames_dir}", "--route", str(bad),
                  "--out", str(rec), timeout=60)  # fmt: skip
    _one_line_error(res, "bad.yaml", "speed", "m/s")
    assert not rec.exists()


def test_unreachable_robot(tmp_path, route, frames_dir):
    rec = tmp_path / "rec"
    res = run_cli("scan", "--robot", str(tmp_path / "ttyUSB9"), "--kinect", f"replay://{frames_dir}",
                  "--route", str(route), "--out", str(rec), timeout=60)  # fmt: skip
    _one_line_error(res, "ttyUSB9")
    assert not rec.exists()


@pytest.mark.parametrize(("kinect", "fragment"), [("sim://127.0.0.1:9", "127.0.0.1:9"), ("usb://kinect", "usb")])
def test_missing_kinect(tmp_path, route, kinect, fragment):
    rec = tmp_path / "rec"
    res = run_cli("scan", "--robot", "/dev/null", "--kinect", kinect, "--route", str(route), "--out", str(rec),
                  timeout=60)  # fmt: skip
    _one_line_error(res, fragment)
    assert not rec.exists()


@pytest.mark.parametrize(
    ("out", "extra", "fragment"),
    [
        ("/sys/tunnelbot-rec", (), "not writable"),
        ("{tmp}/no/such/dir/rec", (), "does not exist"),
        ("{tmp}", (), "already exists"),
        ("{tmp}/rec", ("--reserve-mb", "1e8"), "MiB free"),  # 100 TB: in range, more than any disk here
        ("{tmp}/rec", ("--max-mb", "-3"), "--max-mb"),
        ("{tmp}/rec", ("--split-mb", "0"), "--split-mb: expected a finite number > 0"),
        ("{tmp}/rec", ("--split-s", "nan"), "--split-s: expected a finite number > 0"),
    ],
)
def test_bad_output(tmp_path, route, frames_dir, out, extra, fragment):
    out = out.format(tmp=tmp_path)
    before = set(os.listdir(tmp_path))
    res = run_cli("scan", "--robot", "/dev/null", "--kinect", f"replay://{frames_dir}", "--route", str(route),
                  "--out", out, *extra, timeout=60)  # fmt: skip
    _one_line_error(res, fragment)
    assert set(os.listdir(tmp_path)) == before


# ------------------------------------------------------------------------------------ with twins


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    work = tmp_path_factory.mktemp("twins")
    with Twins(demo_world(12.0, seed=5), seed=5, workdir=work, color=False) as tw:
        yield tw


def _scan_cmd(twins, route, rec, *extra):
    truth = rec.parent / "world-truth.json"
    truth.write_text(json.dumps(twins.truth))
    return [sys.executable, "-m", "tunnelbot.robot.cli", "scan", "--robot", twins.serial_port, "--kinect",
            twins.kinect_address, "--route", str(route), "--out", str(rec), "--world-truth", str(truth),
            "--clear-faults", "3", *extra]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("split", [(), ("--split-mb", "2")], ids=["one-file", "split"])
def test_sigkill_mid_capture_then_reconstruct_up_to_the_last_complete_frame(twins, tmp_path, split):
    route = tmp_path / "route.yaml"
    route.write_text(ROUTE.format(mode="continuous", speed=0.15, length=3.0))
    rec = tmp_path / "killed"
    proc = subprocess.Popen(_scan_cmd(twins, route, rec, *split), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)  # fmt: skip
    shown = 0
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:  # progress lines every 2 s: "... frames N ..."
            line = proc.stderr.readline()
            if not line:
                break
            m = re.search(r"frames (\d+)", line)
            if m:
                shown = int(m.group(1))
                if shown >= 4:
                    break
        assert shown >= 4, "capture did not get going"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.communicate(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    # the next replay recovers the index and says so; every frame the progress had shown is there
    res = run_cli("replay", str(rec), "--json", timeout=60)
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert not s["closed_cleanly"] and s["recovered_now"] and "recovered" in s["recovered"]["describe"]
    assert s["frames"] >= shown and s["recovered"]["partial_frames_dropped"] <= 1
    # ... and reconstruct reads all of them, seeded by the wheel odometry recorded before the kill. The last frame
    # may lie past the last odometry sample (capture waits at most recorder.ODOMETRY_WAIT for the odometry after a frame
    # and the kill can land in between): reconstruct leaves such a frame out rather than extrapolate, and counts it
    out = tmp_path / "recon"
    res = run_cli("-q", "reconstruct", str(rec), "--out", str(out), "--prior", "odometry", "--no-fusion", timeout=120)
    assert res.returncode == 0, res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    outside = metrics.get("frames_outside_odometry", 0)
    assert outside <= 1 and metrics["frames"] + outside == s["frames"] and metrics["prior"] == "odometry"
    with RecordingReader(rec) as r:
        assert r.recovered is None and r.recovered_before is not None  # recovered once, in place
        assert len(list(r.frames(color=False, ir=False))) == s["frames"]
        if split:  # every file but the one being written when the kill came was closed
            assert len(r.files) >= 2 and r.recovered_before.files == (r.files[-1].name,)


@pytest.mark.slow
def test_size_limit_stops_cleanly_mid_run(twins, tmp_path):
    route = tmp_path / "route.yaml"
    route.write_text(ROUTE.format(mode="stop-and-scan", speed=0.4, length=1.6))
    rec = tmp_path / "capped"
    res = subprocess.run(_scan_cmd(twins, route, rec, "--max-mb", "2.5"), capture_output=True, text=True,
                         timeout=120, cwd=ROOT)  # fmt: skip
    line = _one_line_error(res, "stopped cleanly", "size limit")
    n = int(re.search(r"after (\d+) frames", line).group(1))
    assert n >= 1
    with RecordingReader(rec, repair=False) as r:  # closed cleanly: no repair needed
        s = r.summary()
        assert s["closed_cleanly"] and s["frames"] == n
        assert s["bytes"] <= 2.5 * (1 << 20)
        kinds = [e["kind"] for e in r.events()]
        assert "capture_aborted" not in kinds or kinds[-1] == "capture_aborted"
