"""Serial framing, the streaming decoder, and CAN pack/unpack.

Serial frame (PC <-> host board)::

    0x00 COBS( ver/flags u8 | seq u16 | msg_id u8 | len u8 | payload[len] | CRC-32C u32 ) 0x00

All little-endian. ``ver/flags``: low nibble the protocol version, high nibble flags
(reserved, 0). The CRC covers header and payload and is *seeded with the spec hash*
(``crc32c(body, spec_hash)``), so a frame from a peer built from another spec fails its
CRC; HELLO alone is seeded with 0 and its layout never changes, so a mismatched peer can
still read the other's HELLO and say "spec mismatch: PC …, board …" instead of dropping
frames silently. COBS guarantees the only 0x00 on the line is the delimiter, so after any
corruption the decoder is back in sync at the next frame. Each frame is sent between two
delimiters (back-to-back frames give an empty part, skipped): line garbage, a truncated
frame or a lost delimiter then costs only the frame it hit, never the good one after it.

Per-message ``struct.Struct`` objects and encode/decode functions are generated (with
``exec``) from the spec once per message class: the decode path is C COBS, C CRC-32C,
one ``unpack_from`` and one generated function with the range checks inlined.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import crc32c as _crc32c
from cobs import cobs as _cobs

from . import messages as m
from .errors import DecodeError, EncodeError, ProtocolError, SpecMismatchError, VersionMismatchError
from .spec import CAN_ID_SPACING, CRC_SIZE, F32_MAX, HEADER_SIZE, FieldSpec, MessageSpec

__all__ = [
    "CounterTracker",
    "DecodeError",
    "Decoded",
    "DecoderStats",
    "EncodeError",
    "FrameDecoder",
    "ProtocolError",
    "Rejected",
    "SpecMismatchError",
    "VersionMismatchError",
    "can_decode",
    "can_encode",
    "check_hello",
    "decode_payload",
    "encode_frame",
    "encode_payload",
    "max_encoded_size",
    "raw_to_value",
    "round_f32",
    "value_to_raw",
    "wire",
]

_crc = _crc32c.crc32c
_cobs_encode = _cobs.encode
_cobs_decode = _cobs.decode
_CobsError = _cobs.DecodeError
#: CRC-32C over data followed by its own CRC (little-endian) is this constant, whatever the seed
CRC_RESIDUE = 0x48674BC7
_HEADER = struct.Struct("<BHBB")
_STRUCT_CODES = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "i8": "b", "i16": "h", "i32": "i", "i64": "q"}
_STRUCT_CODES |= {"f32": "f", "f64": "d", "u24": "3s", "i24": "3s"}


class _RejectError(Exception):
    """A frame the fast path refuses; FrameDecoder._reject says why."""


class _InvalidError(ValueError):
    """A value the spec does not allow (raised by generated code, never escapes this module)."""


def max_encoded_size(payload: int) -> int:
    """Bytes on the wire for a payload of ``payload`` bytes, both delimiters included."""
    body = HEADER_SIZE + payload + CRC_SIZE
    return body + (body + 253) // 254 + 2


@dataclass(frozen=True, slots=True)
class Decoded:
    """One accepted frame: the typed message and its sequence number."""

    msg: Any
    seq: int


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame whose CRC is good, so its ``seq`` and ``msg_id`` are trusted, that the spec does not allow.

    Only a decoder built with ``rejects=True`` (the board's side) returns these, so the board can
    answer them with NACK; the PC's decoder counts and drops them. A frame whose CRC fails is never
    one: nothing in it can be trusted, not even who to answer.
    """

    seq: int
    msg_id: int
    #: why, as the :class:`DecoderStats` counter it was counted under
    reason: str  # "unknown_id" | "bad_length" | "bad_version" | "bad_value"
    #: the first field the spec refuses (reason ``bad_value``), e.g. ``"param"``; None otherwise
    field: str | None
    detail: str  # one line for a log: what was wrong, where


class _DecodedTwin:
    """Same slots as Decoded, mutable: built by plain stores, then its class is swapped (fast)."""

    __slots__ = Decoded.__slots__  # type: ignore[attr-defined]


