"""Recordings that detect damage: real flipped bits in real recordings, anywhere in them.

A flipped bit must never give back a wrong frame, never lose a frame it did not hit without
saying so, and never stop the reading of the frames after it.
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_recording import CAL, T_BASE_KINECT, make_frame, pose_of
from tunnelbot.drivers.recording import RecordingError, RecordingReader, RecordingWriter
from tunnelbot.drivers.recording.chunks import read_summary

N = 8
SHAPE = (24, 32)


def frame(i: int):
    return make_frame(i, color=False, shape=SHAPE)


def write(path: Path, n: int = N, **kw) -> Path:
    """Frames with odometry and telemetry between them, so chunks hold more than images."""
    with RecordingWriter(path, config_yaml="name: t\n", calibration=CAL, T_base_kinect=T_BASE_KINECT,
                         reserve_bytes=0, **kw) as w:  # fmt: skip
        for i in range(n):
            f = frame(i)
            w.write_odometry(f.host_time_ns - 2000, pose_of(i), np.eye(6) * 1e-4)
            w.write_telemetry(f.host_time_ns - 1000, {"i": i})
            w.write_frame(f, pose_of(i), np.eye(6) * i)
    return path


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("intact") / "rec")


def same(got, i: int) -> bool:
    want = frame(i)
    return (
        got.sequence == i
        and got.host_time_ns == want.host_time_ns
        and np.array_equal(got.depth, want.depth)
        and np.array_equal(got.ir, want.ir)
    )


def damaged_copy(rec: Path, tmp: Path, flips: list[tuple[int, int]], name: str = "rec") -> Path:
    """A copy of ``rec`` with bit ``b`` of byte ``pos`` flipped for each (pos, b); pos < 0 counts from the end."""
    d = tmp / name
    shutil.copytree(rec, d)
    mcap = d / f"{rec.name}.mcap"
    data = bytearray(mcap.read_bytes())
    for pos, bit in flips:
        data[pos] ^= 1 << bit
    mcap.write_bytes(bytes(data))
    return d


def read_all(path: Path):
    with RecordingReader(path) as r:
        s = r.summary()
        frames = list(r.frames())
        return s, frames, r.damaged, r.recovered


def accounted(rec_times: list[int], frames, damaged) -> None:
    """Every frame read is exact; every frame not read is covered by a reported damaged chunk."""
    got = {f.sequence for f, _, _ in frames}
    assert len(got) == len(frames)  # no frame twice
    for f, pose, cov in frames:
        assert same(f, f.sequence), f"frame {f.sequence} came back different"
        np.testing.assert_allclose(pose, pose_of(f.sequence), atol=1e-12)
        np.testing.assert_array_equal(cov, np.eye(6) * f.sequence)
    for i, t in enumerate(rec_times):
        if i not in got:
            assert any(d.covers(t) for d in damaged), f"frame {i} lost without a damaged chunk that held it"


TIMES = [frame(i).host_time_ns for i in range(N)]


# --------------------------------------------------------------------------- one place at a time


def chunk_of_frame(rec: Path, i: int):
    s = read_summary(rec / f"{rec.name}.mcap")
    t = TIMES[i]
    return next(c for c in s.chunks if c.message_start_time <= t <= c.message_end_time)


@pytest.mark.parametrize(
    ("where", "lost"),
    [
        ("data", [3]),  # inside the records: the CRC fails
        ("crc", [3]),  # the CRC field itself: the data cannot be vouched for
        ("length", []),  # the record's length: the index knows it, and the records pass their CRC
        ("opcode", []),  # likewise
        ("times", []),  # the header's times (outside the CRC): read by the index
        ("index", []),  # a message index record (the reader only needs it to name a damaged chunk's frames)
    ],
)
def test_a_flip_in_one_chunk_costs_at_most_its_frame(rec: Path, tmp_path: Path, where: str, lost: list[int]) -> None:
    ci = chunk_of_frame(rec, 3)
    o = ci.chunk_start_offset
    pos = {
        "data": o + ci.chunk_length // 2,
        "crc": o + 9 + 24,
        "length": o + 3,
        "opcode": o,
        "times": o + 9 + 2,
        "index": min(ci.message_index_offsets.values()) + 20,
    }[where]
    d = damaged_copy(rec, tmp_path, [(pos, 2)])
    s, frames, damaged, recovered = read_all(d)
    assert recovered is None  # the summary was intact: nothing to repair
    assert sorted(set(range(N)) - {f.sequence for f, _, _ in frames}) == lost
    accounted(TIMES, frames, damaged)
    assert s["frames"] == N - len(lost) and s["damaged_frames"] == len(lost) and s["frames_recorded"] == N
    if lost:
        (d0,) = damaged
        assert d0.frames == (TIMES[3],) and d0.numbers == (3,)
        line = d0.describe()
        assert f"{rec.name}.mcap chunk" in line and "lost frame 3 (t=" in line and "/odom" in line
    else:
        assert damaged == []


def test_a_damaged_summary_is_rebuilt_from_the_data(rec: Path, tmp_path: Path) -> None:
    mcap = rec / f"{rec.name}.mcap"
    size = mcap.stat().st_size
    d = damaged_copy(rec, tmp_path, [(size - 300, 5)])  # inside the summary (CRC-checked)
    s, frames, damaged, recovered = read_all(d)
    assert recovered is not None and recovered.writer_closed and "summary fails its CRC" in recovered.reason
    assert len(frames) == N and damaged == [] and s["closed_cleanly"]
    assert "repaired a damaged recording index" in recovered.describe()
    accounted(TIMES, frames, damaged)


def test_damage_in_an_unclosed_recording_is_a_stretch_not_a_tail(rec: Path, tmp_path: Path) -> None:
    """Killed, and a flip in the middle: recovery must not cut everything after the flip as 'torn'."""
    s0 = read_summary(rec / f"{rec.name}.mcap")
    last = s0.chunks[-1]
    ci = chunk_of_frame(rec, 2)
    d = damaged_copy(rec, tmp_path, [(ci.chunk_start_offset + 3, 4)])  # the chunk's length field
    mcap = d / f"{rec.name}.mcap"
    mcap.write_bytes(mcap.read_bytes()[: last.chunk_start_offset + last.chunk_length + last.message_index_length])
    (d / "metadata.yaml").unlink()
    _, frames, damaged, recovered = read_all(d)
    assert recovered is not None and not recovered.writer_closed and recovered.damaged_chunks == 1
    assert [f.sequence for f, _, _ in frames] == [0, 1, 3, 4, 5, 6, 7]
    (d0,) = damaged
    assert d0.frames == (TIMES[2],)  # its message index, found at the end of the stretch, names the frame
    accounted(TIMES, frames, damaged)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_flipped_bits_anywhere(rec: Path, tmp_path_factory, data) -> None:
    """Up to 32 flips anywhere (chunks, headers, indexes, summary, footer): never a wrong frame, never an
    unreported loss, never an internal error; and the frames a flip did not hit are read."""
    size = (rec / f"{rec.name}.mcap").stat().st_size
    torn = data.draw(st.booleans(), label="also torn")
    flips = data.draw(
        st.lists(st.tuples(st.integers(0, size - 1), st.integers(0, 7)), min_size=1, max_size=32), label="flips"
    )
    d = damaged_copy(rec, tmp_path_factory.mktemp("flip"), flips)
    if torn:  # and killed before the summary was written
        mcap = d / f"{rec.name}.mcap"
        mcap.write_bytes(mcap.read_bytes()[: read_summary(rec / f"{rec.name}.mcap").chunks[-1].chunk_start_offset + 50])
        (d / "metadata.yaml").unlink()
    try:
        s, frames, damaged, _recovered = read_all(d)
    except RecordingError as err:  # only a file whose very first bytes are gone cannot be read at all
        assert any(p < 8 for p, _ in flips), err
        return
    times = TIMES[: N - 1] if torn else TIMES  # the torn last frame was in flight
    accounted(times, frames, damaged)
    hit = {k for k, c in enumerate(read_summary(rec / f"{rec.name}.mcap").chunks)
           for p, _ in flips if c.chunk_start_offset <= p < c.chunk_start_offset + c.chunk_length}  # fmt: skip
    # each flip costs at most the chunk it hits, unless it hit both copies of a channel's definition (the
    # chunk that declared it and the channel record outside the chunks) in a file whose summary is gone too:
    # then every later chunk with that channel is reported as damaged (docs/recording.md, "Damage")
    own = [d for d in damaged if d.reason != "message on an undeclared channel"]
    assert len(own) <= len(flips) + 1
    if not torn and len(hit) == 0:
        assert len(frames) == N  # flips outside every chunk's data cost no frame
    assert s["frames"] == len(frames)


# --------------------------------------------------------------------------- metadata.yaml and file names


def test_a_copied_recording_opens(rec: Path, tmp_path: Path) -> None:
    d = tmp_path / "rec0-copy"
    shutil.copytree(rec, d)  # metadata.yaml still names rec.mcap, which is what the directory holds
    with RecordingReader(d) as r:
        assert r.files == [d / "rec.mcap"] and r.notes == [] and len(list(r.frames())) == N
    p = run_cli("replay", str(d))
    assert p.returncode == 0 and "closed cleanly" in p.stdout, p.stderr


def test_a_renamed_file_is_found_and_said(rec: Path, tmp_path: Path) -> None:
    d = tmp_path / "renamed"
    shutil.copytree(rec, d)
    (d / "rec.mcap").rename(d / "renamed.mcap")
    with RecordingReader(d) as r:
        assert r.files == [d / "renamed.mcap"] and len(list(r.frames())) == N
        assert "lists rec.mcap, not found" in r.notes[0] and "renamed.mcap" in r.notes[0]
    p = run_cli("replay", str(d))
    assert p.returncode == 0 and "not found here (renamed?)" in p.stdout


@pytest.mark.parametrize("how", ["garbage", "count"])
def test_damaged_metadata_is_rewritten_from_the_files(rec: Path, tmp_path: Path, how: str) -> None:
    d = tmp_path / "meta"
    shutil.copytree(rec, d)
    mp = d / "metadata.yaml"
    if how == "garbage":
        raw = bytearray(mp.read_bytes())
        raw[40] ^= 0x80  # no longer UTF-8
        mp.write_bytes(bytes(raw))
    else:  # still valid YAML, one count off: only the check against the files finds it
        mp.write_text(mp.read_text().replace(f"message_count: {N}\n", f"message_count: {N + 2}\n", 1))
    with RecordingReader(d) as r:
        assert r.recovered is not None and r.recovered.writer_closed and len(list(r.frames())) == N
        assert "metadata.yaml" in r.recovered.reason and r.recovered.files == ()
    assert (d / "metadata.yaml.damaged").is_file()
    new, old = (yaml.safe_load(p.read_text())["rosbag2_bagfile_information"] for p in (mp, rec / "metadata.yaml"))
    assert new.pop("custom_data") == {"tunnelbot.recovered": "true"} and old.pop("custom_data")
    assert new == old  # the writer's metadata.yaml, written again from the same files
    with RecordingReader(d) as r:  # and now it is consistent
        assert r.recovered is None


# --------------------------------------------------------------------------- the commands


@pytest.mark.slow
def test_replay_reports_each_damaged_chunk_and_exits_1(rec: Path, tmp_path: Path) -> None:
    cis = [chunk_of_frame(rec, i) for i in (2, 5)]
    d = damaged_copy(rec, tmp_path, [(c.chunk_start_offset + c.chunk_length // 2, 0) for c in cis])
    out = tmp_path / "frames"
    p = run_cli("replay", str(d), "--frames-out", str(out))
    assert p.returncode == 1, p.stderr
    assert f"DAMAGED    2 chunk(s) failed their checks, 2 of {N} frames lost" in p.stdout
    assert "lost frame 2 (t=" in p.stdout and "lost frame 5 (t=" in p.stdout
    assert p.stderr.count("damaged chunk:") == 2  # one warning line each, as found
    assert f"wrote {N - 2} frames" in p.stdout and len(list(out.glob("frame-*.depth.png"))) == N - 2
    s = json.loads(run_cli("replay", str(d), "--json").stdout)
    assert s["damaged_frames"] == 2 and [c["numbers"] for c in s["damaged_chunks"]] == [[2], [5]]


def _room_recording(path: Path, n: int) -> Path:
    """A small rendered scene with odometry and truth, as capture writes it."""
    from test_recon_cli import _room
    from test_recon_scenes import INTR, Renderer, pose_x
    from tunnelbot.drivers.camera import CameraCalibration, CameraModel, KinectFrame

    T_bc = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1.0]])
    r = Renderer(_room(), T_base_camera=T_bc)
    depth = CameraModel(width=INTR.width, height=INTR.height, fx=INTR.fx, fy=INTR.fy, cx=INTR.cx, cy=INTR.cy)
    with RecordingWriter(path, calibration=CameraCalibration(depth=depth), T_base_kinect=T_bc, color="none",
                         reserve_bytes=0) as w:  # fmt: skip
        for k in range(n):
            t = 1_000_000_000 + k * 100_000_000
            for j in range(3):
                s = k - 0.6 + 0.3 * j
                w.write_odometry(t - 60_000_000 + j * 30_000_000, pose_x(0.03 * s, 0.01 * s, 0.01 * s))
            T = pose_x(0.03 * k, 0.01 * k, 0.01 * k)
            f = KinectFrame(depth=r.depth(T).astype(np.float32), device_timestamp=k, sequence=k, host_time_ns=t,
                            T_world_base=T)  # fmt: skip
            w.write_frame(f, T, np.eye(6) * 1e-6)
    return path


@pytest.mark.slow
def test_reconstruct_goes_on_without_the_damaged_frames_and_says_so(tmp_path: Path) -> None:
    src = _room_recording(tmp_path / "room", 10)
    s = read_summary(src / "room.mcap")
    ci = next(c for c in s.chunks if c.message_start_time <= 1_400_000_000 <= c.message_end_time)  # frame 4
    d = damaged_copy(
        src, tmp_path / "d", [(ci.chunk_start_offset + ci.chunk_length // 2 + k, k % 8) for k in range(32)]
    )
    out = tmp_path / "out"
    p = run_cli("reconstruct", str(d), "--out", str(out), "--prior", "odometry", "--no-fusion", "--no-report")
    assert p.returncode == 0, p.stderr
    assert "damaged chunk: room.mcap chunk" in p.stderr and "lost frame 4 (t=" in p.stderr
    assert "reconstructed without 1 frame(s) lost in 1 damaged chunk(s)" in p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 9 and m["recording_damage"]["damaged_frames"] == 1
    assert "lost frame 4 (t=" in m["recording_damage"]["damaged_chunks"][0]


def test_old_style_recordings_without_crcs_still_read(tmp_path: Path) -> None:
    """Recordings written before chunk CRCs (CRC field 0) read as before: nothing to check, nothing refused."""
    d = write(tmp_path / "old", 3)
    mcap = d / "old.mcap"
    data = bytearray(mcap.read_bytes())
    for c in read_summary(mcap).chunks:
        struct.pack_into("<I", data, c.chunk_start_offset + 9 + 24, 0)
    mcap.write_bytes(bytes(data))
    _, frames, damaged, recovered = read_all(d)
    assert len(frames) == 3 and damaged == [] and recovered is None
