"""``rtmd run --config FILE [--time-scale S] [--allow-root]``: the daemon (systemd Type=notify service).

The daemon refuses to run as root (effective uid 0) unless told to by ``--allow-root`` or
``service.allow_root = true`` (``RTMD_SERVICE__ALLOW_ROOT=true``): it drives the heaters from
files and a socket, and needs no privilege for either (systemd runs it as ``User=rtmd``).

The daemon solves small dense problems every cycle on a shared mold PC: a threaded BLAS only
adds contention there, so it runs with one BLAS thread (``OPENBLAS_NUM_THREADS=1``, also set by
the systemd units). Its numerics run in worker threads, and glibc gives each thread its own
malloc arena, which keeps the pages it freed: it runs with two arenas (``MALLOC_ARENA_MAX=2``,
also set by the units; 6 MiB less RSS over 24 plant hours, docs/benchmarks.md). glibc reads that
variable when the process starts, and the BLAS one when numpy loads: when one is unset, the
process sets it and re-executes itself once (same PID, so systemd's notify socket and watchdog
still belong to it).
"""
from __future__ import annotations

import argparse
import asyncio
import os
import sys
from pathlib import Path

__all__ = ["register", "run", "check_not_root", "BLAS_THREAD_VARIABLES", "DAEMON_MALLOC_ARENAS", "ROOT_UID"]

#: Thread-count variables of the BLAS/OpenMP runtimes numpy and scipy may load, set to 1.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
#: Malloc arenas of the daemon process (glibc; read at the process's start).
MALLOC_ARENA_VARIABLE, DAEMON_MALLOC_ARENAS = "MALLOC_ARENA_MAX", 2
#: Marks a process that already re-executed itself for these variables (never loop).
REEXEC_MARK = "RTMD_BLAS_REEXEC"
#: The superuser's uid.
ROOT_UID = 0


def _exit_codes_text() -> str:
    from rtmd.daemon.exit_codes import EXIT_CODES

    return "exit status:\n" + "\n".join(f"  {code}  {what}" for code, what in sorted(EXIT_CODES.items()))


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser("run", help="run the control daemon", epilog=_exit_codes_text(),
                       description="Run the control daemon until SIGTERM. A start-up failure is one line on "
                                   "stderr naming the file or address and the cause.",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, required=True, help="daemon configuration TOML")
    p.add_argument("--time-scale", type=float, default=None,
                   help="plant seconds per wall second (benches; default service.time_scale)")
    p.add_argument("--allow-root", action="store_true",
                   help="run even as root (refused by default; also service.allow_root in the config)")
    p.set_defaults(func=run)


def check_not_root(euid: int, *, allowed: bool) -> None:
    """Refuse to run the daemon as root unless ``allowed``.

    Raises
    ------
    PermissionError
        When ``euid`` is root's and running as root was not allowed; the message says how to run it.
    """
    if euid == ROOT_UID and not allowed:
        raise PermissionError("refusing to run the daemon as root: run it as the service user (systemd/rtmd.service "
                              "has User=rtmd), or pass --allow-root (or set service.allow_root = true) "
                              "if you really mean it")


def _process_environment(*, malloc_arenas: int | None = None) -> None:
    """Set the BLAS thread variables to 1 if unset (and ``MALLOC_ARENA_MAX`` to ``malloc_arenas``,
    if given and unset); re-exec once if numpy already started its BLAS, or for the arenas."""
    missing = [v for v in BLAS_THREAD_VARIABLES if v not in os.environ]
    for v in missing:
        os.environ[v] = "1"
    at_start = malloc_arenas is not None and MALLOC_ARENA_VARIABLE not in os.environ
    if at_start:
        os.environ[MALLOC_ARENA_VARIABLE] = str(malloc_arenas)
    if not (at_start or (missing and "numpy" in sys.modules)):
        return
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    from_cli = (spec is not None and spec.name == "rtmd.cli") or Path(sys.argv[0]).name == "rtmd"
    if from_cli and REEXEC_MARK not in os.environ:
        os.environ[REEXEC_MARK] = "1"
        os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])


def run(args: argparse.Namespace) -> int:
    """Load and check the configuration, then run the daemon until SIGTERM (exit 0).

    Exit status (:data:`rtmd.daemon.service.EXIT_CODES`): 2 for a configuration error (raised as
    ``ValueError``/``OSError`` to the CLI, which prints it), the :class:`StartupError`'s code for a
    start-up failure (one line on stderr naming the file or address), 3 when records were lost
    during the run, 1 for an unexpected error (one line on stderr, the traceback in the log).
    """
    _process_environment(malloc_arenas=DAEMON_MALLOC_ARENAS)
    import structlog

    from rtmd.daemon.config import load_config
    from rtmd.daemon.exit_codes import EXIT_INTERNAL_ERROR
    from rtmd.daemon.service import Daemon, StartupError
    from rtmd.daemon.structured_log import configure_logging

    cfg = load_config(args.config)
    check_not_root(os.geteuid(), allowed=bool(getattr(args, "allow_root", False)) or cfg.service.allow_root)
    configure_logging(cfg.logging.level)

    async def main() -> int:
        daemon = Daemon(cfg, time_scale=args.time_scale)
        return await daemon.run()

    try:
        return asyncio.run(main())
    except StartupError as err:
        structlog.get_logger("rtmd.daemon").error("daemon_start_failed", error=str(err), exit_code=err.exit_code)
        print(f"rtmd run: {err}", file=sys.stderr)
        return err.exit_code
    except (ValueError, OSError):
        raise  # a configuration error: the CLI prints it on one line, exit 2
    except Exception as err:
        structlog.get_logger("rtmd.daemon").error("daemon_failed", error=f"{type(err).__name__}: {err}",
                                                  exc_info=True)
        print(f"rtmd run: internal error: {type(err).__name__}: {err} (traceback in the log)", file=sys.stderr)
        return EXIT_INTERNAL_ERROR
