"""The committed generated files are current, and the CAN database decodes like codec.can_decode."""

from __future__ import annotations

import math
import random
import subprocess
import sys

import cantools
import pytest
from tunnelbot.firmware_protocol import codec, fault_injection, generate, reference
from tunnelbot.firmware_protocol import messages as m

CAN = [c for c in m.MESSAGES if c.LINK == "can"]


def test_committed_generated_files_are_up_to_date() -> None:
    assert generate.stale() == [], "run: python -m tunnelbot.firmware_protocol.generate"


def test_generate_check_entry_point(tmp_path) -> None:
    cmd = [sys.executable, "-m", "tunnelbot.firmware_protocol.generate"]
    stale = subprocess.run([*cmd, "--check", "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert stale.returncode == 1 and "out of date with spec.yaml" in stale.stderr
    subprocess.run([*cmd, "--out", str(tmp_path)], check=True, capture_output=True, timeout=60)
    ok = subprocess.run([*cmd, "--check", "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(generate.outputs())


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return cantools.database.load_file(str(generate.GENERATED / generate.DBC))


def test_dbc_has_every_can_message_for_every_slave(db) -> None:
    ids = {msg.frame_id for msg in db.messages}
    assert ids == {c.BASE_ID + s for c in CAN for s in m.SPEC.can.slave_ids}
    for cls in CAN:
        frame = db.get_message_by_frame_id(cls.BASE_ID + 1)
        assert frame.length == cls.SPEC.size and frame.name == f"{cls.NAME}_1"


def _flatten(msg) -> dict[str, float]:
    out = {}
    for f in msg.SPEC.fields:
        v = getattr(msg, f.name)
        if f.ftype.is_array:
            out.update({f"{f.name}_{i}": float(x) for i, x in enumerate(v)})
        else:
            out[f.name] = float(v)
    return out


def test_dbc_decodes_like_the_codec(db) -> None:
    rng = random.Random(8)
    for cls in CAN:
        for _ in range(200):
            msg = fault_injection.random_message(rng, cls)
            slave = rng.choice(m.SPEC.can.slave_ids)
            can_id, data = codec.can_encode(msg, slave)
            ours = _flatten(codec.can_decode(can_id, data)[1])
            theirs = db.decode_message(can_id, data, decode_choices=False, scaling=True)
            assert set(theirs) == set(ours)
            for name, value in ours.items():
                assert math.isclose(theirs[name], value, rel_tol=1e-9, abs_tol=1e-9), (cls.NAME, name)
            assert db.encode_message(can_id, theirs, scaling=True) == data


def test_dbc_names_enum_values(db) -> None:
    frame = db.get_message_by_frame_id(m.SlaveStatus.BASE_ID + 2)
    _, data = codec.can_encode(m.SlaveStatus(state=m.SlaveState.RUNNING, faults=0, uptime=1.0, spec_hash16=0), 2)
    assert str(db.decode_message(frame.frame_id, data)["state"]) == "running"


def test_markdown_reference_lists_every_field_with_units() -> None:
    text = (generate.GENERATED / generate.MARKDOWN).read_text()
    assert f"{m.SPEC_HASH:08x}" in text
    for cls in m.MESSAGES:
        assert f"### {cls.NAME} (" in text
        for f in cls.SPEC.fields:
            assert f"| `{f.name}` | `{f.type}` | {f.unit or ''} |" in text


def test_markdown_reference_gives_what_a_client_needs_exactly() -> None:
    text = (generate.GENERATED / generate.MARKDOWN).read_text()
    spec = m.SPEC
    assert "1677721.5" in text and "4294967.295" in text and "e+0" not in text  # exact ranges, not %g
    assert f"max_payload = {spec.serial.max_payload} bytes" in text
    assert max(msg.size for msg in spec.serial_messages) == spec.serial.max_payload  # the spec's cap is the truth
    assert f"`{spec.spec_hash ^ 0xFFFFFFFF:08x}`" in text  # the CRC register's start value, spelled out
    for name, e in spec.enums.items():
        for key, value in e.values.items():
            assert f"| {value} | `{key}` |" in text, (name, key)
    for key in spec.enums["nack_code"].values:  # every NACK code says when it is sent
        assert spec.enums["nack_code"].meanings.get(key), key
    for name, ps in spec.parameters.items():
        assert f"| `{name}` | {ps.unit} | {reference.num(ps.default)} |" in text
    for mo in spec.can.motors:
        assert f"| `{mo.name}` | {mo.kind} | {mo.slave} | {mo.channel} | {'yes' if mo.inverted else 'no'} |" in text
