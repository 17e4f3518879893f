"""The ``gcmpc`` command line.

Each subcommand lives in its own module under :mod:`gcmpc.commands` and exposes
``register(subparsers)``; the module is imported only when listed below, so a slow
import (torch) does not delay unrelated commands more than necessary.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from gcmpc import __version__

# Modules under gcmpc.commands, each with ``register(subparsers)``.
COMMANDS: list[str] = [
    "models",
    "bench",
    "track",
    "train",
    "evaluate",
    "experiment",
    "reproduce",
    "export",
    "value",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcmpc",
        description="Goal-conditioned terminal value MPC for the Diablo wheel-legged "
        "biped in MuJoCo.",
    )
    parser.add_argument("--version", action="version", version=f"gcmpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"gcmpc.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, PermissionError) as exc:
        print(f"gcmpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gcmpc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
