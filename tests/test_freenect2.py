"""freenect2:// with a stand-in for our ``_freenect2`` binding: runs where libfreenect2 is not built.

The stand-in keeps the binding's contract (drivers/_freenect2_src/_freenect2.cpp): ``Context``
enumerates serials (str), ``open_device`` raises ``OpenError`` naming the serial and reason,
``check_pipeline`` raises ``PipelineError``, ``Device.wait(ms)`` returns None on timeout or
{name: (array, timestamp, sequence, status)} with mirrored float32 mm / BGRX frames in 0.125 ms
ticks, and libfreenect2's log lines wait in ``drain_log``. tests/test_freenect2_real.py runs
the same paths against the real library.
"""

from __future__ import annotations

import importlib.abc
import logging
import subprocess
import sys
import threading
import time
import types

import numpy as np
import pytest
from conftest import ROOT
from tunnelbot.drivers.camera import COLOR_SHAPE, DEPTH_SHAPE, open_camera
from tunnelbot.drivers.errors import DeviceNotFoundError, DriverError
from tunnelbot.drivers.freenect2_backend import LIBFREENECT2_VERSION, PIPELINE_ORDER
from waiting import wait_for

MODULE = "tunnelbot.drivers._freenect2"
IR_PARAMS = dict(fx=365.5, fy=365.5, cx=250.0, cy=205.0, k1=0.09, k2=-0.27, k3=0.09, p1=0.001, p2=0.002)
_POLY = ("x3y0", "x0y3", "x2y1", "x1y2", "x2y0", "x0y2", "x1y1", "x1y0", "x0y1", "x0y0")
COLOR_PARAMS = dict(
    fx=1081.37, fy=1081.37, cx=959.5, cy=539.5, shift_d=863.0, shift_m=52.0,
    **{f"{a}_{b}": 0.01 for a in ("mx", "my") for b in _POLY},
)  # fmt: skip


def make_binding(*, devices: int, pipelines=("cpu",), open_error: str | None = None, version=LIBFREENECT2_VERSION):
    log: dict = {"opened": [], "started": [], "stopped": 0, "closed": 0, "waits": 0}
    mod = types.ModuleType(MODULE)
    mod.LIBFREENECT2_VERSION = version
    mod.REPLAY_COLOR = True

    class OpenError(RuntimeError):
        pass

    class PipelineError(ValueError):
        pass

    mod.OpenError, mod.PipelineError = OpenError, PipelineError
    lines = [(3, "[Freenect2Impl] enumerating devices...")]
    mod.drain_log = lambda: [lines.pop() for _ in range(len(lines))]
    mod.available_pipelines = lambda: list(pipelines)

    def check_pipeline(name):
        if name not in pipelines:
            raise PipelineError(f"libfreenect2 was built without the {name} pipeline (built: {', '.join(pipelines)})")

    mod.check_pipeline = check_pipeline
    serials = [f"00{i}4455" for i in range(devices)]
    cols = np.arange(512, dtype=np.float32)
    raw_depth = np.broadcast_to(1000.0 + cols, DEPTH_SHAPE).copy()  # mirrored: mm grows with raw column
    raw_ir = np.broadcast_to(cols * 2.0, DEPTH_SHAPE).copy()
    raw_color = np.zeros((1080, 1920, 4), np.uint8)
    raw_color[..., 0] = (np.arange(1920) % 256).astype(np.uint8)
    raw_color[..., 3] = 255  # the X of BGRX

    class Device:
        def __init__(self, serial, pipeline):
            self.serial, self.pipeline, self.k, self.running = serial, pipeline, 0, False

        def start(self, color=True, depth=True):
            log["started"].append((color, depth))
            self.running = True
            return True

        def stop(self):
            log["stopped"] += 1
            self.running = False
            return True

        def close(self):
            log["closed"] += 1
            return True

        def wait(self, timeout_ms):
            log["waits"] += 1
            if not self.running:
                time.sleep(timeout_ms / 1000)
                return None
            time.sleep(0.005)
            self.k += 1
            ts = 8000 * self.k  # one second per frame in 0.125 ms ticks
            lines.append((2, "[DepthPacketStreamParser] 1 packets were lost"))
            return {
                "depth": (raw_depth.copy(), ts, self.k, 0),
                "ir": (raw_ir.copy(), ts, self.k, 0),
                "color": (raw_color.copy(), ts + 3, self.k + 100, 0),
            }

        def ir_params(self):
            return dict(IR_PARAMS)

        def color_params(self):
            return dict(COLOR_PARAMS)

    class Context:
        def enumerate(self):
            return list(serials)

    def open_device(ctx, serial, pipeline="cpu"):
        log["opened"].append((serial, pipeline))
        if open_error:
            raise OpenError(f"Kinect v2 {serial}: libfreenect2 could not open it: {open_error}")
        if serial not in serials:
            raise OpenError(f"Kinect v2 {serial}: not connected")
        return Device(serial, pipeline)

    mod.Context, mod.open_device = Context, open_device
    return mod, log


