"""The wire form of each message class: its struct, encode/build/frame functions, and why a value is refused.

The package's own classes use the functions generated into ``generated/codecs.py`` (checked in,
written by ``generate`` from the spec, no code built at run time). A :class:`MessageSet` built
from another spec (tests, tools) gets the same checks interpreted field by field: slower, the
same bytes and the same refusals, which ``tests/test_protocol_generated.py`` holds them to.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from . import messages as m
from .errors import EncodeError
from .framing import Decoded, FlagTable, InvalidValueError, decode_str, full_flag_table
from .gen_python import inverse, struct_format
from .generated import codecs as compiled
from .spec import F32_MAX, FieldSpec, MessageSpec

__all__ = [
    "SETS",
    "WIRES",
    "Wire",
    "explain",
    "explain_raw",
    "first_bad",
    "interpreted",
    "raw_to_value",
    "register",
    "round_f32",
    "set_of",
    "value_to_raw",
    "wire",
]


class Wire:
    """The compiled wire form of one message class."""

    __slots__ = ("build", "cls", "encode", "frame", "key", "link", "name", "size", "spec", "struct", "unpack_from")

    def __init__(self, cls: type, msg: MessageSpec, ms: m.MessageSet) -> None:
        self.cls = cls
        self.spec = msg
        self.name = msg.name
        self.link = msg.link
        self.key = msg.id if msg.link == "serial" else msg.base_id
        self.struct = struct.Struct("<" + "".join(struct_format(f) for f in msg.fields))
        self.size = self.struct.size
        self.unpack_from = self.struct.unpack_from
        #: ``encode(msg) -> payload`` and ``build(raw values) -> msg``; both raise on what the spec refuses
        self.encode: Callable[[Any], bytes]
        self.build: Callable[[tuple], Any]
        #: ``frame(body) -> Decoded`` for a COBS-decoded serial frame whose CRC was checked
        self.frame: Callable[[bytes], Decoded] | None
        if ms is m.DEFAULT and m.GENERATED_IS_CURRENT:
            self.encode, self.build, self.frame = compiled.CODECS[msg.name]
        else:
            self.encode, self.build, self.frame = interpreted(cls, msg, ms, self.struct)


# --------------------------------------------------------------------- interpreted (other specs)
def _int_field(f: FieldSpec, ms: m.MessageSet) -> tuple[Callable[[Any], Any], Callable[[Any], Any]]:
    """(value -> packed item, raw item -> value) for one item of an integer field, with the generated checks."""
    ft = f.ftype
    lo, hi = f.raw_bounds
    tlo, thi = ft.int_bounds
    wide = ft.base in ("u24", "i24")
    signed = ft.base[0] == "i"
    bounded = (lo, hi) != (tlo, thi)
    if f.scale is not None:
        vlo, vhi = f.value_range
        inv = inverse(f.scale)
        scale = f.scale
        exact = inv and max(-lo, hi) < 2**53 and inv < 2**53
        div = int(inv) if exact else inv  # type: ignore[arg-type]

        def to_raw(x: Any) -> Any:
            if not vlo <= x <= vhi:
                raise InvalidValueError()
            return round(x * inv) if inv else round(x / scale)

        def to_value(r: Any) -> Any:
            return r / div if inv else r * scale
    elif f.enum:
        ok = frozenset(ms.spec.enums[f.enum].values.values())
        members = {int(e): e for e in ms.enums[f.enum]}

        def to_raw(x: Any) -> Any:
            if x not in ok:
                raise InvalidValueError()
            return x

        to_value = members.__getitem__
    elif f.flags:
        mask = ms.spec.flags[f.flags].mask
        table = FlagTable(ms.flags[f.flags], mask)
        if mask.bit_count() <= 12:
            table.update(full_flag_table(ms.flags[f.flags], mask))

        def to_raw(x: Any) -> Any:
            if not (0 <= x and not x & ~mask):
                raise InvalidValueError()
            return x

        to_value = table.__getitem__
    else:

        def to_raw(x: Any) -> Any:
            if (bounded or wide) and not lo <= x <= hi:
                raise InvalidValueError()
            return x

        def to_value(r: Any) -> Any:
            return r

    def pack_item(x: Any) -> Any:
        packed = to_raw(x)
        if wide:
            if not lo <= packed <= hi:
                raise InvalidValueError()
            return packed.to_bytes(3, "little", signed=signed)
        return packed

    def unpack_item(r: Any) -> Any:
        if wide:
            r = int.from_bytes(r, "little", signed=signed)
        if bounded and not lo <= r <= hi:
            raise InvalidValueError()
        return to_value(r)

    return pack_item, unpack_item


def _float_item(x: Any) -> Any:
    if not -F32_MAX <= x <= F32_MAX:
        raise InvalidValueError()
    return x


def _field_codec(f: FieldSpec, ms: m.MessageSet) -> tuple[Callable[[Any], Any], Callable[[Any], Any]]:
    """(value -> packed item, raw item -> value) for one item of any field."""
    ft = f.ftype
    if ft.is_str:
        count = ft.count

        def pack_str(x: Any) -> bytes:
            raw = x.encode()
            if not (len(raw) <= count and b"\x00" not in raw):
                raise InvalidValueError()
            return raw

        return pack_str, decode_str
    if ft.is_float:
        return _float_item, _float_item
    return _int_field(f, ms)


def interpreted(cls: type, msg: MessageSpec, ms: m.MessageSet, st: struct.Struct) -> tuple[Callable, Callable, Any]:
    """``encode``, ``build`` and (serial) ``frame`` for ``cls``, checking field by field like the generated ones."""
    layout = []  # (name, items: None for a scalar, pack_item, unpack_item)
    for f in msg.fields:
        pack_item, unpack_item = _field_codec(f, ms)
        layout.append((f.name, f.ftype.count if f.ftype.is_array else None, pack_item, unpack_item))
    pack = st.pack

    def encode(obj: Any) -> bytes:
        args: list[Any] = []
        for name, n, pack_item, _ in layout:
            value = getattr(obj, name)
            if n is None:
                args.append(pack_item(value))
            else:
                items = tuple(value)
                if len(items) != n:
                    raise InvalidValueError()
                args.extend(pack_item(x) for x in items)
        return pack(*args)

    def build(values: tuple) -> Any:
        kwargs: dict[str, Any] = {}
        i = 0
        for name, n, _, unpack_item in layout:
            if n is None:
                kwargs[name] = unpack_item(values[i])
                i += 1
            else:
                kwargs[name] = tuple(unpack_item(r) for r in values[i : i + n])
                i += n
        return cls(**kwargs)

    if msg.link != "serial":
        return encode, build, None
    unpack_frame = struct.Struct("<BHxB" + st.format[1:] + "4x").unpack
    any_version = msg.name == "HELLO"  # HELLO keeps its layout across protocol versions
    version, size = ms.protocol_version, st.size

    def frame(body: bytes) -> Decoded:
        h_ver, h_seq, h_len, *values = unpack_frame(body)
        if not ((any_version or h_ver == version) and h_len == size):
            raise InvalidValueError()
        return Decoded(msg=build(values), seq=h_seq)

    return encode, build, frame


# --------------------------------------------------------------------- registry
def _wire_table(ms: m.MessageSet) -> dict[type, Wire]:
    return {cls: Wire(cls, cls.SPEC, ms) for cls in ms.messages}


WIRES: dict[type, Wire] = _wire_table(m.DEFAULT)
SETS: dict[int, m.MessageSet] = {id(m.DEFAULT): m.DEFAULT}


def wire(cls_or_msg: Any) -> Wire:
    """The compiled wire form of a message class (or instance); registers other specs' sets lazily."""
    cls = cls_or_msg if isinstance(cls_or_msg, type) else type(cls_or_msg)
    try:
        return WIRES[cls]
    except KeyError:
        pass
    spec = getattr(cls, "SPEC", None)
    if not isinstance(spec, MessageSpec):
        raise EncodeError(f"{cls.__name__} is not a protocol message (expected one of tunnelbot messages' classes)")
    raise EncodeError(f"{cls.__name__}: message class from an unregistered spec; build its codec with register()")


