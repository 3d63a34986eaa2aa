"""How long and how much memory a config file takes before it is loaded or refused.

Each case is a file a user (or an attacker) could hand ``tunnelbot config check``: the
shipped config, the same padded to just under the size cap, a 12 MB file, 5,000-deep
nesting, a 5,000-digit integer, an alias bomb. "typed_yaml" is
``tunnelbot.robot.config.load_config`` (read with the caps, libyaml's parser, the bounded
composer); "PyYAML SafeLoader" is what the loader did before: read the whole file, then
``yaml.load(text, SafeLoader)``, then the schema (only timed on the files it survives in
reasonable time). Time is the median of ``--repeat`` runs; memory is tracemalloc's peak of
Python allocations in one extra run.

    .venv/bin/python bench/config_limits.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import yaml
from tunnelbot.robot.config import default_config_path, load_config, parse_config
from tunnelbot.typed_yaml import MAX_BYTES, SchemaError


def cases(tmp: Path) -> list[tuple[str, Path, bool]]:
    """(name, file, whether the old loader is timed on it)."""
    text = default_config_path().read_text()
    out = []

    def put(name: str, content: str, old: bool) -> None:
        f = tmp / f"{len(out)}.yaml"
        f.write_text(content)
        out.append((name, f, old))

    put(f"shipped config ({len(text.encode()) / 1024:.1f} KiB)", text, True)
    pad = MAX_BYTES - len(text.encode()) - 64
    row = "  - [1.0, 2.0, 3.0]\n"
    put("config + unknown key, list data up to the cap", text + "extra:\n" + row * (pad // len(row)), True)
    put("config + comments up to the cap", text + ("# " + "x" * 77 + "\n") * (pad // 80), True)
    put("12 MB of comments after the config", text + ("#" * 79 + "\n") * (12 * 1024 * 1024 // 80), False)
    put("nesting 5,000 deep", text.replace("name: tunnelbot-01", "name: " + "[" * 5000 + "]" * 5000), False)
    put(
        "5,000-digit integer",
        text.replace("encoder_ticks_per_rev: 2048", "encoder_ticks_per_rev: " + "9" * 5000),
        False,
    )
    bomb = "".join(f"x{i}: &x{i} [" + ", ".join([f"*x{i - 1}" if i else "1"] * 10) + "]\n" for i in range(9))
    put("alias bomb (10^9 values)", text + bomb, False)
    return out


def new_loader(path: Path) -> str:
    try:
        load_config(path)
        return "loaded"
    except SchemaError as err:
        return "refused: " + (err.key or err.expected)[:40]


def old_loader(path: Path) -> str:
    try:
        data = yaml.load(path.read_text(), Loader=yaml.SafeLoader)
        parse_config(data, str(path))
        return "loaded"
    except (SchemaError, yaml.YAMLError) as err:
        return "refused: " + str(err).split(": ", 2)[-1][:40]


def measure(fn: Callable[[Path], str], path: Path, repeat: int) -> tuple[float, float, str]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        outcome = fn(path)
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return statistics.median(times) * 1e3, peak / 2**20, outcome


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    load_config()  # warm imports
    print(f"\n## Config files under the caps (size cap {MAX_BYTES // 1024} KiB; median of {args.repeat} runs)\n")
    print("| case | typed_yaml ms | peak MiB | outcome | PyYAML SafeLoader ms | peak MiB |")
    print("| --- | ---: | ---: | --- | ---: | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for name, path, time_old in cases(Path(tmp)):
            ms, mib, outcome = measure(new_loader, path, args.repeat)
            old = measure(old_loader, path, args.repeat) if time_old else None
            old_cols = f"{old[0]:.1f} | {old[1]:.1f}" if old else "not run | "
            print(f"| {name} | {ms:.1f} | {mib:.1f} | {outcome} | {old_cols} |")


if __name__ == "__main__":
    main()
