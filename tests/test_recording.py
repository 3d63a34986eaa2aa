"""Recordings: exact round trip, standard readers (rosbags, mcap), crash recovery, disk-full stops."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tunnelbot.drivers.camera import CameraCalibration, CameraModel, KinectFrame
from tunnelbot.drivers.errors import DriverError
from tunnelbot.drivers.recording import (
    RecordingError,
    RecordingFullError,
    RecordingReader,
    RecordingWriter,
    recover,
)

CAL = CameraCalibration(
    depth=CameraModel(
        width=512, height=424, fx=364.785, fy=365.491, cx=257.812, cy=207.425, k1=0.09, k2=-0.27, k3=0.09
    ),
    color=CameraModel(width=1920, height=1080, fx=1081.37, fy=1081.37, cx=959.5, cy=539.5),
    T_depth_color=np.array([[1, 0, 0, 0.025], [0, 1, 0, 0.0018], [0, 0, 1, 0.0023], [0, 0, 0, 1.0]]),
    source="test",
)
T_BASE_KINECT = np.array([[0, 0, 1, 0.3], [-1, 0, 0, 0], [0, -1, 0, 0.45], [0, 0, 0, 1.0]])

# A writer run in a child process: frame i's content is a function of i, so the parent can check it.
CHILD = textwrap.dedent(
    """
    import sys, time, numpy as np
    from tunnelbot.drivers.camera import KinectFrame
    from tunnelbot.drivers.recording import RecordingWriter
    sys.path.insert(0, sys.argv[3])
    from test_recording import make_frame, pose_of, CAL, T_BASE_KINECT
    n = int(sys.argv[2])
    with RecordingWriter(sys.argv[1], config_yaml="name: child\\n", calibration=CAL, T_base_kinect=T_BASE_KINECT,
                         reserve_bytes=0, max_bytes=int(sys.argv[4]) if len(sys.argv) > 4 else None) as w:
        for i in range(n):
            f = make_frame(i, color=(i % 2 == 0))
            w.write_odometry(f.host_time_ns - 1000, pose_of(i))
            w.write_telemetry(f.host_time_ns - 500, {"i": i, "ticks": [i, -i]})
            w.write_frame(f, pose_of(i), np.eye(6) * i)
            print("frame", i, flush=True)
    print("closed", flush=True)
    """
)


def make_frame(i: int, *, color: bool = True, shape=(424, 512)) -> KinectFrame:
    """Deterministic frame number ``i`` (integer-mm depth so PNG is exact)."""
    rng = np.random.default_rng(i)
    depth = rng.integers(0, 8000, shape).astype(np.float32)
    depth[rng.random(shape) < 0.1] = 0.0
    ir = (rng.random(shape, dtype=np.float32) * 65535).astype(np.float32)
    col = rng.integers(0, 256, (1080, 1920, 3), dtype=np.uint8) if color else None
    T = pose_of(i)
    return KinectFrame(
        depth=depth,
        ir=ir,
        color=col,
        device_timestamp=10_000 + 267 * i,
        sequence=i,
        host_time_ns=1_000_000_000 + i * 33_333_333,
        T_world_base=T,
    )


def pose_of(i: int) -> np.ndarray:
    c, s = np.cos(0.01 * i), np.sin(0.01 * i)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = (0.1 * i, 0.02 * i, 0.001 * i)
    return T


def check_frame(got: KinectFrame, pose, cov, i: int, *, color: bool) -> None:
    want = make_frame(i, color=color)
    assert got.sequence == i
    assert got.device_timestamp == want.device_timestamp
    assert got.host_time_ns == want.host_time_ns
    assert got.depth.dtype == np.float32 and np.array_equal(got.depth, want.depth)
    assert np.array_equal(got.ir, want.ir)
    if color:
        assert np.array_equal(got.color, want.color)
    else:
        assert got.color is None
    np.testing.assert_allclose(pose, pose_of(i), atol=1e-12)
    np.testing.assert_allclose(got.T_world_base, pose_of(i), atol=1e-12)
    np.testing.assert_array_equal(cov, np.eye(6) * i)


def write_rec(path: Path, n: int, **kw) -> RecordingWriter:
    with RecordingWriter(
        path,
        config_yaml="name: tunnelbot-01\n",
        calibration=CAL,
        T_base_kinect=T_BASE_KINECT,
        world_truth={"debris": [{"volume_m3": 1.5}]},
        reserve_bytes=0,
        **kw,
    ) as w:
        for i in range(n):
            f = make_frame(i, color=(i % 2 == 0))
            for k in range(3):
                t = f.host_time_ns - 30_000_000 + k * 10_000_000
                w.write_odometry(t, pose_of(i), np.eye(6) * 1e-4)
                w.write_truth(t, pose_of(i))
                w.write_telemetry(t, {"left_ticks": i * 10 + k})
            w.write_diagnostics(f.host_time_ns, "serial link", 0, "ok", {"frames_lost": 0})
            w.write_frame(f, pose_of(i), np.eye(6) * i)
        w.write_event(f.host_time_ns + 1, "safety_stop", "obstacle at 0.4 m", distance=0.4)
    return w


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "scan1"
    write_rec(path, 4)
    return path


EXPECTED_COUNTS = {
    "/kinect/depth/image_raw/compressed": 4,
    "/kinect/color/image_raw": 2,
    "/kinect/ir/image_raw": 4,
    "/kinect/depth/camera_info": 4,
    "/kinect/color/camera_info": 2,
    "/kinect/odom": 4,
    "/kinect/frame_info": 4,
    "/ground_truth/frame_base": 4,
    "/odom": 12,
    "/tf": 12,
    "/tf_static": 1,
    "/robot/telemetry": 12,
    "/robot/events": 1,
    "/diagnostics": 4,
    "/ground_truth/odom": 12,
    "/robot/config": 1,
    "/kinect/calibration": 1,
    "/ground_truth/world": 1,
    "/recording/info": 1,
}


def test_round_trip_is_exact(rec: Path) -> None:
    with RecordingReader(rec) as r:
        assert r.recovered is None
        frames = list(r.frames())
        assert len(frames) == len(r) == 4
        for i, (f, pose, cov) in enumerate(frames):
            check_frame(f, pose, cov, i, color=(i % 2 == 0))
        assert r.config_yaml() == "name: tunnelbot-01\n"
        cal = r.calibration()
        assert cal.depth == CAL.depth and cal.color == CAL.color
        np.testing.assert_array_equal(cal.T_depth_color, CAL.T_depth_color)
        np.testing.assert_array_equal(r.T_base_kinect, T_BASE_KINECT)
        ci = r.camera_info()
        assert ci["depth"]["k2"] == -0.27 and ci["color"]["width"] == 1920
        t, T, cov = r.odometry()
        assert T.shape == (12, 4, 4) and cov.shape == (12, 6, 6) and np.all(np.diff(t) > 0)
        np.testing.assert_allclose(cov[0], np.eye(6) * 1e-4)
        truth = r.truth()
        assert truth["world"] == {"debris": [{"volume_m3": 1.5}]}
        assert truth["T_world_base"].shape == (12, 4, 4)
        ev = r.events()
        assert ev[0]["kind"] == "safety_stop" and ev[0]["distance"] == 0.4
        assert [s[1]["left_ticks"] for s in r.telemetry()][:3] == [0, 1, 2]


def test_every_n_and_skip_color(rec: Path) -> None:
    with RecordingReader(rec) as r:
        got = [f for f, _, _ in r.frames(every=2, color=False, ir=False)]
    assert [f.sequence for f in got] == [0, 2]
    assert all(f.color is None and f.ir is None for f in got)


def test_summary(rec: Path) -> None:
    with RecordingReader(rec) as r:
        s = r.summary()
    assert s["closed_cleanly"] and s["recovered"] is None
    assert s["frames"] == 4 and s["odometry"] and s["truth"] and s["config"]
    assert {t: d["count"] for t, d in s["topics"].items()} == EXPECTED_COUNTS
    assert s["frame_rate_hz"] == pytest.approx(30.0, rel=1e-6)


def _rosbags_counts(path: Path) -> dict[str, int]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    counts: dict[str, int] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for conn, _t, raw in r.messages():
            r.deserialize(raw, conn.msgtype)  # every message decodes with the standard types
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        assert {c.topic: c.msgcount for c in r.connections} == counts
    return counts


def _mcap_counts(path: Path) -> dict[str, int]:
    return _mcap_counts_of(path / f"{path.name}.mcap")


def _mcap_counts_of(file: Path) -> dict[str, int]:
    """Topic counts as the mcap library's own reader sees one file (and its summary agrees, CRCs checked)."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with open(file, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, _msg in reader.iter_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        by_id = {cid: summary.channels[cid].topic for cid in summary.channels}
        assert {by_id[c]: n for c, n in summary.statistics.channel_message_counts.items()} == counts
    return counts


