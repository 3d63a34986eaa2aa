"""Generate the boards' C, the Python message classes and codecs, the reference, the CAN database and test vectors.

``python -m tunnelbot.firmware_protocol.generate`` rewrites ``generated/``;
``--check`` exits 1 (naming the stale files) when a committed file differs from what the
spec gives, which the test suite also checks.

Each output has its own module: :mod:`.gen_c_header` and :mod:`.gen_c_source` (the C),
:mod:`.gen_python` (``messages.py``, ``codecs.py``), :mod:`.reference` (``protocol.md``),
:mod:`.gen_dbc` and :mod:`.gen_vectors`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from . import messages as m
from .gen_c_header import c_header
from .gen_c_source import c_source
from .gen_dbc import dbc
from .gen_python import codecs_source, messages_source
from .gen_vectors import test_vectors
from .reference import markdown
from .spec import Spec

GENERATED = Path(__file__).with_name("generated")
C_HEADER = "tunnelbot_protocol.h"
C_SOURCE = "tunnelbot_protocol.c"
MARKDOWN = "protocol.md"
DBC = "tunnelbot.dbc"
VECTORS = "test_vectors.json"
PY_MESSAGES = "messages.py"
PY_CODECS = "codecs.py"
#: the generated Python modules (the rest of generated/ is C, docs and data)
PYTHON = (PY_MESSAGES, PY_CODECS)


def outputs(spec: Spec | None = None) -> dict[str, str]:
    """File name -> content for everything in generated/."""
    spec = spec or m.SPEC
    vectors = json.dumps(test_vectors(spec), indent=1, ensure_ascii=False) + "\n"
    builders: dict[str, Callable[[Spec], str]] = {
        C_HEADER: c_header,
        C_SOURCE: c_source,
        MARKDOWN: markdown,
        DBC: dbc,
        PY_MESSAGES: messages_source,
        PY_CODECS: codecs_source,
    }
    files = {name: build(spec) for name, build in builders.items()}
    files[VECTORS] = vectors
    return files


def python_outputs(spec: Spec | None = None) -> dict[str, str]:
    """File name -> content for the generated Python alone (cheap: no test vectors)."""
    spec = spec or m.SPEC
    return {PY_MESSAGES: messages_source(spec), PY_CODECS: codecs_source(spec)}


def stale(directory: Path = GENERATED, files: dict[str, str] | None = None) -> list[str]:
    """Generated files whose committed content differs from what the spec gives (``files``: outputs())."""
    return [
        name
        for name, text in (outputs() if files is None else files).items()
        if not (directory / name).is_file() or (directory / name).read_text(encoding="utf-8") != text
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tunnelbot.firmware_protocol.generate", description=__doc__)
    parser.add_argument("--check", action="store_true", help="only check that generated/ is up to date")
    parser.add_argument("--out", type=Path, default=GENERATED, help="output directory (default: the package's)")
    args = parser.parse_args(argv)
    if args.check:
        bad = stale(args.out)
        if bad:
            print(f"{args.out}: out of date with spec.yaml: {', '.join(bad)} (run without --check)", file=sys.stderr)
            return 1
        print(f"{args.out}: up to date (spec hash {m.SPEC_HASH:08x})")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in outputs().items():
        (args.out / name).write_text(text, encoding="utf-8")
        print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
