"""freenect2:// against the real libfreenect2, through our binding (built by scripts/install-kinect.sh).

No Kinect is attached here (CI, developers' PCs): these tests cover what a machine without
one can check — failing cleanly, timed waits, libfreenect2's own replay device fed with
frames the simulated Kinect rendered (through the same listener, reader and conversion as a
USB device), and libfreenect2's C++ Registration against ours (``recon.kinect_geometry``).
They skip, saying why, where the binding is not built.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import ROOT, run_cli
from tunnelbot.drivers.camera import COLOR_SHAPE, DEPTH_SHAPE, open_camera
from tunnelbot.drivers.errors import DeviceNotFoundError, DriverError
from tunnelbot.drivers.freenect2_backend import Freenect2ReplaySource, import_binding, replay_frame_name

try:
    fn2 = import_binding()
except DriverError as err:
    pytest.skip(f"libfreenect2 binding not built ({err})", allow_module_level=True)

from tunnelbot.hil_mocks.kinect_camera import DEFAULT_COLOR_INTRINSICS, DEFAULT_DEPTH_INTRINSICS
from tunnelbot.recon.kinect_geometry import COLOR_Q, DepthCamera, Registration, distort_pixels

NO_KINECT = pytest.mark.skipif(bool(fn2.Context().enumerate()), reason="a Kinect v2 is connected")

#: libfreenect2's IrCameraParams of the simulated camera, for its raw (mirrored) images
_D = DEFAULT_DEPTH_INTRINSICS
IR_RAW = dict(fx=_D.fx, fy=_D.fy, cx=511.0 - _D.cx, cy=_D.cy, k1=_D.k1, k2=_D.k2, k3=_D.k3, p1=_D.p1, p2=-_D.p2)


def factory_params(shift_m: float = 52.0, shift_d: float = 863.0) -> dict:
    """ColorCameraParams for the simulated color camera: its pinhole at shift_d (mirrored, as a
    device reports them), with small quadratic and cubic terms so every coefficient is exercised."""
    c = DEFAULT_COLOR_INTRINSICS
    ir = IR_RAW
    terms = ((3, 0), (0, 3), (2, 1), (1, 2), (2, 0), (0, 2), (1, 1), (1, 0), (0, 1), (0, 0))
    p = {f"{a}_x{i}y{j}": 0.0 for a in ("mx", "my") for i, j in terms}
    # a color pixel offset (px) = coefficient polynomial(depth offset * 0.01) / COLOR_Q (y) or /(fx COLOR_Q) (x)
    p["mx_x1y0"] = c.fx * COLOR_Q / (ir["fx"] * 0.01) * 1.0
    p["my_x0y1"] = COLOR_Q * c.fy / (ir["fy"] * 0.01)
    p["mx_x0y0"] = c.fx * COLOR_Q * shift_m / shift_d
    p["mx_x2y0"], p["mx_x3y0"], p["my_x1y1"], p["my_x0y3"] = 1e-4, 2e-5, 5e-5, -1e-5
    return dict(fx=c.fx, fy=c.fy, cx=1919.0 - c.cx, cy=c.cy, shift_d=shift_d, shift_m=shift_m, **p)


@pytest.fixture(scope="module")
def sim_frames():
    """Three frames of the short tunnel world from the simulated Kinect (depth mm, BGR color)."""
    from tunnelbot.hil_mocks.kinect_sim import KinectSim
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import load_world

    world = TunnelWorld(load_world(ROOT / "configs/worlds/short.yaml"))
    ks = KinectSim(world, seed=5)
    out = []
    for i, s in enumerate((2.0, 2.1, 2.2)):
        T_wb = np.eye(4)
        a = float(world.heading(s))
        T_wb[:3, :3] = [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
        T_wb[:3, 3] = world.centerline(s)[:3, 3]
        out.append(ks.render(T_wb, 1.0 + i / 30))
    return out


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)


@NO_KINECT
def test_no_device_is_one_line_exit_2_and_nothing_on_stdout(tmp_path):
    route = tmp_path / "route.yaml"
    route.write_text("levelling: {enabled: false}\ncapture: stop-and-scan\nscan_spacing: 0.4\nspeed: 0.4\n"
                     "waypoints:\n  - [0.0, 0.0]\n  - [1.0, 0.0]\n")  # fmt: skip
    res = run_cli("scan", "--robot", "/dev/null", "--kinect", "freenect2://", "--route", str(route),
                  "--out", str(tmp_path / "rec"), timeout=60)  # fmt: skip
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert res.stdout == ""  # libfreenect2's own log lines ("enumerating devices...") went to logging
    assert res.stderr.strip().splitlines() == [
        "tunnelbot scan: error: freenect2://: no Kinect v2 found (libfreenect2 enumerated 0 devices); check the"
        " USB 3 port, the sensor's power supply and libfreenect2's udev rules"
    ]


@NO_KINECT
def test_unknown_serial_is_an_exception_naming_it_not_a_crash():
    # in a child process: pylibfreenect2's null device segfaulted exactly here
    res = _python(
        "from tunnelbot.drivers import _freenect2 as m\n"
        "try:\n    m.open_device(m.Context(), '299150235147', 'cpu')\n"
        "except m.OpenError as e:\n    print('OpenError:', e)\n"
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout == "OpenError: Kinect v2 299150235147: not connected (libfreenect2 found no Kinect v2)\n"
    with pytest.raises(DeviceNotFoundError, match="no Kinect v2"):
        open_camera("freenect2://299150235147").open()


@pytest.mark.parametrize(
    ("address", "fragment"),
    [
        ("freenect2://?pipeline=cuda", "built without the cuda pipeline"),
        ("freenect2://?pipeline=opengl", "opengl"),
        ("freenect2://?pipeline=vulkan", "pipeline 'vulkan'"),
    ],
)
def test_a_pipeline_it_cannot_make_is_one_line(address, fragment):
    with pytest.raises(DriverError) as err:
        open_camera(address).open()
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_opengl_without_a_display_is_refused_before_libfreenect2_can_exit(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(fn2.PipelineError, match="opengl"):
        fn2.check_pipeline("opengl")  # built without it here; with it, "needs a display"
    fn2.check_pipeline("cpu")


def test_a_timed_wait_returns_on_time_and_stop_leaves_no_reader():
    dev = fn2.open_replay([], [], "cpu", 0.0)  # a device that never sends a frame
    assert dev.start(color=True, depth=False) is True
    t0 = time.monotonic()
    assert dev.wait(250) is None
    took = time.monotonic() - t0
    assert 0.2 <= took < 1.5, took
    assert dev.stop() is True and dev.close() is True
    with pytest.raises(RuntimeError, match="closed"):
        dev.wait(10)  # a closed device is an exception, never a crash
    # through the backend: start/stop/start/stop leaves no reader thread behind
    src = Freenect2ReplaySource(files=(), ir_params=IR_RAW, color_params=factory_params())
    before = threading.active_count()
    cam = open_camera("freenect2://", replay=src, wait_ms=100)
    for _ in range(2):
        cam.start()
        t0 = time.monotonic()
        with pytest.raises(DriverError, match="no frame"):
            cam.read(timeout=0.3)
        assert time.monotonic() - t0 < 1.5
        cam.stop()
    cam.close()
    assert threading.active_count() <= before


def test_replayed_jpeg_frames_reach_the_backend_with_their_clocks(sim_frames, tmp_path):
    files = []
    for i, f in enumerate(sim_frames):
        ts, seq = 8000 + 267 * i, 40 + i  # 0.125 ms ticks, ~30 Hz
        raw = np.ascontiguousarray(f.color[:, ::-1])  # a Kinect's JPEGs are mirrored
        ok, jpg = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok
        path = tmp_path / replay_frame_name(ts, seq)
        path.write_bytes(jpg.tobytes())
        files.append(str(path))
    src = Freenect2ReplaySource(files=tuple(files), ir_params=IR_RAW, color_params=factory_params(), interval=0.15)
    with open_camera("freenect2://", replay=src) as cam:
        got = [cam.read(timeout=5) for _ in sim_frames]
        cal = cam.calibration
    assert [g.sequence for g in got] == [40, 41, 42]
    assert [g.device_timestamp for g in got] == [8000, 8267, 8534]
    assert got[1].device_time == pytest.approx(8267 * 1.25e-4)
    for g, f in zip(got, sim_frames, strict=True):
        assert g.color.shape == COLOR_SHAPE and g.color.dtype == np.uint8 and g.color.flags.c_contiguous
        err = np.abs(g.color.astype(np.int16) - f.color.astype(np.int16))
        assert err.mean() < 2.0, err.mean()  # decoded by libfreenect2's TurboJPEG, un-mirrored by us
        assert g.depth.shape == DEPTH_SHAPE and not g.depth.any()  # a color-only replay measures no depth
    # the parameters given to libfreenect2's device come back as the flipped images' intrinsics
    assert cal.depth.cx == pytest.approx(_D.cx, abs=1e-4) and cal.depth.fx == pytest.approx(_D.fx, rel=1e-6)
    assert cal.factory_color.shift_m == pytest.approx(52.0) and cal.mirrored_factory


def test_a_depth_replay_is_refused_in_one_line(tmp_path):
    # libfreenect2's replay decodes a .depth packet, then blocks for ever in its packet pool, and its
    # stop() joins that thread: the process would hang on close. Refused until that is solved.
    src = Freenect2ReplaySource(files=(replay_frame_name(8000, 40, "depth"),), ir_params=IR_RAW,
                                color_params=factory_params())  # fmt: skip
    with pytest.raises(DriverError, match="depth replay") as err:
        open_camera("freenect2://", replay=src).open()
    assert "\n" not in str(err.value)


def test_libfreenect2_registration_agrees_with_ours(sim_frames):
    f = sim_frames[0]
    raw_depth = np.ascontiguousarray(f.depth[:, ::-1])  # as libfreenect2 delivers it
    raw_bgrx = np.concatenate([f.color[:, ::-1], np.full((*f.color.shape[:2], 1), 255, np.uint8)], axis=2)
    factory = factory_params()
    theirs = fn2.Registration(IR_RAW, factory)
    und_t, reg_t, _big, map_t = theirs.apply(np.ascontiguousarray(raw_bgrx), raw_depth, True)
    # ours, as the backend uses it: flipped frames, intrinsics of the flipped images
    ours = Registration(DepthCamera(**{k: getattr(_D, k) for k in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2",
                                                                    "k3")}), factory=factory)  # fmt: skip
    res = ours.apply(f.depth, f.color)
    und_t = und_t[:, ::-1]
    both = (und_t > 0) & (res.undistorted > 0)
    assert both.mean() > 0.3
    assert (np.abs(und_t - res.undistorted)[both] <= 1.0).mean() > 0.999  # mm
    # where they differ on validity: only pixels whose distorted position lies in [-1.5, -0.5) px,
    # which libfreenect2's (int)(x + 0.5) truncates onto row/column 0 and our floor leaves outside
    raw_cam = DepthCamera(**{k: IR_RAW[k] for k in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")})
    vv, uu = np.mgrid[0:424, 0:512].astype(np.float64)
    ud, vd = distort_pixels(uu, vv, raw_cam)
    quirk = (((ud >= -1.5) & (ud < -0.5)) | ((vd >= -1.5) & (vd < -0.5)))[:, ::-1]
    assert not ((und_t > 0) != (res.undistorted > 0))[~quirk].any()
    assert quirk.mean() < 0.005
    np.testing.assert_array_equal(theirs.undistort(raw_depth)[:, ::-1], und_t)
    # color pixels: libfreenect2's float positions vs our integer ones, within 0.5 px
    v, u = np.nonzero(res.undistorted > 0)
    z = res.undistorted[v, u]
    cx, cy = theirs.map_points(511 - u, v, z)  # raw column of flipped column u
    cols, rows = ours.color_pixels(ours._oriented(res.undistorted))
    cols, rows = cols[:, ::-1][v, u], rows[:, ::-1][v, u]  # raw color column, raw depth orientation
    inside = cols >= 0
    assert inside.mean() > 0.7  # the depth camera sees more rows than the color camera
    assert np.abs(cols[inside] - cx[inside]).max() <= 0.5 + 1e-3
    assert np.abs(rows[inside] - cy[inside]).max() <= 0.5 + 1e-3
    # the whole apply: the same color pixel (our index is for the flipped color image) and occlusions
    map_t = map_t[:, ::-1]
    idx_t = np.where(map_t >= 0, (map_t // 1920) * 1920 + (1919 - map_t % 1920), -1)
    valid = both & (idx_t >= 0) & (res.color_index >= 0)
    assert (idx_t[valid] == res.color_index[valid]).mean() > 0.995
    col_t = reg_t[:, ::-1, :3]
    shown = valid & (col_t.any(axis=2)) & (res.registered.any(axis=2))
    assert shown.sum() > 0.25 * valid.sum()
    assert (col_t[shown] == res.registered[shown]).all(axis=1).mean() > 0.995
    hidden_t, hidden_o = valid & ~col_t.any(axis=2), res.occluded & valid
    assert (hidden_t == hidden_o).mean() > 0.995


def test_binding_loads_without_ld_library_path():
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}  # its RUNPATH names libfreenect2's lib/
    code = "from tunnelbot.drivers import _freenect2 as m; print(m.LIBFREENECT2_VERSION)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 0 and res.stdout == "0.2.0\n", res.stderr
    assert Path(fn2.__file__).parent == ROOT / "drivers"


def test_misuse_is_an_exception_never_a_crash():
    # in a child process, so that a segfault would show as its exit status
    res = _python(
        "import threading, numpy as np\n"
        "from tunnelbot.drivers import _freenect2 as m\n"
        "d = m.open_replay([], [], 'cpu', 0.0)\n"
        "assert d.start(color=True, depth=False)\n"
        "out = []\n"
        "t = threading.Thread(target=lambda: out.append(d.wait(400)))\n"
        "t.start()\n"
        "import time; time.sleep(0.05)\n"
        "assert d.close()\n"  # while the other thread waits
        "t.join()\n"
        "print('waited', out)\n"
        "r = m.Registration({'fx': 1.0}, {})\n"
    )
    assert res.stdout == "waited [None]\n", (res.returncode, res.stderr)
    assert res.returncode == 1 and "KeyError" in res.stderr and "lack" in res.stderr
    reg = fn2.Registration(IR_RAW, factory_params())
    with pytest.raises(ValueError, match="424x512"):
        reg.undistort(np.zeros((10, 10), np.float32))
    with pytest.raises(ValueError, match="1080x1920x4"):
        reg.apply(np.zeros((1080, 1920, 3), np.uint8), np.zeros((424, 512), np.float32), True)
    with pytest.raises(IndexError):
        reg.map_points([600], [0], [1000.0])
