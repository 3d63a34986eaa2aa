"""``tunnelbot status|drive|params`` as a user runs them: a separate process on the twins' pty."""

from __future__ import annotations

import json
import os
import pty
import subprocess
import sys

import pytest
from conftest import ROOT, run_cli
from tunnelbot.drivers.errors import DriverError
from tunnelbot.drivers.host_board import param_id
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks.sim_config import SimConfig
from tunnelbot.hil_mocks.simulation import Simulation
from tunnelbot.hil_mocks.world_config import default_world_config
from waiting import wait_for


@pytest.fixture(scope="module")
def twin():
    sim = Simulation(
        SimConfig(start_s=5.0), world=default_world_config(support_kind="none", width=8.0), seed=11, realtime=True
    )
    with sim:
        yield sim


def one_line_error(proc, *needles):
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    assert "Traceback" not in proc.stderr
    return lines[0]


@pytest.mark.parametrize("cmd", [["status"], ["drive"], ["params", "list"]])
def test_no_such_port(cmd):
    p = run_cli(*cmd, "--robot", "/dev/ttyNOPE7", timeout=30)
    one_line_error(p, "/dev/ttyNOPE7", "no such serial port")


def test_port_that_is_not_the_robot():
    master, slave = pty.openpty()
    try:
        path = os.ttyname(slave)
        p = run_cli("status", "--robot", path, "--timeout", "0.5", timeout=30)
        one_line_error(p, path, "no HELLO from the host board within 0.5 s")
    finally:
        os.close(slave)
        os.close(master)


DROP_AND_RUN = """
import os, sys
from tunnelbot.robot.cli import build_parser, main   # imported as root: the interpreter lives under /root
build_parser().parse_args(sys.argv[1:])   # every lazy import (commands, metadata) happens now, as root
import importlib.metadata, importlib.readers, email.parser, logging.handlers   # noqa
import tunnelbot.drivers.host_board, tunnelbot.robot.robot   # noqa: the handlers import these lazily, so now
os.setgroups([]); os.setgid(65534); os.setuid(65534)   # then become 'nobody'
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="needs root to drop to 'nobody'")
def test_permission_denied_names_port():
    """As root a permission error cannot happen, so the command drops to 'nobody' on a root-only tty."""
    master, slave = pty.openpty()
    try:
        path = os.ttyname(slave)
        os.chmod(path, 0o600)
        p = subprocess.run(
            [sys.executable, "-c", DROP_AND_RUN, "params", "--robot", path],
            capture_output=True,
            text=True,
            timeout=30,
        )
        one_line_error(p, path, "permission denied")
    finally:
        os.close(slave)
        os.close(master)


@pytest.mark.slow
def test_status_text_refreshes_and_json(twin):
    p = run_cli("status", "--robot", twin.serial_port, "--duration", "0.8", "--rate", "5", timeout=60)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "link    up" in out and "safety  OK" in out and "odom    x" in out and "1.0.0-sim" in out
    assert out.count("safety  ") >= 3  # one block per refresh when not a terminal
    p = run_cli("status", "--robot", twin.serial_port, "--once", "--json", timeout=60)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d["link"]["connected"] and d["safety"]["ok"] and d["telemetry"]["board_time_us"] > 0
    assert len(d["pose"]["T_world_base"]) == 4


@pytest.mark.slow
def test_params_set_list_and_refusals(twin):
    p = run_cli("params", "--robot", twin.serial_port, "set", "range_stop_distance", "0.4", timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[:2] == ["range_stop_distance", "0.4"]
    p = run_cli("params", "--robot", twin.serial_port, timeout=60)
    assert p.returncode == 0, p.stderr
    names = [ln.split()[0] for ln in p.stdout.splitlines()]
    assert names == [p.name.lower() for p in m.ParamId] and "telemetry_rate" in names
    assert "range_stop_distance  0.4 m" in p.stdout and "watchdog_timeout     0.1 s" in p.stdout
    p = run_cli("params", "--robot", twin.serial_port, "set", "watchdog_timeout", "99", timeout=60)
    one_line_error(p, "refused SET_PARAM: bad_value")
    with pytest.raises(DriverError, match="unknown host parameter 'warp_factor'; the board has: track_kp"):
        param_id("warp_factor")


def test_drive_keyboard_through_a_pty(twin):
    pexpect = pytest.importorskip("pexpect")
    child = pexpect.spawn(
        sys.executable,
        ["-m", "tunnelbot.robot.cli", "drive", "--robot", twin.serial_port, "--duration", "30"],
        cwd=str(ROOT),
        encoding="utf-8",
        timeout=20,
    )
    try:
        child.expect("driving")
        for _ in range(3):
            child.send("w")
        child.expect(r"req v \+0\.30")
        wait_for(lambda: twin.truth()["v"] > 0.2, 10.0, "the twin to drive at 0.3 m/s", clock=twin)
        child.send(" ")
        child.expect(r"req v \+0\.00 w \+0\.00")
        wait_for(lambda: abs(twin.truth()["v"]) <= 0.02, 10.0, "the twin to stop", clock=twin)
        child.send("e")
        child.expect("STOP estop")
        child.send("c")
        child.expect("cleared; still active: none")
        child.send("q")
        child.expect("stopped")
        child.expect(pexpect.EOF)
    finally:
        child.close()
    assert child.exitstatus == 0


def test_params_units_name_every_parameter_in_spec_order():
    # `params get`'s help lists UNITS' keys (no protocol import while building the parser)
    from tunnelbot.firmware_protocol import messages as m
    from tunnelbot.robot.commands_params import UNITS

    assert list(UNITS) == [p.name.lower() for p in m.ParamId]


def test_building_the_parser_imports_no_device_or_simulation_code():
    code = (
        "import sys; from tunnelbot.robot.cli import build_parser; build_parser();"
        " heavy = ('tunnelbot.drivers.host_board', 'tunnelbot.drivers.recording',"
        " 'tunnelbot.firmware_protocol.messages', 'tunnelbot.hil_mocks.simulation', 'tunnelbot.robot.robot',"
        " 'tunnelbot.robot.capture', 'tunnelbot.robot.demo',"
        " 'rosbags', 'open3d', 'cv2');"
        " print(' '.join(sorted(n for n in heavy if n in sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"the command-line parser pulls in: {out}"
