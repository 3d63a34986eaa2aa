"""The message spec as typed, validated objects, and its hash.

``spec.yaml`` is the single source of truth; this module turns it into frozen dataclasses
(through :mod:`tunnelbot.typed_yaml`, so a malformed spec fails naming the key) and computes the spec
hash from a canonical form: comments, key order and whitespace do not change it, any
change to a message, field, enum or limit does.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Literal

import crc32c

from ..typed_yaml import FailFn, from_mapping, param, read_yaml, to_mapping

__all__ = [
    "DEFAULT_SPEC_PATH",
    "FieldSpec",
    "FieldType",
    "MessageSpec",
    "MotorSpec",
    "ParamSpec",
    "Spec",
    "canonical_bytes",
    "compute_hash",
    "load_spec",
    "spec_from_mapping",
]

DEFAULT_SPEC_PATH = Path(__file__).with_name("spec.yaml")

#: serial frame header: ver/flags u8, seq u16, msg_id u8, len u8
HEADER_SIZE = 5
CRC_SIZE = 4
CAN_MAX_DLC = 8
#: CAN ids are base_id + slave id; base ids are spaced by this so slave ids never collide
CAN_ID_SPACING = 0x80


@dataclass(frozen=True, kw_only=True)
class FieldType:
    """A wire type: ``u16``, ``i16[4]``, ``str[16]`` parsed once."""

    base: str  # u8 u16 u24 u32 u64 i8 i16 i24 i32 i64 f32 f64 str
    count: int  # array length (1 for scalars); byte length for str
    is_array: bool

    @property
    def is_int(self) -> bool:
        return self.base[0] in "ui"

    @property
    def is_float(self) -> bool:
        return self.base[0] == "f"

    @property
    def is_str(self) -> bool:
        return self.base == "str"

    @property
    def item_size(self) -> int:
        return 1 if self.is_str else int(self.base[1:]) // 8

    @property
    def size(self) -> int:
        return self.item_size * self.count

    @property
    def int_bounds(self) -> tuple[int, int]:
        bits = int(self.base[1:])
        if self.base[0] == "u":
            return 0, (1 << bits) - 1
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1


_TYPE_RE = re.compile(r"^(u8|u16|u24|u32|u64|i8|i16|i24|i32|i64|f32|f64|str)(?:\[(\d+)\])?$")
F32_MAX = 3.4028234663852886e38


def parse_type(text: str) -> FieldType | None:
    """``"i16[4]"`` → FieldType; None when the text is not a type."""
    match = _TYPE_RE.match(text)
    if not match:
        return None
    base, count = match.group(1), match.group(2)
    if base == "str":
        if count is None or int(count) < 1:
            return None
        return FieldType(base=base, count=int(count), is_array=False)
    if count is not None and int(count) < 1:
        return None
    return FieldType(base=base, count=int(count) if count else 1, is_array=count is not None)


_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_MSG_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]*$")


@dataclass(frozen=True, kw_only=True)
class FieldSpec:
    """One field of a message."""

    name: str
    type: str
    unit: str | None = None
    scale: float | None = param(default=None, gt=0)
    range: tuple[float, float] | None = None
    enum: str | None = None
    flags: str | None = None
    description: str = ""

    def validate(self, fail: FailFn) -> None:
        if not _NAME_RE.match(self.name):
            fail("name", "a lower_snake_case identifier", repr(self.name))
        ftype = parse_type(self.type)
        if ftype is None:
            fail("type", "u8 u16 u24 u32 u64 i8 i16 i24 i32 i64 f32 f64, TYPE[N] or str[N]", repr(self.type))
        if self.enum and self.flags:
            fail("flags", "either enum or flags, not both", "both")
        if (self.enum or self.flags) and not ftype.is_int:
            fail("enum" if self.enum else "flags", "an integer field type", repr(self.type))
        if (self.scale is not None or self.range is not None) and (self.enum or self.flags):
            fail("scale" if self.scale is not None else "range", "no scale/range on an enum or flags field", "one")
        if ftype.is_str and (self.scale is not None or self.range is not None):
            fail("type", "a numeric type for a scaled or ranged field", repr(self.type))
        if self.scale is not None and not ftype.is_int:
            fail("scale", "a scale only on an integer field", repr(self.type))
        if self.range is not None:
            lo, hi = self.range
            if not lo <= hi:
                fail("range", "[low, high] with low <= high", f"[{lo:g}, {hi:g}]")
            if ftype.is_int:
                scale = self.scale or 1.0
                tlo, thi = ftype.int_bounds
                for which, bound in (("low", lo), ("high", hi)):
                    raw = bound / scale
                    if abs(raw - round(raw)) > 1e-6 * max(1.0, abs(raw)):
                        fail("range", f"a {which} bound that is a whole multiple of scale {scale:g}", f"{bound:g}")
                    if not tlo <= round(raw) <= thi:
                        fail("range", f"a range that fits {self.type} (raw {tlo}..{thi})", f"{bound:g} -> raw {raw:g}")

    @cached_property
    def ftype(self) -> FieldType:
        parsed = parse_type(self.type)
        assert parsed is not None  # validated on load
        return parsed

    @cached_property
    def raw_bounds(self) -> tuple[int, int]:
        """Inclusive bounds of the integer on the wire."""
        if self.range is None:
            return self.ftype.int_bounds
        scale = self.scale or 1.0
        return round(self.range[0] / scale), round(self.range[1] / scale)

    @property
    def value_range(self) -> tuple[float, float]:
        """Bounds in the field's unit (the type's bounds when the spec gives no range)."""
        if self.range is not None:
            return self.range
        if self.ftype.is_float:
            return (-F32_MAX, F32_MAX) if self.ftype.base == "f32" else (-math.inf, math.inf)
        lo, hi = self.ftype.int_bounds
        scale = self.scale or 1
        return lo * scale, hi * scale


@dataclass(frozen=True, kw_only=True)
class MessageSpec:
    """One message: a serial frame payload (``id``) or a CAN frame (``base_id``)."""

    name: str
    link: Literal["serial", "can"]
    direction: Literal["both", "pc_to_board", "board_to_pc", "host_to_slave", "slave_to_host"]
    id: int | None = param(default=None, ge=0, le=255)
    base_id: int | None = param(default=None, ge=0, le=0x7FF)
    ack: bool = False
    description: str = ""
    fields: tuple[FieldSpec, ...] = ()

    def validate(self, fail: FailFn) -> None:
        if not _MSG_NAME_RE.match(self.name):
            fail("name", "an UPPER_SNAKE_CASE name", repr(self.name))
        if self.link == "serial":
            if self.id is None:
                fail("id", "a message id 0..255 (serial messages)", "nothing")
            if self.base_id is not None:
                fail("base_id", "no base_id on a serial message (use id)", hex(self.base_id))
            if self.direction not in ("both", "pc_to_board", "board_to_pc"):
                fail("direction", "both, pc_to_board or board_to_pc on the serial link", repr(self.direction))
        else:
            if self.base_id is None:
                fail("base_id", "a CAN base id (can messages)", "nothing")
            if self.id is not None:
                fail("id", "no id on a CAN message (use base_id)", hex(self.id))
            if self.base_id % CAN_ID_SPACING:
                fail("base_id", f"a multiple of {CAN_ID_SPACING:#x} (id = base_id + slave id)", hex(self.base_id))
            if self.direction not in ("host_to_slave", "slave_to_host"):
                fail("direction", "host_to_slave or slave_to_host on the CAN link", repr(self.direction))
            if self.size > CAN_MAX_DLC:
                fail("fields", f"at most {CAN_MAX_DLC} payload bytes on classic CAN", f"{self.size} bytes")
            if not self.fields or self.fields[-1].name != "counter" or self.fields[-1].type != "u8":
                fail("fields", "a last field {name: counter, type: u8} (the rolling counter)", "none")
        seen: set[str] = set()
        for i, f in enumerate(self.fields):
            if f.name in seen:
                fail(f"fields[{i}].name", "a field name unique in the message", repr(f.name))
            seen.add(f.name)

    @property
    def size(self) -> int:
        return sum(f.ftype.size for f in self.fields)

    @property
    def class_name(self) -> str:
        return camel(self.name)


@dataclass(frozen=True, kw_only=True)
class EnumSpec:
    description: str = ""
    values: dict[str, int]
    #: what each value means (optional; the reference prints it), keyed by value name
    meanings: dict[str, str] = dataclasses.field(default_factory=dict)

    def validate(self, fail: FailFn) -> None:
        _check_table(self.values, "values", fail, 0, None)
        _check_meanings(self.meanings, self.values, fail)


@dataclass(frozen=True, kw_only=True)
class FlagsSpec:
    description: str = ""
    bits: dict[str, int]
    meanings: dict[str, str] = dataclasses.field(default_factory=dict)

    def validate(self, fail: FailFn) -> None:
        _check_table(self.bits, "bits", fail, 0, 63)
        _check_meanings(self.meanings, self.bits, fail)

    @property
    def mask(self) -> int:
        return sum(1 << b for b in self.bits.values())


def _check_table(table: dict[str, int], key: str, fail: FailFn, lo: int, hi: int | None) -> None:
    if not table:
        fail(key, "at least one entry", "none")
    seen: dict[int, str] = {}
    for name, value in table.items():
        if not _NAME_RE.match(name):
            fail(f"{key}.{name}", "a lower_snake_case name", repr(name))
        if value < lo or (hi is not None and value > hi):
            fail(f"{key}.{name}", f"an integer {lo}..{hi if hi is not None else ''}", str(value))
        if value in seen:
            fail(f"{key}.{name}", f"a value not already used by {seen[value]!r}", str(value))
        seen[value] = name


def _check_meanings(meanings: dict[str, str], table: dict[str, int], fail: FailFn) -> None:
    for name in meanings:
        if name not in table:
            fail(f"meanings.{name}", "a name of the table (" + ", ".join(table) + ")", repr(name))


@dataclass(frozen=True, kw_only=True)
class SerialSpec:
    """The serial link's framing limits and the timing both ends keep to."""

    description: str = ""
    default_baudrate: int = param(gt=0)
    #: largest payload a receiver accepts; receivers size their buffers by it, every message fits it
    max_payload: int = param(ge=1, le=255)
    boot_time: float = param(unit="s", gt=0.0, le=10.0)
    board_heartbeat_rate: float = param(unit="Hz", gt=0.0, le=1000.0)
    pc_heartbeat_period: float = param(unit="s", gt=0.0, le=10.0)
    hello_retry_period: float = param(unit="s", gt=0.0, le=10.0)


