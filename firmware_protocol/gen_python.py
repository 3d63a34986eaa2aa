"""The Python side of ``generated/``: the message classes and their per-message codec functions as source.

``generated/messages.py`` holds one frozen, slotted, keyword-only dataclass per message and one
IntEnum / IntFlag per enum / flags table, written out so editors and type checkers see real
classes with annotated fields. ``generated/codecs.py`` holds, per message, ``encode_x(msg)``,
``build_x(values)`` and (serial messages) ``frame_x(body)``: the codec's hot paths with the
spec's range, enum and flag checks inlined, so the decode path is C COBS, C CRC-32C, one
``unpack`` and one plain function. Both are written by ``generate`` beside the C and checked in;
the test suite fails when they differ from what the spec gives, as it does for the C.
"""

from __future__ import annotations

from .spec import F32_MAX, FieldSpec, MessageSpec, Spec, camel

__all__ = ["STRUCT_CODES", "codecs_source", "inverse", "messages_source", "struct_format"]

STRUCT_CODES = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "i8": "b", "i16": "h", "i32": "i", "i64": "q"}
STRUCT_CODES |= {"f32": "f", "f64": "d", "u24": "3s", "i24": "3s"}


def struct_format(f: FieldSpec) -> str:
    """The ``struct`` codes of one field (little-endian, no padding, prefix not included)."""
    if f.ftype.is_str:
        return f"{f.ftype.count}s"
    return STRUCT_CODES[f.ftype.base] * f.ftype.count


def inverse(scale: float) -> float | None:
    """``1 / scale`` when it is a whole number (the decoder divides by it: exact, like the C), else None."""
    inv = 1.0 / scale
    return float(round(inv)) if abs(inv - round(inv)) < 1e-9 * inv else None


def _banner(spec: Spec) -> str:
    return (
        "# Generated from firmware_protocol/spec.yaml by tunnelbot.firmware_protocol.generate; do not edit.\n"
        f"# protocol_version {spec.protocol_version}, spec hash {spec.spec_hash:08x}\n"
    )


def _doc(text: str, indent: str) -> str:
    """A docstring literal for ``text`` (repr when the text would need escapes in triple quotes)."""
    if '"""' in text or "\\" in text or text.endswith('"') or "\n" in text:
        return f"{indent}{text!r}\n"
    return f'{indent}"""{text}"""\n'


# ============================================================================= messages.py
def _annotation(f: FieldSpec) -> str:
    ftype = f.ftype
    if f.enum:
        item = camel(f.enum)
    elif f.flags:
        item = camel(f.flags)
    elif ftype.is_str:
        return "str"
    elif ftype.is_float or f.scale is not None:
        item = "float"
    else:
        item = "int"
    return f"tuple[{item}, ...]" if ftype.is_array else item


def _enum_source(name: str, values: dict[str, int], base: str, description: str, bits: bool) -> str:
    out = [f"class {camel(name)}(enum.{base}):\n", _doc(description or camel(name), "    ")]
    members = {key.upper(): value for key, value in values.items()}
    aliases = {key: value for key, value in values.items() if key not in members}
    if members:
        out.append("\n")
    for key, value in members.items():
        out.append(f"    {key} = {'1 << ' if bits else ''}{value}\n")
    if aliases:
        out.append("    # the spec's lower-case names, aliases of the members above\n")
    for key, value in aliases.items():
        out.append(f"    {key} = {'1 << ' if bits else ''}{value}\n")
    return "".join(out)


def _class_source(msg: MessageSpec, spec: Spec) -> str:
    out = [
        "@dataclass(frozen=True, slots=True, kw_only=True)\n",
        f"class {msg.class_name}:\n",
        _doc(msg.description or msg.name, "    "),
        "\n",
        # class constants unannotated and SPEC declared for type checkers only: the dataclass's
        # __dataclass_fields__ are then the message's fields alone, as with build_messages()
        f"    NAME = {msg.name!r}\n",
        f"    LINK = {msg.link!r}\n",
        f"    DIRECTION = {msg.direction!r}\n",
    ]
    if msg.link == "serial":
        out.append(f"    MSG_ID = {msg.id:#04x}\n")
    else:
        out.append(f"    BASE_ID = {msg.base_id:#05x}\n")
    out.append("    if TYPE_CHECKING:  # bound by tunnelbot.firmware_protocol.messages once the spec hash matches\n")
    out.append("        SPEC: ClassVar[MessageSpec]\n")
    if msg.fields:
        out.append("\n")
    for f in msg.fields:
        meta = {"unit": f.unit, "scale": f.scale, "range": f.range, "type": f.type, "description": f.description}
        default = ""
        if msg.name == "HELLO" and f.name == "protocol_version":
            default = f"default={spec.protocol_version}, "
        elif msg.name == "HELLO" and f.name == "spec_hash":
            default = f"default={spec.spec_hash:#010x}, "
        elif msg.link == "can" and f.name == "counter":
            default = "default=0, "
        elif msg.name == "ACK" and f.name == "flags":
            default = f"default={camel(f.flags)}(0), "  # an ACK that changed nothing in the command
        out.append(f"    {f.name}: {_annotation(f)} = field({default}metadata={meta!r})\n")
    return "".join(out)


