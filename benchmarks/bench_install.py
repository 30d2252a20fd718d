"""Benchmark of the daemon-only install: the wheel from a fresh clone, in a fresh venv, with the constraints.

Run: ``.venv/bin/python benchmarks/bench_install.py [--limit-mb 200] [--keep DIR]``

1. ``git clone`` this repository's HEAD into a temporary folder (what a mold PC gets: committed
   files only, no ``.venv``, no build leftovers);
2. build the wheel there (``pip wheel --no-deps``, build isolation: setuptools from the
   build-system table);
3. create a fresh venv and ``pip install --no-compile -c deploy/constraints.txt`` the wheel, no
   extras, then ``deploy/venv-finish.sh`` (bytecode for the daemon's imports, no numpy/scipy test
   suites): exactly what ``deploy/install.sh`` does (``--plain``: a plain ``pip install`` instead);
4. ``du -sm`` the venv (the figure of issue 18: under 200 MB), and the largest packages in it;
5. in that venv: none of cvxopt, matplotlib, rich is installed; building the CLI parser, importing
   ``rtmd.daemon.service`` and ``rtmd check-config`` on the shipped example import none of them;
   the simulated station advances on SuperLU and logs ``cholmod_unavailable`` once;
   the installed versions are the pinned ones; ``rtmd --version`` is the wheel's version.

Needs the package index (or a pip cache / ``--find-links``) for the dependencies. Exit status 1
when the venv is over the limit or a check fails.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONSTRAINTS = ROOT / "deploy" / "constraints.txt"
#: Issue 18: the daemon-only install must stay under this, MB (du -sm of the venv).
LIMIT_MB = 200
#: Packages the daemon's install must not contain (GPL-3, plotting, progress bars).
OPTIONAL = ("cvxopt", "matplotlib", "rich")
#: Largest site-packages entries listed in the report.
TOP_N = 8

_CHECK = r"""
import importlib.util, json, sys
opt = sys.argv[1].split(",")
installed = [m for m in opt if importlib.util.find_spec(m) is not None]
from rtmd.cli import build_parser, main
build_parser()
import rtmd.daemon.service
code = main(["check-config", sys.argv[2]])
imported = sorted({m.split(".")[0] for m in sys.modules if m.split(".")[0] in opt})
import rtmd
print(json.dumps({"installed": installed, "check_config": code, "version": rtmd.__version__, "imported": imported}))
"""


#: In a process of its own (the fallback is logged once per process): the simulated station, the
#: example config's backend, runs without cvxopt, on SuperLU.
_SIM = r"""
import json
from structlog.testing import capture_logs
from rtmd.drivers.sim import build_station_model
with capture_logs() as logs:
    build_station_model("S1", resolution="test").advance(10.0)
