"""Reading a YAML file a user wrote, with bounds, so any file at all gives data or one SchemaError.

Bounds. A file is read only if it is a regular file (never a FIFO, a device, a directory or a
socket: those block, never end, or are not YAML) of at most :data:`MAX_BYTES`; nesting
deeper than :data:`MAX_DEPTH`, more than :data:`MAX_NODES` values (counting each use of an
alias, so a "billion laughs" file is refused before it is expanded) and numbers longer than
:data:`MAX_NUMBER_CHARS` are refused with the key where they occur. Without them a 12 MB
file took a minute and 1.4 GB before its first wrong key was found, deep nesting hit
Python's recursion limit, and a 5,000-digit integer Python's integer-conversion limit.

Scalars follow the YAML 1.2 core schema (the one a person reading the file assumes), not
PyYAML's YAML 1.1 rules:

* numbers are read as written: ``6.5e1``, ``1e-3``, ``.5``, ``+1.0``, ``1.`` are floats
  (YAML 1.1 wants a dot and a signed exponent, so ``6.5e1`` was the string "6.5e1");
  ``010`` is ten (not octal eight), ``1:30`` a string (not sexagesimal ninety);
  ``0x1F``, ``0o17``, ``0b101`` and Python's digit separators ``1_000_000`` are integers;
  ``.inf`` and ``.nan`` are floats (a schema then refuses them where it wants a finite number);
* only ``true``/``false`` (any case of those two) are booleans: ``yes``, ``no``, ``on``,
  ``off``, ``y``, ``n`` stay strings, so ``name: no`` is the name "no" and ``inverted: yes``
  is refused by the schema (it expects true or false) instead of silently becoming true;
* dates stay strings, and the tags that build other Python types (``!!binary``,
  ``!!timestamp``, ``!!set``, ``!!omap``, ``!!pairs``, ``!!python/...``) are refused.

Merge keys (``<<: *defaults``) work, and a key given beside a merge overrides the merged one;
the same key written twice in one mapping is an error (PyYAML keeps the last silently).
"""

from __future__ import annotations

import os
import re
import stat
import typing
from typing import Any, NoReturn

import yaml
import yaml.emitter
import yaml.representer
import yaml.resolver
import yaml.serializer
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.events import AliasEvent, ScalarEvent
from yaml.nodes import MappingNode, Node, ScalarNode
from yaml.resolver import BaseResolver

from .errors import SchemaError

__all__ = ["MAX_BYTES", "MAX_DEPTH", "MAX_NODES", "MAX_NUMBER_CHARS", "dump_yaml", "parse_yaml", "read_yaml"]

#: Largest file read (bytes): 20x the largest YAML file we ship (the protocol spec, 12 KB).
MAX_BYTES = 256 * 1024
#: Deepest nesting of lists and mappings (the top-level mapping is level 1); our schemas nest 6 deep.
MAX_DEPTH = 32
#: Most values (scalars, lists, mappings) in one file, counting every use of an alias.
MAX_NODES = 200_000
#: Longest number literal: a float needs at most 24 characters to be exact.
MAX_NUMBER_CHARS = 64

_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"
_BOOL_TAG = "tag:yaml.org,2002:bool"
_STR_TAG = "tag:yaml.org,2002:str"
_MERGE_TAG = "tag:yaml.org,2002:merge"
_NULL_TAG = "tag:yaml.org,2002:null"

_DIGITS = r"[0-9](?:_?[0-9])*"
_INT_RE = re.compile(
    rf"[-+]?(?:{_DIGITS}|0[xX][0-9a-fA-F](?:_?[0-9a-fA-F])*|0[oO][0-7](?:_?[0-7])*|0[bB][01](?:_?[01])*)"
)
_FLOAT_RE = re.compile(
    rf"[-+]?(?:(?:{_DIGITS}\.(?:{_DIGITS})?|\.{_DIGITS})(?:[eE][-+]?{_DIGITS})?|{_DIGITS}[eE][-+]?{_DIGITS})"
)
_SPECIAL_FLOATS = {
    **{s + inf: (-1.0 if s == "-" else 1.0) * float("inf") for s in ("", "+", "-") for inf in (".inf", ".Inf", ".INF")},
    **{nan: float("nan") for nan in (".nan", ".NaN", ".NAN")},
}
_BOOLS = {"true": True, "True": True, "TRUE": True, "false": False, "False": False, "FALSE": False}


class _Resolver(BaseResolver):
    """Implicit tags of the YAML 1.2 core schema (plus merge keys), instead of YAML 1.1's."""


