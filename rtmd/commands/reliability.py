"""``rtmd reliability [--cases NAME ...] [--time-scale S] --report docs/reliability.md``: the fault matrix.

Runs each case of :data:`rtmd.reliability.cases.CASES` (or the named ones) with the station
and the daemon as separate processes over Modbus TCP (:mod:`rtmd.reliability.runner`), then
the CAN path's cases (:data:`rtmd.reliability.can_matrix.CAN_CASES`, in process on a virtual
bus), prints one line per case, and writes each table into its section of the report ("Fault
matrix", "Fault matrix: CAN path"). Exit status 0 when every case passed, 1 otherwise.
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
    p.add_argument("--path", choices=("both", "modbus", "can"), default="both",
                   help="which matrix: Modbus TCP processes, the in-process CAN bus, or both (default)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the selected cases; write the report; 0 if all passed."""
    from rtmd.reliability.can_matrix import CAN_CASES, CAN_SUPERVISION_S, CAN_TIME_SCALE, run_can_matrix
    from rtmd.reliability.cases import CASES, case_by_name
    from rtmd.reliability.report import (
        CAN_MATRIX_HEADING,
        MATRIX_HEADING,
        can_matrix_section,
        matrix_section,
        write_section,
    )
    from rtmd.reliability.runner import DEFAULT_TIME_SCALE, MatrixSettings, run_matrix

    want_modbus, want_can = args.path in ("both", "modbus"), args.path in ("both", "can")
    if args.list:
        for c in (list(CASES) if want_modbus else []) + (list(CAN_CASES) if want_can else []):
            print(f"{c.name:24s} {c.fault}")
        return 0
    can_names = {c.name for c in CAN_CASES}
    if args.cases:
        cases = [case_by_name(n) for n in args.cases if n not in can_names]
        can_cases = [c for c in CAN_CASES if c.name in args.cases]
    else:
        cases = list(CASES) if want_modbus else []
        can_cases = list(CAN_CASES) if want_can else []
    scale = DEFAULT_TIME_SCALE if args.time_scale is None else float(args.time_scale)
    if not scale > 0:
        raise ValueError(f"--time-scale must be > 0, got {scale}")
    settings = MatrixSettings(time_scale=scale, workdir=args.workdir, keep=args.workdir is not None)

    def progress(r) -> None:
        print(f"{'PASS' if r.passed else 'FAIL'} {r.name:24s} {r.wall_s:6.1f} s wall  "
              + ("; ".join(r.failures) if r.failures else ""), flush=True)

    results = run_matrix(cases, settings, progress) if cases else []
    can_results = run_can_matrix(can_cases, workdir=args.workdir, keep=args.workdir is not None,
                                 progress=progress) if can_cases else []
    if args.report is not None:
        command = "rtmd reliability" + (f" --cases {' '.join(args.cases)}" if args.cases else "") \
            + (f" --time-scale {scale:g}" if args.time_scale is not None else "") \
            + (f" --path {args.path}" if args.path != "both" else "") + f" --report {args.report}"
        if cases:
            write_section(args.report, MATRIX_HEADING,
                          matrix_section(cases, results, time_scale=scale, command=command))
        if can_cases:
            write_section(args.report, CAN_MATRIX_HEADING,
                          can_matrix_section(can_cases, can_results, time_scale=CAN_TIME_SCALE,
                                             supervision_s=CAN_SUPERVISION_S, command=command))
        print(f"wrote {args.report}", file=sys.stderr)
    return 0 if all(r.passed for r in results + can_results) else 1
