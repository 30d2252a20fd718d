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
from rtmd.commands import EXIT_USER_ERROR

__all__ = ["EXIT_USER_ERROR", "build_parser", "main"]


def _command_modules() -> list[str]:
    """The module names of :mod:`rtmd.commands`, sorted (module ``check_config`` is command ``check-config``)."""
    return sorted(info.name for info in pkgutil.iter_modules(rtmd.commands.__path__))


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand, or only ``command``'s when it names one.

    Building one command's parser imports only that command's module: ``rtmd run`` does not import
    the experiment or reliability code that other commands' help texts draw on.
    """
    parser = argparse.ArgumentParser(prog="rtmd", description="MPC temperature control for RTM molds")
    parser.add_argument("--version", action="version", version=f"rtmd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    names = _command_modules()
    if command is not None and command.replace("-", "_") in names:
        names = [command.replace("-", "_")]
    for name in names:
        module = importlib.import_module(f"rtmd.commands.{name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rtmd`` console script; returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv[0] if argv else None)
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