# --------------------------------------------------------------------- code generation
class Wire:
    """The compiled wire form of one message class."""

    __slots__ = ("build", "cls", "encode", "frame", "key", "link", "name", "size", "spec", "struct", "unpack_from")

    def __init__(self, cls: type, msg: MessageSpec, ms: m.MessageSet) -> None:
        self.cls = cls
        self.spec = msg
        self.name = msg.name
        self.link = msg.link
        self.key = msg.id if msg.link == "serial" else msg.base_id
        self.struct = struct.Struct("<" + "".join(_fmt(f) for f in msg.fields))
        self.size = self.struct.size
        self.unpack_from = self.struct.unpack_from
        #: ``frame(body) -> Decoded`` for a COBS-decoded serial frame whose CRC was checked
        self.frame: Callable[[bytes], Decoded] | None
        self.encode, self.build, self.frame = _generate(cls, msg, ms, self.struct)


def _fmt(f: FieldSpec) -> str:
    if f.ftype.is_str:
        return f"{f.ftype.count}s"
    return _STRUCT_CODES[f.ftype.base] * f.ftype.count


def _inverse(scale: float) -> float | None:
    inv = 1.0 / scale
    return float(round(inv)) if abs(inv - round(inv)) < 1e-9 * inv else None


class _FlagTable(dict):
    """raw int -> IntFlag member, built on first use; refuses undefined bits."""

    def __init__(self, flag_cls: type, mask: int) -> None:
        super().__init__()
        self.flag_cls = flag_cls
        self.mask = mask

    def __missing__(self, raw: int) -> Any:
        if raw & ~self.mask or raw < 0:
            raise _InvalidError(raw)
        value = self[raw] = self.flag_cls(raw)
        return value


def _full_flag_table(flag_cls: type, mask: int) -> dict[int, Any]:
    """Every allowed raw -> IntFlag member, as a plain dict (its lookup is specialised; a dict subclass's is not)."""
    bits = [1 << i for i in range(mask.bit_length()) if mask >> i & 1]
    raws = [0]
    for b in bits:
        raws += [r | b for r in raws]
    return {r: flag_cls(r) for r in raws}


def _decode_str(raw: bytes) -> str:
    text = raw.rstrip(b"\x00")
    if b"\x00" in text:
        raise _InvalidError("bytes after the string terminator")
    return text.decode("utf-8", "replace")


