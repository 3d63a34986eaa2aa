"""The options every robot command shares (``--robot``, ``--config``, ...), and the config they name.

Apart from :mod:`.robot` so that building the command line's parser stays cheap: the
``commands_*`` modules call :func:`add_robot_options` at start-up, before any command runs,
and must not pull in the drivers to do it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .arguments import integer, number

__all__ = ["add_robot_options", "config_from_args", "make_writable_dir"]


def make_writable_dir(path: Path, error: type[Exception], option: str = "--out") -> None:
    """Create ``path`` and prove it writable now, so a bad --out fails before any work starts."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise error(f"{option} {path}: expected a writable output directory, found {err.strerror or err}") from None


def add_robot_options(p, *, nested: bool = False) -> None:
    """The options every robot command shares: ``--robot ADDR``, ``--config FILE``.

    ``nested=True`` for a sub-action's parser (``params get``): the options are accepted
    there too without overwriting what was given before the action.
    """
    kw: dict[str, Any] = {"default": argparse.SUPPRESS} if nested else {}
    p.add_argument(
        "--robot",
        metavar="ADDR",
        help="host board serial port or pyserial URL (default: devices.host_serial of the config)",
        **kw,
    )
    p.add_argument("--config", metavar="FILE", help="robot configuration YAML (default: the shipped one)", **kw)
    p.add_argument("--baudrate", type=integer(50, 12_000_000, unit="baud"), help="override devices.baudrate", **kw)
    p.add_argument(
        "--timeout",
        type=number(0, 3600, lo_open=True, unit="s"),
        metavar="S",
        help="handshake timeout (default 1 s)",
        **(kw or {"default": 1.0}),
    )


def config_from_args(args):
    """Load the config named by ``--config`` with the ``--robot`` / ``--baudrate`` overrides."""
    from .config import load_config

    cfg = load_config(args.config)
    changes: dict[str, Any] = {}
    if getattr(args, "robot", None):
        changes["host_serial"] = args.robot
    if getattr(args, "baudrate", None):
        changes["baudrate"] = args.baudrate
    return cfg.with_devices(**changes) if changes else cfg
