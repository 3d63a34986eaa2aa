"""Scan capture against the twins: stop-and-scan and continuous, poses, topics, clocks, output checks."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from tunnelbot.drivers.camera import KinectFrame, open_camera
from tunnelbot.drivers.recording import RecordingError, RecordingFullError, RecordingReader, check_recording_path
from tunnelbot.robot.capture import Capture, CaptureOptions, describe_link, open_writer
from tunnelbot.robot.config import load_config
from tunnelbot.robot.demo_twins import GroundTruthTail, Twins, demo_world
from tunnelbot.robot.errors import RobotError
from tunnelbot.robot.mission import slow_on_the_same_arc
from tunnelbot.robot.recorder import FrameClock, PoseTrack
from tunnelbot.robot.robot import Robot
from tunnelbot.robot.route import Route
from tunnelbot.typed_yaml import from_mapping
from waiting import wait_for

# ------------------------------------------------------------------------------------------- fast


def _frame(dev_s: float, host_ns: int) -> KinectFrame:
    return KinectFrame(
        depth=np.zeros((4, 4), np.float32),
        ir=None,
        color=None,
        device_timestamp=round(dev_s / 1.25e-4),
        sequence=0,
        host_time_ns=host_ns,
    )


def test_frame_clock_takes_out_delivery_jitter():
    rng = np.random.default_rng(3)
    offset_ns = 5_000_000_000
    clock = FrameClock(latency_s=0.004)
    errs = []
    for k in range(300):
        dev = 10.0 + k / 30.0
        exposure_ns = round(dev * 1e9) + offset_ns
        rx = exposure_ns + 4_000_000 + int(rng.exponential(3e6))  # 4 ms fixed + jitter
        t = clock.capture_ns(_frame(dev, rx))
        if k > 30:
            errs.append(abs(t - exposure_ns))
    assert max(errs) < 1.0e6  # within 1 ms once the minimum offset is seen; raw jitter is ~3 ms


def test_frame_clock_survives_a_device_restart():
    clock = FrameClock()
    clock.capture_ns(_frame(100.0, 1_000_000_000))
    t = clock.capture_ns(_frame(0.5, 2_000_000_000))  # device clock restarted
    assert t == 2_000_000_000


@pytest.mark.parametrize(
    "kw",
    [
        {"mode": "sometimes"},
        {"scan_spacing": 0.0},
        {"frames_per_scan": 0},
        {"stride": 0},
        {"speed": -1.0},
        {"frame_clock": "wall"},
        {"mode": "continuous", "look_back_every": 2.0},
        {"look_back_every": 0.0},
        {"look_back_angle": 4.0},
        {"turn_speed": 0.0},
    ],
)
def test_capture_options_refuse_nonsense(kw):
    with pytest.raises(RobotError):
        CaptureOptions(**kw)


def test_options_follow_the_route_and_overrides():
    r = from_mapping(Route, {"waypoints": [[0, 0], [1, 0]], "capture": "continuous", "stride": 3, "speed": 0.3})
    o = CaptureOptions.from_route(r, speed=None, latency=0.02)
    assert (o.mode, o.stride, o.speed, o.latency) == ("continuous", 3, 0.3, 0.02)
    r = from_mapping(Route, {"waypoints": [[0, 0], [1, 0]], "look_back_every": 2.5, "look_back_angle": 2.0})
    o = CaptureOptions.from_route(r)
    assert (o.look_back_every, o.look_back_angle) == (2.5, 2.0)


@given(v=st.floats(0.0, 2.0), w=st.floats(-3.0, 3.0), v_max=st.floats(0.0, 2.0))
def test_braking_to_a_station_keeps_the_route_s_curvature(v, w, v_max):
    """Slowed for a station, the robot turns slower alike: on the same arc, not a tighter one."""
    v2, w2 = slow_on_the_same_arc(v, w, v_max)
    if v <= v_max:
        assert (v2, w2) == (v, w)  # below the cap (and turning on the spot) nothing changes
    else:
        assert v2 == v_max
        assert w2 * v == pytest.approx(w * v2, abs=1e-12)  # the same curvature w / v
        assert abs(w2) <= abs(w)


def test_link_description_says_when_the_pc_stalled_past_the_watchdog():
    base = {"heartbeat_gap_max": 0.031, "heartbeats_late": 0, "lost_frames": 2, "crc_errors": 1,
            "watchdog_timeout_s": 0.1, "heartbeat_period_s": 0.02}  # fmt: skip
    ok = describe_link(base)
    assert ok == (
        "heartbeats: longest gap 31 ms against the board's 100 ms watchdog, 0 sent more than 60 ms apart;"
        " 2 frame(s) lost, 1 CRC error(s)"
    )
    stalled = describe_link({**base, "heartbeat_gap_max": 0.169, "heartbeats_late": 3})
    assert "169 ms against the board's 100 ms watchdog: LONGER, 3 sent more than 60 ms apart" in stalled
    assert describe_link(None) is None and describe_link({**base, "heartbeat_gap_max": None}) is None


def test_output_is_checked_before_any_device(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(RecordingError, match="already exists"):
        check_recording_path(tmp_path / "taken")
    with pytest.raises(RecordingError, match="does not exist"):
        check_recording_path(tmp_path / "no" / "rec")
    with pytest.raises(RecordingError, match="not writable"):
        check_recording_path("/sys/tunnelbot-rec")  # read-only even for root
    with pytest.raises(RecordingFullError, match="MiB free"):
        check_recording_path(tmp_path / "rec", reserve_bytes=1 << 60)
    assert not (tmp_path / "rec").exists()
    assert check_recording_path(tmp_path / "rec") == tmp_path / "rec"


def test_pose_at_interpolates_between_received_poses():
    track = PoseTrack()
    A, B = np.eye(4), np.eye(4)
    B[:3, 3] = (1.0, 0.0, 0.0)
    c, s = math.cos(0.2), math.sin(0.2)
    B[:2, :2] = [[c, -s], [s, c]]
    track.append(1_000, A, np.eye(6))
    track.append(3_000, B, 3 * np.eye(6))
    T, cov = track.pose_at(2_000)
    assert T[0, 3] == pytest.approx(0.5) and math.atan2(T[1, 0], T[0, 0]) == pytest.approx(0.1)
    assert cov[0, 0] == pytest.approx(2.0)
    assert np.allclose(track.pose_at(3_000 + 50_000_000)[0], B)  # just past the newest: the newest
    with pytest.raises(RobotError, match="stalled"):
        track.pose_at(3_000 + 500_000_000)
    with pytest.raises(RobotError, match="before the oldest"):
        track.pose_at(10)


# ------------------------------------------------------------------------------------ with twins


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    work = tmp_path_factory.mktemp("twins")
    with Twins(demo_world(12.0, seed=3), seed=3, workdir=work, color=False) as tw:
        yield tw


def _capture(twins, route: Route, out, *, on_progress=None, before=None, **opts):
    """Capture ``route`` on the twins into ``out``; ``on_progress(robot, progress)`` is called as the
    capture goes, ``before(robot)`` once the robot runs, before the capture starts."""
    config = load_config()
    camera = open_camera(twins.kinect_address)
    robot = Robot(config, twins.serial_port)
    try:
        camera.open()
        camera.start()
        robot.start()
        if before is not None:
            before(robot)
        options = CaptureOptions.from_route(route, fault_retries=3, **opts)  # the twins' flipper stall faults
        truth = GroundTruthTail(twins.ground_truth_path, every=5)
        hook = None if on_progress is None else (lambda p: on_progress(robot, p))
        with open_writer(out, config=config, camera=camera, route=route, options=options,
                         world_truth=twins.truth) as writer:  # fmt: skip
            return Capture(robot, camera, writer, route, options, truth_source=truth.poll, on_progress=hook).run()
    finally:
        robot.close()
        camera.close()


def _straight_route(twins, length: float, *, waypoints: int = 2, **keys) -> Route:
    """A route ``length`` m straight ahead of the twins' true start pose, anchored there, through
    ``waypoints`` evenly spaced waypoints (route keys in ``keys``)."""
    T0 = twins.T_world_base0
    yaw = math.atan2(T0[1, 0], T0[0, 0])
    ahead = np.outer(np.linspace(0.0, length, waypoints), [math.cos(yaw), math.sin(yaw)]) + T0[:2, 3]
    start = {"x": float(T0[0, 3]), "y": float(T0[1, 3]), "z": float(T0[2, 3]), "yaw": yaw}
    keys.setdefault("levelling", {"enabled": False})  # the spin has tests of its own (test_levelling_hil.py)
    return from_mapping(Route, {"waypoints": ahead.tolist(), "start": start, **keys})


@pytest.mark.slow
def test_stop_and_scan_records_each_station_at_a_standstill(twins, tmp_path):
    """Anchored at the true start pose: each frame's odometry pose matches where the renderer really
    was, and the stations are where the route puts them (waypoints at the stations: a robot settling
    back after a stop once made the next station fire where it stood)."""
    route = _straight_route(twins, 1.6, waypoints=5, capture="stop-and-scan", scan_spacing=0.4, speed=0.5)
    rec = tmp_path / "rec"
    res = _capture(twins, route, rec)
    assert res.completed and res.ended_by is None
    assert res.stations == 5 and res.frames == 5 and res.frames_without_pose == 0
    assert res.distance_m == pytest.approx(1.6, abs=0.2)
    # the link's health over the run: the PC's heartbeats were timed, against the board's watchdog
    assert res.link["watchdog_timeout_s"] == load_config().limits.watchdog_timeout
    assert res.link["heartbeat_gap_max"] > 0.5 * load_config().limits.heartbeat_period
    assert res.link["heartbeats_rx"] > 0 and "against the board's 100 ms watchdog" in describe_link(res.link)
    with RecordingReader(rec) as r:
        s = r.summary()
        assert s["closed_cleanly"] and s["frames"] == 5
        errs = []
        for frame, pose, cov in r.frames(ir=False):
            assert pose is not None and cov is not None and frame.T_world_base is not None
            errs.append(np.linalg.norm(pose[:3, 3] - frame.T_world_base[:3, 3]))
        # exposed at a standstill: only odometry drift over ~1.6 m separates them (a frame exposed while
        # moving at 0.5 m/s would be off by the render time x speed, 10-50 cm)
        assert max(errs) < 0.05, errs
        # each scan at its station (braked to it, not past it), none twice at one spot; the route's
        # end is reached when the odometry is within the follower's goal tolerance of it (the last
        # scan stands up to that short of the end; the truth is within 5 cm of the odometry, above)
        where = np.array([frame.T_world_base[:2, 3] for frame, _, _ in r.frames(ir=False)])
        along = np.linalg.norm(where - twins.T_world_base0[:2, 3], axis=1)
        assert np.all(np.abs(along[:-1] - [0.0, 0.4, 0.8, 1.2]) < 0.03), along
        odo = np.array([pose[:2, 3] for _, pose, _ in r.frames(ir=False)])
        odo_along = np.linalg.norm(odo - twins.T_world_base0[:2, 3], axis=1)
        tolerance = CaptureOptions.from_route(route).tolerance
        assert 1.6 - tolerance - 0.005 < odo_along[-1] < 1.65, (odo_along, tolerance)
        ev = [e["kind"] for e in r.events()]
        assert ev.count("scan") == 5 and "route_start" in ev and "route_end" in ev
        assert r.truth()["world"]["debris"] and len(r.truth()["t"]) > 10
    _check_standard_readers(rec, frames=5)


@pytest.mark.slow
def test_a_stop_before_the_capture_started_is_in_the_recording(twins, tmp_path):
    """A stop between the robot's start and the route's (the board's watchdog while the camera and
    the recording opened, once in a demo) was in neither the recording nor the stop counts."""
    from tunnelbot.robot.safety import SafetyInput

    def obstacle_for_a_moment(robot):
        # one sample with something 0.1 m ahead: a real stop (zero targets sent), cleared by the next telemetry
        robot.supervisor.update(
            SafetyInput(host_time_ns=time.monotonic_ns(), speed=0.0, range_m=0.1, pitch=0.0, roll=0.0)
        )
        wait_for(lambda: robot.supervisor.ok, 2.0, "the next telemetry to clear the stop")

    route = _straight_route(twins, 0.3, capture="stop-and-scan", scan_spacing=0.3, speed=0.3)
    res = _capture(twins, route, tmp_path / "rec", before=obstacle_for_a_moment)
    assert res.completed
    assert [e.split(":")[0] for e in res.safety_events] == ["STOP obstacle", "clear obstacle"]
    with RecordingReader(tmp_path / "rec") as r:
        ev = r.events()
    kinds = [(e["kind"], e.get("before_route")) for e in ev]
    assert kinds[:3] == [("safety_stop", True), ("safety_clear", True), ("route_start", None)], kinds
    assert "0.10 m ahead" in ev[0]["message"] and ev[0]["t"] < ev[2]["t"]


def _check_standard_readers(rec, frames: int) -> None:
    """ROS 2 users open it with rosbags, Foxglove users with mcap: expected topics, counts, types."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([rec], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        types = {c.topic: c.msgtype for c in r.connections}
        for conn, _t, raw in r.messages(connections=[c for c in r.connections if c.topic == "/kinect/odom"]):
            msg = r.deserialize(raw, conn.msgtype)
            assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
    assert counts["/kinect/depth/image_raw/compressed"] == frames
    assert counts["/kinect/odom"] == frames and counts["/kinect/frame_info"] == frames
    assert counts["/kinect/depth/camera_info"] == frames
    assert counts["/odom"] > 50 and counts["/tf"] == counts["/odom"] and counts["/robot/telemetry"] >= counts["/odom"]
    assert counts["/robot/config"] == 1 and counts["/kinect/calibration"] == 1 and counts["/tf_static"] == 1
    assert counts["/diagnostics"] >= 1 and counts["/robot/events"] >= 2 and counts["/ground_truth/odom"] > 10
    assert types["/kinect/depth/image_raw/compressed"] == "sensor_msgs/msg/CompressedImage"
    assert types["/odom"] == "nav_msgs/msg/Odometry" and types["/tf"] == "tf2_msgs/msg/TFMessage"
    with open(rec / f"{rec.name}.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_id = {c.id: c.topic for c in summary.channels.values()}
        mcounts = {by_id[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
        assert summary.schemas and all(s.encoding == "ros2msg" for s in summary.schemas.values())
    assert mcounts == {t: n for t, n in counts.items()}


@pytest.mark.slow
def test_continuous_capture_stamps_frames_on_the_odometry_clock(twins, tmp_path):
    route = from_mapping(Route, {"waypoints": [[0, 0], [1.2, 0]], "capture": "continuous", "speed": 0.25,
                                 "levelling": {"enabled": False}})  # fmt: skip
    rec = tmp_path / "cont"
    res = _capture(twins, route, rec, latency=0.0)
    assert res.completed and res.frames >= 2 and res.frames_without_pose == 0
    with RecordingReader(rec) as r:
        odo = r.odometry()
        fr = r.frame_poses()
        assert np.all(np.diff(fr.t) > 0) and fr.t[0] >= odo.t[0] and fr.t[-1] <= odo.t[-1] + 0.1
        x = fr.T[:, 0, 3]
        assert np.all(np.diff(x) >= -1e-3) and x[-1] > x[0]  # moving forward through the frames
        # a frame's pose is the odometry stream interpolated at the frame's stamp
        k = len(fr) // 2
        xi = np.interp(fr.t[k], odo.t, odo.T[:, 0, 3])
        assert fr.T[k, 0, 3] == pytest.approx(xi, abs=0.01)