@pytest.fixture
def binding(monkeypatch):
    def install(**kw):
        mod, log = make_binding(**kw)
        monkeypatch.setitem(sys.modules, MODULE, mod)
        return log

    return install


class _FailingLoader(importlib.abc.MetaPathFinder):
    """Makes importing the binding fail the way a missing or mismatched libfreenect2.so does."""

    def __init__(self, message: str):
        self.message = message

    def find_spec(self, name, path=None, target=None):
        if name == MODULE:
            raise ImportError(self.message)
        return None


def test_missing_binding_says_what_to_run(monkeypatch):
    monkeypatch.setitem(sys.modules, MODULE, None)  # as if never built
    with pytest.raises(DriverError) as err:
        open_camera("freenect2://").open()
    msg = str(err.value)
    assert "\n" not in msg and "not built" in msg and "scripts/install-kinect.sh" in msg


@pytest.mark.parametrize(
    ("message", "fragment"),
    [
        ("libfreenect2.so.0.2: cannot open shared object file: No such file or directory", "cannot load libfreenect2"),
        ("_freenect2.so: undefined symbol: _ZN12libfreenect28Freenect2C1EPv", "not the one it was built against"),
    ],
)
def test_a_missing_or_other_libfreenect2_is_one_line(monkeypatch, message, fragment):
    monkeypatch.delitem(sys.modules, MODULE, raising=False)
    monkeypatch.setattr(sys, "meta_path", [_FailingLoader(message), *sys.meta_path])
    with pytest.raises(DriverError) as err:
        open_camera("freenect2://").open()
    assert fragment in str(err.value) and "install-kinect.sh" in str(err.value) and "\n" not in str(err.value)


def test_a_binding_for_another_libfreenect2_version_is_refused(binding):
    binding(devices=1, version="0.3.0")
    with pytest.raises(DriverError, match=r"built against libfreenect2 0\.3\.0, tunnelbot needs 0\.2\.0"):
        open_camera("freenect2://").open()


_CLI = """
import sys
sys.argv[0] = "tunnelbot"
{setup}
from tunnelbot.robot.cli import main
sys.exit(main(["-q", "scan", "--robot", "/dev/null", "--kinect", {address!r}, "--route", {route!r}, "--out", {out!r}]))
"""


@pytest.mark.parametrize(
    ("setup", "address", "fragment"),
    [
        (f"sys.modules[{MODULE!r}] = None", "freenect2://", "binding is not built"),
        ("", "freenect2://?pipeline=vulkan", "pipeline 'vulkan'"),
        (
            "import importlib.abc\nclass F(importlib.abc.MetaPathFinder):\n def find_spec(self, n, p=None, t=None):\n"
            f"  if n == {MODULE!r}: raise ImportError('libfreenect2.so.0.2: cannot open shared object file')\n"
            "sys.meta_path.insert(0, F())",
            "freenect2://",
            "cannot load libfreenect2",
        ),
    ],
)
def test_bad_setups_through_the_cli_are_one_line_exit_2_nothing_on_stdout(tmp_path, setup, address, fragment):
    route = tmp_path / "route.yaml"
    route.write_text("levelling: {enabled: false}\ncapture: stop-and-scan\nspeed: 0.4\nwaypoints: [[0, 0], [1, 0]]\n")
    code = _CLI.format(setup=setup, address=address, route=str(route), out=str(tmp_path / "rec"))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tunnelbot scan: error: ") and fragment in lines[0], res.stderr


def test_no_device_is_a_clear_error_and_never_opens(binding):
    log = binding(devices=0)
    with pytest.raises(DeviceNotFoundError) as err:
        open_camera("freenect2://").open()
    assert "no Kinect v2 found" in str(err.value) and "\n" not in str(err.value)
    assert log["opened"] == []


