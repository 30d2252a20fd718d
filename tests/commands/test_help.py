"""Every subcommand's ``--help`` prints and exits 0 (issue 18: ``rtmd experiment --help`` crashed on a
literal ``%`` in a help string). The subcommands are found from the parser itself, so a new one is covered."""
from __future__ import annotations

import argparse

import pytest

from rtmd.cli import build_parser


def _subcommand_paths() -> list[list[str]]:
    paths: list[list[str]] = []

    def walk(parser: argparse.ArgumentParser, prefix: list[str]) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    paths.append([*prefix, name])
                    walk(sub, [*prefix, name])
    walk(build_parser(), [])
    return paths


PATHS = _subcommand_paths()


def test_the_parser_has_the_main_subcommands() -> None:
    names = {p[0] for p in PATHS}
    assert {"run", "ctl", "experiment", "identify", "records", "station", "check-config"} <= names


@pytest.mark.parametrize("path", PATHS, ids=[" ".join(p) for p in PATHS])
def test_help_of_every_subcommand_prints(path: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*path, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: rtmd " + " ".join(path))
