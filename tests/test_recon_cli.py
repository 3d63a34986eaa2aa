"""``tunnelbot reconstruct``: outputs a user can open, and one clear line for each kind of bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import open3d as o3d
import pytest
from conftest import run_cli
from test_recon_scenes import INTR, Renderer, pose_x
from tunnelbot.recon.trajectory import read_tum
from tunnelbot.robot.cli import main

#: a room with furniture: every direction constrained, so a short sequence registers well
_ROOM = None


def _room():
    global _ROOM
    if _ROOM is None:
        from test_recon_scenes import _box

        m = _box(-1, 5, -2, 2, -0.1, 0) + _box(5, 5.1, -2, 2, 0, 2.5) + _box(-1, 5, 2, 2.1, 0, 2.5)
        m += _box(-1, 5, -2.1, -2, 0, 2.5) + _box(3.0, 3.5, 0.5, 1.2, 0, 0.8) + _box(2.5, 2.8, -1.5, -0.9, 0, 1.5)
        _ROOM = m
    return _ROOM


def write_frames(path, n=8, *, step=0.03, size=None):
    """A frame-N.* directory rendered from the room (depth PNG mm, color, camera-to-world pose)."""
    path.mkdir(parents=True, exist_ok=True)
    r = Renderer(_room(), T_base_camera=np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1.0]]))
    np.savetxt(path / "camera-intrinsics.txt", np.array([[INTR.fx, 0, INTR.cx], [0, INTR.fy, INTR.cy], [0, 0, 1]]))
    for k in range(n):
        T = pose_x(step * k, 0.01 * k, 0.01 * k)
        d = r.depth(T)
        cv2.imwrite(str(path / f"frame-{k:06d}.depth.png"), d.astype(np.uint16))
        color = np.full((INTR.height, INTR.width, 3), 80 + 10 * k, np.uint8)
        cv2.imwrite(str(path / f"frame-{k:06d}.color.png"), color)
        np.savetxt(path / f"frame-{k:06d}.pose.txt", T @ r.T_bc)
    return path


def _err(capsys, *argv) -> str:
    rc = main(["-q", "reconstruct", *map(str, argv)])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


@pytest.mark.slow
def test_reconstruct_writes_the_output_directory(tmp_path):
    src = write_frames(tmp_path / "in")
    out = tmp_path / "out"
    p = run_cli("reconstruct", str(src), "--out", str(out), "--prior", "constant-velocity")
    assert p.returncode == 0, p.stderr
    assert "ATE" in p.stdout
    for name in ("map.ply", "mesh.ply", "trajectory.tum", "trajectory_before.tum", "groundtruth.tum", "metrics.json"):
        assert (out / name).is_file(), name
    assert len(o3d.io.read_point_cloud(str(out / "map.ply")).points) > 1000
    assert len(o3d.io.read_triangle_mesh(str(out / "mesh.ply")).triangles) > 1000
    assert len(read_tum(out / "trajectory.tum")) == 8
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 8 and m["ate_rmse_m"] < 0.01
    assert list((out / "samples").glob("*.depth.png"))
    # the depth filter ran on the frames registered (the default), and both say so
    assert m["depth_filter"]["registration"] is True and m["depth_filter"]["fusion"] is False
    assert m["depth_filter"]["median_ms"] > 0 and "depth filter on the frames registered" in p.stdout


def test_missing_input(capsys, tmp_path):
    assert "no such path" in _err(capsys, tmp_path / "nope", "--out", tmp_path / "o")


def test_directory_without_frames(capsys, tmp_path):
    (tmp_path / "empty").mkdir()
    assert "expected frame-N.depth.png files or a recording" in _err(
        capsys, tmp_path / "empty", "--out", tmp_path / "o"
    )


def _tum(path, poses, times):
    from scipy.spatial.transform import Rotation

    with open(path, "w") as f:
        for ti, T in zip(times, poses, strict=True):
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            f.write(f"{ti:.6f} {T[0, 3]:.6f} {T[1, 3]:.6f} {T[2, 3]:.6f} {q[0]:.7f} {q[1]:.7f} {q[2]:.7f} {q[3]:.7f}\n")
    return path


def _poses(src, ks):
    return [np.loadtxt(src / f"frame-{k:06d}.pose.txt") for k in ks]


def test_a_directory_thinned_to_every_other_frame_is_read_with_its_timing(tmp_path):
    src = write_frames(tmp_path / "in", n=7)
    for k in (1, 3, 5):  # frame-000000, -000002, -000004, -000006: a common way datasets are subsampled
        for ext in ("depth.png", "color.png", "pose.txt"):
            (src / f"frame-{k:06d}.{ext}").unlink()
    out = tmp_path / "out"
    assert main(["-q", "reconstruct", str(src), "--out", str(out), "--no-fusion", "--no-report"]) == 0
    traj = read_tum(out / "trajectory.tum")
    assert np.allclose(traj.times, [0, 2 / 30, 4 / 30, 6 / 30])  # frame number over the frame rate


@pytest.mark.slow
def test_a_users_odometry_file_seeds_the_registration_matched_by_time(tmp_path):
    src = write_frames(tmp_path / "in", n=6)
    (src / "timestamps.txt").write_text("".join(f"{k} {10 + 0.2 * k:.3f}\n" for k in range(6)))
    # the camera's odometry: the reference, 5 % long, sampled twice as often as the frames
    ks = np.arange(11) / 2
    P = []
    for k in ks:
        a, b = _poses(src, [int(np.floor(k)), min(5, int(np.ceil(k)))])
        T = a.copy()
        T[:3, 3] = a[:3, 3] + (k - np.floor(k)) * (b[:3, 3] - a[:3, 3])
        T[:3, 3] = _poses(src, [0])[0][:3, 3] + 1.05 * (T[:3, 3] - _poses(src, [0])[0][:3, 3])
        P.append(T)
    odo = _tum(tmp_path / "odometry.tum", P, 10 + 0.2 * ks)
    out = tmp_path / "out"
    assert main(["-q", "reconstruct", str(src), "--out", str(out), "--odometry", str(odo), "--no-fusion"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["prior"] == "odometry" and m["frames"] == 6  # auto: the input carries odometry
    assert m["ate_rmse_m"] < m["odometry"]["ate_rmse_m"]  # the geometry corrects the 5 % scale


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("0 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n", "line 2: expected times increasing"),
        ("0 0 0 0 0 0 1\n", "line 1: expected 8, 14 or 44 numbers"),
        ("0 0 0 nan 0 0 0 1\n1 0 0 0 0 0 0 1\n", "line 1: expected finite numbers"),
        ("0 0 0 0 0 0 0 1\n0.02 0 0 0 0 0 0 1\n", "expected odometry over every frame"),
        ("", "expected at least one pose line"),
    ],
)
def test_a_bad_odometry_file_is_one_line_and_nothing_is_written(capsys, tmp_path, text, fragment):
    src = write_frames(tmp_path / "in", n=3)
    odo = tmp_path / "bad.tum"
    odo.write_text(text)
    err = _err(capsys, src, "--out", tmp_path / "o", "--odometry", odo)
    assert str(odo) in err and fragment in err, err
    assert not (tmp_path / "o").exists()


def test_a_bad_timestamps_file_is_one_line(capsys, tmp_path):
    src = write_frames(tmp_path / "in", n=3)
    (src / "timestamps.txt").write_text("0 0.0\n1 0.1\n")
    err = _err(capsys, src, "--out", tmp_path / "o")
    assert "timestamps.txt" in err and "frame-000002" in err


def test_mismatched_intrinsics(capsys, tmp_path):
    src = write_frames(tmp_path / "in", n=3)
    d = cv2.imread(str(src / "frame-000001.depth.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(src / "frame-000001.depth.png"), cv2.resize(d, (80, 60), interpolation=cv2.INTER_NEAREST))
    err = _err(capsys, src, "--out", tmp_path / "o", "--no-fusion")
    assert "frame-000001.depth.png" in err and "160x120" in err


def test_empty_depth(capsys, tmp_path):
    src = write_frames(tmp_path / "in", n=3)
    cv2.imwrite(str(src / "frame-000001.depth.png"), np.zeros((INTR.height, INTR.width), np.uint16))
    err = _err(capsys, src, "--out", tmp_path / "o", "--no-fusion")
    assert "frame 1" in err and "usable points" in err


def test_odometry_prior_without_odometry(capsys, tmp_path):
    src = write_frames(tmp_path / "in", n=3)
    err = _err(capsys, src, "--out", tmp_path / "o", "--prior", "odometry")
    assert "needs wheel odometry" in err and "constant-velocity" in err


def test_unwritable_out(capsys, tmp_path):
    src = write_frames(tmp_path / "in", n=3)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert "writable output directory" in _err(capsys, src, "--out", blocker / "sub")


@pytest.mark.parametrize(
    ("key", "value", "expect"), [("prior", "wheels", "prior"), ("registration", "{kernel: -1}", "kernel")]
)
def test_bad_config_file_names_the_key(capsys, tmp_path, key, value, expect):
    src = write_frames(tmp_path / "in", n=3)
    cfg = tmp_path / "recon.yaml"
    cfg.write_text(f"{key}: {value}\n")
    err = _err(capsys, src, "--out", tmp_path / "o", "--config", cfg)
    assert "recon.yaml" in err and expect in err
