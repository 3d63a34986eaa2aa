"""TSDF fusion: the weight threshold counts the frames that saw a surface."""

from __future__ import annotations

import numpy as np
import pytest
from tunnelbot.recon.fusion import FusionConfig, TSDFFusion
from tunnelbot.recon.pointcloud import CameraIntrinsics

K = CameraIntrinsics(width=128, height=96, fx=100.0, fy=100.0, cx=64.0, cy=48.0)


def _slanted_wall() -> np.ndarray:
    """Depth (mm) of a plane 1.5-1.9 m away, slanted so that it crosses voxel planes."""
    _, u = np.mgrid[0 : K.height, 0 : K.width]
    return (1500.0 + 3.0 * u).astype(np.float32)


@pytest.mark.parametrize("need", [1, 2, 3])
def test_a_surface_is_kept_once_at_least_weight_threshold_frames_saw_it(need):
    f = TSDFFusion(K, FusionConfig(weight_threshold=float(need), block_count=2000), color=False)
    counts = []
    for _ in range(need):
        f.integrate(_slanted_wall(), np.eye(4))
        counts.append(_count_or_zero(f))
    assert all(c == 0 for c in counts[:-1]) and counts[-1] > 0, counts
    pts = np.asarray(f.point_cloud().points)
    assert len(pts) > 500
    # the points lie on the wall: z = 1.5 + 3 mm per pixel column, x = (u - cx) z / fx
    u = pts[:, 0] / pts[:, 2] * K.fx + K.cx
    assert np.median(np.abs(pts[:, 2] - (1.5 + 0.003 * u))) < 0.01


def _count_or_zero(f: TSDFFusion) -> int:
    n = len(f.point_cloud().points)  # an empty volume is an empty cloud, not an error
    assert n or len(f.mesh().triangles) == 0
    return n


def test_a_weight_threshold_below_one_frame_is_refused_with_the_key(tmp_path):
    from tunnelbot.recon.pipeline import ReconConfig
    from tunnelbot.typed_yaml import SchemaError, load_yaml

    bad = tmp_path / "recon.yaml"
    bad.write_text("fusion:\n  weight_threshold: 0.5\n")
    with pytest.raises(SchemaError, match="weight_threshold"):
        load_yaml(ReconConfig, bad)


def _fuse(runs_in: str, frames: int = 3, *, color: bool = True) -> TSDFFusion:
    f = TSDFFusion(K, FusionConfig(weight_threshold=2.0, block_count=100, runs_in=runs_in), color=color)
    rng = np.random.default_rng(7)
    for k in range(frames):
        T = np.eye(4)
        T[0, 3] = 0.01 * k
        bgr = rng.integers(0, 255, (K.height, K.width, 3), dtype=np.uint8)
        f.integrate(_slanted_wall(), T, bgr)
    return f


def _rows(*columns) -> np.ndarray:
    """The rows of the arrays side by side, sorted: a set of points compared as one."""
    m = np.hstack([np.asarray(c).reshape(len(np.asarray(c)), -1) for c in columns])
    return m[np.lexsort(m.T[::-1])]


def test_the_worker_process_fuses_exactly_what_this_process_would():
    """The volume in a worker process (what a process with a robot's link in it gets: open3d holds
    the GIL while it fuses) gives the same surface as one here, point for point; block_count is
    only the hash map's first capacity (100 blocks here), the map grows past it."""
    here, there = _fuse("here"), _fuse("process")
    assert (here.runs_in, there.runs_in) == ("here", "process")
    a, b = here.point_cloud(), there.point_cloud()
    assert len(a.points) > 500
    # open3d's hash map is filled in parallel: the same surface, in an order of its own
    np.testing.assert_array_equal(_rows(a.points, a.colors, a.normals), _rows(b.points, b.colors, b.normals))
    ma, mb = here.mesh(), there.mesh()
    assert len(ma.triangles) > 500
    va, vb = np.asarray(ma.vertices), np.asarray(mb.vertices)
    np.testing.assert_array_equal(_rows(va[np.asarray(ma.triangles)].reshape(-1, 9)),
                                  _rows(vb[np.asarray(mb.triangles)].reshape(-1, 9)))  # fmt: skip
    np.testing.assert_array_equal(_rows(va, ma.vertex_normals, ma.vertex_colors),
                                  _rows(vb, mb.vertex_normals, mb.vertex_colors))  # fmt: skip
    there.close()
    assert there._grid.proc.returncode == 0


def test_auto_puts_the_volume_in_a_process_when_other_threads_run_here():
    import threading

    assert _fuse("auto", 1).runs_in == "here"  # pytest's own thread only
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        f = _fuse("auto", 1)
        assert f.runs_in == "process"
        f.close()
    finally:
        stop.set()
        t.join()


def test_a_killed_worker_is_a_recon_error_that_says_how_it_ended():
    import signal

    from tunnelbot.recon.errors import ReconError

    f = _fuse("process", 1)
    f._grid.proc.send_signal(signal.SIGKILL)
    f._grid.proc.wait(10)
    with pytest.raises(ReconError, match=r"worker process \(pid \d+\) ended with signal 9"):
        for _ in range(10):  # integrations are pipelined: the loss surfaces within a few frames
            f.integrate(_slanted_wall(), np.eye(4))
        f.point_cloud()


def test_the_worker_ends_when_its_parent_is_killed(tmp_path):
    """No orphan: the worker reads EOF on its socket when the parent dies, even by SIGKILL."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import sys, numpy as np\n"
        f"sys.path.insert(0, {str(os.path.dirname(__file__))!r})\n"
        "import test_fusion as t\n"
        "f = t._fuse('process', 1)\n"
        "print(f._grid.proc.pid, flush=True)\n"
        "import time; time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(parent.stdout.readline())
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            os.kill(worker, signal.SIGKILL)
            pytest.fail("the fusion worker outlived its SIGKILLed parent")
    finally:
        parent.kill()
