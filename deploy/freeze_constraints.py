#!/usr/bin/env python3
"""Write deploy/constraints.txt: the pinned versions of the daemon's dependency closure and of the lint tools.

The closure is walked from ``[project].dependencies`` of pyproject.toml (the daemon's install,
no extras of rtmd) through each installed distribution's own requirements, with the extras asked
for (``pymodbus[serial]``) and the environment markers of this interpreter, and every package is
pinned at the version installed in the environment this script runs in:

    /work/main/.venv/bin/python deploy/freeze_constraints.py            # writes the file
    /work/main/.venv/bin/python deploy/freeze_constraints.py --check    # exit 1 if it differs

The lint tools (``[project.optional-dependencies].lint``: ruff, mypy, import-linter, which
``python3 dev.py lint`` runs) and what they pull in follow in a second section, so every checkout
lints with the same rules; a mold PC never installs them (a constraint installs nothing).

``setuptools`` is left out: osqp lists it as a run-time requirement, the venv's own copy satisfies
that, and a pin would constrain the build of rtmd itself (setuptools >= 77 for PEP 639).
"""
from __future__ import annotations

import argparse
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
CONSTRAINTS = ROOT / "deploy" / "constraints.txt"
#: Packages never pinned (see the module docstring).
UNPINNED = frozenset({"setuptools", "pip", "wheel"})
HEADER = ("# Pinned versions of the rtmd daemon's dependency closure (no extras: no simulator, plots or tests).\n"
          "# deploy/install.sh installs with 'pip install -c deploy/constraints.txt', so every mold PC gets the\n"
          "# versions tested here. Regenerate after changing [project].dependencies or upgrading the dev venv:\n"
          "#   .venv/bin/python deploy/freeze_constraints.py\n")
LINT_HEADER = ("# The lint tools of 'python3 dev.py lint' ([project.optional-dependencies].lint) and what\n"
               "# they pull in beyond the daemon's closure; never installed on a mold PC.\n")


def runtime_closure(pyproject: Path = ROOT / "pyproject.toml") -> dict[str, str]:
    """Canonical name -> installed version of every distribution the daemon's dependencies pull in."""
    return closure(tomllib.loads(pyproject.read_text())["project"]["dependencies"])


def lint_closure(pyproject: Path = ROOT / "pyproject.toml") -> dict[str, str]:
    """Canonical name -> installed version of the lint tools and what they pull in."""
    return closure(tomllib.loads(pyproject.read_text())["project"]["optional-dependencies"]["lint"])


def closure(deps: list[str]) -> dict[str, str]:
    """Canonical name -> installed version of every distribution that the requirements ``deps`` pull in."""
    extras_of: dict[str, set[str]] = {}
    versions: dict[str, str] = {}
    todo = [Requirement(d) for d in deps]
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        if name in UNPINNED:
            continue
        known = extras_of.get(name)
        if known is not None and set(req.extras) <= known:
            continue
        extras = (known or set()) | set(req.extras)
        extras_of[name] = extras
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise SystemExit(f"freeze_constraints: {req.name} (needed by {deps}) is not installed here") from None
        versions[name] = dist.version
        envs = [{"extra": e} for e in sorted(extras)] or [{"extra": ""}]
        for text in dist.requires or []:
            sub = Requirement(text)
            if sub.marker is None or any(sub.marker.evaluate(env) for env in envs):
                todo.append(sub)
    return dict(sorted(versions.items()))


def render(pins: dict[str, str], lint_pins: dict[str, str] | None = None) -> str:
    """The constraints file's text: the daemon's pins, then the lint tools' pins not already among them."""
    lint = {name: v for name, v in (lint_pins or {}).items() if name not in pins}
    return (HEADER + "".join(f"{name}=={version}\n" for name, version in pins.items())
            + (LINT_HEADER + "".join(f"{name}=={version}\n" for name, version in lint.items()) if lint else ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the file instead of writing it")
    args = ap.parse_args(argv)
    text = render(runtime_closure(), lint_closure())
    if args.check:
        same = CONSTRAINTS.is_file() and CONSTRAINTS.read_text() == text
        print(f"{CONSTRAINTS}: {'up to date' if same else 'differs from this environment'}")
        return 0 if same else 1
    CONSTRAINTS.write_text(text)
    print(f"wrote {CONSTRAINTS} ({text.count('==')} pins)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
