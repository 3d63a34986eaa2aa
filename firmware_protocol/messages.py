"""Typed, immutable message classes, generated from ``spec.yaml`` into ``generated/messages.py``.

One frozen, slotted, keyword-only dataclass per message (CamelCase of the spec name) and
one IntEnum / IntFlag per enum / flags table, so the classes cannot drift from the spec
the boards' C is generated from. Values are in the spec's units: scaled fields are floats
(m/s, A, rad, m, s), unscaled integers are ints, arrays are tuples, enum fields decode to
IntEnum members and flags to IntFlag.

Enum members are UPPER_CASE (``ControlMode.VELOCITY``) with the spec's lower-case names as
aliases (``ControlMode.velocity`` is the same member).

The classes of the package's spec are real source (``generated/messages.py``, written by
``python -m tunnelbot.firmware_protocol.generate`` and checked in), so editors and type checkers
see them; this module binds each one's ``SPEC`` once the file's spec hash matches ``spec.yaml``.
A file generated from another spec is not used: the classes are then built from the spec at
import (with a warning), so the generator still runs and the tests say the file is stale.
:func:`build_messages` builds the classes of any other spec the same way (tests, tools).
"""

from __future__ import annotations

import dataclasses
import enum
import warnings
from dataclasses import dataclass
from typing import Any

from .generated import messages as generated
from .generated.messages import *  # noqa: F403 - the classes and enums, as source for editors
from .spec import FieldSpec, MessageSpec, Spec, camel, load_spec

__all__ = [
    "CAN_MESSAGES_BY_BASE",
    "MESSAGES",
    "MESSAGES_BY_ID",
    "MESSAGES_BY_NAME",
    "PROTOCOL_VERSION",
    "SPEC",
    "SPEC_HASH",
    "MessageSet",
    "build_messages",
]


@dataclass(frozen=True, kw_only=True)
class MessageSet:
    """Everything built from one spec: classes, enums, lookup tables.

    The module exposes the set built from the package's ``spec.yaml``; tests build others
    (a modified spec) to show what a spec mismatch does.
    """

    spec: Spec
    spec_hash: int
    protocol_version: int
    enums: dict[str, type[enum.IntEnum]]
    flags: dict[str, type[enum.IntFlag]]
    messages: tuple[type, ...]
    by_name: dict[str, type]
    by_id: dict[int, type]
    can_by_base: dict[int, type]


def _make_enum(name: str, values: dict[str, int], base: type) -> Any:
    members: dict[str, int] = {}
    for key, value in values.items():
        members[key.upper()] = value
    for key, value in values.items():  # lower-case aliases after the canonical names
        if key not in members:
            members[key] = value
    return base(camel(name), members)


def _annotation(f: FieldSpec, enums: dict[str, Any], flags: dict[str, Any]) -> Any:
    ftype = f.ftype
    if f.enum:
        item: Any = enums[f.enum]
    elif f.flags:
        item = flags[f.flags]
    elif ftype.is_str:
        return str
    elif ftype.is_float or f.scale is not None:
        item = float
    else:
        item = int
    return tuple[item, ...] if ftype.is_array else item


def _make_class(msg: MessageSpec, spec: Spec, spec_hash: int, enums: dict, flags: dict) -> type:
    fields = []
    for f in msg.fields:
        meta = {"unit": f.unit, "scale": f.scale, "range": f.range, "type": f.type, "description": f.description}
        kw: dict[str, Any] = {"metadata": meta}
        if msg.name == "HELLO" and f.name == "protocol_version":
            kw["default"] = spec.protocol_version
        elif msg.name == "HELLO" and f.name == "spec_hash":
            kw["default"] = spec_hash
        elif msg.link == "can" and f.name == "counter":
            kw["default"] = 0
        elif msg.name == "ACK" and f.name == "flags":
            kw["default"] = flags[f.flags](0)  # an ACK that changed nothing in the command
        fields.append((f.name, _annotation(f, enums, flags), dataclasses.field(**kw)))
    namespace: dict[str, Any] = {"NAME": msg.name, "LINK": msg.link, "SPEC": msg, "DIRECTION": msg.direction}
    if msg.link == "serial":
        namespace["MSG_ID"] = msg.id
    else:
        namespace["BASE_ID"] = msg.base_id
    cls = dataclasses.make_dataclass(
        msg.class_name,
        fields,
        namespace=namespace,
        frozen=True,
        slots=True,
        kw_only=True,
    )
    cls.__module__ = __name__
    cls.__doc__ = msg.description or msg.name
    cls.__qualname__ = msg.class_name
    return cls


def build_messages(spec: Spec) -> MessageSet:
    """Generate the message classes and enums for ``spec`` (at run time: for a spec other than the package's)."""
    spec_hash = spec.spec_hash
    enums = {name: _make_enum(name, e.values, enum.IntEnum) for name, e in spec.enums.items()}
    flags = {
        name: _make_enum(name, f.bits and {k: 1 << v for k, v in f.bits.items()}, enum.IntFlag)
        for name, f in spec.flags.items()
    }
    classes = tuple(_make_class(msg, spec, spec_hash, enums, flags) for msg in spec.messages)
    return _message_set(spec, enums, flags, classes)


def _message_set(spec: Spec, enums: dict, flags: dict, classes: tuple[type, ...]) -> MessageSet:
    return MessageSet(
        spec=spec,
        spec_hash=spec.spec_hash,
        protocol_version=spec.protocol_version,
        enums=enums,
        flags=flags,
        messages=classes,
        by_name={c.NAME: c for c in classes},
        by_id={c.MSG_ID: c for c in classes if c.LINK == "serial"},
        can_by_base={c.BASE_ID: c for c in classes if c.LINK == "can"},
    )


def _default_set(spec: Spec) -> MessageSet:
    """The checked-in classes when they were generated from ``spec``; else ``spec``'s, built now."""
    if generated.SPEC_HASH == spec.spec_hash:
        for cls in generated.MESSAGES:
            cls.SPEC = spec.message(cls.NAME)
        return _message_set(spec, dict(generated.ENUMS), dict(generated.FLAGS), generated.MESSAGES)
    warnings.warn(
        f"{generated.__file__} is stale (spec hash {generated.SPEC_HASH:08x}, spec.yaml {spec.spec_hash:08x}); "
        "using classes built at import: run python -m tunnelbot.firmware_protocol.generate",
        stacklevel=2,
    )
    built = build_messages(spec)
    for obj in (*built.messages, *built.enums.values(), *built.flags.values()):
        globals()[obj.__name__] = obj
    return built


DEFAULT: MessageSet = _default_set(load_spec())
SPEC: Spec = DEFAULT.spec
PROTOCOL_VERSION: int = DEFAULT.protocol_version
SPEC_HASH: int = DEFAULT.spec_hash
MESSAGES: tuple[type, ...] = DEFAULT.messages
MESSAGES_BY_NAME: dict[str, type] = DEFAULT.by_name
MESSAGES_BY_ID: dict[int, type] = DEFAULT.by_id
CAN_MESSAGES_BY_BASE: dict[int, type] = DEFAULT.can_by_base
#: True when the classes are the checked-in source (the codec then uses the checked-in codecs too)
GENERATED_IS_CURRENT: bool = DEFAULT.messages is generated.MESSAGES
__all__ += generated.__all__


def __getattr__(name: str) -> Any:
    """A clear error for a message or enum the spec does not define (module attributes are dynamic)."""
    raise AttributeError(
        f"tunnelbot.firmware_protocol.messages has no {name!r}; the spec defines "
        + ", ".join(c.__name__ for c in DEFAULT.messages)
    )
