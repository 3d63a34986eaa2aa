"""The typed-YAML loader: bounded reading, YAML 1.2 core scalars, and schema definitions that
cannot silently lose a constraint."""

from __future__ import annotations

import dataclasses
import importlib
import io
import math
import os
import pkgutil
import threading
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from tunnelbot.typed_yaml import (
    MAX_DEPTH,
    MAX_NUMBER_CHARS,
    SchemaDefinitionError,
    SchemaError,
    check_definition,
    dump_yaml,
    from_mapping,
    param,
    parse_yaml,
    read_yaml,
)
from tunnelbot.typed_yaml import reader as reader_module


def value(text: str):
    return parse_yaml(f"v: {text}\n")["v"]


# ---- scalars as a user writes them (YAML 1.2 core schema) ----------------------------

READ_AS = [
    ("6.5e1", 65.0),
    ("1e-3", 0.001),
    ("-2E+2", -200.0),
    (".5", 0.5),
    ("+1.0", 1.0),
    ("1.", 1.0),
    ("-0.0", -0.0),
    ("1_000.5", 1000.5),
    ("65", 65),
    ("+7", 7),
    ("010", 10),  # YAML 1.1: octal 8
    ("1_000_000", 1_000_000),
    ("0x1F", 31),
    ("0o17", 15),
    ("0b101", 5),
    ("1:30", "1:30"),  # YAML 1.1: sexagesimal 90
    ("yes", "yes"),  # YAML 1.1: true
    ("no", "no"),
    ("on", "on"),
    ("Off", "Off"),
    ("y", "y"),
    ("true", True),
    ("False", False),
    ("TRUE", True),
    ("2024-05-01", "2024-05-01"),  # YAML 1.1: a date
    ("~", None),
    ("null", None),
    ("", None),
    ("1e", "1e"),
    ("1__0", "1__0"),
    ("0x", "0x"),
    ("e5", "e5"),
    ("'6.5e1'", "6.5e1"),
    ("!!float 1", 1.0),
    ("!!float 0x10", 16.0),
    ("!!int 0x10", 16),
    ("!!str 12", "12"),
]


@pytest.mark.parametrize(("text", "expected"), READ_AS, ids=[t or "empty" for t, _ in READ_AS])
def test_scalars_read_as_written(text, expected):
    got = value(text)
    assert got == expected and type(got) is type(expected), (text, got)
    if isinstance(expected, float):
        assert math.copysign(1, got) == math.copysign(1, expected)


def test_non_finite_floats_are_floats_for_the_schema_to_refuse():
    assert value(".inf") == math.inf and value("-.Inf") == -math.inf and math.isnan(value(".nan"))


@given(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(["{!r}", "{:e}", "{:.6g}", "{:E}", "{:+.3f}"]))
def test_any_float_a_user_or_python_writes_reads_back(x, form):
    text = form.format(x)
    if len(text) > MAX_NUMBER_CHARS:  # e.g. 1e59 written out in full
        with pytest.raises(SchemaError, match=f"<text>: v: expected a number of at most {MAX_NUMBER_CHARS} characters"):
            value(text)
        return
    got = value(text)
    assert isinstance(got, (int, float)) and not isinstance(got, bool), text
    assert got == float(text), text


@given(st.integers(min_value=-(10**40), max_value=10**40), st.sampled_from(["{}", "{:_}", "{:+}", "{:#x}"]))
def test_any_integer_reads_back(n, form):
    text = form.format(n)
    assert value(text) == n, text


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("!!bool yes", "expected a value !!bool can hold, found !!bool 'yes'"),
        ("!!int 1.5", "expected a value !!int can hold, found !!int '1.5'"),
        ("!!float abc", "expected a value !!float can hold, found !!float 'abc'"),
        ("!!binary aGVsbG8=", "found a value tagged !!binary"),
        ("!!timestamp 2024-05-01", "found a value tagged !!timestamp"),
        ("!!set {a: null}", "found a value tagged !!set"),
        ("!!omap [a: 1]", "found a value tagged !!omap"),
        ("!!python/object:os.system x", "found a value tagged !!python/object:os.system"),
        ("!custom 1", "found a value tagged !custom"),
        ("{[a]: 1}", "expected a plain key (a string or a number), found a list or mapping as a key"),
    ],
)
def test_tags_that_build_other_types_are_refused_naming_the_key(text, why):
    with pytest.raises(SchemaError) as info:
        value(text)
    msg = str(info.value)
    assert why in msg and msg.startswith("<text>: v"), msg