def test_unknown_serial_lists_the_connected_ones(binding):
    log = binding(devices=2)
    with pytest.raises(DeviceNotFoundError, match="no Kinect v2 with serial 999; found 0004455, 0014455"):
        open_camera("freenect2://999").open()
    assert log["opened"] == []


def test_a_busy_device_is_one_line_naming_serial_and_reason(binding):
    binding(devices=1, open_error="failed to open Kinect v2: @2:3 LIBUSB_ERROR_BUSY Resource busy")
    with pytest.raises(DeviceNotFoundError) as err:
        open_camera("freenect2://0004455").open()
    msg = str(err.value)
    assert "0004455" in msg and "LIBUSB_ERROR_BUSY" in msg and "\n" not in msg


@pytest.mark.parametrize(
    ("built", "requested", "used"),
    [(("cpu",), None, "cpu"), (("cuda", "opencl", "cpu"), None, "cpu"), (("opencl", "cpu"), "opencl", "opencl")],
)
def test_the_pipeline_is_the_one_named_cpu_by_default(binding, built, requested, used):
    log = binding(devices=1, pipelines=built)
    cam = open_camera("freenect2://" + (f"?pipeline={requested}" if requested else ""))
    cam.open()
    assert cam.pipeline == used and log["opened"] == [("0004455", used)]
    cam.close()
    assert PIPELINE_ORDER == ("cuda", "opencl", "opengl", "cpu")


def test_a_pipeline_not_built_is_refused_before_any_device(binding):
    log = binding(devices=0, pipelines=("cpu",))
    with pytest.raises(DriverError, match="built without the cuda pipeline") as err:
        open_camera("freenect2://?pipeline=cuda").open()
    assert not isinstance(err.value, DeviceNotFoundError) and log["opened"] == []


def test_frames_are_unmirrored_with_real_units_clocks_and_the_log_forwarded(binding, caplog):
    log = binding(devices=1)
    before = threading.active_count()
    with caplog.at_level(logging.DEBUG, logger="tunnelbot.drivers.libfreenect2"):
        with open_camera("freenect2://0004455") as cam:
            frames = [cam.read(timeout=5) for _ in range(3)]
            cal = cam.calibration
    for f in frames:
        assert f.depth.shape == DEPTH_SHAPE and f.depth.dtype == np.float32
        assert f.ir.shape == DEPTH_SHAPE and f.ir.dtype == np.float32
        assert f.color.shape == COLOR_SHAPE and f.color.dtype == np.uint8 and f.color.flags.c_contiguous
        # flipped: the raw last column is now the first
        assert f.depth[10, 0] == 1000.0 + 511 and f.depth[10, 511] == 1000.0
        assert f.ir[0, 0] == 2.0 * 511
        assert f.color[0, 0, 0] == 1919 % 256 and f.color[0, 1919, 0] == 0
        assert f.device_time == pytest.approx(f.sequence * 1.0)  # 8000 ticks of 0.125 ms
    assert [f.sequence for f in frames] == sorted(f.sequence for f in frames)
    # intrinsics for the flipped images; the factory registration parameters as the device gave them
    assert cal.depth.cx == 511.0 - IR_PARAMS["cx"] and cal.depth.p2 == -IR_PARAMS["p2"]
    assert cal.depth.p1 == IR_PARAMS["p1"] and cal.depth.k1 == IR_PARAMS["k1"]
    assert cal.color.cx == 1919.0 - COLOR_PARAMS["cx"]
    assert cal.factory_color.shift_m == 52.0 and cal.mirrored_factory
    assert log["started"] == [(True, True)] and log["stopped"] == 1 and log["closed"] == 1
    # libfreenect2's lines went to logging, a level below its own (its warning is our info)
    lost = [r for r in caplog.records if "packets were lost" in r.getMessage()]
    assert lost and all(r.levelno == logging.INFO for r in lost)
    wait_for(lambda: threading.active_count() <= before, 3.0, "the reader thread to end after close")


def test_stop_waits_for_the_reader_so_a_restart_has_one(binding):
    binding(devices=1)
    cam = open_camera("freenect2://", wait_ms=50)
    cam.open()
    for _ in range(3):
        cam.start()
        cam.read(timeout=5)
        cam.stop()
        assert not [t for t in threading.enumerate() if t.name.startswith("freenect2-")]
    cam.close()