def _generate(cls: type, msg: MessageSpec, ms: m.MessageSet, st: struct.Struct) -> tuple[Callable, Callable, Any]:
    """Source for ``encode(msg) -> payload``, ``build(values) -> msg`` and (serial messages)
    ``frame(body) -> Decoded``, exec'd once.

    ``frame`` is the decoder's hot path for one message id: a single ``Struct.unpack`` of
    the whole body (header, payload, CRC; a wrong body length is a ``struct.error``), the
    header, range, enum and flag checks in one short-circuit expression, then the message
    and its :class:`Decoded` built through mutable twins (see below), all in one call.
    """
    env: dict[str, Any] = {
        "_pack": st.pack,
        "_cls": cls,
        "_twin": type(f"_{cls.__name__}Builder", (), {"__slots__": cls.__slots__}),
        "_InvalidError": _InvalidError,
        "_str": _decode_str,
        "_from_bytes": int.from_bytes,
        "_Decoded": Decoded,
        "_dtwin": _DecodedTwin,
    }
    enc = ["def encode(msg):"]
    enc_checks: list[str] = []
    pack_args: list[str] = []
    dec_names: list[str] = []
    dec_pre: list[str] = []
    dec_checks: list[str] = []
    dec_sets: list[str] = []
    # frame(): its own struct codes and values (flags through a plain dict)
    frm_codes: list[str] = []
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
            value_items = [f"_str({raw_items[0]})"]
            frm_codes.append(_fmt(f))
            frm_values = value_items
        elif ft.is_float:
            pack_args.extend(items)
            for x in items:
                enc_checks.append(f"{-F32_MAX!r} <= {x} <= {F32_MAX!r}")
            for r in raw_items:
                dec_checks.append(f"{-F32_MAX!r} <= {r} <= {F32_MAX!r}")
                frm_checks.append(f"{-F32_MAX!r} <= {r} <= {F32_MAX!r}")
            value_items = raw_items
            frm_codes.append(_fmt(f))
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
                    inv = _inverse(f.scale)
                    packed = f"round({x} * {inv!r})" if inv else f"round({x} / {f.scale!r})"
                    # int / int is one C call (float(r) / inv would try int's nb_true_divide first)
                    # and the same correctly rounded double while both are below 2**53
                    exact = inv and max(-lo, hi) < 2**53 and inv < 2**53
                    value = f"{r} / {int(inv)}" if exact else f"{r} / {inv!r}" if inv else f"{r} * {f.scale!r}"
                else:
                    packed = x
                    value = r
                    if f.enum:
                        env[f"_ok_{f.enum}"] = frozenset(ms.spec.enums[f.enum].values.values())
                        env[f"_E_{f.enum}"] = {int(e): e for e in ms.enums[f.enum]}
                        enc_checks.append(f"{x} in _ok_{f.enum}")
                        value = f"_E_{f.enum}[{r}]"
                    elif f.flags:
                        mask = ms.spec.flags[f.flags].mask
                        env[f"_F_{f.flags}"] = _FlagTable(ms.flags[f.flags], mask)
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
                value_items.append(value)
                frm_codes.append(_STRUCT_CODES[ft.base])
                if (lo, hi) != (tlo, thi):
                    frm_checks.append(f"{lo} <= {r} <= {hi}")
                if f.flags and (mask := ms.spec.flags[f.flags].mask).bit_count() <= 12:
                    env[f"_FF_{f.flags}"] = _full_flag_table(ms.flags[f.flags], mask)
                    value = f"_FF_{f.flags}[{r}]"
                frm_values.append(value)
        if ft.is_array:  # a tuple display of locals is cheaper than slicing v
            dec_sets.append(f"    o.{f.name} = ({', '.join(value_items)},)")
            frm_sets.append(f"    o.{f.name} = ({', '.join(frm_values)},)")
        else:
            dec_sets.append(f"    o.{f.name} = {value_items[0]}")
            frm_sets.append(f"    o.{f.name} = {frm_values[0]}")
    if enc_checks:
        enc.append("    if not (" + "\n            and ".join(enc_checks) + "):")
        enc.append("        raise _InvalidError()")
    enc.append(f"    return _pack({', '.join(pack_args)})")
    # Build through a mutable twin with the same slots, then swap the class: a plain
    # attribute store is about a tenth of the cost of the frozen class's object.__setattr__.
    make = ["    o = _twin()", *dec_sets, "    o.__class__ = _cls"]
    dec = ["def build(v):"]
    if dec_names:
        dec.append(f"    {', '.join(dec_names)}, = v")
    dec.extend(dec_pre)
    if dec_checks:
        dec.append("    if not (" + "\n            and ".join(dec_checks) + "):")
        dec.append("        raise _InvalidError()")
    dec.extend(make)
    dec.append("    return o")
    source = "\n".join(enc) + "\n\n" + "\n".join(dec) + "\n"
    if msg.link == "serial":
        # HELLO keeps its layout across protocol versions, so any version is delivered
        header = [] if msg.name == "HELLO" else [f"h_ver == {ms.protocol_version}"]
        header.append(f"h_len == {st.size}")
        # the id byte and the CRC (both checked already) as pad bytes: no int objects for them
        env["_unpack_frame"] = struct.Struct("<BHxB" + "".join(frm_codes) + "4x").unpack
        frm = [
            "def frame(body):",
            f"    h_ver, h_seq, h_len, {''.join(n + ', ' for n in dec_names)}= _unpack_frame(body)",
        ]
        frm.extend(dec_pre)
        frm.append("    if not (" + "\n            and ".join(header + frm_checks) + "):")
        frm.append("        raise _InvalidError()")
        frm += ["    o = _twin()", *frm_sets, "    o.__class__ = _cls"]
        frm += ["    d = _dtwin()", "    d.msg = o", "    d.seq = h_seq", "    d.__class__ = _Decoded", "    return d"]
        source += "\n\n" + "\n".join(frm) + "\n"
    code = compile(source, f"<tunnelbot codec {msg.name}>", "exec")
    exec(code, env)  # noqa: S102 - source generated from the validated spec above
    return env["encode"], env["build"], env.get("frame")


