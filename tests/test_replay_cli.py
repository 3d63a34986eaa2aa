"""``tunnelbot replay REC``: summary, recovery report, frames out as PNGs, bad input."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_cli
from test_recording import T_BASE_KINECT, make_frame, pose_of, write_rec
from tunnelbot.drivers.recording import RecordingWriter
from tunnelbot.drivers.rgbd_dataset import FrameDirectory


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "scan"
    write_rec(path, 3)
    return path


def test_summary(rec: Path) -> None:
    p = run_cli("replay", str(rec))
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "closed cleanly" in out
    assert "frames     3 over 0.07 s, 30.0 Hz" in out
    assert "odometry   yes (3 frame poses)" in out and "truth      yes" in out
    assert "/kinect/depth/image_raw/compressed        3  sensor_msgs/msg/CompressedImage" in out
    assert "/odom" in out and "/tf_static" in out


def test_summary_json(rec: Path) -> None:
    p = run_cli("replay", str(rec), "--json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["frames"] == 3 and s["topics"]["/kinect/frame_info"]["count"] == 3 and s["closed_cleanly"]


@pytest.mark.slow
def test_frames_out_reads_back_as_a_dataset(rec: Path, tmp_path: Path) -> None:
    out = tmp_path / "frames"
    p = run_cli("replay", str(rec), "--frames-out", str(out), "--every", "2")
    assert p.returncode == 0, p.stderr
    assert "wrote 2 frames" in p.stdout
    assert sorted(x.name for x in out.glob("frame-*.depth.png")) == ["frame-000000.depth.png", "frame-000001.depth.png"]
    raw = cv2.imread(str(out / "frame-000001.depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and np.array_equal(raw, make_frame(2).depth.astype(np.uint16))
    ir = cv2.imread(str(out / "frame-000000.ir.png"), cv2.IMREAD_UNCHANGED)
    assert ir.dtype == np.uint16 and np.array_equal(ir, np.rint(make_frame(0).ir).astype(np.uint16))
    assert (out / "frame-000000.color.jpg").exists()
    ds = FrameDirectory(out)  # the frame-N layout replay:// and reconstruct read
    assert len(ds) == 2 and ds.intrinsics.fx == pytest.approx(364.785)
    f = ds.read(1)
    np.testing.assert_allclose(f.T_world_camera, pose_of(2) @ T_BASE_KINECT, atol=1e-8)
    odo = np.loadtxt(out / "odometry.tum")
    assert odo.shape == (2, 8)
    np.testing.assert_allclose(odo[1, 1:4], (pose_of(2) @ T_BASE_KINECT)[:3, 3], atol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("cut", "kept"),
    [
        (5000, 2),  # inside the last frame's chunk: that frame was in flight
        (100, 3),  # inside its message index only: the chunk is whole (its CRC says so), the index is rebuilt
    ],
)
def test_unclosed_recording_is_recovered_and_reported(tmp_path: Path, cut: int, kept: int) -> None:
    path = tmp_path / "torn"
    w = RecordingWriter(path, reserve_bytes=0)
    w.open()
    for i in range(3):
        w.write_frame(make_frame(i, color=False), pose_of(i))
    data = (path / "torn.mcap").read_bytes()
    w.close()
    (path / "metadata.yaml").unlink()
    (path / "torn.mcap").write_bytes(data[: len(data) - cut])
    p = run_cli("replay", str(path))
    assert p.returncode == 0, p.stderr
    assert "NOT closed cleanly (recovered)" in p.stdout
    assert f"kept {kept} complete frames" in p.stdout and f"frames     {kept}" in p.stdout
    assert "recovered an unclosed recording" in p.stderr  # said once, as a warning, when it happens
    p2 = run_cli("replay", str(path))
    assert "(earlier) recovered" in p2.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["/nonexistent/rec"], "no such recording"),
        (["{tmp}"], "not a recording"),
        (["{rec}", "--every", "0"], "--every: expected a whole number >= 1"),
        (["{rec}", "--frames-out", "{file}"], "exists and is not a directory"),
    ],
)
def test_bad_input_one_line(rec: Path, tmp_path: Path, args: list[str], needle: str) -> None:
    (tmp_path / "f.txt").write_text("x")
    args = [a.format(tmp=tmp_path, rec=rec, file=tmp_path / "f.txt") for a in args]
    p = run_cli("replay", *args)
    assert p.returncode == 2
    assert needle in p.stderr and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


def test_frames_out_refuses_a_used_directory(rec: Path, tmp_path: Path) -> None:
    out = tmp_path / "used"
    out.mkdir()
    (out / "frame-000000.depth.png").write_bytes(b"")
    p = run_cli("replay", str(rec), "--frames-out", str(out))
    assert p.returncode == 2 and "already holds frame-N files" in p.stderr


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_frames_out_unwritable(rec: Path, tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    p = run_cli("replay", str(rec), "--frames-out", str(ro / "x"))
    assert p.returncode == 2 and "cannot create the directory" in p.stderr