@dataclass(frozen=True, kw_only=True)
class MotorSpec:
    """One motor of the host firmware's wiring: which slave channel drives it, and in which sense."""

    name: str
    kind: Literal["track", "flipper"]
    slave: int = param(ge=1, le=CAN_ID_SPACING - 1)
    channel: int = param(ge=0, le=1)
    inverted: bool = False


@dataclass(frozen=True, kw_only=True)
class CanSpec:
    description: str = ""
    default_bitrate: int = param(gt=0)
    slave_ids: tuple[int, ...] = param(min_len=1)
    host_command_rate: float = param(unit="Hz", gt=0.0, le=10000.0)
    slave_status_rate: float = param(unit="Hz", gt=0.0, le=10000.0)
    slave_timeout: float = param(unit="s", gt=0.0, le=10.0)
    slave_host_timeout: float = param(unit="s", gt=0.0, le=10.0)
    motors: tuple[MotorSpec, ...] = param(min_len=1)

    def validate(self, fail: FailFn) -> None:
        for i, sid in enumerate(self.slave_ids):
            if not 1 <= sid < CAN_ID_SPACING:
                fail(f"slave_ids[{i}]", f"a slave id 1..{CAN_ID_SPACING - 1}", str(sid))
        if len(set(self.slave_ids)) != len(self.slave_ids):
            fail("slave_ids", "unique slave ids", str(list(self.slave_ids)))
        seen: set[tuple[int, int]] = set()
        names: set[str] = set()
        for i, mo in enumerate(self.motors):
            if not _NAME_RE.match(mo.name) or mo.name in names:
                fail(f"motors[{i}].name", "a unique lower_snake_case name", repr(mo.name))
            names.add(mo.name)
            if mo.slave not in self.slave_ids:
                fail(f"motors[{i}].slave", f"one of slave_ids {list(self.slave_ids)}", str(mo.slave))
            if (mo.slave, mo.channel) in seen:
                where = f"slave {mo.slave} channel {mo.channel}"
                fail(f"motors[{i}].channel", "a slave channel no other motor uses", where)
            seen.add((mo.slave, mo.channel))


