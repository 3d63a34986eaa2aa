"""``tunnelbot sim`` as a user runs it: a subprocess that prints its ports and stops on Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import can
import pytest
import serial
from conftest import run_cli, start_sim
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks import can_bus


@pytest.mark.slow
def test_sim_prints_its_ports_serves_them_and_stops_on_sigint(tmp_path):
    gt = tmp_path / "run.gt.csv"
    proc, info = start_sim("--seed", "3", "--ground-truth", str(gt))
    try:
        assert set(info) >= {"serial", "serial_device", "can", "can_bus", "ground_truth", "baudrate"}
        assert info["can"].startswith("udp_multicast:239.")
        assert json.loads(info["can_bus"]) == can_bus.bus_kwargs(info["can"])
        assert info["ground_truth"] == str(gt)
        # the serial twin answers HELLO with the spec hash, over the printed path
        with serial.Serial(info["serial"], int(info["baudrate"]), timeout=0.1) as ser:
            ser.write(codec.encode_frame(m.Hello(board_kind=m.BoardKind.SIMULATOR, board_id=0,
                                                 firmware_version="cli-test", uptime=0.0), 0))  # fmt: skip
            dec = codec.FrameDecoder()
            hello = None
            deadline = time.monotonic() + 3
            while hello is None and time.monotonic() < deadline:
                for d in dec.feed(ser.read(512)):
                    if isinstance(d.msg, m.Hello):
                        hello = d.msg
            assert hello is not None
            codec.check_hello(hello)
        # the slaves report on the printed CAN bus, to a user's plain python-can code
        bus = can.Bus(**json.loads(info["can_bus"]))
        try:
            ids = set()
            deadline = time.monotonic() + 2
            while len(ids) < 3 and time.monotonic() < deadline:
                msg = bus.recv(0.1)
                if msg is not None and m.SlaveEncoders.BASE_ID < msg.arbitration_id <= m.SlaveEncoders.BASE_ID + 3:
                    ids.add(msg.arbitration_id)
            assert len(ids) == 3
        finally:
            bus.shutdown()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _out, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert not os.path.exists(info["serial"])  # the tty link is gone with the process
    assert gt.read_text().startswith("# format: tunnelbot-groundtruth/1")


@pytest.mark.parametrize(
    ("option", "text", "key"),
    [
        ("--world", "length: -3\n", "length"),
        ("--world", "sectoin: arch\n", "sectoin"),
        ("--faults", "faults:\n  - {kind: serial_drop, probabilty: 0.1}\n", "faults[0].probabilty"),
        ("--faults", "faults:\n  - {kind: encoder_stuck}\n", "faults[0].motor"),
        ("--config", "name: x\n", "geometry"),
    ],
)
def test_bad_input_file_fails_at_start_with_one_line_naming_the_key(tmp_path, option, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    res = run_cli("sim", option, str(path), timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and str(path) in lines[0], res.stderr
    assert res.stdout == ""
