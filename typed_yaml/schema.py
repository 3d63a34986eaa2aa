"""Plain data (as YAML gives it) -> frozen dataclasses, checked against each field's type and constraints.

A field's constraints are its ``dataclasses.field(metadata=...)`` entries, named by
:data:`CONSTRAINTS`; :func:`param` writes them with keyword arguments, so a misspelled one
fails when the module is imported. Modules that may import nothing of ours (``recon``)
write the same dict by hand; a key the loader does not know there (``"gee"``), bounds on a
field that holds no number, a length on one that has none, or a default outside its own
bounds raise :class:`SchemaDefinitionError` the first time the class is loaded (and
tests/test_typed_yaml.py checks every dataclass of the package, so CI sees it first).

A dataclass may define ``validate(self, fail)`` for cross-field checks; ``fail(key,
expected, found)`` raises the same one-line error for a key below the dataclass.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import functools
import math
import os
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, Literal, NoReturn, TypeVar, get_args, get_origin, get_type_hints

from .errors import SchemaDefinitionError, SchemaError
from .reader import MAX_BYTES, key_text, read_yaml

T = TypeVar("T")

__all__ = [
    "CONSTRAINTS",
    "FailFn",
    "check_definition",
    "from_mapping",
    "load_yaml",
    "param",
    "to_mapping",
]

#: ``fail(key, expected, found)`` as a dataclass's ``validate`` receives it.
FailFn = Callable[[str, str, str], NoReturn]

#: The metadata keys the loader reads, and what each must hold.
CONSTRAINTS: dict[str, str] = {
    "unit": "a string (SI unit shown in messages)",
    "doc": "a string",
    "ge": "a number (value >= it)",
    "le": "a number (value <= it)",
    "gt": "a number (value > it)",
    "lt": "a number (value < it)",
    "min_len": "a non-negative integer (shortest string or list)",
    "max_len": "a non-negative integer (longest string or list)",
}
_BOUNDS = ("ge", "le", "gt", "lt")
_LENGTHS = ("min_len", "max_len")


def param(
    *,
    default: Any = dataclasses.MISSING,
    default_factory: Any = dataclasses.MISSING,
    unit: str | None = None,
    ge: float | None = None,
    le: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    min_len: int | None = None,
    max_len: int | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with the constraints the loader enforces (keyword-only: a typo is a TypeError)."""
    meta = {
        "unit": unit,
        "ge": ge,
        "le": le,
        "gt": gt,
        "lt": lt,
        "min_len": min_len,
        "max_len": max_len,
        "doc": doc,
    }
    if default is not dataclasses.MISSING:
        return dataclasses.field(default=default, metadata=meta)
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(metadata=meta)


def _leaf_types(tp: Any) -> list[Any]:
    """Every type a value of ``tp`` may hold at a leaf (through unions, tuples and dict values)."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return [leaf for arg in get_args(tp) for leaf in _leaf_types(arg)]
    if origin is tuple:
        return [leaf for arg in get_args(tp) if arg is not Ellipsis for leaf in _leaf_types(arg)]
    if origin is dict:
        return _leaf_types(get_args(tp)[1])
    return [tp]


def _has_length(tp: Any) -> bool:
    """Whether the loader checks a length on ``tp`` (strings and variable-length lists)."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_has_length(arg) for arg in get_args(tp))
    if origin is dict:
        return _has_length(get_args(tp)[1])
    variadic = origin is tuple and len(get_args(tp)) == 2 and get_args(tp)[1] is Ellipsis
    return tp is str or tp is Any or variadic or (origin is tuple and any(_has_length(a) for a in get_args(tp)))


