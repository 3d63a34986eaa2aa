"""Shared test fixtures."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

# The twins start in-process from these fixtures (`sim`, `make_sim`, `pc`, ...).
pytest_plugins = ["tunnelbot.hil_mocks.pytest_plugin"]

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
DATA = SHARED / "data"
DEFAULT_CONFIG = ROOT / "configs" / "tunnelbot.yaml"


def shared_data(*parts: str) -> Path:
    """A path under ../shared/data, or skip the test with the reason when it is absent."""
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs ../shared/data/{'/'.join(parts)} beside the clone (not shipped with the package)")
    return p


def run_cli(*args: str, timeout: float = 120, env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    """Run the installed ``tunnelbot`` command as a user would, capturing its output."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "tunnelbot.robot.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
        **kw,
    )


def start_sim(*args: str) -> tuple[subprocess.Popen, dict[str, str]]:
    """Start ``tunnelbot sim`` as a subprocess (the twins in a process of their own, as the real
    boards are) and return it with what it printed (``serial=...``, ``can=...``) once ready."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tunnelbot.robot.cli", "sim", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    info: dict[str, str] = {}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        line = line.strip()
        if line == "ready":
            return proc, info
        key, _, value = line.partition("=")
        info[key] = value
    proc.kill()
    out, err = proc.communicate()
    raise AssertionError(f"tunnelbot sim did not get ready: {info} {out} {err}")


@pytest.fixture
def default_config_path() -> Path:
    return DEFAULT_CONFIG
