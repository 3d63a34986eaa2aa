"""The robot configuration: the shipped default loads; every kind of bad file fails with
one line naming the file and the key path."""

from __future__ import annotations

import copy
import math
import os
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import DEFAULT_CONFIG, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tunnelbot.robot.config import ConfigError, load_config, parse_config
from tunnelbot.typed_yaml import SchemaError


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
    from tunnelbot.hil_mocks.sim_config import SimConfig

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
    ("relative serial path", _set("devices.host_serial", "ttyUSB0"), "devices.host_serial", "absolute device path"),
    ("unknown serial URL", _set("devices.host_serial", "tcp://h:1"), "devices.host_serial", "unknown URL scheme 'tcp'"),
    ("socket:// without a port", _set("devices.host_serial", "socket://h"), "devices.host_serial", "HOST:PORT"),
    ("unknown CAN interface", _set("devices.can_channel", "sockcan:can0"), "devices.can_channel", "socketcan"),
    ("bad socketcan name", _set("devices.can_channel", "socketcan:can 0"), "devices.can_channel", "ip link"),
    (
        "unicast udp_multicast group",
        _set("devices.can_channel", "udp_multicast:10.0.0.1"),
        "devices.can_channel",
        "224.",
    ),
    ("sim:// port out of range", _set("devices.kinect", "sim://host:70000"), "devices.kinect", "sim://HOST:PORT"),
    ("unknown freenect2 pipeline", _set("devices.kinect", "freenect2://?pipeline=vulkan"), "devices.kinect", "cuda"),
    ("replay:// without a path", _set("devices.kinect", "replay://"), "devices.kinect", "replay://PATH"),
    ("yes for a boolean", _set("motors.0.inverted", "yes"), "motors[0].inverted", "true or false"),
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


def test_floats_read_as_a_user_writes_them(tmp_path: Path):
    f = tmp_path / "c.yaml"
    text = DEFAULT_CONFIG.read_text()
    for written, expected in (("6.5e1", 65.0), ("65", 65.0), ("+65.", 65.0), ("650e-1", 65.0)):
        f.write_text(text.replace("mass: 65.0 ", f"mass: {written} "))
        mass = load_config(f).geometry.mass
        assert mass == expected and isinstance(mass, float), written
    f.write_text(text.replace("depth_shift: 0.0 ", "depth_shift: .5e-1 "))
    assert load_config(f).kinect_calibration.depth_shift == 0.05


def test_every_address_form_the_drivers_open_passes_the_check():
    good = {
        "host_serial": [
            "/dev/ttyUSB0",
            "/tmp/tunnelbot-sim-x/ttyTB0",
            "COM3",
            "loop://",
            "socket://10.0.0.2:4000",
            "rfc2217://[::1]:2217?ign_set_control",
            "spy:///dev/ttyUSB0?file=log.txt",
            "hwgrep://USB",
        ],
        "can_channel": [
            "socketcan:can0",
            "udp_multicast:239.74.163.2",
            "udp_multicast:ff15:7079:7468:6f6e:6465:6d6f:6d63:6173",
            "virtual:bench",
            "pcan:PCAN_USBBUS1",
            "slcan:/dev/ttyACM0",
        ],
        "kinect": [
            "freenect2://",
            "freenect2://012345?pipeline=cpu",
            "sim://127.0.0.1:5000",
            "sim:///tmp/k.sock",
            "replay:///data/rec0",
            "replay://rec?1",
        ],
    }
    for key, addresses in good.items():
        for address in addresses:
            data = base()
            data["devices"][key] = address
            assert getattr(parse_config(data).devices, key) == address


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
    f = tmp_path / "shown.yaml"  # and it is a file `config check` takes
    f.write_text(r.stdout)
    assert load_config(f) == load_config(DEFAULT_CONFIG)


def test_cli_version_and_help():
    v = run_cli("--version")
    assert v.returncode == 0 and v.stdout.startswith("tunnelbot ")
    h = run_cli("--help")
    assert h.returncode == 0 and "config" in h.stdout


# ---- hostile files at the command line --------------------------------------------------


@pytest.fixture
def check(capsys):
    """``tunnelbot config check FILE`` in this process: (exit status, stderr lines, stdout)."""
    import logging

    from tunnelbot.robot.cli import main

    root = logging.getLogger()
    saved = root.handlers[:], root.level

    def run(path) -> tuple[int, list[str], str]:
        try:
            rc = main(["config", "check", str(path)])
        finally:
            root.handlers[:], _ = saved[0], root.setLevel(saved[1])
        out = capsys.readouterr()
        return rc, out.err.strip().splitlines(), out.out

    return run