def test_merge_keys_work_and_a_key_beside_the_merge_overrides_it():
    data = parse_yaml("base: &b {x: 1, y: 2}\nm:\n  <<: *b\n  y: 3\n")
    assert data["m"] == {"x": 1, "y": 3}


def test_a_key_twice_in_one_mapping_names_its_path():
    with pytest.raises(SchemaError) as info:
        parse_yaml("a:\n  b: [{c: 1, d: 2, c: 3}]\n")
    msg = str(info.value)
    assert msg.startswith("<text>: a.b[0].c: expected each key once"), msg
    assert "duplicate key 'c'" in msg
    with pytest.raises(SchemaError, match=r"<text>: 0x1: .*duplicate key '0x1' at line 2 \(first at line 1\)"):
        parse_yaml("1: a\n0x1: b\n")  # the same integer key written two ways


PLAIN = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**40), 10**40)
    | st.floats(allow_nan=False)
    | st.text(max_size=20)
    | st.sampled_from(["6.5e1", "yes", "off", "010", "1:30", "2024-05-01", ".inf", "~", "0x1F", "1_000"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(max_size=8), PLAIN, min_size=1, max_size=5))
def test_dumped_data_reads_back_unchanged_here_and_in_yaml_1_1(data):
    """`config show` output is a file `config check` (and any YAML 1.1 tool) reads as shown."""
    out = io.StringIO()
    dump_yaml(data, out)
    assert parse_yaml(out.getvalue()) == data
    assert yaml.safe_load(out.getvalue()) == data


# ---- bounds ----------------------------------------------------------------------------


@pytest.mark.parametrize("flow", [True, False], ids=["flow", "block"])
def test_nesting_is_bounded_and_the_message_names_where(flow):
    def nested(depth: int) -> str:
        if flow:
            return "top: " + "[" * (depth - 1) + "1" + "]" * (depth - 1) + "\n"
        return "".join("  " * i + f"k{i}:\n" for i in range(depth - 1)) + "  " * (depth - 1) + "x: 1\n"

    parse_yaml(nested(MAX_DEPTH))  # the deepest allowed (the root mapping is level 1)
    for depth in (MAX_DEPTH + 1, 5000 if flow else 300):  # 5,000 block levels would be 25 MB of indentation
        with pytest.raises(SchemaError) as info:
            parse_yaml(nested(depth))
        msg = str(info.value)
        assert f"expected at most {MAX_DEPTH} levels of nesting" in msg, msg
        assert msg.startswith("<text>: top" if flow else "<text>: k0.k1.k2"), msg


def test_number_length_is_bounded_naming_the_key():
    assert value("9" * MAX_NUMBER_CHARS) == int("9" * MAX_NUMBER_CHARS)
    for text in ("9" * 5000, "1." + "0" * 5000, "1e" + "9" * 100):
        with pytest.raises(
            SchemaError, match=rf"<text>: v: expected a number of at most {MAX_NUMBER_CHARS} characters"
        ):
            value(text)
    with pytest.raises(SchemaError, match=r"<text>: a\[0\]: expected a number"):
        parse_yaml("a: [" + "7" * 5000 + "]\n")
    assert value("'" + "9" * 5000 + "'") == "9" * 5000  # a quoted string is a string


def test_alias_expansion_is_bounded_and_recursive_aliases_refused():
    bomb = 'a: &a ["x","x","x","x","x","x","x","x","x","x"]\n' + "".join(
        f"{c}: &{c} [" + ",".join([f"*{p}"] * 10) + "]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True)
    )
    with pytest.raises(SchemaError, match=r"expected at most 200,000 values \(counting each use of an alias\)"):
        parse_yaml(bomb)
    assert parse_yaml("d: &d {x: 1}\ne: [*d, *d]\n")["e"] == [{"x": 1}, {"x": 1}]
    with pytest.raises(SchemaError, match=r"<text>: a\[0\]: expected an alias outside its own anchor"):
        parse_yaml("a: &a [*a]\n")