def _wire_table(ms: m.MessageSet) -> dict[type, Wire]:
    return {cls: Wire(cls, cls.SPEC, ms) for cls in ms.messages}


_WIRES: dict[type, Wire] = _wire_table(m.DEFAULT)
_SETS: dict[int, m.MessageSet] = {id(m.DEFAULT): m.DEFAULT}


def wire(cls_or_msg: Any) -> Wire:
    """The compiled wire form of a message class (or instance); registers other specs' sets lazily."""
    cls = cls_or_msg if isinstance(cls_or_msg, type) else type(cls_or_msg)
    try:
        return _WIRES[cls]
    except KeyError:
        pass
    spec = getattr(cls, "SPEC", None)
    if not isinstance(spec, MessageSpec):
        raise EncodeError(f"{cls.__name__} is not a protocol message (expected one of tunnelbot messages' classes)")
    raise EncodeError(f"{cls.__name__}: message class from an unregistered spec; build its codec with register()")


def register(ms: m.MessageSet) -> None:
    """Compile the codec for a :class:`MessageSet` built from another spec (tests, tools)."""
    if id(ms) not in _SETS:
        _SETS[id(ms)] = ms
        _WIRES.update(_wire_table(ms))


# --------------------------------------------------------------------- helpers
_F32 = struct.Struct("<f")


def round_f32(x: float) -> float:
    """``x`` as the nearest float32 (what an f32 field gives back after a round trip)."""
    return _F32.unpack(_F32.pack(x))[0]


def raw_to_value(f: FieldSpec, raw: int) -> float | int:
    """A plain numeric field's value in its unit from the integer on the wire (as the decoder computes it)."""
    if f.scale is None:
        return raw
    inv = _inverse(f.scale)
    return raw / inv if inv else raw * f.scale


def value_to_raw(f: FieldSpec, value: float) -> int:
    """The integer on the wire for a plain numeric field's value (as the encoder computes it)."""
    if f.scale is None:
        return int(value)
    inv = _inverse(f.scale)
    return round(value * inv) if inv else round(value / f.scale)


# --------------------------------------------------------------------- encode
def _explain(w: Wire, msg: Any) -> str:
    """The first field of ``msg`` the spec refuses, as 'MSG.field[i]: value unit outside [lo, hi]'."""
    ms = next(s for s in _SETS.values() if w.cls in s.messages)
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


def encode_payload(msg: Any) -> bytes:
    """The message's payload bytes (no framing); EncodeError names the offending field."""
    w = wire(msg)
    try:
        return w.encode(msg)
    except Exception as err:
        problem = _explain(w, msg) or f"{w.name}: cannot encode ({err})"
        raise EncodeError(problem) from None


def encode_frame(msg: Any, seq: int, *, spec_hash: int | None = None) -> bytes:
    """One complete serial frame for ``msg``: ``0x00 + COBS(header + payload + CRC) + 0x00``.

    ``spec_hash`` seeds the CRC (default: the hash of the spec ``msg``'s class was built
    from); HELLO is always seeded with 0.
    """
    w = wire(msg)
    if w.link != "serial":
        raise EncodeError(f"{w.name} is a CAN message; use can_encode(msg, slave_id)")
    if not 0 <= seq <= 0xFFFF or isinstance(seq, bool):
        raise EncodeError(f"{w.name}: sequence number {seq!r} outside [0, 65535]")
    try:
        payload = w.encode(msg)
    except Exception as err:
        problem = _explain(w, msg) or f"{w.name}: cannot encode ({err})"
        raise EncodeError(problem) from None
    ms = _set_of(w)
    body = _HEADER.pack(ms.protocol_version, seq, w.key, len(payload)) + payload
    if w.key == _HELLO_ID:
        seed = 0
    else:
        seed = ms.spec_hash if spec_hash is None else spec_hash
    return b"\x00" + _cobs_encode(body + _crc(body, seed).to_bytes(4, "little")) + b"\x00"


def _set_of(w: Wire) -> m.MessageSet:
    for s in _SETS.values():
        if w.cls in s.by_name.values():
            return s
    raise EncodeError(f"{w.name}: message class from an unregistered spec")


