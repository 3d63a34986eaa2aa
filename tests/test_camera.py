"""The camera interface: sim:// across a real socket, replay:// of datasets and recordings, addresses."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import shared_data
from tunnelbot.drivers.camera import (
    COLOR_SHAPE,
    DEPTH_SHAPE,
    CameraCalibration,
    CameraModel,
    EndOfStream,
    KinectFrame,
    open_camera,
    parse_address,
)
from tunnelbot.drivers.errors import DeviceNotFoundError, DriverError, LinkLostError
from tunnelbot.hil_mocks.kinect_server import KinectServer
from waiting import wait_for

DEPTH_K = {"width": 512, "height": 424, "fx": 366.9, "fy": 364.8, "cx": 243.0, "cy": 207.7, "k1": 0.0966}
COLOR_K = {"width": 1920, "height": 1080, "fx": 1059.9, "fy": 1053.9, "cx": 954.9, "cy": 523.7}

# A tiny stand-in renderer (the real one is hil_mocks.kinect_sim): a wall whose distance
# (mm) encodes the pose's x and the time, so the test can tell which render it received.
RENDERER = textwrap.dedent(
    """
    import numpy as np
    from types import SimpleNamespace

    class WallRenderer:
        depth_intrinsics = {DEPTH_K!r}
        color_intrinsics = {COLOR_K!r}
        T_depth_color = np.eye(4)

        def render(self, T_world_base, t):
            z = np.float32(2000.0 + 1000.0 * T_world_base[0, 3])
            depth = np.full((424, 512), z, np.float32)
            depth[:, :8] = 0.0  # invalid pixels exist
            ir = np.full((424, 512), 1234.5, np.float32)
            color = np.zeros((1080, 1920, 3), np.uint8)
            color[..., 2] = int(t * 10) % 256
            return SimpleNamespace(depth=depth, ir=ir, color=color, time=t)
    """
).format(DEPTH_K=DEPTH_K, COLOR_K=COLOR_K)
namespace: dict = {}
exec(RENDERER, namespace)
WallRenderer = namespace["WallRenderer"]


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def _check_kinect_frame(f: KinectFrame) -> None:
    assert f.depth.shape == DEPTH_SHAPE and f.depth.dtype == np.float32
    assert f.ir.shape == DEPTH_SHAPE and f.ir.dtype == np.float32
    assert f.color.shape == COLOR_SHAPE and f.color.dtype == np.uint8
    assert isinstance(f.device_timestamp, int) and isinstance(f.sequence, int)
    assert 0 < f.host_time_ns <= time.monotonic_ns()


def test_sim_frames_cross_a_process_boundary(tmp_path):
    sock = tmp_path / "kinect.sock"
    server_code = RENDERER + textwrap.dedent(
        f"""
        import sys, time
        from tunnelbot.hil_mocks.kinect_server import KinectServer
        t0 = time.monotonic()
        def pose():
            t = time.monotonic() - t0
            T = np.eye(4); T[0, 3] = 0.1 * t
            return T, t
        with KinectServer(WallRenderer(), pose, listen={str(sock)!r}, rate=30.0) as srv:
            print(srv.address, flush=True)
            sys.stdin.read()
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", server_code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        address = proc.stdout.readline().strip()
        assert address == f"sim://{sock}"
        with open_camera(address) as cam:
            frames = [cam.read(timeout=10) for _ in range(6)]
            cal = cam.calibration
        for f in frames:
            _check_kinect_frame(f)
            sim_t = f.device_time
            assert f.device_timestamp == round(sim_t / 1.25e-4)
            # units: mm, as rendered for the pose the frame says it was rendered at
            assert f.depth[0, 100] == pytest.approx(2000.0 + 1000.0 * f.T_world_base[0, 3], abs=1e-3)
            assert f.T_world_base[0, 3] == pytest.approx(0.1 * sim_t, abs=0.02)
            assert np.all(f.depth[:, :8] == 0) and f.ir[5, 5] == np.float32(1234.5)
        seqs = [f.sequence for f in frames]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        host = [f.host_time_ns for f in frames]
        assert host == sorted(host)
        dev = np.diff([f.device_time for f in frames])
        # paced on the wall clock at 30 Hz: never faster; slower only when the machine is busy
        assert np.all(dev > 0) and 0.5 / 30 <= np.median(dev) <= 0.5, dev
        assert (cal.depth.fx, cal.depth.k1, cal.color.cx) == (DEPTH_K["fx"], DEPTH_K["k1"], COLOR_K["cx"])
        np.testing.assert_array_equal(cal.T_depth_color, np.eye(4))
    finally:
        proc.stdin.close()
        proc.wait(timeout=10)
    assert proc.returncode == 0
    assert not sock.exists()


