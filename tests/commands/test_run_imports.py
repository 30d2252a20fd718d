"""``rtmd run`` imports no bench or research code (issue 15): neither :mod:`rtmd.experiment` nor
:mod:`rtmd.reliability` is loaded by the CLI path of ``rtmd run`` or by any module of :mod:`rtmd.daemon`.

The import-linter contract "rtmd run imports no bench or research code" (pyproject.toml, run by
``python3 dev.py lint``) checks the same statically; this checks what a fresh interpreter loads."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BENCH_PACKAGES = ("rtmd.experiment", "rtmd.reliability")

#: A fresh interpreter: parse an ``rtmd run`` command line as the console script does, import the
#: run command and every daemon module (what ``run`` imports when it starts), list the rtmd modules.
_PROBE = r"""
import importlib, json, pkgutil, sys
from rtmd.cli import build_parser
args = build_parser("run").parse_args(["run", "--config", "unused.toml"])
assert args.command == "run"
import rtmd.commands.run
import rtmd.daemon
for info in pkgutil.walk_packages(rtmd.daemon.__path__, "rtmd.daemon."):
    importlib.import_module(info.name)
print(json.dumps(sorted(m for m in sys.modules if m.startswith("rtmd"))))
"""


def _loaded(probe: str) -> list[str]:
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    return list(json.loads(r.stdout.strip().splitlines()[-1]))


def test_rtmd_run_loads_no_experiment_or_reliability_module() -> None:
    loaded = _loaded(_PROBE)
    assert "rtmd.daemon.service" in loaded and "rtmd.commands.run" in loaded  # the probe did import them
    bench = [m for m in loaded if m.startswith(BENCH_PACKAGES)]
    assert bench == []


def test_the_probe_sees_a_bench_import_when_there_is_one() -> None:
    """The same probe, once the full parser is built (the experiment command's help lists the plant
    override keys of rtmd.experiment.overrides): the check can fail."""
    loaded = _loaded(_PROBE.replace('build_parser("run")', "build_parser()"))
    assert "rtmd.experiment.overrides" in loaded