_HELLO_ID: int = m.DEFAULT.by_name["HELLO"].MSG_ID


def decode_payload(cls: type, payload: bytes) -> Any:
    """A message from its payload bytes (no framing); DecodeError on a bad length or value."""
    w = wire(cls)
    if len(payload) != w.size:
        raise DecodeError(f"{w.name}: payload of {len(payload)} bytes, expected {w.size}")
    return _build_or_raise(w, payload)


def _build_or_raise(w: Wire, payload: bytes) -> Any:
    values = w.unpack_from(payload)
    try:
        return w.build(values)
    except (ValueError, KeyError, UnicodeError):
        raise DecodeError(_explain_raw(w, values)) from None


def _explain_raw(w: Wire, values: tuple) -> str:
    return _first_bad(w, values)[1]


def _first_bad(w: Wire, values: tuple) -> tuple[str | None, str]:
    """(field name, 'MSG.field[i]: what is wrong') of the first raw value the spec refuses."""
    ms = _set_of(w)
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


# --------------------------------------------------------------------- streaming decoder
@dataclass(slots=True)
class DecoderStats:
    """What the decoder saw. Every dropped frame is counted under exactly one reason."""

    frames: int = 0  # accepted
    bytes: int = 0  # fed
    crc_errors: int = 0  # CRC mismatch (corruption, or a peer built from another spec)
    oversize: int = 0  # longer than max_frame before its delimiter
    bad_length: int = 0  # too short for a header, or len byte / payload size disagree
    unknown_id: int = 0  # CRC fine but the message id is not in the spec
    bad_value: int = 0  # CRC fine but a value the spec does not allow (range, enum, flags)
    cobs_errors: int = 0  # not valid COBS
    bad_version: int = 0  # CRC fine, but another protocol version (HELLO is still delivered)
    seq_gaps: int = 0  # times the sequence number jumped
    lost_frames: int = 0  # frames missing by the sequence numbers (sum of forward gaps)

    @property
    def dropped(self) -> int:
        return (
            self.crc_errors
            + self.oversize
            + self.bad_length
            + self.unknown_id
            + self.bad_value
            + self.cobs_errors
            + self.bad_version
        )


