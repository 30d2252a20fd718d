"""``rtmd run --config FILE [--time-scale S]``: the daemon (systemd Type=notify service).

The daemon solves small dense problems every cycle on a shared mold PC: a threaded BLAS only
adds contention there, so it runs with one BLAS thread (``OPENBLAS_NUM_THREADS=1``, also set by
the systemd units). When the variable is unset and numpy is already loaded by the command line,
the process re-executes itself once with the variable set (same PID, so systemd's notify
socket and watchdog still belong to it).
"""
from __future__ import annotations

import argparse
import asyncio
import os
import sys
from pathlib import Path

__all__ = ["register", "run", "BLAS_THREAD_VARIABLES"]

#: Thread-count variables of the BLAS/OpenMP runtimes numpy and scipy may load, set to 1.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
#: Marks a process that already re-executed itself for the BLAS variables (never loop).
REEXEC_MARK = "RTMD_BLAS_REEXEC"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser("run", help="run the control daemon")
    p.add_argument("--config", type=Path, required=True, help="daemon configuration TOML")
    p.add_argument("--time-scale", type=float, default=None,
                   help="plant seconds per wall second (benches; default service.time_scale)")
    p.set_defaults(func=run)


def _one_blas_thread() -> None:
    """Set the BLAS thread variables to 1 if unset; re-exec once if numpy already started its BLAS."""
    missing = [v for v in BLAS_THREAD_VARIABLES if v not in os.environ]
    if not missing:
        return
    for v in missing:
        os.environ[v] = "1"
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    from_cli = (spec is not None and spec.name == "rtmd.cli") or Path(sys.argv[0]).name == "rtmd"
    if "numpy" in sys.modules and from_cli and REEXEC_MARK not in os.environ:
        os.environ[REEXEC_MARK] = "1"
        os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])


def run(args: argparse.Namespace) -> int:
    """Load and check the configuration, then run the daemon until SIGTERM (exit 0)."""
    _one_blas_thread()
    from rtmd.daemon.config import load_config
    from rtmd.daemon.logging import configure_logging
    from rtmd.daemon.service import Daemon

    cfg = load_config(args.config)
    configure_logging(cfg.logging.level)

    async def main() -> int:
        daemon = Daemon(cfg, time_scale=args.time_scale)
        return await daemon.run()

    return asyncio.run(main())
