"""Typed, validated YAML → frozen dataclasses.

One mechanism serves every YAML file of the project: the protocol spec, the robot
configuration, the simulator's world and fault files. A wrong key or value fails at load
with the file, the key path, what was expected and what was found — never later as a
``KeyError`` deep inside a driver thread.

Fields declare their constraints with :func:`param` (unit, bounds, choices, length), and
a dataclass may define ``validate(self, fail)`` for cross-field checks; ``fail(key,
expected, found)`` raises the same one-line error for a key below the dataclass.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import os
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, NoReturn, TypeVar, get_args, get_origin, get_type_hints

import yaml

T = TypeVar("T")

__all__ = [
    "SchemaError",
    "from_mapping",
    "load_yaml",
    "param",
    "read_yaml",
    "to_mapping",
]


class SchemaError(ValueError):
    """A YAML file (or mapping) does not match its schema.

    ``str(err)`` is the one line a user sees: ``FILE: KEY: expected X, found Y``.
    """

    def __init__(self, source: str, key: str, expected: str, found: str) -> None:
        self.source = source
        self.key = key
        self.expected = expected
        self.found = found
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: expected {expected}, found {found}")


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
    """A dataclass field with the constraints the loader enforces."""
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
        return f"a mapping with keys {sorted(map(str, value))[:6]}"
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
            self.check_bounds(number, key, meta)
            return number
        if tp is str:
            if not isinstance(value, str):
                self.fail(key, "a string", _describe(value))
            self.check_length(value, key, meta)
            return value
        raise TypeError(f"schema: unsupported field type {tp!r} at {key}")

    def check_bounds(self, value: float, key: str, meta: Mapping[str, Any]) -> None:
        ge, le, gt, lt = meta.get("ge"), meta.get("le"), meta.get("gt"), meta.get("lt")
        bad = (
            (ge is not None and value < ge)
            or (le is not None and value > le)
            or (gt is not None and value <= gt)
            or (lt is not None and value >= lt)
        )
        if bad:
            self.fail(key, _expected_number(meta), _describe(value))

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
            sub = f"{key}.{k}" if key else str(k)
            out[self.convert(key_tp, k, sub, {})] = self.convert(val_tp, v, sub, meta)
        return out

    def dataclass(self, cls: type[T], value: Any, key: str) -> T:
        if not isinstance(value, Mapping):
            self.fail(key or "(top level)", "a mapping", _describe(value))
        hints = get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        for name in value:
            if name not in fields:
                sub = f"{key}.{name}" if key else str(name)
                close = difflib.get_close_matches(str(name), list(fields), n=1)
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


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice (PyYAML silently keeps the last)."""


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    out: dict = {}
    for key_node, value_node in node.value:
        k = loader.construct_object(key_node, deep=deep)
        if k in out:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {k!r} (line {mark.line + 1})", mark)
        out[k] = loader.construct_object(value_node, deep=deep)
    return out


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
    _construct_mapping,  # type: ignore[arg-type]
)


def read_yaml(path: str | os.PathLike[str]) -> Any:
    """Parse a YAML file, turning every way it can fail into one :class:`SchemaError`."""
    p = Path(path)
    source = str(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SchemaError(source, "", "an existing YAML file", "no such file") from None
    except IsADirectoryError:
        raise SchemaError(source, "", "a YAML file", "a directory") from None
    except PermissionError:
        raise SchemaError(source, "", "a readable YAML file", "permission denied") from None
    except UnicodeDecodeError as err:
        raise SchemaError(source, "", "UTF-8 text", f"undecodable byte at offset {err.start}") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - SafeLoader subclass
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "somewhere"
        problem = err.problem or err.context or "a syntax error"
        raise SchemaError(source, where, "valid YAML", problem) from None
    except yaml.YAMLError as err:
        raise SchemaError(source, "", "valid YAML", str(err).splitlines()[0]) from None
    if data is None:
        raise SchemaError(source, "", "a YAML mapping", "an empty file")
    return data


def load_yaml(cls: type[T], path: str | os.PathLike[str]) -> T:
    """Read ``path`` and validate it into ``cls``."""
    return from_mapping(cls, read_yaml(path), source=str(path))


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


FailFn = Callable[[str, str, str], NoReturn]
