#!/usr/bin/env python3
"""Set up the project's virtual environment on demand and run its two main jobs.

``python3 dev.py demo`` runs the main job on the embedded simulated mold;
``python3 dev.py test`` runs the test suite (fast step, then the slow step).
Only a Python >= 3.11 interpreter is needed: the environment ``.venv`` is
created and (re)installed whenever it is missing or ``pyproject.toml`` or
``deploy/constraints.txt`` changed. It holds rtmd with the test, simulator and
plot extras; the daemon's own dependencies are pinned by the same constraints
file ``deploy/install.sh`` uses on a mold PC.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".rtmd-installed"
CONSTRAINTS = ROOT / "deploy" / "constraints.txt"
MIN_PYTHON = (3, 11)


def _venv_python() -> Path:
    return VENV / ("Scripts" if os.name == "nt" else "bin") / "python"


def ensure_env() -> Path:
    """Create ``.venv`` and install rtmd with its test, simulator and plot extras if needed; return its python."""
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
    subprocess.run([str(py), "-m", "pip", "install", "-q", "-c", str(CONSTRAINTS), "-e", f"{ROOT}[test,sim,plots]"],
                   check=True)
    STAMP.write_text(digest)
    return py


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "env"}:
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