_Resolver.add_implicit_resolver(_BOOL_TAG, re.compile("^(?:" + "|".join(_BOOLS) + ")$"), list("tTfF"))
_Resolver.add_implicit_resolver(_INT_TAG, re.compile(rf"^{_INT_RE.pattern}$"), list("-+0123456789"))
_Resolver.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(rf"^(?:{_FLOAT_RE.pattern}|" + "|".join(re.escape(s) for s in _SPECIAL_FLOATS) + ")$"),
    list("-+0123456789."),
)
_Resolver.add_implicit_resolver(_NULL_TAG, re.compile(r"^(?:~|null|Null|NULL|)$"), ["~", "n", "N", ""])
_Resolver.add_implicit_resolver(_MERGE_TAG, re.compile(r"^(?:<<)$"), ["<"])


def _is_int(text: str) -> bool:
    return _INT_RE.fullmatch(text) is not None


def _is_float(text: str) -> bool:
    return text in _SPECIAL_FLOATS or _FLOAT_RE.fullmatch(text) is not None or _is_int(text)


#: The tags a node may carry, and for scalars the form their text must have (checked while
#: composing, where the key path is known, so construction cannot fail on a scalar).
_TAGS: dict[str, typing.Callable[[str], bool] | None] = {
    _STR_TAG: None,
    _INT_TAG: _is_int,
    _FLOAT_TAG: _is_float,
    _BOOL_TAG: _BOOLS.__contains__,
    _NULL_TAG: None,
    _MERGE_TAG: None,
    "tag:yaml.org,2002:seq": None,
    "tag:yaml.org,2002:map": None,
}


class _Constructor(SafeConstructor):
    """SafeConstructor with the core schema's numbers and booleans (forms checked by the composer)."""

    def construct_yaml_int(self, node: ScalarNode) -> int:  # type: ignore[override]
        text = self.construct_scalar(node)
        body = text.lstrip("+-")
        return int(text, 0 if body[:2].lower() in ("0x", "0o", "0b") else 10)

    def construct_yaml_float(self, node: ScalarNode) -> float:  # type: ignore[override]
        text = self.construct_scalar(node)
        if text in _SPECIAL_FLOATS:
            return _SPECIAL_FLOATS[text]
        return float(text) if _FLOAT_RE.fullmatch(text) else float(self.construct_yaml_int(node))  # `!!float 0x10`

    def construct_yaml_bool(self, node: ScalarNode) -> bool:  # type: ignore[override]
        return _BOOLS[self.construct_scalar(node)]


_Constructor.add_constructor(_INT_TAG, _Constructor.construct_yaml_int)
_Constructor.add_constructor(_FLOAT_TAG, _Constructor.construct_yaml_float)
_Constructor.add_constructor(_BOOL_TAG, _Constructor.construct_yaml_bool)


def _tag_text(tag: str) -> str:
    return "!!" + tag.removeprefix("tag:yaml.org,2002:") if tag.startswith("tag:yaml.org,2002:") else tag


def key_text(key: object, limit: int = 60) -> str:
    """A key as a message shows it: a 1 MB key name must not make a 1 MB line."""
    text = str(key)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def key_path(components: list[str]) -> str:
    """``a``, ``.b``, ``[0]`` components as ``a.b[0]``; a long path keeps its start."""
    text = "".join(components[:6])
    text = text[1:] if text.startswith(".") else text
    if len(components) > 6:
        text += f"…({len(components)} levels)"
    return text


