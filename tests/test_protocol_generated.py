"""The committed generated files are current, the CAN database decodes like codec.can_decode, and the
package runs on the generated Python (and never on a stale one)."""

from __future__ import annotations

import ast
import dataclasses
import math
import random
import struct
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
import yaml
from tunnelbot.firmware_protocol import codec, fault_injection, generate, reference, wire
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.firmware_protocol.generated import codecs as generated_codecs
from tunnelbot.firmware_protocol.generated import messages as generated_messages
from tunnelbot.firmware_protocol.spec import replace_message
from tunnelbot.typed_yaml import to_mapping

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


# ----------------------------------------------------------------------------- the generated Python
def test_checked_in_python_is_what_the_spec_gives() -> None:
    """generated/messages.py and codecs.py, regenerated in memory, equal the checked-in files (like the C)."""
    assert generate.stale(files=generate.python_outputs()) == [], "run: python -m tunnelbot.firmware_protocol.generate"


def test_a_spec_change_makes_the_checked_in_python_stale() -> None:
    other = replace_message(m.SPEC, "LOG", description="a changed description")
    assert generate.stale(files=generate.python_outputs(other)) == [generate.PY_MESSAGES, generate.PY_CODECS]


def test_the_package_runs_on_the_checked_in_python() -> None:
    assert m.GENERATED_IS_CURRENT and m.MESSAGES is generated_messages.MESSAGES
    for cls in m.MESSAGES:
        assert cls.__module__ == generated_messages.__name__ and cls.SPEC is m.SPEC.message(cls.NAME)
        encode, build, frame = generated_codecs.CODECS[cls.NAME]
        w = codec.wire(cls)
        assert (w.encode, w.build, w.frame) == (encode, build, frame)
    assert m.ControlMode is generated_messages.ControlMode and m.ControlMode.velocity is m.ControlMode.VELOCITY


def _shape(t: object) -> object:
    """An annotation with enum classes by name (the built and the generated ones are other objects)."""
    args = getattr(t, "__args__", None)
    return (t.__origin__, *map(_shape, args)) if args else getattr(t, "__name__", t)


def test_the_generated_classes_are_what_build_messages_gives() -> None:
    """Same fields, types, defaults, metadata, slots, constants and docs as the classes built at run time."""
    built = m.build_messages(m.SPEC)
    for gen, dyn in zip(m.MESSAGES, built.messages, strict=True):
        assert gen.__name__ == dyn.__name__ and gen.__doc__ == dyn.__doc__ and gen.__slots__ == dyn.__slots__
        assert gen.__dataclass_params__.__repr__() == dyn.__dataclass_params__.__repr__()
        assert list(gen.__dataclass_fields__) == list(dyn.__dataclass_fields__)  # no ClassVar pseudo-fields
        for a, b in zip(dataclasses.fields(gen), dataclasses.fields(dyn), strict=True):
            assert (a.name, a.kw_only, dict(a.metadata), _shape(a.type)) == (
                b.name,
                b.kw_only,
                dict(b.metadata),
                _shape(b.type),
            )
            assert a.default == b.default and type(a.default).__name__ == type(b.default).__name__, (gen.NAME, a.name)
        for const in ("NAME", "LINK", "DIRECTION", "MSG_ID", "BASE_ID", "SPEC"):
            assert getattr(gen, const, None) == getattr(dyn, const, None), (gen.NAME, const)
    for name, cls in (*m.DEFAULT.enums.items(), *m.DEFAULT.flags.items()):
        other = built.enums.get(name) or built.flags[name]
        assert cls.__name__ == other.__name__ and type(cls).__mro__[1:] == type(other).__mro__[1:]
        assert cls.__bases__ == other.__bases__
        assert {k: int(v) for k, v in cls.__members__.items()} == {k: int(v) for k, v in other.__members__.items()}
        assert list(cls) == [other[e.name] for e in cls] and [e.name for e in cls] == [e.name for e in other]


def test_nothing_in_the_protocol_package_builds_code_at_run_time() -> None:
    for path in sorted(Path(generate.__file__).parent.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id not in ("exec", "eval", "compile"), f"{path}:{node.lineno} calls {node.func.id}"


def _outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except Exception:
        return "refused", None


def test_a_set_from_another_spec_encodes_and_decodes_like_the_generated_code() -> None:
    """The interpreted codec (message sets built at run time) and the generated one agree, value for value."""
    rng = random.Random(26)
    for cls in m.MESSAGES:
        w = codec.wire(cls)
        encode, build, frame = wire.interpreted(cls, cls.SPEC, m.DEFAULT, w.struct)
        for k in range(300):
            msg = fault_injection.random_message(rng, cls)
            if k % 3 == 0 and cls.SPEC.fields:  # and values the spec refuses: range, type, length
                f = rng.choice(cls.SPEC.fields)
                bad = rng.choice([1e12, -1e12, -1, 2**70, "x", None, math.nan, (), (1,) * 9, True])
                msg = dataclasses.replace(msg, **{f.name: bad})
            assert _outcome(encode, msg) == _outcome(w.encode, msg), (cls.NAME, msg)
            payload = bytes(rng.getrandbits(8) for _ in range(w.size))
            if k % 2 == 0:
                payload = codec.encode_payload(fault_injection.random_message(rng, cls))
            values = w.unpack_from(payload)
            assert _outcome(build, values) == _outcome(w.build, values), (cls.NAME, payload.hex())
            if frame is not None:
                version = m.PROTOCOL_VERSION + (k % 7 == 0)
                body = struct.pack("<BHBB", version, k, cls.MSG_ID, len(payload) + (k % 11 == 0)) + payload + bytes(4)
                assert _outcome(frame, body) == _outcome(w.frame, body), (cls.NAME, body.hex())


STALE_SCRIPT = """
import sys, warnings
from tunnelbot.firmware_protocol import spec
spec.DEFAULT_SPEC_PATH = sys.argv[1]
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    from tunnelbot.firmware_protocol import codec, generate, messages as m
print(caught[0].message if caught else "no warning")
hb = m.Heartbeat(sender_time=1, echo_time=2)
(d,) = codec.FrameDecoder().feed(codec.encode_frame(hb, 5))
print(not m.GENERATED_IS_CURRENT, m.Heartbeat.__module__, d.msg == hb, m.SPEC_HASH == spec.load_spec().spec_hash)
print(" ".join(generate.stale()))
"""


def test_stale_checked_in_python_is_not_used_and_the_generator_still_runs(tmp_path) -> None:
    """Edit spec.yaml and forget to regenerate: the classes are built from the spec (with a warning),
    so nothing runs on stale code, the generator can still run, and --check names the stale files."""
    other = replace_message(m.SPEC, "LOG", description="a spec edited without regenerating")
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(to_mapping(other), sort_keys=False))
    run = subprocess.run([sys.executable, "-c", STALE_SCRIPT, str(path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    warning, state, stale = run.stdout.splitlines()
    assert "is stale" in warning and "run python -m tunnelbot.firmware_protocol.generate" in warning
    assert state == "True tunnelbot.firmware_protocol.messages True True"
    assert {generate.PY_MESSAGES, generate.PY_CODECS} <= set(stale.split())
