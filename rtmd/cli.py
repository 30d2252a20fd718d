"""The ``rtmd`` command line: one subcommand per module of :mod:`rtmd.commands`.

Each module in ``rtmd/commands/`` defines ``register(subparsers)`` adding its
subcommand(s) with ``set_defaults(func=...)``; ``func(args) -> int`` runs it.
Errors meant for the user (bad input, refused models, bad config) are
``ValueError``/``OSError`` subclasses and are printed without a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import rtmd.commands
from rtmd import __version__

__all__ = ["build_parser", "main"]

#: Exit status for a user error (bad input, refused model, bad config).
EXIT_USER_ERROR = 2


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(prog="rtmd", description="MPC temperature control for RTM molds")
    parser.add_argument("--version", action="version", version=f"rtmd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(rtmd.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"rtmd.commands.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rtmd`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USER_ERROR
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as err:
        print(f"rtmd {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USER_ERROR


if __name__ == "__main__":
    sys.exit(main())