@dataclass(frozen=True, kw_only=True)
class ParamSpec:
    """One host parameter: its unit, boot value and the range SET_PARAM accepts."""

    unit: str
    default: float
    range: tuple[float, float]
    read_only: bool = False
    forwarded_to: Literal["none", "track", "flipper", "all"] = "none"
    description: str = ""

    def validate(self, fail: FailFn) -> None:
        lo, hi = self.range
        if not -F32_MAX <= lo <= hi <= F32_MAX:
            fail("range", "[low, high] with low <= high, both float32", f"[{lo!r}, {hi!r}]")
        if not lo <= self.default <= hi:
            fail("default", f"a value in the range [{lo!r}, {hi!r}]", repr(self.default))
        if self.read_only and self.forwarded_to != "none":
            fail("forwarded_to", "none for a read-only parameter", self.forwarded_to)


@dataclass(frozen=True, kw_only=True)
class Spec:
    """The whole protocol: links, enums, flags, messages."""

    protocol_version: int = param(ge=0, le=15)
    serial: SerialSpec
    can: CanSpec
    enums: dict[str, EnumSpec]
    flags: dict[str, FlagsSpec]
    #: one entry per ``param_id`` value, in any order
    parameters: dict[str, ParamSpec]
    messages: tuple[MessageSpec, ...] = param(min_len=1)

    def validate(self, fail: FailFn) -> None:
        if "param_id" not in self.enums:
            fail("enums", "a param_id enum (the host parameters)", "none")
        ids = self.enums["param_id"].values
        for name in self.parameters:
            if name not in ids:
                fail(f"parameters.{name}", "a name of enums.param_id", repr(name))
        for name in ids:
            if name not in self.parameters:
                fail("parameters", f"an entry for every param_id (missing {name})", f"{len(self.parameters)} entries")
        names: dict[str, int] = {}
        ids: dict[int, str] = {}
        bases: dict[int, str] = {}
        for i, msg in enumerate(self.messages):
            where = f"messages[{i}]"
            if msg.name in names:
                fail(f"{where}.name", "a message name used once", repr(msg.name))
            names[msg.name] = i
            if msg.link == "serial":
                assert msg.id is not None
                if msg.id in ids:
                    fail(f"{where}.id", f"an id not already used by {ids[msg.id]}", hex(msg.id))
                ids[msg.id] = msg.name
                if msg.size > self.serial.max_payload:
                    fail(
                        f"{where}.fields",
                        f"at most serial.max_payload={self.serial.max_payload} bytes",
                        f"{msg.size} bytes",
                    )
            else:
                assert msg.base_id is not None
                if msg.base_id in bases:
                    fail(f"{where}.base_id", f"a base id not already used by {bases[msg.base_id]}", hex(msg.base_id))
                bases[msg.base_id] = msg.name
            for j, f in enumerate(msg.fields):
                if f.enum and f.enum not in self.enums:
                    fail(f"{where}.fields[{j}].enum", "one of the enums " + ", ".join(self.enums), repr(f.enum))
                if f.flags:
                    if f.flags not in self.flags:
                        fail(f"{where}.fields[{j}].flags", "one of the flags " + ", ".join(self.flags), repr(f.flags))
                    top = max(self.flags[f.flags].bits.values())
                    if top >= f.ftype.item_size * 8:
                        fail(f"{where}.fields[{j}].flags", f"bits that fit {f.type}", f"bit {top}")
                if f.enum:
                    lo, hi = f.ftype.int_bounds
                    for vname, v in self.enums[f.enum].values.items():
                        if not lo <= v <= hi:
                            fail(f"{where}.fields[{j}].enum", f"enum values that fit {f.type}", f"{vname}={v}")
        if "HELLO" not in names or self.messages[names["HELLO"]].link != "serial":
            fail("messages", "a serial HELLO message (carries the spec hash)", "none")

    # -- derived -------------------------------------------------------------------
    @cached_property
    def spec_hash(self) -> int:
        return compute_hash(self)

    def message(self, name: str) -> MessageSpec:
        for msg in self.messages:
            if msg.name == name:
                return msg
        raise KeyError(name)

    @property
    def serial_messages(self) -> list[MessageSpec]:
        return [m for m in self.messages if m.link == "serial"]

    @property
    def can_messages(self) -> list[MessageSpec]:
        return [m for m in self.messages if m.link == "can"]