def test_sim_clock_pacing_gives_30_frames_per_simulated_second():
    clock = SimpleNamespace(t=0.0)
    with KinectServer(WallRenderer(), lambda: (_pose(clock.t), clock.t), pacing="sim") as srv:
        assert srv.address.startswith("sim://127.0.0.1:")
        with open_camera(srv.address) as cam:
            wait_for(lambda: srv.clients, 5.0, "the camera to connect to the server")
            got = []
            for step in range(200):  # 2 simulated seconds in 10 ms steps, as fast as we can
                clock.t = step * 0.01
                if srv.tick(clock.t):
                    got.append((clock.t, cam.read(timeout=5)))
        assert srv.stats.frames_rendered == len(got)
    assert len(got) == 60
    for t, f in got:
        assert f.device_time == pytest.approx(t, abs=1.25e-4)
        assert f.depth[0, 100] == pytest.approx(2000.0 + 1000.0 * t)
    assert [f.sequence for _, f in got] == list(range(got[0][1].sequence, got[0][1].sequence + 60))


def test_sim_camera_reports_server_shutdown_and_loss():
    clock = SimpleNamespace(t=0.0)
    srv = KinectServer(WallRenderer(), lambda: (_pose(0.0), clock.t), pacing="sim").start()
    cam = open_camera(srv.address)
    cam.open()
    cam.start()
    wait_for(lambda: srv.clients, 5.0, "the camera to connect to the server")
    srv.request()
    assert cam.read(timeout=5).sequence == 1
    srv.stop()  # a clean BYE: iteration simply ends
    assert list(cam) == []
    with pytest.raises(EndOfStream):
        cam.read(timeout=1)
    cam.close()