def register(ms: m.MessageSet) -> None:
    """Build the codec for a :class:`MessageSet` built from another spec (tests, tools)."""
    if id(ms) not in SETS:
        SETS[id(ms)] = ms
        WIRES.update(_wire_table(ms))


def set_of(w: Wire) -> m.MessageSet:
    """The registered message set ``w``'s class belongs to."""
    for s in SETS.values():
        if w.cls in s.by_name.values():
            return s
    raise EncodeError(f"{w.name}: message class from an unregistered spec")


# --------------------------------------------------------------------- values
_F32 = struct.Struct("<f")


def round_f32(x: float) -> float:
    """``x`` as the nearest float32 (what an f32 field gives back after a round trip)."""
    return _F32.unpack(_F32.pack(x))[0]


def raw_to_value(f: FieldSpec, raw: int) -> float | int:
    """A plain numeric field's value in its unit from the integer on the wire (as the decoder computes it)."""
    if f.scale is None:
        return raw
    inv = inverse(f.scale)
    return raw / inv if inv else raw * f.scale


def value_to_raw(f: FieldSpec, value: float) -> int:
    """The integer on the wire for a plain numeric field's value (as the encoder computes it)."""
    if f.scale is None:
        return int(value)
    inv = inverse(f.scale)
    return round(value * inv) if inv else round(value / f.scale)


