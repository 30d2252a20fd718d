"""``rtmd records``: list runs, show a run's summary, export its cycles as CSV, plot it."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``records`` subcommand with ``list``, ``summary``, ``export`` and ``plot``."""
    p = sub.add_parser("records", help="run records: list, summary, export, plot")
    p.add_argument("--db", type=Path, default=None, help="records database (default: from --config)")
    p.add_argument("--config", type=Path, default=None, help="daemon config naming the database")
    s = p.add_subparsers(dest="records_cmd", metavar="ACTION", required=True)
    s.add_parser("list", help="list the runs")
    sm = s.add_parser("summary", help="a run's summary (indicators, energy, cure)")
    sm.add_argument("run", type=int, help="run id (-1: the latest)")
    ex = s.add_parser("export", help="export a run's cycles")
    ex.add_argument("run", type=int, help="run id (-1: the latest)")
    ex.add_argument("--csv", action="store_true", required=True, help="CSV (the only format)")
    ex.add_argument("--out", type=Path, default=None, help="output file (default stdout)")
    pl = s.add_parser("plot", help="plot a run (readings, reference, duties)")
    pl.add_argument("run", type=int, help="run id (-1: the latest)")
    pl.add_argument("--out", type=Path, default=None, help="PNG file (default run-<id>.png)")
    p.set_defaults(func=run)


def _db(args: argparse.Namespace) -> Path:
    if args.db is not None:
        return args.db
    from rtmd.daemon.config import DaemonConfig, load_config
    cfg = load_config(args.config) if args.config is not None else DaemonConfig().resolve_paths(Path.cwd())
    return cfg.records.path


def run(args: argparse.Namespace) -> int:
    """Run the records action."""
    import numpy as np

    from rtmd.daemon.records import RecordsReader

    reader = RecordsReader(_db(args))
    if args.records_cmd == "list":
        for r in reader.runs():
            ref = "" if not r.summary or r.summary.get("rmse_ref_global_c") is None else \
                f"  ref,global {r.summary['rmse_ref_global_c']:.2f} C"
            print(f"{r.id:4d}  {r.recipe or '-':8s} {r.controller:10s} {r.status:9s} {r.reason or ''}{ref}")
        return 0
    info = reader.run(args.run)
    if args.records_cmd == "summary":
        print(json.dumps({"run": info.id, "recipe": info.recipe, "status": info.status, "reason": info.reason,
                          "summary": info.summary}, indent=2))
        return 0
    if args.records_cmd == "export":
        if args.out is None:
            n = reader.export_csv(info.id, sys.stdout)
        else:
            with open(args.out, "w", newline="") as f:
                n = reader.export_csv(info.id, f)
            print(f"wrote {n} cycles to {args.out}")
        return 0
    from rtmd.plots import plot_tracking

    cyc = reader.cycles(info.id)
    if len(cyc["t_s"]) == 0:
        raise ValueError(f"run {info.id} has no recorded cycles to plot")
    power = cyc["duties"] * np.asarray(info.rated_w)
    out = args.out or Path(f"run-{info.id}.png")
    plot_tracking(out, cyc["t_s"], cyc["readings_c"], info.sensor_ids, reference_c=cyc["reference_c"],
                  power_w=power, power_labels=info.heater_ids,
                  title=f"run {info.id}: {info.recipe or '-'} with {info.controller} ({info.status})")
    print(f"wrote {out}")
    return 0
