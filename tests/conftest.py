"""Shared test fixtures."""

from __future__ import annotations

import os
import subprocess
import sys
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


@pytest.fixture
def default_config_path() -> Path:
    return DEFAULT_CONFIG