# --------------------------------------------------------------------- why a value is refused
def explain(w: Wire, msg: Any) -> str:
    """The first field of ``msg`` the spec refuses, as 'MSG.field[i]: value unit outside [lo, hi]'."""
    ms = next(s for s in SETS.values() if w.cls in s.messages)
    for f in w.spec.fields:
        value = getattr(msg, f.name, None)
        where = f"{w.name}.{f.name}"
        ft = f.ftype
        if ft.is_array:
            if not isinstance(value, (tuple, list)) or len(value) != ft.count:
                return f"{where}: expected {ft.count} values, found {_show(value)}"
            items = [(f"{where}[{i}]", v) for i, v in enumerate(value)]
        else:
            items = [(where, value)]
        for name, v in items:
            problem = _explain_value(f, v, ms)
            if problem:
                return f"{name}: {problem}"
    return ""


def _show(value: Any) -> str:
    if isinstance(value, (tuple, list)):
        return f"{len(value)} value(s)"
    return f"{type(value).__name__} {value!r}"


def _explain_value(f: FieldSpec, v: Any, ms: m.MessageSet) -> str:
    ft = f.ftype
    unit = f" {f.unit}" if f.unit else ""
    if ft.is_str:
        if not isinstance(v, str):
            return f"expected a string, found {_show(v)}"
        raw = v.encode()
        if b"\x00" in raw:
            return "a NUL character cannot be sent (strings are zero-padded)"
        if len(raw) > ft.count:
            return f"{len(raw)} UTF-8 bytes, at most {ft.count} fit"
        return ""
    if ft.is_float or f.scale is not None:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"expected a number{unit}, found {_show(v)}"
        lo, hi = f.value_range
        if not (lo <= v <= hi):
            return f"{v!r}{unit} outside [{lo!r}, {hi!r}]"
        return ""
    if not isinstance(v, int) or isinstance(v, bool):
        return f"expected an integer{unit}, found {_show(v)}"
    if f.enum:
        names = ms.enums[f.enum]
        if v not in ms.spec.enums[f.enum].values.values():
            allowed = ", ".join(f"{e.name}={int(e)}" for e in names)
            return f"{v!r} is not a {names.__name__} (expected one of {allowed})"
        return ""
    if f.flags:
        mask = ms.spec.flags[f.flags].mask
        if v < 0 or v & ~mask:
            return f"{v:#x} sets bits {ms.flags[f.flags].__name__} does not define (mask {mask:#x})"
        return ""
    lo, hi = f.raw_bounds
    if not lo <= v <= hi:
        return f"{v!r}{unit} outside [{lo}, {hi}]"
    return ""


def explain_raw(w: Wire, values: tuple) -> str:
    """'MSG.field[i]: what is wrong' for the first raw value the spec refuses."""
    return first_bad(w, values)[1]


def first_bad(w: Wire, values: tuple) -> tuple[str | None, str]:
    """(field name, 'MSG.field[i]: what is wrong') of the first raw value the spec refuses."""
    ms = set_of(w)
    i = 0
    for f in w.spec.fields:
        ft = f.ftype
        n = 1 if ft.is_str else ft.count
        for k in range(n):
            raw = values[i]
            i += 1
            name = f"{w.name}.{f.name}" + (f"[{k}]" if ft.is_array else "")
            if ft.base in ("u24", "i24"):
                raw = int.from_bytes(raw, "little", signed=ft.base[0] == "i")
            if ft.is_str:
                if b"\x00" in raw.rstrip(b"\x00"):
                    return f.name, f"{name}: bytes after the string terminator"
                continue
            if ft.is_float:
                if not -F32_MAX <= raw <= F32_MAX:
                    return f.name, f"{name}: {raw!r} is not a finite number"
                continue
            lo, hi = f.raw_bounds
            if not lo <= raw <= hi:
                return f.name, f"{name}: raw value {raw} outside [{lo}, {hi}]"
            if f.enum and raw not in ms.spec.enums[f.enum].values.values():
                return f.name, f"{name}: raw value {raw} is not a {ms.enums[f.enum].__name__}"
            if f.flags and raw & ~ms.spec.flags[f.flags].mask:
                return f.name, f"{name}: raw value {raw:#x} sets undefined {ms.flags[f.flags].__name__} bits"
    return None, f"{w.name}: invalid values"
