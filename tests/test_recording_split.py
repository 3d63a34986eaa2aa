"""Split recordings (REC_0.mcap, REC_1.mcap ... as ``ros2 bag record --max-bag-size`` makes them): written,
read in order by every reader, streamed, and recovered per file after a kill."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_cli
from test_recording import _mcap_counts_of, _rosbags_counts, make_frame, pose_of
from tunnelbot.drivers.camera import EndOfStream, open_camera
from tunnelbot.drivers.recording import RecordingError, RecordingReader, RecordingWriter
from tunnelbot.drivers.recording.chunks import read_summary
from tunnelbot.drivers.recording.topics import LATCHED

SHAPE = (48, 64)


def frame(i: int):
    return make_frame(i, color=False, shape=SHAPE)


def write(path: Path, n: int, **kw) -> RecordingWriter:
    with RecordingWriter(path, config_yaml="name: split\n", reserve_bytes=0, **kw) as w:
        for i in range(n):
            f = frame(i)
            w.write_odometry(f.host_time_ns - 1000, pose_of(i))
            w.write_frame(f, pose_of(i), np.eye(6))
    return w


def test_split_by_size_makes_rosbag2_files_every_reader_reads_in_order(tmp_path: Path) -> None:
    one = write(tmp_path / "one", 12)
    frame_bytes = one.stats.bytes // 12
    limit = 4 * frame_bytes
    w = write(tmp_path / "rec", 12, split_bytes=limit)
    names = [p.name for p in w.files]
    assert len(names) >= 3 and names == [f"rec_{k}.mcap" for k in range(len(names))]
    assert sorted(p.name for p in (tmp_path / "rec").glob("*.mcap")) == sorted(names)
    info = yaml.safe_load((tmp_path / "rec" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == names and [f["path"] for f in info["files"]] == names
    per_file = []
    for p in w.files:
        s = read_summary(p)  # every file is closed and self-contained
        n = s.topic_counts()["/kinect/frame_info"][1]
        per_file.append(n)
        assert n == 1 or p.stat().st_size <= limit, (p.name, p.stat().st_size, limit)
        assert s.topic_counts()["/robot/config"][1] == 1  # the latched topics again in each file
    assert sum(per_file) == 12
    with RecordingReader(tmp_path / "rec") as r:
        got = list(r.frames())
        assert [f.sequence for f, _, _ in got] == list(range(12))
        for f, pose, _cov in got:
            assert np.array_equal(f.depth, frame(f.sequence).depth)
            np.testing.assert_allclose(pose, pose_of(f.sequence), atol=1e-12)
        assert len(r.odometry()) == 12 and r.config_yaml() == "name: split\n"
        assert r.summary()["files"] == names
    counts = _rosbags_counts(tmp_path / "rec")  # rosbags reads the split bag through metadata.yaml
    assert counts["/kinect/frame_info"] == 12 and counts["/robot/config"] == len(names)
    assert sum(_mcap_counts_of(p)["/kinect/frame_info"] for p in w.files) == 12


def test_split_by_duration(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    w = write(tmp_path / "rec", 10, split_seconds=0.1)  # frames 33 ms apart, odometry 1 us before each
    spans = []
    for p in w.files:
        with open(p, "rb") as f:  # the latched topics are stamped when the writer opened: not the streams' clock
            ts = [m.log_time for _s, c, m in make_reader(f).iter_messages() if c.topic not in LATCHED]
        spans.append((max(ts) - min(ts)) * 1e-9)
    assert len(w.files) == 3 and all(d <= 0.1 for d in spans), spans  # 4 + 4 + 2 frames


def test_replay_camera_and_replay_read_a_split_recording(tmp_path: Path) -> None:
    write(tmp_path / "rec", 6, split_bytes=1)  # one frame a file
    with open_camera(f"replay://{tmp_path / 'rec'}") as cam:
        seqs = []
        while True:
            try:
                seqs.append(cam.read().sequence)
            except EndOfStream:
                break
    assert seqs == list(range(6))
    p = run_cli("replay", str(tmp_path / "rec"))
    assert p.returncode == 0 and "in 6 file(s)" in p.stdout and "frames     6" in p.stdout, p.stderr


def test_reading_streams_chunk_by_chunk(tmp_path: Path) -> None:
    """A 40 MB recording in one file reads with a few MB in memory: never the whole file."""
    path = tmp_path / "big"
    with RecordingWriter(path, reserve_bytes=0) as w:
        for i in range(40):  # ~1 MB a frame (IR float32 512x424)
            w.write_frame(make_frame(i, color=False))
    size = (path / "big.mcap").stat().st_size
    assert size > 35e6
    with RecordingReader(path) as r:
        tracemalloc.start()
        n = sum(1 for _ in r.frames())
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert n == 40 and peak < size / 4, (peak, size)


def test_bad_split_arguments(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="split_bytes"):
        RecordingWriter(tmp_path / "a", split_bytes=0)
    with pytest.raises(RecordingError, match="split_seconds"):
        RecordingWriter(tmp_path / "b", split_seconds=float("nan"))


CHILD = textwrap.dedent(
    """
    import sys, numpy as np
    sys.path.insert(0, sys.argv[2])
    from test_recording_split import frame
    from test_recording import pose_of
    from tunnelbot.drivers.recording import RecordingWriter
    with RecordingWriter(sys.argv[1], reserve_bytes=0, split_bytes=60_000) as w:
        for i in range(100_000):
            f = frame(i)
            w.write_odometry(f.host_time_ns - 1000, pose_of(i))
            w.write_frame(f, pose_of(i), np.eye(6))
            print("frame", i, len(w.files), flush=True)
    """
)


@pytest.mark.slow
def test_sigkill_mid_split_recording_recovers_per_file(tmp_path: Path) -> None:
    path = tmp_path / "killed"
    here = str(Path(__file__).parent)
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), here], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    done, files = -1, 0
    deadline = time.monotonic() + 60
    while files < 4 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        _, i, files = line.split()
        done, files = int(i), int(files)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert files >= 4, proc.stderr.read()
    assert not (path / "metadata.yaml").exists()
    with RecordingReader(path) as r:
        assert r.recovered is not None and r.recovered.files == (r.files[-1].name,)  # only the last was open
        got = [f.sequence for f, _, _ in r.frames()]
    assert got == list(range(len(got))) and done + 1 <= len(got) <= done + 2
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == [p.name for p in r.files] and len(r.files) >= 4
    assert _rosbags_counts(path)["/kinect/frame_info"] == len(got)


def test_a_missing_split_file_is_reported_and_the_rest_read(tmp_path: Path) -> None:
    w = write(tmp_path / "rec", 6, split_bytes=1)
    w.files[2].unlink()
    with RecordingReader(tmp_path / "rec") as r:
        assert r.missing_files == ["rec_2.mcap"] and "missing" in r.notes[0]
        assert [f.sequence for f, _, _ in r.frames()] == [0, 1, 3, 4, 5]
    p = run_cli("replay", str(tmp_path / "rec"))
    assert p.returncode == 1 and "rec_2.mcap is listed in metadata.yaml but missing" in p.stdout
