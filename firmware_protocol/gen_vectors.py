"""The shared test vectors (``generated/test_vectors.json``) the C, the native framer and clients are checked against.

Every message at its min and max edges and at random values, with the payload's raw tokens as
the C harness prints them, the serial frame or the CAN id and data: what Python encodes is what
the boards' C must encode and decode, byte for byte.
"""

from __future__ import annotations

import random

from . import codec
from . import messages as m
from .spec import F32_MAX, FieldSpec, Spec

__all__ = ["message_from_fields", "payload_tokens", "test_vectors"]


# ============================================================================= test vectors
def payload_tokens(cls: type, payload: bytes) -> list[str]:
    """The raw field values of a payload as the C harness prints them: ints in decimal,
    floats as their IEEE bits in hex, strings as hex bytes up to the NUL ('-' when empty)."""
    tokens: list[str] = []
    offset = 0
    for f in cls.SPEC.fields:
        ft = f.ftype
        if ft.is_str:
            raw = payload[offset : offset + ft.count].split(b"\x00")[0]
            tokens.append(raw.hex() or "-")
            offset += ft.count
            continue
        for _ in range(ft.count):
            chunk = payload[offset : offset + ft.item_size]
            if ft.is_float:
                tokens.append(chunk[::-1].hex())
            else:
                tokens.append(str(int.from_bytes(chunk, "little", signed=ft.base[0] == "i")))
            offset += ft.item_size
    return tokens


def _json_value(v: object) -> object:
    if isinstance(v, tuple):
        return [_json_value(x) for x in v]
    if isinstance(v, int):
        return int(v)
    return v


def _edge_message(cls: type, which: str, ms: m.MessageSet) -> object:
    kwargs = {}
    for f in cls.SPEC.fields:
        ft = f.ftype
        if ft.is_str:
            one: object = "" if which == "min" else ("é" * (ft.count // 2) + "x" * (ft.count % 2))
        elif ft.is_float:
            one = codec.round_f32(-F32_MAX if which == "min" else F32_MAX) if ft.base == "f32" else 0.0
        elif f.enum:
            members = list(ms.enums[f.enum])
            one = members[0] if which == "min" else members[-1]
        elif f.flags:
            one = ms.flags[f.flags](0 if which == "min" else ms.spec.flags[f.flags].mask)
        else:
            lo, hi = f.raw_bounds
            one = codec.raw_to_value(f, lo if which == "min" else hi)
        kwargs[f.name] = tuple([one] * ft.count) if ft.is_array else one
    return cls(**kwargs)


def test_vectors(spec: Spec | None = None, *, seed: int = 1234, per_message: int = 4) -> dict:
    """Deterministic vectors: every message at its min and max edges and at random values."""
    from .fault_injection import random_message

    ms = m.DEFAULT
    rng = random.Random(seed)
    serial, can = [], []
    for cls in ms.messages:
        msgs = [_edge_message(cls, "min", ms), _edge_message(cls, "max", ms)]
        msgs += [random_message(rng, cls) for _ in range(per_message)]
        for k, msg in enumerate(msgs):
            payload = codec.encode_payload(msg)
            entry = {
                "message": cls.NAME,
                "fields": {f.name: _json_value(getattr(msg, f.name)) for f in cls.SPEC.fields},
                "raw": payload_tokens(cls, payload),
            }
            if cls.LINK == "serial":
                seq = (0, 0xFFFF)[k] if k < 2 else rng.randrange(0x10000)
                entry |= {"msg_id": cls.MSG_ID, "seq": seq, "frame": codec.encode_frame(msg, seq).hex()}
                serial.append(entry)
            else:
                slave = spec_slave = rng.choice(ms.spec.can.slave_ids)
                can_id, data = codec.can_encode(msg, spec_slave)
                entry |= {"base_id": cls.BASE_ID, "slave_id": slave, "can_id": can_id, "data": data.hex()}
                can.append(entry)
    return {"spec_hash": f"{ms.spec_hash:08x}", "protocol_version": ms.protocol_version, "serial": serial, "can": can}


def message_from_fields(name: str, fields: dict) -> object:
    """Rebuild a message from a vector's JSON fields."""
    cls = m.MESSAGES_BY_NAME[name]
    ms = m.DEFAULT
    kwargs = {}
    for f in cls.SPEC.fields:
        v = fields[f.name]

        def conv(x: object, f: FieldSpec = f) -> object:
            if f.enum:
                return ms.enums[f.enum](x)
            if f.flags:
                return ms.flags[f.flags](x)
            return x

        kwargs[f.name] = tuple(conv(x) for x in v) if f.ftype.is_array else conv(v)
    return cls(**kwargs)
