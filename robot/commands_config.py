"""``tunnelbot config check FILE`` and ``tunnelbot config show [FILE]``."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``config`` command group."""
    p = sub.add_parser("config", help="check or show a robot configuration file")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    csub.required = True

    check = csub.add_parser("check", help="validate FILE; exit 0 if good, 2 with one line naming the key if not")
    check.add_argument("file", metavar="FILE")
    check.set_defaults(func=_check)

    show = csub.add_parser("show", help="print the resolved configuration (the shipped default without FILE)")
    show.add_argument("file", metavar="FILE", nargs="?")
    show.set_defaults(func=_show)


def _check(args: argparse.Namespace) -> int:
    from .config import load_config

    cfg = load_config(args.file)
    if not args.quiet:
        print(f"{args.file}: ok ({cfg.name}: {len(cfg.slaves)} slaves, {len(cfg.motors)} motors)")
    return 0


def _show(args: argparse.Namespace) -> int:
    from ..typed_yaml import dump_yaml
    from .config import default_config_path, load_config

    path = args.file or default_config_path()
    cfg = load_config(path)
    sys.stdout.write(f"# resolved from {path}\n")
    dump_yaml(cfg.to_dict(), sys.stdout)  # `config show > f.yaml; config check f.yaml` passes
    return 0