def camel(name: str) -> str:
    """``MOTOR_TARGETS`` / ``board_kind`` → ``MotorTargets`` / ``BoardKind``."""
    return "".join(part.capitalize() for part in name.split("_"))


def canonical_bytes(spec: Spec) -> bytes:
    """The spec as key-sorted compact JSON of its validated content (defaults filled in)."""
    data = to_mapping(spec)
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


def compute_hash(spec: Spec) -> int:
    """CRC-32C of :func:`canonical_bytes` (u32)."""
    return crc32c.crc32c(canonical_bytes(spec))


def spec_from_mapping(data: object, *, source: str = "<spec>") -> Spec:
    """Validate plain data (as parsed YAML) into a :class:`Spec`; SchemaError names the key."""
    return from_mapping(Spec, data, source=source)


def load_spec(path: str | os.PathLike[str] | None = None) -> Spec:
    """Load and validate a spec file (the package's ``spec.yaml`` by default)."""
    p = Path(path) if path is not None else DEFAULT_SPEC_PATH
    return spec_from_mapping(read_yaml(p), source=str(p))


def replace_message(spec: Spec, name: str, **changes: object) -> Spec:
    """A copy of ``spec`` with one message changed (used to show what a spec change does)."""
    msgs = tuple(dataclasses.replace(m, **changes) if m.name == name else m for m in spec.messages)
    return spec_from_mapping(to_mapping(dataclasses.replace(spec, messages=msgs)), source="<modified spec>")