def _check_field(cls: type, f: dataclasses.Field, tp: Any) -> None:
    where = f"{cls.__module__}.{cls.__qualname__}.{f.name}"

    def bad(problem: str) -> NoReturn:
        raise SchemaDefinitionError(f"{where}: {problem}")

    for key, value in f.metadata.items():
        if key not in CONSTRAINTS:
            close = difflib.get_close_matches(str(key), list(CONSTRAINTS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            bad(f"unknown constraint {key!r} in the field's metadata{hint}; the loader reads {', '.join(CONSTRAINTS)}")
        if value is None:
            continue
        if key in _BOUNDS:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value)
        elif key in _LENGTHS:
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
        else:
            ok = isinstance(value, str)
        if not ok:
            bad(f"constraint {key!r} must be {CONSTRAINTS[key]}, not {value!r}")
    meta = f.metadata
    if any(meta.get(k) is not None for k in _BOUNDS):
        if not any(leaf in (int, float, Any) for leaf in _leaf_types(tp)):
            bad(f"bounds on a field of type {tp!r}, which holds no number")
        low = max((meta[k] for k in ("ge", "gt") if meta.get(k) is not None), default=-math.inf)
        high = min((meta[k] for k in ("le", "lt") if meta.get(k) is not None), default=math.inf)
        if low > high:
            bad(f"bounds no value can meet (lower {low:g} above upper {high:g})")
    if any(meta.get(k) is not None for k in _LENGTHS) and not _has_length(tp):
        bad(f"a length constraint on a field of type {tp!r}, which has no length")
    if f.default is not dataclasses.MISSING:
        default = f.default
    elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        default = f.default_factory()  # type: ignore[misc]
    else:
        return
    try:
        _Loader("<default>").convert(tp, to_mapping(default), f.name, meta)
    except SchemaError as err:
        bad(f"the default {default!r} does not meet the field's own constraints: {err}")


@functools.cache
def check_definition(cls: type) -> None:
    """Raise :class:`SchemaDefinitionError` if a field of dataclass ``cls`` declares constraints
    the loader cannot honour; nested dataclasses are checked when the loader reaches them."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.init:
            _check_field(cls, f, hints[f.name])


def _describe(value: Any) -> str:
    """A short, readable rendering of a found value."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, (int, float)):
        return f"{type(value).__name__} {value!r}"
    if isinstance(value, str):
        text = value if len(value) <= 40 else value[:37] + "..."
        return f"string {text!r}"
    if isinstance(value, Mapping):
        return f"a mapping with keys {sorted(key_text(k, 20) for k in value)[:6]}"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} item(s)"
    return type(value).__name__


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return "a mapping"
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} item(s)"
    if origin is dict:
        return "a mapping"
    return str(tp)