def test_sim_camera_link_lost_when_the_server_process_dies(tmp_path):
    sock = tmp_path / "k.sock"
    code = RENDERER + textwrap.dedent(
        f"""
        import numpy as np, time
        from tunnelbot.hil_mocks.kinect_server import KinectServer
        srv = KinectServer(WallRenderer(), lambda: (np.eye(4), time.monotonic()), listen={str(sock)!r}).start()
        print(srv.address, flush=True)
        time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        address = proc.stdout.readline().strip()
        with open_camera(address) as cam:
            cam.read(timeout=10)
            proc.kill()
            with pytest.raises(LinkLostError, match=r"k\.sock"):
                for _ in range(100):
                    cam.read(timeout=5)
    finally:
        proc.kill()
        proc.wait(timeout=10)


@pytest.mark.slow
def test_sim_camera_with_the_real_renderer():
    """hil_mocks.kinect_sim's frames through the transport keep the real backend's shapes and units."""
    kinect_sim = pytest.importorskip("tunnelbot.hil_mocks.kinect_sim")
    world_mod = pytest.importorskip("tunnelbot.hil_mocks.world")
    world_config = pytest.importorskip("tunnelbot.hil_mocks.world_config")
    world = world_mod.TunnelWorld(world_config.WorldConfig())
    sim = kinect_sim.KinectSim(world, seed=3)
    T = world.centerline(3.0)
    with (
        KinectServer(sim, lambda: (T, 0.5), pacing="sim") as srv,
        open_camera(srv.address) as cam,
    ):
        wait_for(lambda: srv.clients, 10.0, "the camera to connect to the server")
        srv.request()
        f = cam.read(timeout=60)
        cal = cam.calibration
    _check_kinect_frame(f)
    valid = f.depth[f.depth > 0]
    assert valid.size > 0.3 * f.depth.size
    assert 450 <= valid.min() and valid.max() <= 4650  # mm: the 0.5-4.5 m range, plus noise
    assert f.device_time == pytest.approx(0.5, abs=1.25e-4)
    np.testing.assert_array_equal(f.T_world_base, T)
    assert cal.depth.fx == sim.depth_intrinsics.fx and cal.color.width == 1920
    np.testing.assert_allclose(cal.T_depth_color, sim.T_depth_color)


def test_sim_address_without_server():
    with pytest.raises(DeviceNotFoundError, match="no simulated Kinect listening"):
        open_camera("sim:///nonexistent/dir/k.sock").open()


@pytest.mark.parametrize(
    "address, why",
    [
        ("kinect0", "no scheme"),
        ("usb://1", "unknown scheme 'usb'"),
        ("sim://localhost", "HOST:PORT"),
        ("sim://host:notaport", "HOST:PORT"),
        ("replay://", "needs a PATH"),
        ("freenect2://?pipeline=vulkan", "pipeline 'vulkan'"),
        ("freenect2://?depth=on", "unknown option"),
    ],
)
def test_bad_addresses_name_the_address_and_the_accepted_forms(address, why):
    with pytest.raises(DriverError) as err:
        open_camera(address)
    msg = str(err.value)
    assert "\n" not in msg and address in msg and why in msg
    if "option" not in why and "pipeline" not in why:
        assert "freenect2://" in msg and "sim://HOST:PORT" in msg and "replay://PATH" in msg


def test_parse_address_forms():
    assert parse_address("freenect2://") == ("freenect2", "", {})
    assert parse_address("freenect2://0123?pipeline=cuda") == ("freenect2", "0123", {"pipeline": "cuda"})
    assert parse_address("sim:///tmp/a.sock") == ("sim", "/tmp/a.sock", {})
    assert parse_address("sim://127.0.0.1:5000") == ("sim", "127.0.0.1:5000", {})
    assert parse_address("replay:///data/run?1") == ("replay", "/data/run?1", {})


def test_replay_7scenes_frames_and_intrinsics():
    root = shared_data("7scenes-kitchen-a")
    with open_camera(f"replay://{root}", stride=100) as cam:
        k = cam.intrinsics
        assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (640, 480, 585.0, 585.0, 320.0, 240.0)
        frames = list(cam)
    assert [f.sequence for f in frames] == [0, 100, 200]
    f = frames[1]
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8 and f.ir is None
    assert f.device_time == pytest.approx(100 / 30, abs=1.25e-4)  # 0.125 ms ticks
    np.testing.assert_allclose(f.T_world_camera, np.loadtxt(root / "frame-000100.pose.txt"))
    import cv2

    raw = cv2.imread(str(root / "frame-000100.depth.png"), cv2.IMREAD_UNCHANGED)
    assert np.all(f.depth[raw == 65535] == 0)
    np.testing.assert_array_equal(f.depth[raw != 65535], raw[raw != 65535].astype(np.float32))
    assert 500 < np.median(f.depth[f.depth > 0]) < 4000  # millimetres of a kitchen


def test_replay_of_a_recording(tmp_path):
    recording = pytest.importorskip("tunnelbot.drivers.recording")
    cal = CameraCalibration(
        depth=CameraModel(**DEPTH_K), color=CameraModel(**COLOR_K), T_depth_color=np.eye(4), source="test"
    )
    path = tmp_path / "run"
    rng = np.random.default_rng(1)
    written = []
    with recording.RecordingWriter(path, calibration=cal) as w:
        for i in range(3):
            depth = rng.integers(500, 4000, DEPTH_SHAPE).astype(np.float32)
            f = KinectFrame(
                depth=depth,
                ir=rng.random(DEPTH_SHAPE, dtype=np.float32),
                color=rng.integers(0, 255, COLOR_SHAPE, dtype=np.uint8),
                device_timestamp=1000 + 267 * i,
                sequence=10 + i,
                host_time_ns=time.monotonic_ns(),
                T_world_base=_pose(0.1 * i),
            )
            w.write_frame(f, pose=_pose(0.11 * i))
            written.append(f)
    with open_camera(f"replay://{path}") as cam:
        frames = list(cam)
        assert cam.intrinsics.fx == DEPTH_K["fx"]
        odom, _ = cam.last_odometry
    assert [f.sequence for f in frames] == [10, 11, 12]
    for a, b in zip(frames, written, strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.color, b.color)
        assert a.device_timestamp == b.device_timestamp
        np.testing.assert_allclose(a.T_world_base, b.T_world_base)  # truth, not the odometry
    np.testing.assert_allclose(odom, _pose(0.22))


def test_replay_missing_path():
    with pytest.raises(DeviceNotFoundError, match="no such file"):
        open_camera(f"replay://{os.devnull}-missing").open()


def test_stream_format_rejects_foreign_or_inconsistent_data():
    from tunnelbot.firmware_protocol import camera_stream as cs
    from tunnelbot.firmware_protocol.errors import ProtocolError

    parts = cs.encode_frame(
        sequence=7, device_timestamp=800, server_time_ns=1, sim_time=0.1, depth=np.zeros((4, 6), np.float32)
    )
    header = cs.decode_header(parts[0])
    assert (header.sequence, header.depth_shape, header.payload_len) == (7, (4, 6), 96)
    frame = cs.decode_frame(header, b"".join(bytes(p) for p in parts[1:]))
    assert frame.depth.shape == (4, 6) and frame.ir is None and frame.T_world_base is None
    with pytest.raises(ProtocolError, match="magic"):
        cs.decode_header(b"HTTP" + bytes(parts[0])[4:])
    bad = bytearray(parts[0])
    bad[-8:] = (95).to_bytes(8, "little")
    with pytest.raises(ProtocolError, match="payload is 95 bytes"):
        cs.decode_header(bytes(bad))


@pytest.mark.parametrize("sticky", [False, True])
def test_frame_queue_drops_oldest_frame_never_an_error(sticky):
    import queue

    from tunnelbot.drivers.camera import FrameQueue

    def frame(seq: int) -> KinectFrame:
        return KinectFrame(depth=np.zeros((2, 2), np.float32), device_timestamp=seq, sequence=seq, host_time_ns=seq)

    q = FrameQueue(2, sticky_errors=sticky)
    for seq in range(5):
        q.put(frame(seq))
    assert q.dropped == 3
    end = EndOfStream("done")
    q.put(end)  # full: the oldest frame makes room for the end of the stream
    assert q.dropped == 4
    assert q.get(0.1).sequence == 4
    with pytest.raises(EndOfStream):
        q.get(0.1)
    if sticky:
        with pytest.raises(EndOfStream):
            q.get(0.1)
    else:
        with pytest.raises(queue.Empty):
            q.get(0.01)
