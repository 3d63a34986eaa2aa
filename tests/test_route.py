"""Route files: schema, stations, YAML round trip, routes from a tunnel centreline."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.robot.errors import RobotError
from tunnelbot.robot.route import Route, dump_route, load_route, route_from_centreline
from tunnelbot.typed_yaml import SchemaError

GOOD = """\
# a route
name: east drive
start: {x: 1.0, y: -0.5, yaw: 0.1}
speed: 0.4
capture: stop-and-scan
scan_spacing: 0.75
flippers: [0.3, 0.3, 0.2, 0.2]
waypoints:
  - [0.0, 0.0]
  - [3.0, 0.0]
  - {x: 3.0, y: 4.0}
"""


def write(tmp_path, text: str):
    p = tmp_path / "route.yaml"
    p.write_text(text)
    return p


def test_route_file_loads_both_waypoint_forms(tmp_path):
    r = load_route(write(tmp_path, GOOD))
    assert r.name == "east drive" and r.speed == 0.4 and r.capture == "stop-and-scan"
    assert r.flippers == (0.3, 0.3, 0.2, 0.2)
    np.testing.assert_allclose(r.points, [[0, 0], [3, 0], [3, 4]])
    assert r.length == pytest.approx(7.0)
    T = r.start_matrix()
    assert T[0, 3] == 1.0 and T[1, 3] == -0.5 and math.atan2(T[1, 0], T[0, 0]) == pytest.approx(0.1)


def test_stations_cover_the_route_at_the_spacing(tmp_path):
    r = load_route(write(tmp_path, GOOD))
    s = r.stations()
    assert s[0] == 0.0 and s[-1] == pytest.approx(7.0)
    assert np.all(np.diff(s) > 0) and np.diff(s).max() <= 0.75 * 1.25 + 1e-9
    np.testing.assert_allclose(r.stations(2.0), [0, 2, 4, 6, 7])
    np.testing.assert_allclose(r.stations(2.3), [0, 2.3, 4.6, 7])  # no station 10 cm before the end


@pytest.mark.parametrize(
    ("text", "key", "fragment"),
    [
        ("waypoints: [[0, 0], [1, 0]]\nspeeed: 1\n", "speeed", "did you mean 'speed'"),
        ("waypoints: [[0, 0], [1, 0]]\nspeed: -1\n", "speed", "> 0"),
        ("waypoints: [[0, 0], [1, 0]]\ncapture: sometimes\n", "capture", "continuous"),
        ("waypoints: [[0, 0], [0, 0]]\n", "waypoints[1]", "apart from waypoints[0]"),
        ("waypoints: [[0, 0], [1]]\n", "waypoints[1]", "2 item"),
        ("waypoints: []\n", "waypoints", "item"),
        ("speed: 1\n", "waypoints", "required"),
        ("waypoints: [[0, 0], [1, 0]]\nscan_spacing: 0\n", "scan_spacing", "> 0.05"),
        ("waypoints: [[0, 0], [1, 0]]\nflippers: [0.3, 0.3]\n", "flippers", "4 item"),
        ("waypoints: [[0, 0], [1, 0]]\nflippers: [9, 0, 0, 0]\n", "flippers[0]", "rad"),
        ("waypoints: [[0, 0], [1.0e+9, 0]]\n", "waypoints[1]", "within"),
        ("waypoints: [[0, 0]\n", "line", "valid YAML"),
        ("waypoints: [[0, 0], [1, 0]]\ncapture: continuous\nlook_back_every: 2\n", "look_back_every", "stop-and-scan"),
        ("waypoints: [[0, 0], [1, 0]]\nlook_back_angle: 4\n", "look_back_angle", "<= 3.14"),
    ],
)
def test_bad_route_file_names_the_key(tmp_path, text, key, fragment):
    with pytest.raises(SchemaError) as e:
        load_route(write(tmp_path, text))
    msg = str(e.value)
    assert "\n" not in msg and str(tmp_path / "route.yaml") in msg
    assert key in msg and fragment in msg


def test_missing_route_file(tmp_path):
    with pytest.raises(SchemaError, match="no such file"):
        load_route(tmp_path / "nope.yaml")


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-500, 500, allow_nan=False), st.floats(-500, 500, allow_nan=False)), min_size=1, max_size=30
    ),
    st.sampled_from(["continuous", "stop-and-scan"]),
    st.floats(0.1, 20.0),
)
def test_dump_load_round_trip(tmp_path_factory, pts, capture, spacing):
    pts = [(round(x, 3), round(y, 3)) for x, y in pts]
    keep = [pts[0]]
    for p in pts[1:]:
        if math.hypot(p[0] - keep[-1][0], p[1] - keep[-1][1]) > 0.01:
            keep.append(p)
    from tunnelbot.typed_yaml import from_mapping

    look = 2.0 if capture == "stop-and-scan" else None
    r = from_mapping(Route, {"waypoints": [list(p) for p in keep], "capture": capture, "scan_spacing": spacing,
                             "look_back_every": look})  # fmt: skip
    path = tmp_path_factory.mktemp("rt") / "r.yaml"
    dump_route(r, path)
    back = load_route(path)
    np.testing.assert_allclose(back.points, r.points, atol=1e-4)
    assert back.capture == capture and back.scan_spacing == pytest.approx(spacing) and back.look_back_every == look
    s = back.stations()
    assert s[0] == 0 and s[-1] == pytest.approx(back.length) and np.all(np.diff(s) >= -1e-12)


def test_route_from_centreline_starts_abreast_of_the_robot():
    s = np.linspace(0, 20, 81)
    c = np.column_stack([s, 0.05 * s**1.5])  # a curving centreline
    r = route_from_centreline(c, start_xy_yaw=(2.0, 0.3, 0.05), start_z=0.2, end_margin=1.5, spacing=0.5)
    p = r.points
    assert abs(p[0, 0] - 2.0) < 0.3  # abreast of the start, not at the tunnel mouth
    assert r.start is not None and r.start.z == 0.2
    seg = np.hypot(*np.diff(p, axis=0).T)
    assert seg.max() <= 1.2 * 0.5 + 1e-6  # the last leg may absorb a short remainder
    cum = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
    s0 = cum[np.argmin(np.hypot(c[:, 0] - 2.0, c[:, 1] - 0.3))]
    assert r.length == pytest.approx(cum[-1] - 1.5 - s0, abs=0.3)
    assert np.hypot(*(p[-1] - c[-1])) > 1.0  # stops short of the face


def test_route_from_a_too_short_centreline():
    with pytest.raises(RobotError, match="only"):
        route_from_centreline(np.array([[0.0, 0.0], [1.0, 0.0]]), start_xy_yaw=(0.9, 0, 0), end_margin=0.5)


def test_with_options_revalidates(tmp_path):
    r = load_route(write(tmp_path, GOOD))
    assert r.with_options(speed=0.2, capture=None).speed == 0.2
    with pytest.raises(SchemaError, match="speed"):
        r.with_options(speed=-3.0)


def test_a_look_back_with_the_flippers_unset_is_cautioned_and_one_with_them_set_is_not(tmp_path):
    """Valid but costly: the arms wherever they are (on the twin, resting on the floor) spoil the
    tilt bias found from the look-backs; capture logs and records each caution before driving."""
    looking = load_route(write(tmp_path, GOOD)).with_options(look_back_every=2.0)
    assert looking.cautions() == []  # GOOD sets its flippers
    unset = replace(looking, flippers=None)
    (c,) = unset.cautions()
    assert "east drive" in c and "look_back_every without flippers" in c and "tilt" in c
    assert replace(unset, look_back_every=None).cautions() == []  # no look-back, no caution
    (c,) = replace(unset, name="").cautions()
    assert c.startswith("route: look_back_every")  # an unnamed route reads "route:", not "route :"
