#!/usr/bin/env bash
# Finish the daemon's venv after 'pip install --no-compile' (deploy/install.sh runs it, and
# benchmarks/bench_install.py measures the venv it leaves):
#   1. drop the test suites numpy and scipy ship (their "tests" folders, sources the daemon never
#      imports);
#   2. byte-compile what the daemon imports, by importing it once with bytecode writes on (the
#      unit's ProtectSystem=strict keeps the venv read-only at run time, so this is when the .pyc
#      files are written; bytecode for every module of scipy and numpy is what --no-compile saves);
#   3. uninstall pip, the installer, from the daemon's venv (17 MB): deploy/install.sh puts it back
#      with ensurepip before the next upgrade.
# The sizes, measured by benchmarks/bench_install.py (with and without --plain): docs/benchmarks.md.
#   deploy/venv-finish.sh VENV
set -euo pipefail
VENV="${1:?usage: venv-finish.sh VENV}"
PY="$VENV/bin/python"
[[ -x "$PY" ]] || { echo "venv-finish: $PY not found" >&2; exit 2; }
SITE="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
for pkg in numpy scipy; do
    if [[ -d "$SITE/$pkg" ]]; then
        find "$SITE/$pkg" -depth -type d -name tests -exec rm -rf {} +
    fi
done
# the modules `rtmd run` imports on any station backend (the CLI, the service, the three drivers);
# -I (isolated): the venv's own rtmd, not a checkout in the current folder (which `python -c` puts
# first on sys.path: run from a clone, it was that tree that was imported and byte-compiled, and it
# fails, the drivers being installed as rtmd.drivers), and no PYTHON* variable (PYTHONDONTWRITEBYTECODE)
"$PY" -I -c '
import rtmd.cli, rtmd.daemon.service, rtmd.drivers.modbus, rtmd.drivers.can, rtmd.drivers.sim
rtmd.cli.build_parser()
'
"$PY" -m pip uninstall --quiet --yes pip
