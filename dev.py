#!/usr/bin/env python3
"""Set up the project's virtual environment on demand and run its two main jobs.

``python3 dev.py demo`` runs the main job on the embedded simulated mold;
``python3 dev.py test`` runs the test suite (fast step, then the slow step);
``python3 dev.py lint`` runs ruff, mypy and the import-linter contracts (pyproject.toml's
``[tool.ruff]``, ``[tool.mypy]``, ``[tool.importlinter]``; docs/architecture.md, "Layers").
Only a Python >= 3.11 interpreter is needed: the environment ``.venv`` is
created and (re)installed whenever it is missing or ``pyproject.toml`` or
``deploy/constraints.txt`` changed. It holds rtmd with the test, simulator and
plot extras and the lint tools; the daemon's own dependencies are pinned by the same constraints
file ``deploy/install.sh`` uses on a mold PC.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".rtmd-installed"
CONSTRAINTS = ROOT / "deploy" / "constraints.txt"
#: The installed layout that mypy and lint-imports read (rebuilt by each ``dev.py lint``).
LINT_TREE = ROOT / ".lint"
#: What ruff checks (mypy and lint-imports check the packages, rtmd with rtmd.drivers).
RUFF_PATHS = ("rtmd", "drivers", "tests", "benchmarks", "deploy", "dev.py")
MIN_PYTHON = (3, 11)


def _venv_python() -> Path:
    return VENV / ("Scripts" if os.name == "nt" else "bin") / "python"


def ensure_env() -> Path:
    """Create ``.venv`` and install rtmd with its test, simulator, plot and lint extras if needed; return its python."""
    if sys.version_info < MIN_PYTHON:
        sys.exit(f"rtmd needs Python >= {MIN_PYTHON[0]}.{MIN_PYTHON[1]}, this is {sys.version.split()[0]}")
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + CONSTRAINTS.read_bytes()).hexdigest()
    py = _venv_python()
    if py.exists() and STAMP.exists() and STAMP.read_text() == digest:
        return py
    if not py.exists():
        print("creating .venv ...", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--upgrade", "pip"], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "-q", "-c", str(CONSTRAINTS),
                    "-e", f"{ROOT}[test,sim,plots,lint]"], check=True)
    STAMP.write_text(digest)
    return py


def stage_installed_layout() -> Path:
    """Mirror the packages under ``.lint/`` as a wheel installs them (``[tool.setuptools] package-dir``:
    the top-level ``drivers/`` folder at ``rtmd/drivers``), one symlink per source file, and return it.

    The editable install maps ``rtmd.drivers`` to ``drivers/`` with an import hook that neither mypy
    nor import-linter (grimp) follows: run on the checkout, both would see no ``rtmd.drivers`` at all.
    """
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    shutil.rmtree(LINT_TREE, ignore_errors=True)
    for package, folder in package_dir.items():
        src = ROOT / folder
        for path in src.rglob("*.py"):
            if "__pycache__" in path.parts:
                continue
            dest = LINT_TREE.joinpath(*package.split("."), path.relative_to(src))
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.symlink_to(path)
    (LINT_TREE / ".gitignore").write_text("*\n")
    return LINT_TREE


def _source_path(line: str) -> str:
    """A mypy message about a staged file, with the path of the file in the checkout."""
    return line.replace("rtmd/drivers/", "drivers/", 1) if line.startswith("rtmd/drivers/") else line


def lint(py: Path) -> int:
    """ruff on the checkout, then mypy and lint-imports on the installed layout; 0 if all three pass."""
    bin_dir = py.parent
    failed = []
    if subprocess.call([str(bin_dir / "ruff"), "check", *RUFF_PATHS], cwd=ROOT) != 0:
        failed.append("ruff")
    tree = stage_installed_layout()
    mypy = subprocess.run([str(py), "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
                           "--cache-dir", str(ROOT / ".mypy_cache"), "-p", "rtmd"],
                          cwd=tree, capture_output=True, text=True)
    print("".join(_source_path(line) + "\n" for line in mypy.stdout.splitlines()), end="", flush=True)
    print(mypy.stderr, end="", file=sys.stderr)
    if mypy.returncode != 0:
        failed.append("mypy")
    if subprocess.call([str(bin_dir / "lint-imports"), str(ROOT / "pyproject.toml"), "--no-cache"],
                       cwd=tree) != 0:
        failed.append("lint-imports")
    if failed:
        print(f"lint failed: {', '.join(failed)}")
        return 1
    return 0


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "lint", "env"}:
        print(__doc__)
        return 2
    py = ensure_env()
    # one BLAS thread per process: the controller's small solves are 20x slower when
    # OpenBLAS spreads them over shared cores
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    job, rest = argv[0], argv[1:]
    if job == "env":
        return 0
    if job == "lint":
        return lint(py)
    if job == "demo":
        return subprocess.call([str(py), "-m", "rtmd.cli", "demo", *rest], cwd=ROOT)
    # test: fast step, then slow step; pytest's "no tests collected" (5) is a failure
    fast = subprocess.call([str(py), "-m", "pytest", "-m", "not slow", "-q", *rest], cwd=ROOT)
    if fast != 0:
        print(f"fast test step failed (pytest exit {fast})")
        return fast or 1
    slow = subprocess.call([str(py), "-m", "pytest", "-m", "slow", "-q", *rest], cwd=ROOT)
    if slow != 0:
        print(f"slow test step failed (pytest exit {slow})")
        return slow
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