def test_messages_stay_one_line_whatever_the_keys_hold():
    @dataclass(frozen=True)
    class C:
        x: int = 0

    with pytest.raises(SchemaError) as info:
        from_mapping(C, parse_yaml('"a\\nb": 1\n'))
    assert "\n" not in str(info.value) and "a\\nb" in str(info.value)
    with pytest.raises(SchemaError) as info:
        from_mapping(C, {"k" * 100_000: 1})
    assert len(str(info.value)) < 400


# ---- files -------------------------------------------------------------------------------


def test_files_that_are_not_regular_are_refused_without_blocking(tmp_path: Path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)  # no writer: opening it for reading the usual way would block forever
    cases = [
        (fifo, "a regular YAML file, found a FIFO"),
        (tmp_path, "a regular YAML file, found a directory"),
        (Path("/dev/null"), "a regular YAML file, found a character device"),
        (Path("/proc/self/mem"), "a readable YAML file, found an error reading it"),
        (tmp_path / "nope.yaml", "an existing YAML file, found no such file"),
        (tmp_path / "nope" / "x.yaml", "an existing YAML file, found no such file"),
    ]
    results: dict[Path, str] = {}

    def run() -> None:
        for path, _ in cases:
            try:
                read_yaml(path)
            except SchemaError as err:
                results[path] = str(err)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(30)
    assert not t.is_alive(), "reading blocked"
    for path, expected in cases:
        assert results[path].startswith(f"{path}: expected {expected}"), results[path]


def test_size_is_capped_before_and_while_reading(tmp_path: Path, monkeypatch):
    small = tmp_path / "small.yaml"
    small.write_text("a: 1\n" + "#" * (1000 - 5))
    assert read_yaml(small, max_bytes=1000) == {"a": 1}  # exactly the cap is fine
    big = tmp_path / "big.yaml"
    big.write_text("a: 1\n" + "#" * 5_000_000)
    with pytest.raises(
        SchemaError, match=r"big.yaml: expected a YAML file of at most 256 KiB \(262,144 bytes\), found 5,"
    ):
        read_yaml(big)
    # a file whose stat understates its size (procfs says 0) is still read only to the cap
    real_stat, read = os.stat, []
    monkeypatch.setattr(reader_module.os, "stat", lambda p, *a, **k: real_stat(small if p == big else p, *a, **k))
    real_read = os.read
    monkeypatch.setattr(reader_module.os, "read", lambda fd, n: read.append(real_read(fd, n)) or read[-1])
    with pytest.raises(SchemaError, match="found a larger file"):
        read_yaml(big, max_bytes=1000)
    assert sum(map(len, read)) <= 1001


def test_undecodable_and_empty_files(tmp_path: Path):
    f = tmp_path / "x.yaml"
    f.write_bytes(b"a: \xff\n")
    with pytest.raises(SchemaError, match="expected UTF-8 text, found an undecodable byte at offset 3"):
        read_yaml(f)
    f.write_bytes(b"# only a comment\n")
    with pytest.raises(SchemaError, match="expected a YAML mapping, found an empty file"):
        read_yaml(f)


def _nested(draw, depth: int) -> str:
    leaf = draw(st.sampled_from(["1", "1.5e3", "x", "yes", "'q'", "9" * draw(st.integers(1, 200)), "*a", "&a 1"]))
    text = leaf
    for _ in range(depth):
        text = draw(st.sampled_from(["[{}]", "{{k: {}}}", "[1, {}]", "{{a: 1, b: {}}}"])).format(text)
    return text


@st.composite
def hostile_yaml(draw) -> str:
    """Random nesting, sizes and number lengths, in flow and block style, with junk around them."""
    parts = []
    for i in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["nested", "number", "block", "junk", "alias"]))
        if kind == "nested":
            parts.append(f"k{i}: {_nested(draw, draw(st.integers(0, 120)))}")
        elif kind == "number":
            digits = "".join(draw(st.lists(st.sampled_from("0123456789_.eE+-"), min_size=1, max_size=300)))
            parts.append(f"k{i}: {digits}")
        elif kind == "block":
            depth = draw(st.integers(1, 60))
            parts.append("".join("  " * d + f"b{d}:\n" for d in range(depth)) + "  " * depth + "z: 1")
        elif kind == "alias":
            parts.append(f"k{i}: &a{i} [1, 2, 3]\nl{i}: [" + ", ".join([f"*a{i}"] * draw(st.integers(0, 50))) + "]")
        else:
            parts.append(draw(st.text(max_size=80)))
    return "\n".join(parts) + "\n"


