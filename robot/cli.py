"""The ``tunnelbot`` command line.

Each capability adds its subcommands from its own module (``robot/commands_*.py``,
each with a ``register(subparsers)`` function), so this file only owns what every command
shares: logging (``-v`` / ``-q``), ``--version``, and turning any of our errors into one
line on stderr with a non-zero exit (a traceback only with ``-v``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading
import typing
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from ..drivers.errors import DriverError
from ..firmware_protocol.errors import ProtocolError
from ..hil_mocks.errors import SimError
from ..recon.errors import ReconError
from ..typed_yaml import SchemaError
from .errors import RobotError

log = logging.getLogger("tunnelbot")

#: Our exception families: each becomes one line and exit status 2 at the command line.
OUR_ERRORS: tuple[type[BaseException], ...] = (
    SchemaError,
    ProtocolError,
    DriverError,
    RobotError,
    ReconError,
    SimError,
)


def command_modules() -> list[str]:
    """Modules of this package named ``commands_*``: each adds its subcommands."""
    here = Path(__file__).parent
    return sorted(p.stem for p in here.glob("commands_*.py"))


class UsageError(RobotError):
    """A command-line argument is wrong in a way argparse cannot see."""


_depth = 0  # main() calls in progress: a command may run another through main()


class Terminated(KeyboardInterrupt):
    """SIGTERM (what systemd, docker and ``kill`` send), raised in the main thread like Ctrl-C.

    A KeyboardInterrupt so that every path that already winds a command down on Ctrl-C —
    motors to zero, the recording closed cleanly, the twins stopped — does the same on SIGTERM.
    """


def _on_sigterm(signum: int, _frame: object) -> None:
    # a second SIGTERM while the first is being handled must not cut the clean-up short
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated(f"signal {signum}")


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line (what, where, what was expected) and exit 2."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _version() -> str:
    try:
        return version("tunnelbot")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    """The whole parser, with every registered subcommand."""
    parser = ArgumentParser(
        prog="tunnelbot",
        description="Drive a tracked tunnel-inspection robot, capture Kinect v2 scans, reconstruct the roadway.",
    )
    parser.add_argument("--version", action="version", version=f"tunnelbot {_version()}")
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="count", default=0, help="more log output; tracebacks on error")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="only errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in command_modules():
        importlib.import_module(f"{__package__}.{name}").register(sub)
    return parser


def configure_logging(verbose: int, quiet: bool) -> None:
    """Log to stderr: warnings by default, info with -v, debug with -vv, errors with -q."""
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    # third-party chatter stays quiet unless asked for with -vv
    for noisy in ("can", "matplotlib", "PIL"):
        logging.getLogger(noisy).setLevel(max(level, logging.WARNING if verbose < 2 else logging.DEBUG))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tunnelbot`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose, args.quiet)
    global _depth
    previous = None
    if _depth == 0 and threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    _depth += 1
    try:
        status = args.func(args)
    except KeyboardInterrupt as err:
        if _depth > 1:
            raise  # a command running another (demo -> reconstruct): the outermost one answers the signal
        name = "terminated (SIGTERM)" if isinstance(err, Terminated) else "interrupted"
        print(f"tunnelbot {args.command}: {name}", file=sys.stderr)
        return 128 + signal.SIGTERM if isinstance(err, Terminated) else 130
    except BrokenPipeError:  # `tunnelbot ... | head`: the reader left, which is not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OUR_ERRORS as err:
        if args.verbose:
            log.exception("%s failed", args.command)
        print(f"tunnelbot {args.command}: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # a bug: still one line unless -v, but say it is one
        if args.verbose:
            raise
        print(
            f"tunnelbot {args.command}: internal error: {type(err).__name__}: {err} (run with -v for the traceback)",
            file=sys.stderr,
        )
        return 3
    finally:
        _depth -= 1
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
