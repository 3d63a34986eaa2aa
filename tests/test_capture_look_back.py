"""Look-back scans against their own twins (a module of its own: the twins of test_capture must be gone,
two sets of twins on two cores delay the simulated Kinect by seconds)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_capture import _capture, _straight_route
from tunnelbot.drivers.recording import RecordingReader
from tunnelbot.recon.pivots import pivot_turn_ratio
from tunnelbot.recon.tilt_bias import TiltBiasConfig, estimate_tilt_bias
from tunnelbot.recon.trajectory import Trajectory
from tunnelbot.robot.cli import main
from tunnelbot.robot.demo import recon_config
from tunnelbot.robot.demo_twins import FLIPPERS_RAISED, Twins, demo_world


@pytest.mark.slow
def test_look_back_pivots_scans_behind_and_drives_on_facing_the_route(tmp_path, monkeypatch):
    """Look-back frames face back along the roadway; the pivot back restores the heading; none near the start."""
    import tunnelbot.robot.mission as mission_mod

    monkeypatch.setattr(mission_mod, "LOOK_BACK_MIN", 2.0)  # (6 m in a roadway; shorter here to keep the test quick)
    with Twins(demo_world(12.0, seed=3), seed=3, workdir=tmp_path, color=False) as tw:  # tilt bias -10, -9 mrad
        yaw = math.atan2(tw.T_world_base0[1, 0], tw.T_world_base0[0, 0])
        # look back every 0.7 m, but not at 0.7 and 1.4 (within LOOK_BACK_MIN): at 2.1, then 2.8; the
        # flippers raised clear of the floor as the demo has them
        keys = {"capture": "stop-and-scan", "scan_spacing": 0.7, "speed": 0.5, "look_back_every": 0.7}
        route = _straight_route(tw, 2.8, flippers=list(FLIPPERS_RAISED), **keys)
        rec = tmp_path / "rec"
        res = _capture(tw, route, rec)
    assert res.completed and res.ended_by is None
    assert res.stations == 5 and res.look_backs == 2 and res.frames == 7
    with RecordingReader(rec) as r:
        yaws = [math.atan2(f.T_world_base[1, 0], f.T_world_base[0, 0]) for f, _p, _c in r.frames(ir=False)]
        scans = [e for e in r.events() if e["kind"] == "scan"]
    off = [abs(math.remainder(y - yaw, 2 * math.pi)) for y in yaws]
    looking = [bool(e.get("look_back")) for e in scans]
    assert looking == [False, False, False, False, True, False, True]
    assert [round(e["s"], 1) for e in scans if e.get("look_back")] == [2.1, 2.8]
    back = [o for o, lb in zip(off, looking, strict=True) if lb]
    ahead_ = [o for o, lb in zip(off, looking, strict=True) if not lb]
    assert min(back) > math.radians(170)  # the look-back frames face back down the roadway
    assert max(ahead_) < math.radians(5)  # the others face the route, the 2.8 m one after a pivot back
    # each look-back stands on the spot its forward scans stood on: the tilt sensor's bias (the
    # twin's, drawn from the seed) comes out of the recorded odometry stream
    with RecordingReader(rec) as r:
        o = r.odometry()
    est = estimate_tilt_bias(Trajectory.from_lists(o.t, o.T))
    # Two spots faced both ways (each look-back's stands: before, facing back, after; a stand where the
    # chassis still rocks after the pivot is left out). The pivot turns 184 degrees where the wheels say
    # 181 and puts the tracks on floor a few cm off, so each spot's estimate is 1-2 mrad off the twin's
    # bias (8 runs: 1.4-2.1 mrad from the 14 mrad). With the flippers down an arm sagging onto the floor
    # propped the chassis differently facing each way: 4 runs in 11 were refused, and applied ones were
    # up to 6 mrad off.
    true = np.array(tw.tilt_bias)
    assert est is not None and est.spots == 2 and np.linalg.norm(true) > 0.012
    assert est.refusal(TiltBiasConfig()) is None, est
    assert np.linalg.norm([est.pitch, est.roll] - true) < 0.3 * np.linalg.norm(true), (est, true)
    # the reconstruction measures the pivots' slip: the registered turn per odometry turn, against the
    # twin's true turn at the same frames (its tracks turn about 1.8 % further than the odometry counts)
    out, cfg = tmp_path / "recon", tmp_path / "reconstruct.yaml"
    cfg.write_text(recon_config(1, look_back=True))  # the demo's: the look-backs register to what was seen
    assert main(["-q", "reconstruct", str(rec), "--out", str(out), "--config", str(cfg), "--no-fusion"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    measured = metrics["pivot_turn"]
    with RecordingReader(rec) as r:
        frames = [(f.host_time, f.T_world_base) for f, _p, _c in r.frames(ir=False, color=False)]
    truth = pivot_turn_ratio(Trajectory.from_lists(o.t, o.T), Trajectory.from_lists(*zip(*frames, strict=True)))
    # at 2.1 m there and back, at 2.8 m there (the route ends facing back: no frame after it)
    assert truth is not None and truth.pivots == 3 and abs(truth.ratio - 1.0) > 0.005
    # The look-backs of this short route see little the three forward frames mapped: when one is left at
    # its prior (gated), the pivots to and from it are no evidence and are not counted (they would read
    # 1.000). So none may be left, but only if frames were gated; what is counted must agree with the twin.
    assert measured is not None or metrics["gated_frames"] > 0, metrics
    if measured is not None:
        assert measured["pivots"] <= truth.pivots
        assert measured["ratio"] == pytest.approx(truth.ratio, abs=0.003), (measured, truth)


@pytest.mark.slow
def test_a_stop_during_a_look_back_pivot_ends_the_route_and_keeps_the_recording(tmp_path, monkeypatch):
    """An e-stop while pivoting: the pivot is held, the route ends (ended_by "turn"), the frames so far are kept."""
    import tunnelbot.robot.mission as mission_mod

    monkeypatch.setattr(mission_mod, "LOOK_BACK_MIN", 0.0)  # look back at the first station past the start
    with Twins(demo_world(12.0, seed=6), seed=6, workdir=tmp_path, color=False) as tw:
        route = _straight_route(tw, 2.0, capture="stop-and-scan", scan_spacing=1.0, look_back_every=1.0)
        rec = tmp_path / "rec"

        def estop_while_turning(robot, p) -> None:
            if p.phase == "turning" and robot.supervisor.ok:
                robot.estop()

        res = _capture(tw, route, rec, on_progress=estop_while_turning, stop_timeout=1.0)
    assert not res.completed and res.ended_by == "turn" and "pivot held" in res.end_message
    assert "estop" in res.end_message or "e-stop" in res.end_message
    assert res.look_backs == 0 and res.frames == res.stations == 2  # the start and the 1 m station
    with RecordingReader(rec) as r:
        assert r.summary()["closed_cleanly"] and r.summary()["frames"] == 2
        assert any(e["kind"] == "route_blocked" and e.get("reason") == "turn" for e in r.events())
        (start,) = [e for e in r.events() if e["kind"] == "route_start"]
    # this route leaves the flippers unset: the capture said so, and the recording keeps it
    assert len(start["cautions"]) == 1 and "look_back_every without flippers" in start["cautions"][0]