@settings(max_examples=150, deadline=None)
@given(hostile_yaml())
def test_hostile_text_gives_data_or_one_schema_error(text):
    try:
        parse_yaml(text, "f.yaml")
    except SchemaError as err:
        msg = str(err)
        assert msg.startswith("f.yaml") and "\n" not in msg, msg


# ---- schema definitions ------------------------------------------------------------------


def _broken(metadata: dict, tp=float, default=dataclasses.MISSING):
    return dataclasses.make_dataclass("Broken", [("x", tp, field(default=default, metadata=metadata))], frozen=True)


@pytest.mark.parametrize(
    ("metadata", "tp", "default", "why"),
    [
        (
            {"gee": 0.0},
            float,
            dataclasses.MISSING,
            "unknown constraint 'gee' in the field's metadata (did you mean 'ge'?)",
        ),
        ({"Ge": 0.0}, float, dataclasses.MISSING, "unknown constraint 'Ge'"),
        ({"ge": "0"}, float, dataclasses.MISSING, "constraint 'ge' must be a number"),
        ({"ge": True}, float, dataclasses.MISSING, "constraint 'ge' must be a number"),
        ({"min_len": -1}, str, dataclasses.MISSING, "constraint 'min_len' must be a non-negative integer"),
        ({"ge": 0.0}, str, dataclasses.MISSING, "bounds on a field of type <class 'str'>, which holds no number"),
        ({"max_len": 3}, float, dataclasses.MISSING, "a length constraint on a field of type <class 'float'>"),
        ({"ge": 2.0, "le": 1.0}, float, dataclasses.MISSING, "bounds no value can meet"),
        ({"gt": 0.0}, float, 0.0, "the default 0.0 does not meet the field's own constraints"),
    ],
)
def test_a_constraint_the_loader_cannot_honour_fails_at_load_whatever_the_data(metadata, tp, default, why):
    cls = _broken(metadata, tp, default)
    with pytest.raises(SchemaDefinitionError) as info:
        from_mapping(cls, {})
    assert why in str(info.value), str(info.value)
    assert ".Broken.x: " in str(info.value)


def test_param_spelling_is_checked_when_the_module_is_imported():
    with pytest.raises(TypeError, match="gee"):
        param(gee=0.0)  # type: ignore[call-arg]


def test_a_good_definition_passes_and_its_bounds_apply():
    ok = _broken({"unit": "m", "gt": 0.0, "le": 2.0, "doc": "d"}, float, 0.5)
    assert from_mapping(ok, {"x": 1}).x == 1.0
    with pytest.raises(SchemaError, match=r"x: expected a number > 0 and <= 2 \(m\), found int 3"):
        from_mapping(ok, {"x": 3})


# the wire messages' field metadata is the codec's (scale, wire type); YAML never loads them
# (built at run time in messages, generated from the spec into generated/messages)
NOT_LOADED_FROM_YAML = {"tunnelbot.firmware_protocol.messages", "tunnelbot.firmware_protocol.generated.messages"}


def _package_dataclasses():
    for room in ("firmware_protocol", "drivers", "robot", "recon", "hil_mocks", "typed_yaml"):
        pkg = importlib.import_module(f"tunnelbot.{room}")
        for info in pkgutil.walk_packages(pkg.__path__, f"tunnelbot.{room}."):
            if info.name in NOT_LOADED_FROM_YAML:
                continue
            mod = importlib.import_module(info.name)
            for obj in vars(mod).values():
                if isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == mod.__name__:
                    if any(f.metadata for f in dataclasses.fields(obj)):
                        yield obj


def test_every_constrained_dataclass_of_the_package_is_well_defined():
    """recon cannot import param(): its hand-written metadata dicts are checked here, in CI."""
    classes = list(_package_dataclasses())
    names = {c.__qualname__ for c in classes}
    assert {"Config", "RegistrationConfig", "FusionConfig", "DepthFilterConfig", "Route"} <= names, names
    for cls in classes:
        check_definition(cls)