print(json.dumps([e["event"] for e in logs if e["event"] == "cholmod_unavailable"]))
"""


def sh(*args: str | Path, cwd: Path | None = None, env: dict[str, str] | None = None) -> str:
    r = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"bench_install: {' '.join(map(str, args))} failed:\n{r.stdout}\n{r.stderr}")
    return r.stdout


def canonical(name: str) -> str:
    """A distribution name in its canonical form (PEP 503)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def du_mb(path: Path) -> int:
    """``du -sm`` of a path, MB."""
    return int(sh("du", "-sm", path).split()[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit-mb", type=int, default=LIMIT_MB)
    ap.add_argument("--python", default=sys.executable, help="interpreter for the build and the venv")
    ap.add_argument("--plain", action="store_true",
                    help="a plain pip install (bytecode for every module, test suites kept) instead of install.sh's")
    ap.add_argument("--keep", type=Path, default=None, help="work in this folder and keep it (default: a temp dir)")
    args = ap.parse_args(argv)
    work = args.keep or Path(tempfile.mkdtemp(prefix="rtmd-bench-install-"))
    work.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    try:
        t0 = time.monotonic()
        src = work / "src"
        if src.exists():
            shutil.rmtree(src)
        sh("git", "clone", "--quiet", "--no-hardlinks", ROOT, src)
        head = sh("git", "rev-parse", "--short", "HEAD", cwd=src).strip()
        dist = work / "dist"
        shutil.rmtree(dist, ignore_errors=True)
        sh(args.python, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", dist, src, env=env)
        wheel = next(dist.glob("rtmd-*.whl"))
        wheel_mb = wheel.stat().st_size / 1e6
        venv = work / "venv"
        shutil.rmtree(venv, ignore_errors=True)
        sh(args.python, "-m", "venv", venv, env=env)
        py = venv / "bin" / "python"
        sh(py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-c", src / "deploy/constraints.txt",
           *(() if args.plain else ("--no-compile",)), wheel, env=env)
        if not args.plain:  # what deploy/install.sh does next
            sh("bash", src / "deploy/venv-finish.sh", venv, env=env)
        t_install = time.monotonic() - t0
        size = du_mb(venv)
        site = next((venv / "lib").glob("python3*/site-packages"))
        sizes = sorted(((du_mb(p), p.name) for p in site.iterdir() if p.is_dir() and not p.name.endswith("-info")),
                       reverse=True)[:TOP_N]
        check = json.loads(sh(py, "-c", _CHECK, ",".join(OPTIONAL), src / "rtmd/data/config/example.toml",
                              cwd=work, env=env).strip().splitlines()[-1])
        # installed distributions from their metadata (pip itself may have been removed by venv-finish)
        listing = sh(py, "-c", "from importlib import metadata\nfor d in metadata.distributions(): "
                     "print(d.metadata['Name'] + '==' + d.version)", env=env)
        check["sim_fallback"] = json.loads(sh(py, "-c", _SIM, cwd=work, env=env).strip().splitlines()[-1])
        frozen = {canonical(k): v for k, v in (line.split("==", 1) for line in listing.splitlines() if "==" in line)}
        pins = {canonical(k): v for k, v in (line.split("==", 1) for line in CONSTRAINTS.read_text().splitlines()
                if line and not line.startswith("#"))}
        # pins of the extras and the dev tools (lint, sim) are not installed here: only what is installed
        # is held to its pin (a dependency missing fails the imports and check-config above)
        off_pin = {k: (frozen[k], v) for k, v in pins.items() if k in frozen and frozen[k] != v}
        wheel_version = wheel.name.split("-")[1]
        version_out = sh(venv / "bin" / "rtmd", "--version", env=env).strip()
        has_pip = (venv / "bin" / "pip").exists()
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    ok_size = size < args.limit_mb
    ok = (ok_size and not check["installed"] and not check["imported"] and check["check_config"] == 0
          and check["sim_fallback"] == (["cholmod_unavailable"] if "cvxopt" not in check["installed"] else [])
          and not off_pin and version_out == f"rtmd {wheel_version}" == f"rtmd {check['version']}")
    how = "plain pip install" if args.plain else "pip install --no-compile + deploy/venv-finish.sh"
    print(f"daemon-only install of rtmd {wheel_version} (clone of {head}, Python {sys.version.split()[0]}, "
          f"{how}, -c deploy/constraints.txt):")
    print(f"  venv (du -sm): {size} MB  (limit {args.limit_mb} MB: {'ok' if ok_size else 'OVER'})")
    print(f"  wheel: {wheel.name}, {wheel_mb:.2f} MB; clone + build + install: {t_install:.0f} s")
    print("  largest in site-packages: " + ", ".join(f"{n} {s} MB" for s, n in sizes))
    print(f"  optional packages installed: {check['installed'] or 'none'}; imported by the parser, "
          f"rtmd.daemon.service and check-config: {check['imported'] or 'none'}")
    print(f"  simulated station without cvxopt: ran, logged {check['sim_fallback'] or 'nothing'}")
    print(f"  check-config exit {check['check_config']}; {version_out}; "
          f"versions off the constraints: {off_pin or 'none'}; pip in the venv: {'yes' if has_pip else 'no'}")
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
