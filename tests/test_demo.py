"""``tunnelbot demo``: the whole mission on the twins, end to end on a short roadway; its bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli
from tunnelbot.robot.demo_twins import demo_world
from tunnelbot.robot.errors import DemoError


def test_demo_world_has_every_feature_and_validates():
    from tunnelbot.hil_mocks.world_config import WorldConfig
    from tunnelbot.typed_yaml import from_mapping

    for length in (8.0, 24.0, 120.0):
        w = from_mapping(WorldConfig, demo_world(length, seed=2), source="demo world")
        assert w.support_kind == "props" and len(w.debris) == 2 and len(w.obstacles) == 1
        a, b = w.featureless_span
        assert 0 < a < b < length
        ob = w.obstacles[0]
        assert abs(ob.offset) < ob.width / 2  # on the centreline: the route cannot pass it
    with pytest.raises(DemoError, match="--length"):
        demo_world(3.0)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("--length", "2"), "--length"),
        (("--speed", "3"), "--speed"),
        (("--look-back", "0.2"), "--look-back"),
        (("--out", "/sys/tunnelbot-demo"), "/sys/tunnelbot-demo"),
    ],
)
def test_demo_bad_input_is_one_line(args, fragment, tmp_path):
    res = run_cli("demo", *args, timeout=60, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written (no ./tunnelbot-demo left behind)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("tunnelbot demo: error: ") and fragment in lines[0], res.stderr


@pytest.mark.slow
def test_demo_end_to_end_on_a_short_roadway(tmp_path):
    """Twins → route with an obstacle → stop-and-scan recording → odometry-seeded reconstruction → report."""
    out = tmp_path / "demo"
    args = ("--length", "8", "--spacing", "1.0", "--frames-per-scan", "1", "--seed", "4")
    res = run_cli("demo", "--out", str(out), *args, timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "demo finished" in res.stdout and "ATE" in res.stdout
    for name in ("map.ply", "mesh.ply", "trajectory.tum", "odometry.tum", "groundtruth.tum", "metrics.json",
                 "truth.json", "report.html", "route.yaml", "world.yaml", "demo.json"):  # fmt: skip
        assert (out / name).is_file(), name
    assert (out / "recording" / "recording.mcap").is_file()
    assert list((out / "figures").glob("*.png"))
    s = json.loads((out / "demo.json").read_text())
    m = s["mission"]
    # the timber chock on the centreline stops the robot before the end of the route: reported
    assert not m["completed"] and m["ended_by"] == "obstacle" and "obstacle" in m["end_message"]
    assert any("obstacle" in e for e in m["safety_events"])
    assert m["frames"] >= 4 and m["frames"] == m["stops"] + m["look_backs"]  # none: within LOOK_BACK_MIN
    assert 3.0 < m["distance_driven_m"] < m["route_length_m"]
    a = s["accuracy"]
    assert a["ate_rmse_m"] is not None and a["ate_rmse_m"] < 0.10  # cm-level on a few metres
    assert a["odometry_ate_rmse_m"] is not None
    # a forward-only run cannot tell the tilt sensor's bias from a slope: the route starts with a levelling spin
    lv, true_bias = a["levelling"], np.array(a["tilt_bias_true_rad"])
    assert "levelling   " in res.stdout
    if lv["status"] == "levelled":  # the twin's rough floor leaves a mrad or two (docs/results/survey.md)
        st = lv["stations"][0]
        assert np.abs(np.array([st["applied_pitch"], st["applied_roll"]]) - true_bias).max() < 3e-3, (st, true_bias)
        assert a["tilt_bias"] is None  # the look-back estimate is for runs that were not levelled
    else:  # refused (the chassis moved onto other ground): said, with the error it may leave
        assert "gradient not levelled" in res.stdout
    # what a surveyor reads: tied at the start station, beside the aligned ATE
    sv = a["survey"]
    assert sv["end_error_m"] < 0.10 and sv["distance_m"] > 3.0 and "tied at the start station" in res.stdout
    # no look-back, no pivot: no slip measured at the pivot's rate, and no line for it
    assert a["pivot_turn"] is None and a["pivot_turn_true"] is None and "pivots      turned" not in res.stdout
    sec = s["sections"]  # cross-sections of the fused map against the world's truth, where the camera saw them
    assert sec["stations"] >= 2 and abs(sec["worst_error_percent"]) < 5.0, sec
    truth = json.loads((out / "truth.json").read_text())
    assert [d["true_volume_m3"] for d in s["debris"]] == [d["volume_m3"] for d in truth["debris"]]
    # a found pile is named by the world's s and by the s the report gives it (along the map's axis)
    report_s = [o["s"] for o in json.loads((out / "measurements.json").read_text())["floor_objects"]]
    found = [d for d in s["debris"] if d["measured_volume_m3"] is not None]
    assert found  # the pile at 72 % of the roadway lies in front of the chock that stops the robot
    for d in found:
        assert d["map_s_m"] in report_s and f"(report s={d['map_s_m']:.1f} m)" in res.stdout
        assert f"at world s={d['s_m']:.1f} m" in res.stdout
    rec = run_cli("replay", str(out / "recording"), "--json", timeout=60)
    summary = json.loads(rec.stdout)
    assert summary["closed_cleanly"] and summary["frames"] == m["frames"] and summary["truth"]
    from tunnelbot.drivers.recording import RecordingReader

    with RecordingReader(out / "recording") as r:  # the spin is in the recording, applied or refused
        assert {e["kind"] for e in r.events()} & {"levelling", "levelling_refused"}