class FrameDecoder:
    """Streaming serial decoder: feed bytes in any chunks, get typed messages.

    Never raises on line data: every broken frame is counted in :attr:`stats` and the
    decoder resynchronises at the next 0x00. Sequence numbers are tracked across all
    messages of the peer (HELLO restarts the tracking: a board sends it after a reset).

    With ``rejects=True`` (the board's side) a frame whose CRC is good but whose content the
    spec refuses (unknown id, wrong length, another protocol version, a bad value) is also
    returned, in stream order, as a :class:`Rejected` carrying its seq and id, so the board
    can answer it with NACK instead of leaving the PC to time out. It is counted as before.
    """

    def __init__(
        self,
        spec_hash: int | None = None,
        *,
        max_frame: int | None = None,
        messages: m.MessageSet | None = None,
        rejects: bool = False,
    ) -> None:
        ms = messages or m.DEFAULT
        register(ms)
        self.messages = ms
        self._spec_hash = ms.spec_hash if spec_hash is None else spec_hash
        self._rejects = rejects
        #: longest COBS-encoded frame accepted (delimiter excluded): the spec's max_payload
        self.max_frame = max_encoded_size(ms.spec.serial.max_payload) - 2 if max_frame is None else max_frame
        self.stats = DecoderStats()
        self._table = {mid: (_WIRES[c].size, _WIRES[c].unpack_from, _WIRES[c].build) for mid, c in ms.by_id.items()}
        self._hello = ms.by_name["HELLO"].MSG_ID
        self._version = ms.protocol_version
        # the hot path: every serial message but HELLO (HELLO's CRC is seeded with 0; _slow takes it)
        self._fast = {mid: _WIRES[c].frame for mid, c in ms.by_id.items() if mid != self._hello}
        self._hello_frame = _WIRES[ms.by_id[self._hello]].frame
        self._buf = b""
        self._skipping = False
        self._expect: int | None = None
        self._ctx = (self._fast, self._spec_hash)

    @property
    def spec_hash(self) -> int:
        """The CRC seed frames other than HELLO must carry (the local spec hash)."""
        return self._spec_hash

    @spec_hash.setter
    def spec_hash(self, value: int) -> None:
        self._spec_hash = value
        self._ctx = (self._fast, value)

    def _runaway(self, parts: list[bytes], tail: bytes) -> bytes:
        """Drop a frame longer than max_frame (counted once), however many feeds it spans."""
        if self._skipping and parts:
            parts[0] = b""  # the rest of the oversize frame, already counted
            self._skipping = False
        if len(tail) > self.max_frame:
            if not self._skipping:
                self.stats.oversize += 1
                self._skipping = True
            return b""
        return tail

    def _reject(self, part: bytes) -> Rejected | None:
        """Count why a frame was dropped (the slow path; never raises); a Rejected when its CRC is good."""
        stats = self.stats
        if len(part) > self.max_frame:
            stats.oversize += 1
            return None
        try:
            body = _cobs_decode(part)
        except Exception:
            stats.cobs_errors += 1
            return None
        n = len(body)
        if n < HEADER_SIZE + CRC_SIZE:
            stats.bad_length += 1
            return None
        mid = body[3]
        if _crc(body, 0 if mid == self._hello else self._spec_hash) != CRC_RESIDUE:
            stats.crc_errors += 1
            return None
        seq = body[1] | body[2] << 8
        entry = self._table.get(mid)
        field: str | None = None
        if entry is None:
            stats.unknown_id += 1
            reason, detail = "unknown_id", f"message id {mid:#04x} is not in the spec"
        elif body[4] != n - HEADER_SIZE - CRC_SIZE or entry[0] != body[4]:
            stats.bad_length += 1
            reason = "bad_length"
            size = n - HEADER_SIZE - CRC_SIZE
            detail = f"message id {mid:#04x}: {size} payload bytes (len byte {body[4]}), expected {entry[0]}"
        elif body[0] != self._version and mid != self._hello:
            stats.bad_version += 1
            reason, detail = "bad_version", f"header version {body[0]}, expected {self._version}"
        else:
            stats.bad_value += 1
            reason = "bad_value"
            w = _WIRES[self.messages.by_id[mid]]
            field, detail = _first_bad(w, w.unpack_from(body, HEADER_SIZE))
        if not self._rejects:
            return None
        return Rejected(seq=seq, msg_id=mid, reason=reason, field=field, detail=detail)

    def reset(self) -> None:
        """Forget any partial frame and the sequence tracking (stats are kept)."""
        self._buf = b""
        self._skipping = False
        self._expect = None

    def _slow(self, part: bytes) -> Decoded | Rejected | None:
        """A part the fast path refused: a HELLO (CRC seeded with 0), or counted (and reported or dropped)."""
        try:
            body = _cobs_decode(part)
            if body[3] == self._hello and _crc(body, 0) == CRC_RESIDUE:
                return self._hello_frame(body)
        except Exception:  # noqa: S110 - _reject below classifies and counts it
            pass
        return self._reject(part)

    def feed(self, data: bytes) -> list[Decoded | Rejected]:
        """Decode every frame completed by ``data`` (Rejected items only with ``rejects=True``)."""
        stats = self.stats
        stats.bytes += len(data)
        if self._buf:
            data = self._buf + data
        parts = data.split(b"\x00")
        tail = parts.pop()
        if self._skipping or len(tail) > self.max_frame:
            tail = self._runaway(parts, tail)
        self._buf = tail
        out: list[Decoded | Rejected] = []
        if not parts:
            return out
        fast, seed = self._ctx
        expect = self._expect
        rejected = 0
        for part in parts:
            if not part:
                continue
            # Fast path: C COBS, C CRC-32C, then the message id's generated frame(), which
            # unpacks, checks and builds in one call. Anything it refuses (and HELLO) goes
            # to _slow, off the hot path, which delivers a HELLO or counts why it dropped.
            try:
                body = _cobs_decode(part)
                if _crc(body, seed) != CRC_RESIDUE:
                    raise _RejectError
                d = fast[body[3]](body)
            except Exception:
                d = self._slow(part)
                if d is None:
                    continue
                if d.__class__ is Rejected:
                    out.append(d)  # type: ignore[arg-type]
                    rejected += 1
                    continue
                expect = None  # a HELLO: the board (re)started, its sequence starts afresh
            seq = d.seq
            if seq != expect and expect is not None:
                stats.seq_gaps += 1
                gap = (seq - expect) & 0xFFFF
                if gap < 0x8000:
                    stats.lost_frames += gap
            expect = (seq + 1) & 0xFFFF
            out.append(d)
        self._expect = expect
        stats.frames += len(out) - rejected
        return out