class _BoundedComposer(Composer):
    """PyYAML's composer (it builds the node tree from parser events), bounded.

    It is the one recursive step of loading, and the one that knows where it is in the
    file, so the depth, size, number-length and duplicate-key checks live here.
    """

    source: str

    def __init__(self) -> None:
        super().__init__()
        self._path: list[str] = []
        self._depth = 0
        self._nodes = 0
        self._anchored_size: dict[int, int] = {}

    def _fail(self, expected: str, found: str) -> NoReturn:
        raise SchemaError(self.source, key_path(self._path), expected, found)

    def _count(self, n: int, line: int) -> None:
        self._nodes += n
        if self._nodes > MAX_NODES:
            self._fail(f"at most {MAX_NODES:,} values (counting each use of an alias)", f"more by line {line}")

    def compose_node(self, parent: Node | None, index: object) -> Node:
        if isinstance(index, int):
            self._path.append(f"[{index}]")
        elif isinstance(index, ScalarNode):
            self._path.append("." + key_text(index.value))
        elif isinstance(index, Node):
            self._path.append(".?")
        try:
            return self._compose_counted()
        except yaml.MarkedYAMLError as err:
            if not hasattr(err, "key_path"):  # the innermost node's path, before the finally pops it
                err.key_path = key_path(self._path)  # type: ignore[attr-defined]
            raise
        finally:
            if index is not None:
                self._path.pop()

    def _compose_counted(self) -> Node:
        event = self.peek_event()
        line = event.start_mark.line + 1
        if isinstance(event, AliasEvent):
            target = self.anchors.get(event.anchor)
            if target is not None:
                size = self._anchored_size.get(id(target))
                if size is None:
                    self._fail("an alias outside its own anchor", f"*{key_text(event.anchor)} inside it at line {line}")
                self._count(size, line)
            return super().compose_node(None, None)
        self._depth += not isinstance(event, ScalarEvent)  # a level is a list or mapping
        if self._depth > MAX_DEPTH:
            self._fail(
                f"at most {MAX_DEPTH} levels of nesting", f"more at line {line}, column {event.start_mark.column + 1}"
            )
        before = self._nodes
        self._count(1, line)
        node = super().compose_node(None, None)
        self._depth -= not isinstance(event, ScalarEvent)
        if event.anchor is not None:
            self._anchored_size[id(node)] = self._nodes - before
        self._check_tag(node, line)
        if isinstance(node, ScalarNode) and node.tag in (_INT_TAG, _FLOAT_TAG) and len(node.value) > MAX_NUMBER_CHARS:
            self._fail(
                f"a number of at most {MAX_NUMBER_CHARS} characters", f"{len(node.value):,} characters at line {line}"
            )
        if isinstance(node, MappingNode):
            self._refuse_duplicate_keys(node)
        return node

    def _check_tag(self, node: Node, line: int) -> None:
        if node.tag not in _TAGS:
            self._fail(
                "plain YAML values (strings, numbers, true/false, null, lists, mappings)",
                f"a value tagged {_tag_text(node.tag)} at line {line}",
            )
        form = _TAGS[node.tag]
        if isinstance(node, ScalarNode) and form is not None and not form(node.value):
            self._fail(
                f"a value {_tag_text(node.tag)} can hold", f"{_tag_text(node.tag)} {node.value!r} at line {line}"
            )

    def _refuse_duplicate_keys(self, node: MappingNode) -> None:
        seen: dict[object, int] = {}
        for key_node, _value in node.value:
            if not isinstance(key_node, ScalarNode):
                self._path.append(".?")
                self._fail(
                    "a plain key (a string or a number)",
                    f"a list or mapping as a key at line {key_node.start_mark.line + 1}",
                )
            if key_node.tag == _MERGE_TAG:
                continue  # merged keys may be overridden
            key: object = key_node.value
            construct = self.yaml_constructors.get(key_node.tag)  # type: ignore[attr-defined]
            if key_node.tag != _STR_TAG and construct is not None:
                key = (key_node.tag, construct(self, key_node))
            line = key_node.start_mark.line + 1
            if key in seen:
                self._path.append("." + key_text(key_node.value))
                self._fail(
                    "each key once in a mapping",
                    f"a duplicate key {key_node.value!r} at line {line} (first at line {seen[key]})",
                )
            seen[key] = line


if getattr(yaml, "__with_libyaml__", False):
    from yaml.cyaml import CParser as _Parser  # libyaml scans and parses several times faster

    class _Events(_Parser):
        def __init__(self, text: str) -> None:
            _Parser.__init__(self, text)

else:  # pragma: no cover - PyYAML built without libyaml
    from yaml.parser import Parser
    from yaml.reader import Reader
    from yaml.scanner import Scanner

    class _Events(Reader, Scanner, Parser):  # type: ignore[no-redef]
        def __init__(self, text: str) -> None:
            Reader.__init__(self, text)
            Scanner.__init__(self)
            Parser.__init__(self)


class _Loader(_BoundedComposer, _Events, _Constructor, _Resolver):
    """Events from libyaml (or PyYAML), nodes from the bounded composer, core-schema values."""

    def __init__(self, text: str, source: str) -> None:
        _Events.__init__(self, text)
        _BoundedComposer.__init__(self)
        _Constructor.__init__(self)
        _Resolver.__init__(self)
        self.source = source


def _implicit_tag(table: dict, value: str) -> str | None:
    """The tag a resolver table gives a plain scalar (PyYAML's lookup, for a table not our own)."""
    for tag, regexp in table.get(value[:1], []) + table.get(None, []):
        if regexp.match(value):
            return tag
    return None


