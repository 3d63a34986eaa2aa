"""freenect2:// with a stand-in for the pylibfreenect2 binding (no Kinect, no libfreenect2 here).

The stand-in mimics the binding's observable behaviour: ``enumerateDevices`` counts,
``openDevice`` hands back a handle even when there is no device (calling into that one
would crash the real process, so the stand-in records it as a failure), pipelines
exist only if "built in", frames are mirrored float32 mm / BGRX with 0.125 ms ticks.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import types
from types import SimpleNamespace

import numpy as np
import pytest
from tunnelbot.drivers.camera import COLOR_SHAPE, DEPTH_SHAPE, open_camera
from tunnelbot.drivers.errors import DeviceNotFoundError, DriverError
from tunnelbot.drivers.freenect2_backend import PIPELINE_ORDER
from waiting import wait_for

IR_PARAMS = dict(fx=365.5, fy=365.5, cx=250.0, cy=205.0, k1=0.09, k2=-0.27, k3=0.09, p1=0.001, p2=0.002)
_POLY = ("x3y0", "x0y3", "x2y1", "x1y2", "x2y0", "x0y2", "x1y1", "x1y0", "x0y1", "x0y0")
COLOR_PARAMS = dict(
    fx=1081.37, fy=1081.37, cx=959.5, cy=539.5, shift_d=863.0, shift_m=52.0,
    **{f"{a}_{b}": 0.01 for a in ("mx", "my") for b in _POLY},
)  # fmt: skip


class _Frame:
    def __init__(self, data: np.ndarray, timestamp: int, sequence: int):
        self._data, self.timestamp, self.sequence = data, timestamp, sequence

    def asarray(self, dtype=None):
        return self._data if dtype is None else self._data.astype(dtype, copy=False)


def make_binding(*, devices: int, pipelines=("CpuPacketPipeline",)) -> tuple[types.ModuleType, dict]:
    log: dict = {"opened": [], "null_handle_calls": [], "released": 0, "started": 0, "stopped": 0}
    mod = types.ModuleType("pylibfreenect2")
    mod.FrameType = SimpleNamespace(Color=1, Ir=2, Depth=4)
    for name in pipelines:
        setattr(mod, name, type(name, (), {}))

    cols = np.arange(512, dtype=np.float32)
    raw_depth = np.broadcast_to(1000.0 + cols, DEPTH_SHAPE).copy()  # mirrored: mm grows with raw column
    raw_ir = np.broadcast_to(cols * 2.0, DEPTH_SHAPE).copy()
    raw_color = np.zeros((1080, 1920, 4), np.uint8)
    raw_color[..., 0] = (np.arange(1920) % 256).astype(np.uint8)
    raw_color[..., 3] = 255  # the X of BGRX

    class Listener:
        def __init__(self, types_):
            self.types, self.k, self.device = types_, 0, None

        def waitForNewFrame(self, frame_map=None):  # the binding's blocking signature
            time.sleep(0.005)
            self.k += 1
            ts = 8000 * self.k  # one second per frame in 0.125 ms ticks
            return {
                "depth": _Frame(raw_depth, ts, self.k),
                "ir": _Frame(raw_ir, ts, self.k),
                "color": _Frame(raw_color, ts + 3, self.k + 100),
            }

        def release(self, frames):
            log["released"] += 1

    class NullHandle:
        def __getattr__(self, name):
            log["null_handle_calls"].append(name)  # the real one would kill the process here
            raise RuntimeError("stand-in: call into a null device handle")

    class Device:
        def setColorFrameListener(self, listener):
            self.listener = listener

        def setIrAndDepthFrameListener(self, listener):
            self.listener = listener

        def start(self):
            log["started"] += 1
            return True

        def stop(self):
            log["stopped"] += 1

        def close(self):
            log["closed"] = True

        def getIrCameraParams(self):
            return SimpleNamespace(**IR_PARAMS)

        def getColorCameraParams(self):
            return SimpleNamespace(**COLOR_PARAMS)

    class Freenect2:
        def enumerateDevices(self):
            return devices

        def getDeviceSerialNumber(self, i):
            if i >= devices:
                raise RuntimeError("stand-in: no such device index")
            return f"00{i}4455".encode()

        def openDevice(self, name, pipeline=None):
            log["opened"].append((name, type(pipeline).__name__))
            return Device() if devices else NullHandle()

    mod.Freenect2 = Freenect2
    mod.SyncMultiFrameListener = Listener
    return mod, log


def test_missing_binding_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylibfreenect2", None)  # as if not installed
    cam = open_camera("freenect2://")
    with pytest.raises(DriverError) as err:
        cam.open()
    msg = str(err.value)
    assert "\n" not in msg
    assert "pylibfreenect2" in msg and "libfreenect2 from source" in msg and "tunnelbot[freenect2]" in msg


def test_no_device_is_a_clear_error_and_never_touches_a_handle(monkeypatch):
    mod, log = make_binding(devices=0)
    monkeypatch.setitem(sys.modules, "pylibfreenect2", mod)
    with pytest.raises(DeviceNotFoundError) as err:
        open_camera("freenect2://").open()
    assert "no Kinect v2 found" in str(err.value) and "\n" not in str(err.value)
    assert log["opened"] == [] and log["null_handle_calls"] == []


def test_unknown_serial_lists_the_connected_ones(monkeypatch):
    mod, log = make_binding(devices=2)
    monkeypatch.setitem(sys.modules, "pylibfreenect2", mod)
    with pytest.raises(DeviceNotFoundError, match="no Kinect v2 with serial 999; found 0004455, 0014455"):
        open_camera("freenect2://999").open()
    assert log["opened"] == []


@pytest.mark.parametrize(
    "built, requested, used",
    [
        (("CpuPacketPipeline",), "cuda", "cpu"),
        (("CpuPacketPipeline", "OpenCLPacketPipeline"), "cuda", "opencl"),
        (("CpuPacketPipeline", "OpenCLPacketPipeline"), "opengl", "cpu"),
        (("CpuPacketPipeline", "OpenGLPacketPipeline", "CudaPacketPipeline"), None, "cuda"),
        (("CpuPacketPipeline",), "cpu", "cpu"),
    ],
)
def test_pipeline_falls_back_in_the_stated_order(monkeypatch, caplog, built, requested, used):
    mod, log = make_binding(devices=1, pipelines=built)
    monkeypatch.setitem(sys.modules, "pylibfreenect2", mod)
    address = "freenect2://" + (f"?pipeline={requested}" if requested else "")
    cam = open_camera(address)
    with caplog.at_level(logging.WARNING):
        cam.open()
    assert cam.pipeline == used
    assert log["opened"][0][1].lower().startswith(used)
    fell_back = requested is not None and requested != used
    assert ("built without" in caplog.text) == fell_back
    assert PIPELINE_ORDER == ("cuda", "opencl", "opengl", "cpu")
    cam.close()


def test_frames_are_unmirrored_with_real_units_and_clocks(monkeypatch):
    mod, log = make_binding(devices=1)
    monkeypatch.setitem(sys.modules, "pylibfreenect2", mod)
    before = threading.active_count()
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
    assert log["started"] == 1 and log["stopped"] == 1 and log.get("closed")
    assert log["released"] >= 3  # every FrameMap handed back to libfreenect2
    wait_for(lambda: threading.active_count() <= before, 3.0, "the reader thread to end after close")
