"""The robot configuration: the shipped default loads; every kind of bad file fails with
one line naming the file and the key path."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import DEFAULT_CONFIG, run_cli
from tunnelbot.firmware_protocol.schema import SchemaError
from tunnelbot.robot.config import ConfigError, load_config, parse_config


def base() -> dict:
    return yaml.safe_load(DEFAULT_CONFIG.read_text())


def test_default_loads_into_frozen_typed_objects():
    cfg = load_config(DEFAULT_CONFIG)
    assert cfg.kinect_calibration.depth.fx == pytest.approx(364.785)
    assert cfg.kinect_calibration.depth.k1 == pytest.approx(-0.0410451)
    assert isinstance(cfg.geometry.track_gauge, float)
    assert isinstance(cfg.motors, tuple) and len(cfg.motors) == 6
    with pytest.raises(AttributeError):
        cfg.geometry.track_gauge = 1.0  # type: ignore[misc]
    # the Kinect looks forward, pitched up 12° (to see the roof), image x to the robot's right
    T = cfg.sensors.kinect.matrix()
    p = math.radians(12.0)
    assert np.allclose(T[:3, :3] @ [0, 0, 1], [math.cos(p), 0, math.sin(p)], atol=1e-4)
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-4)
    # re-orthonormalized Table 1 rotation
    R = np.asarray(cfg.kinect_calibration.R_depth_color).reshape(3, 3)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-6)


def test_the_twins_mount_the_kinect_where_the_config_says():
    from tunnelbot.hil_mocks.simulation import SimConfig

    k = load_config(DEFAULT_CONFIG).sensors.kinect
    assert SimConfig().kinect_rpy == pytest.approx(k.rpy) and SimConfig().kinect_xyz == pytest.approx(k.xyz)


def test_derived_geometry():
    g = load_config(DEFAULT_CONFIG).geometry
    assert g.effective_gauge == pytest.approx(g.track_gauge / g.steering_efficiency)
    assert g.metres_per_tick == pytest.approx(2 * math.pi * 0.085 / (2048 * 28))


def test_default_round_trips_through_plain_data():
    cfg = load_config(DEFAULT_CONFIG)
    assert parse_config(cfg.to_dict()) == cfg


def _set(path: str, value) -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        *head, last = path.split(".")
        node = d
        for k in head:
            node = node[int(k)] if isinstance(node, list) else node[k]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value

    return mutate


def _delete(path: str) -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        *head, last = path.split(".")
        node = d
        for k in head:
            node = node[k]
        del node[last]

    return mutate


# (kind, mutation, key path the message must name, a word the expectation must contain)
BAD = [
    ("unknown key", _set("geometry.track_guage", 0.5), "geometry.track_guage", "did you mean 'track_gauge'"),
    ("missing key", _delete("limits"), "limits", "required"),
    ("missing nested key", _delete("geometry.sprocket_radius"), "geometry.sprocket_radius", "required"),
    ("wrong type: string for number", _set("geometry.track_gauge", "wide"), "geometry.track_gauge", "a number"),
    ("wrong type: bool for number", _set("limits.max_pitch", True), "limits.max_pitch", "a number"),
    (
        "wrong type: float for int",
        _set("geometry.encoder_ticks_per_rev", 2048.5),
        "geometry.encoder_ticks_per_rev",
        "integer",
    ),
    ("out of range", _set("geometry.sprocket_radius", -0.1), "geometry.sprocket_radius", "> 0.005"),
    ("out of range (upper)", _set("limits.max_pitch", 3.0), "limits.max_pitch", "<= 1.5708"),
    ("non-finite", _set("limits.braking_decel", float("nan")), "limits.braking_decel", "finite"),
    ("bad choice", _set("motors.0.name", "left_wheel"), "motors[0].name", "left_track"),
    ("wrong list length", _set("sensors.kinect.xyz", [0.3, 0.0]), "sensors.kinect.xyz", "exactly 3"),
    ("motor on a slave that does not exist", _set("motors.3.slave", 7), "motors[3].slave", "configured slave"),
    ("two motors on one channel", _set("motors.1.channel", 0), "motors[1].channel", "not driving another motor"),
    ("duplicate slave id", _set("slaves.1.id", 1), "slaves[1].id", "not used by another"),
    (
        "flipper limits inverted",
        _set("geometry.flipper_min_angle", 2.0),
        "geometry.flipper_min_angle",
        "below flipper_max_angle",
    ),
    (
        "heartbeat slower than watchdog",
        _set("limits.heartbeat_period", 0.2),
        "limits.heartbeat_period",
        "shorter than watchdog",
    ),
    (
        "non-orthonormal rotation (Table 1 typo)",
        _set("kinect_calibration.R_depth_color.4", 0.09998),
        "kinect_calibration.R_depth_color",
        "orthonormal",
    ),
    (
        "principal point outside the image",
        _set("kinect_calibration.depth.cx", 600.0),
        "kinect_calibration.depth.cx",
        "inside the image",
    ),
    ("bad CAN channel", _set("devices.can_channel", "can0"), "devices.can_channel", "INTERFACE:CHANNEL"),
    ("bad camera address", _set("devices.kinect", "usb://kinect"), "devices.kinect", "freenect2://"),
    ("mapping expected", _set("geometry", [1, 2]), "geometry", "a mapping"),
    ("range limits inverted", _set("sensors.range.min_range", 9.0), "sensors.range.min_range", "below max_range"),
]


@pytest.mark.parametrize(("kind", "mutate", "key", "expect"), BAD, ids=[b[0] for b in BAD])
def test_bad_config_names_file_and_key(tmp_path: Path, kind, mutate, key, expect):
    data = copy.deepcopy(base())
    mutate(data)
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        load_config(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: {key}: expected"), msg
    assert expect in msg, msg
    assert "\n" not in msg
    assert isinstance(info.value, SchemaError)


RAW_BAD = [
    ("malformed YAML", "name: [unclosed\n", "line 2", "valid YAML"),
    ("empty file", "", "", "an empty file"),
    ("top level not a mapping", "- just\n- a list\n", "(top level)", "a mapping"),
    ("duplicate key", "name: a\nname: b\n", "line", "duplicate key 'name'"),
]


@pytest.mark.parametrize(("kind", "text", "where", "expect"), RAW_BAD, ids=[b[0] for b in RAW_BAD])
def test_unparseable_files(tmp_path: Path, kind, text, where, expect):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(f)
    msg = str(info.value)
    assert msg.startswith(str(f)), msg
    assert where in msg and expect in msg, msg


def test_missing_file(tmp_path: Path):
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.yaml")


def test_stop_distance_grows_with_speed():
    lim = load_config(DEFAULT_CONFIG).limits
    assert lim.stop_distance(0.0) == pytest.approx(lim.min_stop_distance)
    assert lim.stop_distance(0.8) > lim.stop_distance(0.4) > lim.stop_distance(0.0)
    assert lim.stop_distance(-0.5) == lim.stop_distance(0.5)


# ---- command line --------------------------------------------------------------------


def test_cli_check_good():
    r = run_cli("config", "check", str(DEFAULT_CONFIG))
    assert r.returncode == 0, r.stderr
    assert "ok" in r.stdout


@pytest.mark.parametrize(
    ("kind", "mutate", "key", "expect"), BAD[:6] + BAD[11:13], ids=[b[0] for b in BAD[:6] + BAD[11:13]]
)
def test_cli_check_bad_exits_2_with_one_line(tmp_path: Path, kind, mutate, key, expect):
    data = copy.deepcopy(base())
    mutate(data)
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(data))
    r = run_cli("config", "check", str(f))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert key in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_cli_traceback_only_with_verbose(tmp_path: Path):
    f = tmp_path / "bad.yaml"
    f.write_text("name: [unclosed\n")
    quiet = run_cli("config", "check", str(f))
    loud = run_cli("-v", "config", "check", str(f))
    assert quiet.returncode == loud.returncode == 2
    assert "Traceback" not in quiet.stderr
    assert "Traceback" in loud.stderr


def test_cli_show_prints_resolved_config(tmp_path: Path):
    r = run_cli("config", "show")
    assert r.returncode == 0, r.stderr
    shown = yaml.safe_load(r.stdout)
    assert parse_config(shown) == load_config(DEFAULT_CONFIG)


def test_cli_version_and_help():
    v = run_cli("--version")
    assert v.returncode == 0 and v.stdout.startswith("tunnelbot ")
    h = run_cli("--help")
    assert h.returncode == 0 and "config" in h.stdout