def messages_source(spec: Spec) -> str:
    """``generated/messages.py``: the classes and enums of ``spec``."""
    names = [camel(n) for n in (*spec.enums, *spec.flags)] + [msg.class_name for msg in spec.messages]
    out = [
        _banner(spec),
        '"""The message classes and enums of spec.yaml, as source for editors and type checkers.\n\n'
        "Import them from :mod:`tunnelbot.firmware_protocol.messages`, which binds each class's ``SPEC``\n"
        "after checking that this file was generated from the spec in the tree.\n"
        '"""\n\n',
        "import enum\nfrom dataclasses import dataclass, field\nfrom typing import TYPE_CHECKING, ClassVar\n\n",
        "if TYPE_CHECKING:\n    from ..spec import MessageSpec\n\n",
        "__all__ = [\n" + "".join(f'    "{n}",\n' for n in sorted(names)) + "]\n\n",
        f"PROTOCOL_VERSION = {spec.protocol_version}\n",
        f"SPEC_HASH = {spec.spec_hash:#010x}\n",
    ]
    for name, e in spec.enums.items():
        out.append("\n\n" + _enum_source(name, e.values, "IntEnum", e.description, bits=False))
    for name, fl in spec.flags.items():
        out.append("\n\n" + _enum_source(name, fl.bits, "IntFlag", fl.description, bits=True))
    for msg in spec.messages:
        out.append("\n\n" + _class_source(msg, spec))
    out.append("\n\n#: every message class, in the spec's order\n")
    out.append("MESSAGES = (\n" + "".join(f"    {msg.class_name},\n" for msg in spec.messages) + ")\n")
    out.append("ENUMS = {\n" + "".join(f"    {n!r}: {camel(n)},\n" for n in spec.enums) + "}\n")
    out.append("FLAGS = {\n" + "".join(f"    {n!r}: {camel(n)},\n" for n in spec.flags) + "}\n")
    return "".join(out)