class _Loader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, expected: str, found: str) -> NoReturn:
        raise SchemaError(self.source, key, expected, found)

    # -- dispatch -------------------------------------------------------------------
    def convert(self, tp: Any, value: Any, key: str, meta: Mapping[str, Any]) -> Any:
        origin = get_origin(tp)
        if origin in (typing.Union, types.UnionType):
            args = get_args(tp)
            if value is None and type(None) in args:
                return None
            inner = [a for a in args if a is not type(None)]
            if len(inner) == 1:
                return self.convert(inner[0], value, key, meta)
            errors = []
            for arg in inner:
                try:
                    return self.convert(arg, value, key, meta)
                except SchemaError as err:
                    errors.append(err.expected)
            self.fail(key, " or ".join(errors), _describe(value))
        if tp is Any:
            return value
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            return self.dataclass(tp, value, key)
        if origin is Literal:
            choices = get_args(tp)
            if value not in choices or isinstance(value, bool) != isinstance(choices[0], bool):
                self.fail(key, _type_name(tp), _describe(value))
            return value
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            for member in tp:
                if value == member.value or value == member.name:
                    return member
            self.fail(key, _type_name(tp), _describe(value))
        if origin is tuple:
            return self.sequence(tp, value, key, meta)
        if origin is dict:
            return self.mapping(tp, value, key, meta)
        if tp is bool:
            if not isinstance(value, bool):
                self.fail(key, "true or false", _describe(value))
            return value
        if tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                self.fail(key, "an integer", _describe(value))
            self.check_bounds(value, key, meta)
            return value
        if tp is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                self.fail(key, _expected_number(meta), _describe(value))
            number = float(value)
            if not math.isfinite(number):
                self.fail(key, "a finite number", _describe(value))
            self.check_bounds(number, key, meta, written=value)
            return number
        if tp is str:
            if not isinstance(value, str):
                self.fail(key, "a string", _describe(value))
            self.check_length(value, key, meta)
            return value
        raise SchemaDefinitionError(f"typed_yaml: unsupported field type {tp!r} at {key}")

    def check_bounds(self, value: float, key: str, meta: Mapping[str, Any], written: Any = None) -> None:
        ge, le, gt, lt = meta.get("ge"), meta.get("le"), meta.get("gt"), meta.get("lt")
        bad = (
            (ge is not None and value < ge)
            or (le is not None and value > le)
            or (gt is not None and value <= gt)
            or (lt is not None and value >= lt)
        )
        if bad:
            self.fail(key, _expected_number(meta), _describe(value if written is None else written))

    def check_length(self, value: Any, key: str, meta: Mapping[str, Any]) -> None:
        lo, hi = meta.get("min_len"), meta.get("max_len")
        if (lo is not None and len(value) < lo) or (hi is not None and len(value) > hi):
            if lo == hi:
                want = f"exactly {lo} item(s)"
            else:
                want = f"between {lo or 0} and {hi if hi is not None else 'any number of'} item(s)"
            self.fail(key, want, f"{len(value)}")

    def sequence(self, tp: Any, value: Any, key: str, meta: Mapping[str, Any]) -> tuple:
        if not isinstance(value, (list, tuple)):
            self.fail(key, _type_name(tp), _describe(value))
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            self.check_length(value, key, meta)
            item_meta = {k: v for k, v in meta.items() if k not in ("min_len", "max_len")}
            return tuple(self.convert(args[0], item, f"{key}[{i}]", item_meta) for i, item in enumerate(value))
        if len(value) != len(args):
            self.fail(key, f"a list of exactly {len(args)} item(s)", f"{len(value)} item(s)")
        return tuple(
            self.convert(arg, item, f"{key}[{i}]", meta) for i, (arg, item) in enumerate(zip(args, value, strict=True))
        )

    def mapping(self, tp: Any, value: Any, key: str, meta: Mapping[str, Any]) -> dict:
        if not isinstance(value, Mapping):
            self.fail(key, "a mapping", _describe(value))
        key_tp, val_tp = get_args(tp)
        out = {}
        for k, v in value.items():
            sub = f"{key}.{key_text(k)}" if key else key_text(k)
            out[self.convert(key_tp, k, sub, {})] = self.convert(val_tp, v, sub, meta)
        return out

    def dataclass(self, cls: type[T], value: Any, key: str) -> T:
        if not isinstance(value, Mapping):
            self.fail(key or "(top level)", "a mapping", _describe(value))
        check_definition(cls)
        hints = get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        for name in value:
            if name not in fields:
                sub = f"{key}.{key_text(name)}" if key else key_text(name)
                close = difflib.get_close_matches(key_text(name), list(fields), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                self.fail(sub, "one of the keys " + ", ".join(fields) + hint, "an unknown key")
        kwargs = {}
        for name, f in fields.items():
            sub = f"{key}.{name}" if key else name
            if name not in value:
                if (
                    f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING  # type: ignore[misc]
                ):
                    self.fail(sub, f"{_type_name(hints[name])} (required)", "nothing: the key is missing")
                continue
            kwargs[name] = self.convert(hints[name], value[name], sub, f.metadata)
        try:
            obj = cls(**kwargs)
        except SchemaError:
            raise
        except (TypeError, ValueError) as err:
            self.fail(key or "(top level)", "a consistent set of values", str(err))
        validate = getattr(obj, "validate", None)
        if callable(validate):
            validate(lambda k, expected, found: self.fail(f"{key}.{k}" if key else k, expected, found))
        return obj


def _expected_number(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("ge") is not None:
        parts.append(f">= {meta['ge']:g}")
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']:g}")
    if meta.get("le") is not None:
        parts.append(f"<= {meta['le']:g}")
    if meta.get("lt") is not None:
        parts.append(f"< {meta['lt']:g}")
    text = "a number" + (" " + " and ".join(parts) if parts else "")
    if meta.get("unit"):
        text += f" ({meta['unit']})"
    return text


def from_mapping(cls: type[T], data: Any, *, source: str = "<data>", key: str = "") -> T:
    """Build and validate ``cls`` from plain data (as YAML or JSON would give)."""
    return _Loader(source).dataclass(cls, data, key)


def load_yaml(cls: type[T], path: str | os.PathLike[str], *, max_bytes: int = MAX_BYTES) -> T:
    """Read ``path`` (bounded: see :mod:`.reader`) and validate it into ``cls``."""
    return from_mapping(cls, read_yaml(path, max_bytes=max_bytes), source=str(path))


def to_mapping(obj: Any) -> Any:
    """Plain data (lists, dicts, scalars) for a loaded object; the inverse of ``from_mapping``."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, (list, tuple)):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_mapping(v) for k, v in obj.items()}
    return obj
