"""``rtmd records``: list runs, show a run's summary, export its cycles, samples or events, plot it.

The database is opened read-only without writing anything (``rtmd.daemon.records.open_read_only``),
so an operator in the service's group reads it whether the daemon runs or not. It is found by
:func:`rtmd.daemon.locate.find_daemon` (``--db``, ``--config``, ``--mold NAME``, ``$RTMD_CONFIG``,
``/etc/rtmd/rtmd.toml``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from rtmd.commands.ctl import add_daemon_arguments
from rtmd.core.atomic import atomic_open

__all__ = ["register", "run", "format_report"]

#: Export formats; csv is the default.
FORMATS = ("csv", "parquet")
#: Tables a run exports (rtmd.daemon.records.EXPORT_TABLES).
TABLES = ("cycles", "samples", "events")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``records`` subcommand with ``list``, ``summary``, ``export`` and ``plot``."""
    p = sub.add_parser("records", help="run records: list, summary, export, plot",
                       description="Read the run records (read-only: works for the service's group whether "
                                   "the daemon runs or not). The database is found from --db, --config, "
                                   "--mold NAME, $RTMD_CONFIG or /etc/rtmd/rtmd.toml, in that order.")
    add_daemon_arguments(p, path_flag="--db", path_help="the records database itself (overrides the config)")
    s = p.add_subparsers(dest="records_cmd", metavar="ACTION", required=True)
    ls = s.add_parser("list", help="list the runs")
    ls.add_argument("--json", action="store_true", help="JSON lines, one per run (for scripts)")
    sm = s.add_parser("summary", help="a run's summary: status and why it ended, times, energy, cure, indicators")
    sm.add_argument("run", type=int, help="run id (-1: the latest)")
    sm.add_argument("--json", action="store_true", help="the summary as JSON (for scripts)")
    ex = s.add_parser("export", help="export a run's cycles, samples or events (CSV or Parquet)")
    ex.add_argument("run", type=int, help="run id (-1: the latest)")
    ex.add_argument("--table", choices=TABLES, default="cycles",
                    help="cycles (one row per control cycle, default), samples (the 10 s indicator samples) "
                         "or events (recipe events, operator commands with the caller, alarms)")
    ex.add_argument("--format", choices=FORMATS, default="csv",
                    help="csv (default) or parquet (needs pyarrow: pip install 'rtmd[parquet]')")
    # the old spelling (when CSV was the only format and --csv was required) still works in scripts
    ex.add_argument("--csv", dest="format", action="store_const", const="csv", help=argparse.SUPPRESS)
    ex.add_argument("--out", type=Path, default=None, help="output file (default: stdout for CSV; "
                                                           "run-<id>-<table>.parquet for Parquet)")
    pl = s.add_parser("plot", help="plot a run: readings and reference, heater powers by group; or its "
                                   "estimated cavity surface at a plant time (--field T_S)")
    pl.add_argument("run", type=int, help="run id (-1: the latest)")
    pl.add_argument("--out", type=Path, default=None,
                    help="PNG file (default run-<id>.png; with --field run-<id>-field-<T_S>s.png)")
    pl.add_argument("--field", type=_plant_time, default=None, metavar="T_S",
                    help="the estimated cavity surface of the last cycle at or before plant time T_S (s): a "
                         "heatmap per face, the thermocouples marked, the cold and hot spots labelled")
    pl.add_argument("--mold-file", type=Path, default=None,
                    help="mold definition naming the heater groups (default: the config's mold, else the "
                         "shipped reference mold)")
    p.set_defaults(func=run)