class _Dumper(yaml.emitter.Emitter, yaml.serializer.Serializer, yaml.representer.SafeRepresenter, _Resolver):
    """SafeDumper that quotes a string either YAML 1.2 or YAML 1.1 would read as something else.

    So ``"6.5e1"`` stays a string for this reader and ``"yes"`` for any YAML 1.1 tool.
    """

    def __init__(self, stream: typing.IO[str], width: int) -> None:
        yaml.emitter.Emitter.__init__(self, stream, width=width)  # non-ASCII escaped: NEL, LS, PS are line breaks
        yaml.serializer.Serializer.__init__(self)
        # sort_keys=False: keep the dataclasses' field order
        yaml.representer.SafeRepresenter.__init__(self, default_flow_style=False, sort_keys=False)
        _Resolver.__init__(self)

    def resolve(self, kind: type, value: Any, implicit: Any) -> str:
        tag = super().resolve(kind, value, implicit)
        if kind is ScalarNode and implicit[0] and tag == _STR_TAG:
            old = _implicit_tag(yaml.resolver.Resolver.yaml_implicit_resolvers, value)
            if old not in (None, _STR_TAG):
                return old  # not str: the serializer quotes it
        return tag


def dump_yaml(data: Any, stream: typing.IO[str], *, width: int = 100) -> None:
    """Write plain data as block YAML that :func:`parse_yaml` (and a YAML 1.1 reader) reads back unchanged."""
    dumper = _Dumper(stream, width=width)
    try:
        dumper.open()
        dumper.represent(data)
        dumper.close()
    finally:
        dumper.dispose()


def parse_yaml(text: str, source: str = "<text>", *, max_bytes: int = MAX_BYTES) -> Any:
    """Parse YAML text with the bounds and scalar rules above; any failure is one SchemaError."""
    if len(text) > max_bytes:
        raise SchemaError(source, "", f"at most {_size(max_bytes)} of YAML", f"{len(text):,} characters")
    loader = _Loader(text, source)
    try:
        data = loader.get_single_data()
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        path = getattr(err, "key_path", "")
        where = f"{path} ({where})" if path and where else path or where
        problem = err.problem or err.context or "a syntax error"
        if "maximum nesting depth" in problem:  # libyaml's own limit, met while it scans ahead
            raise SchemaError(source, where, f"at most {MAX_DEPTH} levels of nesting", "more") from None
        raise SchemaError(source, where, "valid YAML", problem) from None
    except yaml.YAMLError as err:
        raise SchemaError(
            source, "", "valid YAML", str(err).splitlines()[0] if str(err) else "a syntax error"
        ) from None
    finally:
        loader.dispose()
    if data is None:
        raise SchemaError(source, "", "a YAML mapping", "an empty file")
    return data


def _size(n: int) -> str:
    return f"{n // 1024} KiB ({n:,} bytes)" if n % 1024 == 0 else f"{n:,} bytes"


_KINDS = {
    stat.S_IFDIR: "a directory",
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
}


def _require_regular(st: os.stat_result, source: str) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise SchemaError(source, "", "a regular YAML file", _KINDS.get(stat.S_IFMT(st.st_mode), "not a regular file"))


def _os_failure(err: OSError, source: str) -> SchemaError:
    if isinstance(err, (FileNotFoundError, NotADirectoryError)):
        return SchemaError(source, "", "an existing YAML file", "no such file")
    if isinstance(err, PermissionError):
        return SchemaError(source, "", "a readable YAML file", "permission denied")
    return SchemaError(source, "", "a readable YAML file", f"an error reading it ({err.strerror or err})")


def read_text(path: str | os.PathLike[str], *, max_bytes: int = MAX_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``; reads no more than that."""
    source = str(path)
    too_big = f"a YAML file of at most {_size(max_bytes)}"
    try:
        st = os.stat(path)
        _require_regular(st, source)
        if st.st_size > max_bytes:
            raise SchemaError(source, "", too_big, f"{st.st_size:,} bytes")
        # O_NONBLOCK: a FIFO swapped in after the stat must not block the open
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as err:
        raise _os_failure(err, source) from None
    chunks: list[bytes] = []
    total = 0
    try:
        _require_regular(os.fstat(fd), source)
        while chunk := os.read(fd, min(1 << 16, max_bytes + 1 - total)):
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise SchemaError(source, "", too_big, "a larger file")
    except OSError as err:  # /proc/self/mem is a "regular" file whose read fails
        raise _os_failure(err, source) from None
    finally:
        os.close(fd)
    try:
        return b"".join(chunks).decode("utf-8")
    except UnicodeDecodeError as err:
        raise SchemaError(source, "", "UTF-8 text", f"an undecodable byte at offset {err.start}") from None


def read_yaml(path: str | os.PathLike[str], *, max_bytes: int = MAX_BYTES) -> Any:
    """Parse a YAML file, turning every way it can fail into one :class:`SchemaError`."""
    return parse_yaml(read_text(path, max_bytes=max_bytes), str(path), max_bytes=max_bytes)