def test_opens_with_rosbags_and_mcap_readers(rec: Path) -> None:
    assert _rosbags_counts(rec) == EXPECTED_COUNTS
    assert _mcap_counts(rec) == EXPECTED_COUNTS


def test_depth_png_and_messages_are_standard(rec: Path) -> None:
    import cv2
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([rec], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = [c for c in r.connections if c.topic == "/kinect/depth/image_raw/compressed"]
        _, t, raw = next(r.messages(connections=conns))
        m = r.deserialize(raw, conns[0].msgtype)
    assert m.format == "16UC1; png compressed" and m.header.frame_id == "kinect_depth_optical_frame"
    assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t
    png = cv2.imdecode(np.asarray(m.data), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and np.array_equal(png, make_frame(0).depth.astype(np.uint16))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    depth=st.lists(st.floats(min_value=0.0, max_value=65535.0, allow_nan=False), min_size=12, max_size=12),
    integral=st.booleans(),
)
def test_depth_round_trip_property(tmp_path_factory, depth, integral) -> None:
    """Integer-mm depth reads back bit-exactly; fractional depth reads back rounded to the nearest mm."""
    d = np.asarray(depth, dtype=np.float32).reshape(3, 4)
    if integral:
        d = np.rint(d)
    path = tmp_path_factory.mktemp("prop") / "r"
    frame = KinectFrame(depth=d, device_timestamp=1, sequence=0, host_time_ns=5)
    with RecordingWriter(path, reserve_bytes=0) as w:
        w.write_frame(frame)
    with RecordingReader(path) as r:
        ((got, pose, cov),) = list(r.frames())
    assert pose is None and cov is None
    expect = np.clip(np.rint(d), 0, 65535)
    assert np.array_equal(got.depth, expect)
    if integral:
        assert np.array_equal(got.depth, d)
    assert w.stats.depth_rounding_max_mm <= 0.5


def test_raw_depth_and_jpeg_color(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    d = (rng.random((424, 512), dtype=np.float32) * 4000).astype(np.float32)  # fractional mm
    col = np.zeros((1080, 1920, 3), np.uint8)
    col[:, :960] = (40, 120, 200)
    f = KinectFrame(depth=d, color=col, device_timestamp=3, sequence=7, host_time_ns=99)
    with RecordingWriter(tmp_path / "r", depth="raw", color="jpeg", reserve_bytes=0) as w:
        w.write_frame(f)
    with RecordingReader(tmp_path / "r") as r:
        ((got, _, _),) = list(r.frames())
        assert "/kinect/color/image_raw/compressed" in r.topics() and "/kinect/depth/image_raw" in r.topics()
    assert np.array_equal(got.depth, d)  # float32 kept bit for bit
    assert got.color.shape == col.shape and np.abs(got.color.astype(int) - col).mean() < 2.0


def test_zstd_chunks(tmp_path: Path) -> None:
    write_rec(tmp_path / "z", 2, compression="zstd")
    with RecordingReader(tmp_path / "z") as r:
        for i, (f, pose, cov) in enumerate(r.frames()):
            check_frame(f, pose, cov, i, color=(i % 2 == 0))
    assert _mcap_counts(tmp_path / "z")["/kinect/frame_info"] == 2


# --------------------------------------------------------------------------- crash safety


def _spawn(path: Path, n: int, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), str(n), str(Path(__file__).parent), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


@pytest.mark.slow
def test_sigkill_mid_capture_loses_at_most_the_frame_in_flight(tmp_path: Path) -> None:
    path = tmp_path / "killed"
    proc = _spawn(path, 10_000)
    done = -1
    deadline = time.monotonic() + 60
    while done < 5 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("frame"):
            done = int(line.split()[1])
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert done >= 5, proc.stderr.read()
    assert not (path / "metadata.yaml").exists()  # it really was not closed
    with RecordingReader(path) as r:
        assert r.recovered is not None and "recovered" in r.recovered.describe()
        frames = list(r.frames())
        # every frame whose write_frame returned is there, plus at most the one in flight
        assert done + 1 <= len(frames) <= done + 2
        for i, (f, pose, cov) in enumerate(frames):
            check_frame(f, pose, cov, i, color=(i % 2 == 0))
        s = r.summary()
        assert not s["closed_cleanly"] and s["recovered_now"] and s["frames"] == len(frames)
        assert r.config_yaml() == "name: child\n"
    counts = _rosbags_counts(path)
    assert counts == _mcap_counts(path)
    assert counts["/kinect/frame_info"] == len(frames) and counts["/odom"] >= len(frames)
    # reading again: already recovered, and it says so
    with RecordingReader(path) as r:
        assert r.recovered is None and r.recovered_before is not None
        assert r.summary()["recovered"]["frames"] == len(frames)


@pytest.mark.slow
def test_truncated_anywhere_recovers_a_prefix(tmp_path: Path) -> None:
    src = tmp_path / "src"
    write_rec(src, 3)
    data = (src / "src.mcap").read_bytes()
    rng = np.random.default_rng(3)
    cuts = sorted({len(data) - 1, len(data) - 40, *rng.integers(100, len(data), 8).tolist()})
    last = -1
    for cut in cuts:
        d = tmp_path / f"c{cut}" / "src"
        d.mkdir(parents=True)
        (d / "src.mcap").write_bytes(data[:cut])
        with RecordingReader(d) as r:
            frames = list(r.frames())
            for i, (f, pose, cov) in enumerate(frames):
                check_frame(f, pose, cov, i, color=(i % 2 == 0))
        assert len(frames) >= last  # a longer prefix never recovers fewer frames
        last = len(frames)
        assert _rosbags_counts(d) == _mcap_counts(d)
    assert last == 3  # cutting only the footer loses nothing


def test_power_loss_zero_filled_tail(tmp_path: Path) -> None:
    """After a power cut the file can end in zeros (allocated, never written): they are cut off."""
    src = tmp_path / "src"
    write_rec(src, 2)
    data = (src / "src.mcap").read_bytes()
    d = tmp_path / "p" / "src"
    d.mkdir(parents=True)
    (d / "src.mcap").write_bytes(data[: len(data) - 100_000] + bytes(1 << 16))  # inside frame 1
    with RecordingReader(d) as r:
        assert r.recovered.bytes_discarded > 1 << 16
        frames = list(r.frames())
    assert len(frames) == 1
    check_frame(*frames[0], 0, color=True)


def test_missing_metadata_only_is_regenerated(rec: Path, tmp_path: Path) -> None:
    """Killed between the MCAP footer and metadata.yaml: nothing is cut, metadata.yaml comes back."""
    d = tmp_path / "scan1"
    shutil.copytree(rec, d)
    (d / "metadata.yaml").unlink()
    size = (d / "scan1.mcap").stat().st_size
    with RecordingReader(d) as r:
        assert r.recovered is not None and r.recovered.bytes_discarded == 0
        assert len(r) == 4
    assert (d / "scan1.mcap").stat().st_size == size and (d / "metadata.yaml").exists()
    assert _rosbags_counts(d) == EXPECTED_COUNTS


def test_recover_refuses_while_being_written(tmp_path: Path) -> None:
    w = RecordingWriter(tmp_path / "live", reserve_bytes=0)
    w.open()
    try:
        w.write_frame(make_frame(0, color=False))
        with pytest.raises(RecordingError, match="still being written"):
            RecordingReader(tmp_path / "live")
    finally:
        w.close()
    assert len(RecordingReader(tmp_path / "live")) == 1


def test_repair_false_refuses_unclosed(tmp_path: Path) -> None:
    w = RecordingWriter(tmp_path / "u", reserve_bytes=0)
    w.open()
    w.write_frame(make_frame(0, color=False))
    shutil.copytree(tmp_path / "u", tmp_path / "copy" / "u")  # a snapshot of an unclosed recording
    w.close()
    with pytest.raises(RecordingError, match="not closed cleanly"):
        RecordingReader(tmp_path / "copy" / "u", repair=False)
    rec = recover(tmp_path / "copy" / "u")
    assert rec is not None and rec.frames == 1
    assert recover(tmp_path / "copy" / "u") is None  # now closed


# --------------------------------------------------------------------------- disk space and bad input


def test_max_bytes_stops_cleanly_and_stays_readable(tmp_path: Path) -> None:
    path = tmp_path / "capped"
    limit = 3_500_000
    with pytest.raises(RecordingFullError, match=r"stopped cleanly after .* frames: size limit") as err:
        with RecordingWriter(path, calibration=CAL, reserve_bytes=0, max_bytes=limit) as w:
            for i in range(100):
                w.write_frame(make_frame(i, color=False), pose_of(i), np.eye(6))
    assert isinstance(err.value, DriverError)
    assert 1 <= w.stats.frames < 100 and w.closed
    assert (path / "metadata.yaml").exists() and (path / "capped.mcap").stat().st_size <= limit
    with RecordingReader(path) as r:
        assert r.recovered is None and len(list(r.frames())) == w.stats.frames
    assert _rosbags_counts(path)["/kinect/frame_info"] == w.stats.frames


def test_reserve_refuses_to_start(tmp_path: Path) -> None:
    free = shutil.disk_usage(tmp_path).free
    with pytest.raises(RecordingFullError, match="MiB free"):
        RecordingWriter(tmp_path / "r", reserve_bytes=free + (1 << 30)).open()
    assert not (tmp_path / "r").exists()


def test_reserve_stops_during_capture(tmp_path: Path, monkeypatch) -> None:
    """Free space shrinking under the reserve mid-capture stops the writer cleanly."""
    real = shutil.disk_usage
    state = {"free": 10 << 30}

    def fake(p):
        u = real(p)
        return type(u)(u.total, u.used, state["free"])

    monkeypatch.setattr(shutil, "disk_usage", fake)
    w = RecordingWriter(tmp_path / "r", reserve_bytes=1 << 30)
    w.open()
    w.write_frame(make_frame(0, color=False))
    state["free"] = (1 << 30) + 100_000
    with pytest.raises(RecordingFullError, match="disk almost full"):
        w.write_frame(make_frame(1, color=False))
    assert w.closed and len(RecordingReader(tmp_path / "r")) == 1


@pytest.mark.slow
def test_file_size_limit_kills_nothing_and_recording_is_recovered(tmp_path: Path) -> None:
    """A hard size limit (RLIMIT_FSIZE, like a full disk) fails with one line; the frames before it read back."""
    path = tmp_path / "full"
    script = (
        "import resource, signal, sys\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (20_000_000, 20_000_000))\n"
        "sys.argv = ['x', sys.argv[1], '1000', sys.argv[3]]\n"
        "try:\n"
        "    exec(compile(CHILD, 'child', 'exec'))\n"
        "except Exception as e:\n"
        "    print('ERROR', e, flush=True); sys.exit(2)\n"
    )
    code = f"CHILD = {CHILD!r}\n" + script
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    p = subprocess.run(
        [sys.executable, "-c", code, str(path), "0", str(Path(__file__).parent)],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert p.returncode == 2, p.stderr
    lines = p.stdout.strip().splitlines()
    written = sum(1 for ln in lines if ln.startswith("frame"))
    assert lines[-1].startswith("ERROR") and "write failed" in lines[-1] and "marked incomplete" in lines[-1]
    assert written >= 1
    assert not (path / "metadata.yaml").exists()
    with RecordingReader(path) as r:
        assert r.recovered is not None
        frames = list(r.frames())
    assert written <= len(frames) <= written + 1
    for i, (f, pose, cov) in enumerate(frames):
        check_frame(f, pose, cov, i, color=(i % 2 == 0))


def test_bad_paths(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    with pytest.raises(RecordingError, match=r"parent directory .* does not exist"):
        RecordingWriter(tmp_path / "afile" / "rec", reserve_bytes=0).open()
    with pytest.raises(RecordingError, match="does not exist"):
        RecordingWriter(tmp_path / "no" / "such" / "rec", reserve_bytes=0).open()
    (tmp_path / "exists").mkdir()
    with pytest.raises(RecordingError, match="already exists"):
        RecordingWriter(tmp_path / "exists", reserve_bytes=0).open()
    with pytest.raises(RecordingError, match=r"not writable|cannot create"):
        RecordingWriter("/proc/tunnelbot-rec", reserve_bytes=0).open()
    with pytest.raises(RecordingError, match="no such recording"):
        RecordingReader(tmp_path / "missing")
    with pytest.raises(RecordingError, match="not a recording"):
        RecordingReader(tmp_path / "exists")
    bad = tmp_path / "junk"
    bad.mkdir()
    (bad / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match=r"cannot recover.*MCAP magic"):
        RecordingReader(bad)


def test_bad_frame_input(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "r", reserve_bytes=0) as w:
        w.write_frame(make_frame(1, color=False))
        with pytest.raises(RecordingError, match="not after the previous frame"):
            w.write_frame(make_frame(0, color=False))
        with pytest.raises(RecordingError, match="6x6 covariance"):
            w.write_frame(make_frame(2, color=False), pose_of(2), np.eye(3))
        with pytest.raises(RecordingError, match="4x4 transform"):
            w.write_frame(make_frame(3, color=False), np.eye(3))
    with pytest.raises(RecordingError, match="color"):
        RecordingWriter(tmp_path / "x", color="png")


def test_a_robot_recording_without_truth_has_none(tmp_path: Path) -> None:
    """A real robot's scan has no truth topics: asking for them must give nothing, not another topic's data."""
    path = tmp_path / "robot"
    with RecordingWriter(path, config_yaml="name: tunnelbot-01\n", calibration=CAL, reserve_bytes=0) as w:
        for i in range(3):
            f = make_frame(i)
            w.write_odometry(f.host_time_ns - 1, pose_of(i), np.eye(6) * 1e-4)
            w.write_frame(f, pose_of(i), np.eye(6))
    r = RecordingReader(path)
    assert r.truth() is None
    assert r.count("/ground_truth/world") == 0
    assert list(r.messages("/no/such/topic")) == []
    assert r.config_yaml() == "name: tunnelbot-01\n"
    assert len(list(r.frames())) == 3
