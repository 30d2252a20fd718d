"""Every command docs/deployment.md gives is run or parsed (issue 18: "every command in them is run by a test").

- each ``sudo deploy/install.sh ...`` line of its code blocks runs as a dry run into a temporary
  prefix (``--dry-run``: every step printed, nothing changed) and succeeds;
- each inline ``rtmd ...`` command parses with the real CLI parser (the ``ctl`` and ``records`` ones
  are run against a daemon by tests/commands/test_operation_doc.py).
"""
from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from rtmd.cli import build_parser
from tests.deploy.test_install import INSTALL, sh

DOC = Path(__file__).resolve().parents[2] / "docs" / "deployment.md"
#: Inline spans of the doc that quote rtmd's own messages, not commands.
MESSAGES = ("rtmd plant needs rich",)


def install_lines(text: str) -> list[list[str]]:
    """The arguments of every ``sudo deploy/install.sh`` line of the doc's indented code blocks."""
    out = []
    for line in text.splitlines():
        if line.startswith("    ") and line.strip().startswith("sudo deploy/install.sh"):
            out.append(shlex.split(line.strip(), comments=True)[2:])
    return out


def inline_rtmd_commands(text: str) -> list[str]:
    """Every inline code span that is an ``rtmd`` command (quoted messages left out)."""
    spans = re.findall(r"`(rtmd [^`]+)`", text)
    return [s for s in spans if not s.startswith(MESSAGES)]


def test_the_doc_has_install_lines_and_rtmd_commands() -> None:
    text = DOC.read_text()
    assert len(install_lines(text)) >= 5
    assert "rtmd ctl status" in inline_rtmd_commands(text)


@pytest.mark.parametrize("args", install_lines(DOC.read_text()), ids=lambda a: " ".join(a) or "default")
def test_every_install_line_of_the_doc_runs_as_a_dry_run(args: list[str], tmp_path: Path) -> None:
    args = [a.replace("...", "X") for a in args]  # the doc's placeholder device name
    r = sh(INSTALL, "--prefix", tmp_path, "--dry-run", *args)
    assert r.returncode == 0, r.stderr
    assert "dry run: nothing was changed" in r.stdout + r.stderr


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


@pytest.mark.parametrize("cmd", inline_rtmd_commands(DOC.read_text()))
def test_every_inline_rtmd_command_of_the_doc_parses(cmd: str) -> None:
    """A full command parses; a bare name (``rtmd run``, ``rtmd opcua make-cert``) names a real subcommand."""
    words = shlex.split(cmd)[1:]
    parser = build_parser()
    node = parser
    for w in words:
        subs = _subcommands(node)
        if w not in subs:
            break
        node = subs[w]
    else:  # every word a subcommand: the doc names the command, its arguments are given elsewhere
        assert node is not parser
        return
    args = parser.parse_args(words)
    assert callable(args.func)