def _hostile_files(tmp_path: Path) -> list[tuple[Path, str]]:
    text = DEFAULT_CONFIG.read_text()
    files = []

    def put(name: str, content: str, expect: str) -> None:
        f = tmp_path / name
        f.write_text(content)
        files.append((f, expect))

    put("big.yaml", text + "#" * (12 << 20) + "\n", "expected a YAML file of at most 256 KiB")
    put("deep.yaml", text.replace("name: tunnelbot-01", "name: " + "[" * 5000 + "]" * 5000), "name")
    put(
        "digits.yaml",
        text.replace("encoder_ticks_per_rev: 2048", "encoder_ticks_per_rev: " + "9" * 5000),
        "geometry.encoder_ticks_per_rev: expected a number of at most 64 characters",
    )
    put(
        "bomb.yaml",
        text + "".join(f"x{i}: &x{i} [" + ", ".join([f"*x{i - 1}" if i else "1"] * 10) + "]\n" for i in range(8)),
        "x5",
    )
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    files.append((fifo, "expected a regular YAML file, found a FIFO"))
    files.append((tmp_path, "expected a regular YAML file, found a directory"))
    files.append((Path("/proc/self/mem"), "expected a readable YAML file, found an error reading it"))
    return files


def test_hostile_files_exit_2_with_one_line(tmp_path: Path, check):
    for path, expect in _hostile_files(tmp_path):
        rc, err, out = check(path)
        assert rc == 2 and len(err) == 1 and out == "", (path, err)
        assert err[0].startswith(f"tunnelbot config: error: {path}: ") and expect in err[0], err[0]


def test_the_real_command_refuses_a_fifo_and_proc_mem_without_blocking(tmp_path: Path):
    fifo = tmp_path / "c.yaml"
    os.mkfifo(fifo)
    for path in (fifo, "/proc/self/mem"):
        r = run_cli("config", "check", str(path), timeout=60)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert f"{path}: expected a " in r.stderr and "Traceback" not in r.stderr


def _leaf_paths(node, prefix: str = "") -> list[tuple[list, str]]:
    """(path in the plain data, path as the messages write it) of every scalar."""
    out = []
    items = enumerate(node) if isinstance(node, list) else node.items()
    for k, v in items:
        shown = f"{prefix}[{k}]" if isinstance(node, list) else (f"{prefix}.{k}" if prefix else k)
        if isinstance(v, (dict, list)):
            out += [([k, *p], s) for p, s in _leaf_paths(v, shown)]
        else:
            out.append(([k], shown))
    return out


LEAVES = _leaf_paths(yaml.safe_load(DEFAULT_CONFIG.read_text()))
_MARK = "__HOSTILE_VALUE__"

#: values no field accepts, whatever its type: the message must name the key they are at
HOSTILE = st.one_of(
    st.integers(33, 3000).map(lambda n: "[" * n + "1" + "]" * n),
    st.integers(33, 3000).map(lambda n: "{a: " * n + "1" + "}" * n),
    st.integers(65, 6000).map(lambda n: "9" * n),
    st.integers(65, 6000).map(lambda n: "-1." + "5" * n),
    st.integers(65, 300).map(lambda n: "1e" + "9" * n),
    st.sampled_from(["!!binary aGVsbG8=", "!!python/object:os.system x", "[[[[]]]]", "{x: {y: {z: [1]}}}", ".nan"]),
)


def _config_with(leaf: list, text: str) -> str:
    data = base()
    node = data
    for k in leaf[:-1]:
        node = node[k]
    node[leaf[-1]] = _MARK
    return yaml.safe_dump(data, sort_keys=False).replace(_MARK, text)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(leaf=st.sampled_from(LEAVES), hostile=HOSTILE)
def test_hostile_values_anywhere_exit_2_naming_the_key(tmp_path: Path, check, leaf, hostile):
    f = tmp_path / "h.yaml"
    f.write_text(_config_with(leaf[0], hostile))
    rc, err, _ = check(f)
    assert rc == 2 and len(err) == 1, err
    # libyaml refuses 1,000 levels while it scans ahead, before the item of a list is reached:
    # then the message names the list (and the line and column)
    shown = (leaf[1], re.sub(r"\[\d+\]$", "", leaf[1]) + " (line ")
    assert err[0].startswith(tuple(f"tunnelbot config: error: {f}: {s}" for s in shown)), (err[0][:300], leaf[1])


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(leaf=st.sampled_from(LEAVES), junk=st.text(max_size=60))
def test_any_text_anywhere_is_data_or_one_line_never_an_internal_error(tmp_path: Path, check, leaf, junk):
    f = tmp_path / "j.yaml"
    f.write_text(_config_with(leaf[0], junk))
    rc, err, _ = check(f)
    assert rc in (0, 2), err
    if rc == 2:
        assert len(err) == 1 and err[0].startswith(f"tunnelbot config: error: {f}: "), err