# ============================================================================= codecs.py
class _Module:
    """Module-level names the generated functions use, each emitted once."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.seen: set[str] = set()

    def define(self, name: str, value: str) -> str:
        if name not in self.seen:
            self.seen.add(name)
            self.lines.append(f"{name} = {value}\n")
        return name


def _checks(conds: list[str]) -> list[str]:
    if not conds:
        return []
    return ["    if not (" + "\n            and ".join(conds) + "):", "        raise InvalidValueError()"]


def _message_codecs(msg: MessageSpec, spec: Spec, mod: _Module) -> str:
    """Source of ``encode_x``, ``build_x`` and (serial) ``frame_x`` for one message.

    ``frame_x`` is the decoder's hot path for one message id: a single ``Struct.unpack`` of
    the whole body (header, payload, CRC; a wrong body length is a ``struct.error``), the
    header, range, enum and flag checks in one short-circuit expression, then the message
    and its :class:`Decoded` built through mutable twins (see below), all in one call.
    """
    low = msg.name.lower()
    cls = msg.class_name
    twin = f"_{cls}Builder"
    payload_fmt = "".join(struct_format(f) for f in msg.fields)
    pack = f"_pack_{low}"
    head = [
        f"{pack} = Struct({'<' + payload_fmt!r}).pack\n",
        f"\n\nclass {twin}:\n",
        f'    """{cls}\'s slots, mutable: built by plain stores, then its class is swapped to {cls}."""\n\n',
        f"    __slots__ = {cls}.__slots__\n",
    ]
    enc = [f"def encode_{low}(msg: {cls}) -> bytes:"]
    enc_checks: list[str] = []
    pack_args: list[str] = []
    dec_names: list[str] = []
    dec_pre: list[str] = []
    dec_checks: list[str] = []
    dec_sets: list[str] = []
    # frame(): its own values (flags through a plain dict when the table is small)
    frm_checks: list[str] = []
    frm_sets: list[str] = []
    for f in msg.fields:
        ft = f.ftype
        var = f"v_{f.name}"
        enc.append(f"    {var} = msg.{f.name}")
        n = ft.count if ft.is_array else 1
        items = [f"{var}_{i}" for i in range(n)] if ft.is_array else [var]
        if ft.is_array:
            enc.append(f"    {', '.join(items)}, = {var}")
        raw_items = [f"r_{f.name}_{i}" for i in range(n)]
        dec_names.extend(raw_items)
        value_items: list[str] = []
        if ft.is_str:
            enc.append(f"    b_{f.name} = {var}.encode()")
            enc_checks.append(f"len(b_{f.name}) <= {ft.count} and b'\\x00' not in b_{f.name}")
            pack_args.append(f"b_{f.name}")
            value_items = [f"decode_str({raw_items[0]})"]
            frm_values = value_items
        elif ft.is_float:
            pack_args.extend(items)
            for x in items:
                enc_checks.append(f"{-F32_MAX!r} <= {x} <= {F32_MAX!r}")
            for r in raw_items:
                dec_checks.append(f"{-F32_MAX!r} <= {r} <= {F32_MAX!r}")
                frm_checks.append(f"{-F32_MAX!r} <= {r} <= {F32_MAX!r}")
            value_items = raw_items
            frm_values = value_items
        else:
            lo, hi = f.raw_bounds
            tlo, thi = ft.int_bounds
            wide = ft.base in ("u24", "i24")
            signed = ft.base[0] == "i"
            frm_values = []
            for x, r in zip(items, raw_items, strict=True):
                if f.scale is not None:
                    vlo, vhi = f.value_range
                    enc_checks.append(f"{vlo!r} <= {x} <= {vhi!r}")
                    inv = inverse(f.scale)
                    packed = f"round({x} * {inv!r})" if inv else f"round({x} / {f.scale!r})"
                    # int / int is one C call (float(r) / inv would try int's nb_true_divide first)
                    # and the same correctly rounded double while both are below 2**53
                    exact = inv and max(-lo, hi) < 2**53 and inv < 2**53
                    value = f"{r} / {int(inv)}" if exact else f"{r} / {inv!r}" if inv else f"{r} * {f.scale!r}"
                else:
                    packed = x
                    value = r
                    if f.enum:
                        ok = sorted(set(spec.enums[f.enum].values.values()))
                        mod.define(f"_ok_{f.enum}", "frozenset({" + ", ".join(map(str, ok)) + "})")
                        mod.define(f"_E_{f.enum}", f"{{int(e): e for e in {camel(f.enum)}}}")
                        enc_checks.append(f"{x} in _ok_{f.enum}")
                        value = f"_E_{f.enum}[{r}]"
                    elif f.flags:
                        mask = spec.flags[f.flags].mask
                        mod.define(f"_F_{f.flags}", f"FlagTable({camel(f.flags)}, {mask:#x})")
                        enc_checks.append(f"0 <= {x} and not {x} & {~mask}")
                        value = f"_F_{f.flags}[{r}]"
                    elif (lo, hi) != (tlo, thi) or wide:
                        enc_checks.append(f"{lo} <= {x} <= {hi}")
                if wide:
                    enc_checks.append(f"{lo} <= {packed} <= {hi}")
                    pack_args.append(f"({packed}).to_bytes(3, 'little', signed={signed})")
                    dec_pre.append(f"    {r} = _from_bytes({r}, 'little', signed={signed})")
                else:
                    pack_args.append(packed)
                if (lo, hi) != (tlo, thi):
                    dec_checks.append(f"{lo} <= {r} <= {hi}")
                    frm_checks.append(f"{lo} <= {r} <= {hi}")
                value_items.append(value)
                if f.flags and (mask := spec.flags[f.flags].mask).bit_count() <= 12:
                    mod.define(f"_FF_{f.flags}", f"full_flag_table({camel(f.flags)}, {mask:#x})")
                    value = f"_FF_{f.flags}[{r}]"
                frm_values.append(value)
        if ft.is_array:  # a tuple display of locals is cheaper than slicing v
            dec_sets.append(f"    o.{f.name} = ({', '.join(value_items)},)")
            frm_sets.append(f"    o.{f.name} = ({', '.join(frm_values)},)")
        else:
            dec_sets.append(f"    o.{f.name} = {value_items[0]}")
            frm_sets.append(f"    o.{f.name} = {frm_values[0]}")
    enc.extend(_checks(enc_checks))
    enc.append(f"    return {pack}({', '.join(pack_args)})")
    # Build through a mutable twin with the same slots, then swap the class: a plain
    # attribute store is about a tenth of the cost of the frozen class's object.__setattr__.
    dec = [f"def build_{low}(v: tuple) -> {cls}:"]
    if dec_names:
        dec.append(f"    {', '.join(dec_names)}, = v")
    dec.extend(dec_pre)
    dec.extend(_checks(dec_checks))
    make = f"    o: Any = {twin}()  # the twin becomes a {cls} below"
    dec += [make, *dec_sets, f"    o.__class__ = {cls}", "    return o"]
    source = "".join(head) + "\n\n" + "\n".join(enc) + "\n\n\n" + "\n".join(dec) + "\n"
    if msg.link == "serial":
        # HELLO keeps its layout across protocol versions, so any version is delivered
        header = [] if msg.name == "HELLO" else [f"h_ver == {spec.protocol_version}"]
        header.append(f"h_len == {msg.size}")
        # the id byte and the CRC (both checked already) as pad bytes: no int objects for them
        unpack = f"_unpack_frame_{low}"
        head_line = f"{unpack} = Struct({'<BHxB' + payload_fmt + '4x'!r}).unpack\n"
        frm = [
            f"def frame_{low}(body: bytes) -> Decoded:",
            f"    h_ver, h_seq, h_len, {''.join(n + ', ' for n in dec_names)}= {unpack}(body)",
            *dec_pre,
            *_checks(header + frm_checks),
            make,
            *frm_sets,
            f"    o.__class__ = {cls}",
            "    d: Any = DecodedBuilder()",
            "    d.msg = o",
            "    d.seq = h_seq",
            "    d.__class__ = Decoded",
            "    return d",
        ]
        source = head_line + source + "\n\n" + "\n".join(frm) + "\n"
    where = f"serial id {msg.id:#04x}" if msg.link == "serial" else f"CAN base id {msg.base_id:#05x}"
    return f"# ----------------------------------------------------------------- {msg.name} ({where})\n" + source