def _plant_time(text: str) -> float:
    """``--field``'s plant time, s: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a plant time in s: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite plant time: {text!r}")
    return v


def _locate(args: argparse.Namespace) -> tuple[Path, Path | None]:
    """(database, mold definition file or None)."""
    from rtmd.daemon.locate import find_daemon

    found = find_daemon(db=args.db, config=args.config, mold=args.mold)
    if found.records is None:
        raise ValueError(f"no records database from {found.source}")
    return found.records, found.mold_path


#: Seconds per minute and per hour.
S_PER_MIN, S_PER_H = 60.0, 3600.0


def _duration(s: float) -> str:
    """A wall-clock duration (s) as ``2.50 h``, ``12.3 min`` or ``9.9 s``."""
    return f"{s / S_PER_H:.2f} h" if s >= S_PER_H else f"{s / S_PER_MIN:.1f} min" if s >= S_PER_MIN else f"{s:.1f} s"


def format_report(r: dict[str, Any]) -> str:
    """The human text of a run's report (:meth:`rtmd.daemon.records.RecordsReader.report`); never ``null``."""
    lines = [f"run {r['run']}: recipe {r['recipe']} with {r['controller']}: {r['status']} ({r['reason']})"]
    when = f"started {r['started_utc']}"
    if "ended_utc" in r:
        when += f", ended {r['ended_utc']} ({_duration(r['duration_wall_s'])} wall-clock)"
    lines.append(when)
    span = r.get("plant_time_s")
    lines.append(f"{r['cycles']} cycles, {r['samples']} samples"
                 + (f", plant time {span[0]:.0f} .. {span[1]:.0f} s" if span else ""))
    lines.append(f"energy {r['energy_kwh']:.2f} kWh"
                 + (f", degree of cure {r['degree_of_cure']:.3f}" if "degree_of_cure" in r else ""))
    lines.append("alarms raised: " + (", ".join(r["alarms_raised"]) or "none"))
    ind = r["indicators"]
    if isinstance(ind, str):
        lines.append(f"indicators: {ind}")
    else:
        lines.append(f"indicators over {', '.join(ind['sensors'])} in [{ind['window_s'][0]:.0f}, "
                     f"{ind['window_s'][1]:.0f}] s ({ind['n_samples']} samples):")
        names = {"rmse_avg_stat_c": "RMSE avg,stat", "rmse_ref_stat_c": "RMSE ref,stat",
                 "rmse_avg_global_c": "RMSE avg,global", "rmse_ref_global_c": "RMSE ref,global",
                 "max_abs_deviation_c": "max |deviation|"}
        for k, label in names.items():
            if k in ind:
                lines.append(f"  {label:17s} {ind[k]:.2f} C")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the records action."""
    from rtmd.daemon.records import RecordsReader

    db, mold_path = _locate(args)
    reader = RecordsReader(db)
    try:
        return _action(args, reader, mold_path)
    finally:
        reader.close()


def _action(args: argparse.Namespace, reader: Any, mold_path: Path | None) -> int:
    from rtmd.daemon.records import iso_utc

    if args.records_cmd == "list":
        runs = reader.runs()
        if args.json:
            for r in runs:
                print(json.dumps({k: v for k, v in {
                    "run": r.id, "recipe": r.recipe, "controller": r.controller, "status": r.status,
                    "reason": r.reason, "started_utc": iso_utc(r.started_wall),
                    "ended_utc": None if r.ended_wall is None else iso_utc(r.ended_wall)}.items() if v is not None}))
            return 0
        if not runs:
            print(f"no runs in {reader.path}")
        for r in runs:
            ref = "" if not r.summary or r.summary.get("rmse_ref_global_c") is None else \
                f"  RMSE ref,global {r.summary['rmse_ref_global_c']:.2f} C"
            print(f"{r.id:4d}  {iso_utc(r.started_wall)[:19]}Z  {r.recipe or '-':8s} {r.controller:10s} "
                  f"{r.status:9s} {r.reason or ''}{ref}")
        return 0
    info = reader.run(args.run)
    if args.records_cmd == "summary":
        report = reader.report(info.id)
        print(json.dumps(report, indent=2) if args.json else format_report(report))
        return 0
    if args.records_cmd == "export":
        return _export(args, reader, info.id)
    return _plot(args, reader, info, mold_path)


def _export(args: argparse.Namespace, reader: Any, run_id: int) -> int:
    if args.format == "parquet":
        out = args.out or Path(f"run-{run_id}-{args.table}.parquet")
        n = reader.export_parquet(run_id, out, args.table)
        print(f"wrote {n} {args.table} rows of run {run_id} to {out}")
        return 0
    if args.out is None:
        reader.export_csv(run_id, sys.stdout, args.table)
        return 0
    with atomic_open(args.out, "w", newline="") as f:
        n = reader.export_csv(run_id, f, args.table)
    print(f"wrote {n} {args.table} rows of run {run_id} to {args.out}")
    return 0


def _plot_field(args: argparse.Namespace, reader: Any, info: Any) -> int:
    """``records plot RUN --field T_S``: the recorded surface estimate of the cycle at or before T_S."""
    import numpy as np

    from rtmd.core.indicators import field_range, field_spread
    from rtmd.plots import plot_surface

    fmap = reader.field_map(info.id)
    if fmap is None:
        raise ValueError(f"run {info.id} recorded no cavity surface (the daemon had no field map for its ROM, "
                         f"or the records predate it)")
    rec = reader.field_at(info.id, args.field)
    if rec is None:
        raise ValueError(f"run {info.id} has a field map but no recorded surface cycle")
    n = fmap.points_mm.shape[0]
    if rec.temperatures_c.shape != (n,):
        raise ValueError(f"run {info.id}, cycle {rec.cycle}: {rec.temperatures_c.size} surface values for the "
                         f"map's {n} nodes")
    T = rec.temperatures_c
    ok = np.isfinite(T)
    spread = field_spread(T[ok], fmap.area_m2[ok]) if ok.any() else float("nan")
    rng = field_range(T[ok]) if ok.any() else float("nan")
    std = rec.std_c[np.isfinite(rec.std_c)]
    std_txt = f", node std up to {float(std.max()):.2f} C" if std.size else ""
    out = args.out or Path(f"run-{info.id}-field-{args.field:g}s.png")
    when = f"cycle {rec.cycle} at t = {rec.t_s:.0f} s" + ("" if rec.t_s <= args.field else
                                                           f" (the first recorded; asked {args.field:g} s)")
    plot_surface(out, [("estimate", fmap.points_mm, fmap.face, fmap.shape, T)], fmap.faces, fmap.thermocouples,
                 title=f"run {info.id} ({info.recipe or '-'}, {info.controller}): estimated cavity surface, {when}; "
                       f"spread {spread:.2f} C RMS, range {rng:.2f} C{std_txt}")
    print(f"wrote {out} ({when})")
    return 0


def _plot(args: argparse.Namespace, reader: Any, info: Any, mold_path: Path | None) -> int:
    import numpy as np

    from rtmd.mold import load_mold
    from rtmd.plots import heater_groups, plot_tracking

    if args.field is not None:
        return _plot_field(args, reader, info)
    cyc = reader.cycles(info.id)
    if len(cyc["t_s"]) == 0:
        raise ValueError(f"run {info.id} has no recorded cycles to plot")
    mold = load_mold(args.mold_file or mold_path)
    power = cyc["duties"] * np.asarray(info.rated_w)
    groups = heater_groups(mold, info.heater_ids)
    out = args.out or Path(f"run-{info.id}.png")
    plot_tracking(out, cyc["t_s"], cyc["readings_c"], info.sensor_ids, reference_c=cyc["reference_c"],
                  power_w=power, power_labels=info.heater_ids, power_groups=groups,
                  title=f"run {info.id}: {info.recipe or '-'} with {info.controller} ({info.status})")
    print(f"wrote {out}")
    return 0
