"""``rtmd reliability [--cases NAME ...] [--time-scale S] --report docs/reliability.md``: the fault matrix.

Runs each case of :data:`rtmd.reliability.cases.CASES` (or the named ones) with the station
and the daemon as separate processes over Modbus TCP (:mod:`rtmd.reliability.runner`),
prints one line per case, and writes the matrix table into the report's "Fault matrix"
section. Exit status 0 when every case passed, 1 otherwise.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reliability`` subcommand."""
    p = sub.add_parser("reliability", help="run the fault-injection matrix on the HIL bench (Modbus TCP)")
    p.add_argument("--cases", nargs="+", default=None, metavar="NAME", help="only these cases (default: all)")
    p.add_argument("--time-scale", type=float, default=None, help="plant s per wall s (default: the matrix's)")
    p.add_argument("--report", type=Path, default=None, help="markdown page to write the matrix section into")
    p.add_argument("--workdir", type=Path, default=None, help="keep the cases' folders here (logs, records)")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the selected cases; write the report; 0 if all passed."""
    from rtmd.reliability.cases import CASES, case_by_name
    from rtmd.reliability.report import MATRIX_HEADING, matrix_section, write_section
    from rtmd.reliability.runner import DEFAULT_TIME_SCALE, MatrixSettings, run_matrix

    if args.list:
        for c in CASES:
            print(f"{c.name:24s} {c.fault}")
        return 0
    cases = list(CASES) if not args.cases else [case_by_name(n) for n in args.cases]
    scale = DEFAULT_TIME_SCALE if args.time_scale is None else float(args.time_scale)
    if not scale > 0:
        raise ValueError(f"--time-scale must be > 0, got {scale}")
    settings = MatrixSettings(time_scale=scale, workdir=args.workdir, keep=args.workdir is not None)

    def progress(r) -> None:  # noqa: ANN001 - CaseResult
        print(f"{'PASS' if r.passed else 'FAIL'} {r.name:24s} {r.wall_s:6.1f} s wall  "
              + ("; ".join(r.failures) if r.failures else ""), flush=True)

    results = run_matrix(cases, settings, progress)
    if args.report is not None:
        command = "rtmd reliability" + (f" --cases {' '.join(args.cases)}" if args.cases else "") \
            + (f" --time-scale {scale:g}" if args.time_scale is not None else "") + f" --report {args.report}"
        write_section(args.report, MATRIX_HEADING,
                      matrix_section(cases, results, time_scale=scale, command=command))
        print(f"wrote {args.report}", file=sys.stderr)
    return 0 if all(r.passed for r in results) else 1