_CODECS_IMPORTS = """from __future__ import annotations

from collections.abc import Callable
from struct import Struct
from typing import Any

from ..framing import Decoded, DecodedBuilder, FlagTable, InvalidValueError, decode_str, full_flag_table
"""


def codecs_source(spec: Spec) -> str:
    """``generated/codecs.py``: per-message encode, build and frame functions for ``spec``."""
    mod = _Module()
    bodies = [_message_codecs(msg, spec, mod) for msg in spec.messages]
    used = {camel(f.enum or f.flags) for msg in spec.messages for f in msg.fields if f.enum or f.flags}
    names = "".join(f"    {n},\n" for n in sorted(used | {msg.class_name for msg in spec.messages}))
    table = []
    for msg in spec.messages:
        low = msg.name.lower()
        frame = f"frame_{low}" if msg.link == "serial" else "None"
        table.append(f"    {msg.name!r}: (encode_{low}, build_{low}, {frame}),\n")
    return "".join(
        [
            _banner(spec),
            '"""Per-message encode, build and frame functions of spec.yaml: the codec\'s hot paths.\n\n'
            "``encode_x(msg) -> payload``, ``build_x(raw values) -> msg`` and, for serial messages,\n"
            "``frame_x(body) -> Decoded`` for a COBS-decoded frame whose CRC was checked. They raise on\n"
            "anything the spec refuses; :mod:`tunnelbot.firmware_protocol.codec` says which field and why.\n"
            '"""\n\n',
            _CODECS_IMPORTS,
            f"from .messages import (\n{names})\n\n",
            f"SPEC_HASH = {spec.spec_hash:#010x}\n",
            "_from_bytes = int.from_bytes\n",
            "#: (encode, build, frame or None for CAN) of one message\n",
            "Codec = tuple[Callable[[Any], bytes], Callable[[tuple], Any], Callable[[bytes], Decoded] | None]\n\n",
            "# enum lookups and flag tables the decoders share\n",
            *mod.lines,
            "\n\n",
            "\n\n".join(bodies),
            "\n\n#: message name -> its functions\n",
            "CODECS: dict[str, Codec] = {\n",
            *table,
            "}\n",
        ]
    )