def check_hello(hello: Any, *, local_hash: int | None = None, local_version: int | None = None) -> None:
    """Refuse a peer built from another spec or protocol version, saying which."""
    local_hash = m.SPEC_HASH if local_hash is None else local_hash
    local_version = m.PROTOCOL_VERSION if local_version is None else local_version
    if hello.protocol_version != local_version:
        raise VersionMismatchError(
            f"protocol version mismatch: PC {local_version}, board {hello.protocol_version}",
            pc=local_version,
            board=hello.protocol_version,
        )
    if hello.spec_hash != local_hash:
        raise SpecMismatchError(
            f"spec mismatch: PC {local_hash:08x}, board {hello.spec_hash:08x}", pc=local_hash, board=hello.spec_hash
        )


# --------------------------------------------------------------------- CAN
_CAN_BY_BASE: dict[int, Wire] = {base: _WIRES[c] for base, c in m.CAN_MESSAGES_BY_BASE.items()}
_SLAVE_IDS = frozenset(m.SPEC.can.slave_ids)
_SLAVE_MASK = CAN_ID_SPACING - 1


def can_encode(msg: Any, slave_id: int) -> tuple[int, bytes]:
    """(11-bit arbitration id = BASE_ID + slave_id, data) for a CAN message."""
    w = wire(msg)
    if w.link != "can":
        raise EncodeError(f"{w.name} is a serial message; use encode_frame(msg, seq)")
    if slave_id not in _SLAVE_IDS:
        raise EncodeError(f"{w.name}: slave id {slave_id!r} is not one of the spec's slave ids {sorted(_SLAVE_IDS)}")
    try:
        data = w.encode(msg)
    except Exception as err:
        problem = _explain(w, msg) or f"{w.name}: cannot encode ({err})"
        raise EncodeError(problem) from None
    return w.key + slave_id, data


def can_decode(arbitration_id: int, data: bytes) -> tuple[int, Any]:
    """(slave_id, msg) for a CAN frame; DecodeError (a ProtocolError) on unknown id, bad length or value."""
    w = _CAN_BY_BASE.get(arbitration_id & ~_SLAVE_MASK)
    slave_id = arbitration_id & _SLAVE_MASK
    if w is None or slave_id not in _SLAVE_IDS:
        raise DecodeError(f"CAN id {arbitration_id:#05x}: not a message of the spec (unknown base id or slave id)")
    if len(data) != w.size:
        raise DecodeError(f"CAN id {arbitration_id:#05x} ({w.name}): {len(data)} data bytes, expected {w.size}")
    values = w.unpack_from(data)
    try:
        return slave_id, w.build(values)
    except (ValueError, KeyError):
        raise DecodeError(f"CAN id {arbitration_id:#05x}: {_explain_raw(w, values)}") from None


class CounterTracker:
    """Rolling 8-bit counters per CAN arbitration id: how many frames were lost or repeated."""

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self.lost = 0
        self.repeated = 0
        self.frames = 0

    def update(self, arbitration_id: int, counter: int) -> int:
        """Frames lost since the previous frame of this id (0 normal, -1 a repeat)."""
        self.frames += 1
        last = self._last.get(arbitration_id)
        self._last[arbitration_id] = counter & 0xFF
        if last is None:
            return 0
        if counter == last:
            self.repeated += 1
            return -1
        gap = (counter - last - 1) & 0xFF
        self.lost += gap
        return gap

    def reset(self, arbitration_id: int | None = None) -> None:
        """Forget one id's counter (a slave rebooted) or all of them."""
        if arbitration_id is None:
            self._last.clear()
        else:
            self._last.pop(arbitration_id, None)
