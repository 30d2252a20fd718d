"""Tables, CSV, JSON and the results page of closed-loop runs.

Everything here formats figures computed by :mod:`rtmd.experiment.harness`;
nothing is typed by hand. The paper's table (:data:`PAPER_FIGURES`) is shown
beside the rows it has. Files are written atomically (temporary name, then
rename), so a failed report never leaves half a page.

Temperatures C, energies kWh, times s.
"""
from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rtmd.core.atomic import write_text_atomic
from rtmd.core.indicators import INDICATOR_KEYS, Indicators
from rtmd.experiment.harness import RunResult
from rtmd.experiment.scenarios import PAPER_FIGURES, RTM_BAND_C

__all__ = [
    "TableRow",
    "run_slug",
    "table_rows",
    "markdown_table",
    "rich_table",
    "write_run_csv",
    "write_json",
    "INDICATOR_HEADERS",
    "SURFACE_HEADERS",
    "surface_markdown",
    "surface_family_markdown",
    "controller_label",
]

#: Column headers of the four indicators, in the paper's order.
INDICATOR_HEADERS: tuple[str, ...] = ("avg,stat", "ref,stat", "avg,global", "ref,global")
#: Columns of the cavity surface table (issue 17), after scenario, controller and source.
SURFACE_HEADERS: tuple[str, ...] = ("surface RMS at t_f", "surface RMS [t_i,t_f]", "max-min at t_f",
                                    "max-min [t_i,t_f]", "max-min on the ramp into the final hold",
                                    "estimate error RMS in holds", "estimate error max in holds",
                                    "error / stated std, RMS")
#: Decimals shown for temperatures and energies.
DECIMALS_C = 2
DECIMALS_KWH = 2
DECIMALS_CURE = 3


@dataclass(frozen=True)
class TableRow:
    """One line of the paper-style table.

    Attributes
    ----------
    scenario, controller, plant : what ran (plant: the overrides' label).
    source : "true" (true temperatures), "readings" (thermocouple readings) or "paper".
    values : the four indicators, C (avg,stat, ref,stat, avg,global, ref,global).
    max_dev_c : max |T - T_ref| in [t_i, t_f], C (None for the paper).
    final_hold_max_dev_c : max |T - T_ref| in the final hold, C (None for the paper).
    energy_kwh : electrical energy to t_f, kWh (None for the paper).
    degree_of_cure : at t_f (None outside S2 and for the paper).
    """

    scenario: str
    controller: str
    plant: str
    source: str
    values: tuple[float, float, float, float]
    max_dev_c: float | None
    final_hold_max_dev_c: float | None
    energy_kwh: float | None
    degree_of_cure: float | None


def controller_label(r: RunResult) -> str:
    """The controller's name in tables: ``symmetric``, or ``symmetric + field`` with the field cost (issue 17)."""
    return r.controller + (" + field" if r.field_cost else "")


def run_slug(r: RunResult) -> str:
    """File-name stem of a run: ``S1-symmetric`` (nominal) or ``S1-symmetric-k=33`` style."""
    base = f"{r.scenario}-{r.controller}" + ("-field" if r.field_cost else "")
    if r.overrides.nominal:
        return base
    safe = "".join(c if c.isalnum() or c in "=.-+" else "_" for c in r.overrides.label().replace(" ", "_"))
    return f"{base}-{safe}"


def _values(ind: Indicators) -> tuple[float, float, float, float]:
    avg_stat, ref_stat, avg_global, ref_global = (float(getattr(ind, k)) for k in INDICATOR_KEYS)
    return avg_stat, ref_stat, avg_global, ref_global


def table_rows(results: Sequence[RunResult], *, paper: bool = True) -> list[TableRow]:
    """Rows per run: true temperatures, readings, and the paper's figures where it has them."""
    rows: list[TableRow] = []
    for r in results:
        cure = r.degree_of_cure if r.scenario == "S2" else None
        plant = r.overrides.label()
        for source, ind, hold in (("true", r.from_truth, r.final_hold_max_dev_true_c),
                                  ("readings", r.from_readings, r.final_hold_max_dev_readings_c)):
            rows.append(TableRow(r.scenario, controller_label(r), plant, source, _values(ind), ind.max_abs_deviation_c,
                                 hold, r.energy_kwh, cure))
        key = (r.scenario, r.controller)
        if paper and key in PAPER_FIGURES and r.overrides.nominal:
            rows.append(TableRow(r.scenario, r.controller, plant, "paper", PAPER_FIGURES[key], None, None, None, None))
    return rows


def _fmt(v: float | None, decimals: int = DECIMALS_C) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{decimals}f}"


_HEADERS = ("scenario", "controller", "source", *INDICATOR_HEADERS, "max dev [t_i,t_f]", "max dev final hold",
            "energy kWh", "cure")


def _cells(row: TableRow) -> list[str]:
    return [row.scenario, row.controller, row.source, *[_fmt(v) for v in row.values], _fmt(row.max_dev_c),
            _fmt(row.final_hold_max_dev_c), _fmt(row.energy_kwh, DECIMALS_KWH),
            _fmt(row.degree_of_cure, DECIMALS_CURE)]


def markdown_table(rows: Sequence[TableRow], *, with_plant: bool = False) -> str:
    """A GitHub-markdown table of ``rows`` (indicators C, energy kWh)."""
    headers = list(_HEADERS)
    if with_plant:
        headers.insert(2, "plant")
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for row in rows:
        cells = _cells(row)
        if with_plant:
            cells.insert(2, row.plant)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def rich_table(rows: Sequence[TableRow], *, title: str = "Indicators (C)", with_plant: bool = False) -> Any:
    """The same table as a :class:`rich.table.Table` for the console (paper rows dimmed)."""
    from rich.table import Table

    headers = list(_HEADERS)
    if with_plant:
        headers.insert(2, "plant")
    table = Table(title=title, header_style="bold")
    for i, h in enumerate(headers):
        table.add_column(h, justify="left" if i < (4 if with_plant else 3) else "right")
    for row in rows:
        cells = _cells(row)
        if with_plant:
            cells.insert(2, row.plant)
        table.add_row(*cells, style="dim" if row.source == "paper" else None)
    return table


def write_run_csv(r: RunResult, path: str | Path) -> Path:
    """The run's samples as CSV: time, reference, readings, true temperatures, duties, energy, cure."""
    s = r.samples
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["t_s", "reference_c", *[f"{x}_reading_c" for x in r.sensor_ids],
                *[f"{x}_true_c" for x in r.sensor_ids], *[f"{h}_duty" for h in r.heater_ids],
                "energy_kwh", "degree_of_cure"])
    for k in range(s.t_s.size):
        w.writerow([f"{s.t_s[k]:.1f}", f"{s.reference_c[k]:.4f}",
                    *["" if not np.isfinite(v) else f"{v:.2f}" for v in s.readings_c[k]],
                    *[f"{v:.4f}" for v in s.true_c[k]], *[f"{v:.4f}" for v in s.duties[k]],
                    f"{s.energy_kwh[k]:.5f}", f"{s.degree_of_cure[k]:.5f}"])
    return write_text_atomic(path, out.getvalue())


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json(results: Iterable[RunResult], path: str | Path, *, extra: dict[str, Any] | None = None) -> Path:
    """One object per run (scenario x controller x plant), keys named after the indicators.

    The file holds ``{"runs": [...], "paper": {...}, "rtm_band_c": 3.0, **extra}``; each run's
    ``from_readings`` and ``from_true_temperatures`` carry ``rmse_avg_stat_c``, ``rmse_ref_stat_c``,
    ``rmse_avg_global_c``, ``rmse_ref_global_c`` and ``max_abs_deviation_c``.
    """
    doc: dict[str, Any] = {
        "runs": [r.as_dict() for r in results],
        "paper": {f"{s}/{c}": dict(zip(INDICATOR_KEYS, v, strict=True)) for (s, c), v in PAPER_FIGURES.items()},
        "rtm_band_c": RTM_BAND_C,
    }
    if extra:
        doc.update(extra)
    return write_text_atomic(path, json.dumps(_jsonable(doc), indent=2) + "\n")


def _surface_lines(r: RunResult, first: Sequence[str]) -> list[str]:
    """The table rows of one run's true and estimated surface, after the cells ``first``."""
    out = []
    for name, si in (("true", r.surface_true), ("estimate", r.surface_est)):
        if si is None:
            continue
        err = [_fmt(r.field_error_holds_rms_c), _fmt(r.field_error_holds_max_c),
               _fmt(r.field_error_holds_z_rms)] if name == "estimate" else ["", "", ""]
        out.append("| " + " | ".join([
            *first, name, _fmt(si.spread_stat_c), _fmt(si.spread_global_c), _fmt(si.range_stat_c),
            _fmt(si.range_max_c), _fmt(si.range_max_ramp_c), *err]) + " |")
    return out


def surface_markdown(results: Sequence[RunResult]) -> str:
    """The cavity surface homogeneity per run (issue 17): from the plant's true field and the estimate, C.

    Area-weighted RMS spread at t_f and over [t_i, t_f] (Eqs. RMSE_eq1/eq3 over the surface nodes),
    max - min at t_f, over the window and on the ramp into the final hold; the estimate's error
    against the truth in the holds (at the control cycles). "-" where a run has no such figure.
    """
    headers = ["scenario", "controller", "plant", "field", *SURFACE_HEADERS]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for r in results:
        lines += _surface_lines(r, (r.scenario, controller_label(r), r.overrides.label()))
    return "\n".join(lines)


def surface_family_markdown(pairs: Sequence[tuple[str, RunResult]]) -> str:
    """The cavity surface homogeneity of each robustness run, true field and estimate (issue 17), C."""
    headers = ["case", "scenario", "ROM", "controller", "field", *SURFACE_HEADERS]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for case, r in pairs:
        lines += _surface_lines(r, (case, r.scenario, "nominal" if r.rom == "nominal" else Path(r.rom).name,
                                    controller_label(r)))
    return "\n".join(lines)


def robustness_markdown(pairs: Sequence[tuple[str, RunResult]]) -> str:
    """Per case, scenario and controller: the four indicators (true temperatures), final-hold max dev, energy."""
    headers = ["case", "scenario", "controller", *INDICATOR_HEADERS, "max dev final hold",
               "same after Np Ts", "heaters at full on the ramp", "energy kWh", "alarms"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for case, r in pairs:
        lines.append("| " + " | ".join([
            case, r.scenario, r.controller, *[_fmt(v) for v in _values(r.from_truth)],
            _fmt(r.final_hold_max_dev_true_c), _fmt(r.settled_max_dev_true_c), f"{r.ramp_saturation:.0%}",
            _fmt(r.energy_kwh, DECIMALS_KWH), str(len(r.alarms))]) + " |")
    return "\n".join(lines)


def verdicts_markdown(verdicts: Sequence[Any]) -> str:
    """The robustness verdicts of the symmetric MPC (band and PID comparison) as a table."""
    headers = ["case", "scenario", "symmetric max dev final hold", f"<= {RTM_BAND_C:g} C", "after Np Ts",
               "ramp into hold: kW needed / available", "symmetric avg,global", "PID avg,global", "below PID"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for v in verdicts:
        b = v.ramp_budget
        budget = "-" if b is None else (f"{b.needed_w / 1e3:.2f} / {b.available_w / 1e3:.2f}"
                                        + ("" if b.feasible else " (**infeasible**)"))
        lines.append("| " + " | ".join([
            v.case, v.scenario, _fmt(v.final_hold_max_dev_c), "yes" if v.within_band else "**no**",
            _fmt(v.settled_max_dev_c), budget,
            _fmt(v.avg_global_c), _fmt(v.pid_avg_global_c),
            "-" if v.below_pid is None else ("yes" if v.below_pid else "**no**")]) + " |")
    return "\n".join(lines)


def reproducibility_markdown(pairs: Sequence[tuple[str, RunResult]], spread: Any) -> str:
    """Indicators (true temperatures, 4 decimals) per solver variant and their largest difference."""
    headers = ["solver", *INDICATOR_HEADERS, "max dev [t_i,t_f]", "fallbacks", "wall s"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for name, r in pairs:
        lines.append("| " + " | ".join([name, *[f"{v:.4f}" for v in _values(r.from_truth)],
                                        f"{r.from_truth.max_abs_deviation_c:.4f}", str(r.n_fallbacks),
                                        f"{r.wall_s:.0f}"]) + " |")
    lines.append("| largest difference | " + " | ".join(f"{v:.4f}" for v in spread.per_indicator_c.values())
                 + " | | |")
    return "\n".join(lines)


def targets_markdown(checks: Sequence[Any]) -> str:
    """The issue's targets as a list: met, MISSED or not evaluated, with the figures compared."""
    mark = {True: "met", False: "**MISSED**", None: "not evaluated"}
    return "\n".join(f"- {mark[c.passed]}: {c.name}. {c.detail}" for c in checks)


def alarms_markdown(results: Sequence[RunResult]) -> str:
    """Alarms the daemon's safety layer raised, per run ("none" when no run raised any)."""
    lines = []
    for r in results:
        for a in r.alarms:
            lines.append(f"- {r.scenario} {r.controller} ({r.overrides.label()}), t = {a.get('t_s', 0):.0f} s, "
                         f"{a.get('code')}: {a.get('message')}")
    return "\n".join(lines) if lines else "none"


def results_page(*, command: str, bench: Any, results: Sequence[RunResult], figures: dict[str, list[str]],
                 comparison_figures: dict[str, str], checks: Sequence[Any],
                 robustness: Sequence[tuple[str, RunResult]] = (), verdicts: Sequence[Any] = (),
                 reproducibility: Sequence[tuple[str, RunResult]] = (), spread: Any = None) -> str:
    """The markdown results page (docs/results.md): targets, tables per scenario, figures, robustness.

    ``figures`` maps a run's slug to its figure paths relative to the page; ``comparison_figures``
    a scenario to its comparison figure.
    """
    from rtmd import __version__
    from rtmd.daemon.config import ModelConfig

    out = [
        "# Results: the paper's experimental analysis in closed loop",
        "",
        f"Generated by `{command}` (rtmd {__version__}); do not edit by hand, rerun the command.",
        "",
        "Each run goes through the daemon's control loop (recipe -> Kalman perturbation observer -> controller -> "
        "validated duties -> simulated station in process) against the high-fidelity plant (variable convection, "
        "thermocouple model with lag, noise and 0.1 C steps; dry preform, injection and exotherm in S2). The "
        f"controllers use the shipped ROM of the default configuration (`[model] rom = \"{ModelConfig().rom}\"`, "
        "docs/rom.md; identified on the nominal plant); `+ field`: the controller's cost weighs the cavity surface "
        "field (issue 17; by default on for the extended and symmetric MPC). Indicators (Eqs. RMSE_eq1..4) "
        "are computed from samples every "
        f"{bench.sample_period_s:g} s over the fitted sensors, from the thermocouple readings (as the paper) and from "
        "the plant's true temperatures at the same points (a calibration offset hides in the readings).",
        "",
        f"Bench: plant resolution `{bench.resolution}`, supervision every {bench.supervision_period_s:g} s, "
        f"station inputs refreshed every {bench.station_refresh_s:g} s, {bench.plant_cycles_per_step} PWM cycles per "
        f"plant step, sensor-noise seed {bench.seed}. Paper rows: the paper's table (empty mold, molding).",
        "",
        "## Targets of issue 5",
        "",
        targets_markdown(checks),
        "",
    ]
    for scenario in sorted({r.scenario for r in results}):
        runs = [r for r in results if r.scenario == scenario]
        first = runs[0]
        out += [f"## {scenario}: {_scenario_line(first)}", "",
                f"Window t_i = {first.window_s[0]:.0f} s, t_f = {first.window_s[1]:.0f} s; final hold "
                f"{first.final_hold_s[0]:.0f}..{first.final_hold_s[1]:.0f} s; fitted {', '.join(_span(first.fitted))}. "
                "Indicators in C, energy from the recipe start to t_f.", "",
                markdown_table(table_rows(runs), with_plant=any(not r.overrides.nominal for r in runs)), ""]
        if any(r.surface_true is not None for r in runs):
            out += ["Cavity surface (issue 17; both cavity faces, area-weighted, rtmd/plant/surface.py), C:", "",
                    surface_markdown(runs), ""]
        if scenario in comparison_figures:
            out += [f"![{scenario} spread per controller]({comparison_figures[scenario]})", ""]
        for r in runs:
            for f in figures.get(run_slug(r), []):
                out += [f"![{run_slug(r)}]({f})", ""]
    if robustness:
        out += ["## Robustness", "",
                "The controllers and the ROM stay configured for the nominal mold; the plant differs "
                "(`--plant` overrides). Indicators from the true temperatures, C.", "",
                robustness_markdown(robustness), "", verdicts_markdown(verdicts), ""]
    if reproducibility:
        out += ["## Reproducibility of the standard MPC across solver settings", "",
                "Same S1 run, different QP solver settings; indicators from the true temperatures, C.", "",
                reproducibility_markdown(reproducibility, spread), ""]
    every = list({id(r): r for r in [*results, *[r for _, r in robustness], *[r for _, r in reproducibility]]}
                 .values())
    out += ["## Alarms raised by the safety layer during the runs", "", alarms_markdown(every), ""]
    return "\n".join(out)


def _scenario_line(r: RunResult) -> str:
    from rtmd.experiment.scenarios import get_scenario

    return get_scenario(r.scenario).description


def _span(ids: Sequence[str]) -> list[str]:
    return [f"{ids[0]}..{ids[-1]}"] if len(ids) > 2 else list(ids)


#: Issue 16's bar for the MPC against the tuned PID on the same plant: at most this ratio on both
#: global indicators, and at most :data:`PID_RATIO_STAT` on both stationary ones.
PID_RATIO_GLOBAL = 0.5
PID_RATIO_STAT = 0.7


def family_markdown(pairs: Sequence[tuple[str, RunResult]]) -> str:
    """The robustness family: per case and scenario, each controller's indicators (true temperatures),
    each MPC's ratio to the PID on the same plant (issue 16: <= 0.5x global, <= 0.7x stationary) and the
    observer's error at the virtual nodes over the final hold (S2; issue 16: <= 0.3 C RMS)."""
    headers = ["case", "scenario", "ROM", "controller", *INDICATOR_HEADERS, "max dev final hold",
               "x PID (avg,stat / ref,stat / avg,global / ref,global)", "virtual nodes RMS final hold", "alarms"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    pid = {(case, r.scenario, r.rom): r for case, r in pairs if r.controller == "pid"}
    for case, r in pairs:
        base = pid.get((case, r.scenario, r.rom))
        if r.controller == "pid" or base is None:
            ratio = "-"
        else:
            parts = []
            for k, (v, b) in enumerate(zip(_values(r.from_truth), _values(base.from_truth), strict=True)):
                bar = PID_RATIO_STAT if k < 2 else PID_RATIO_GLOBAL
                q = v / b if b > 0 else float("inf")
                parts.append(f"{q:.2f}" if q <= bar else f"**{q:.2f}**")
            ratio = " / ".join(parts)
        lines.append("| " + " | ".join([
            case, r.scenario, "nominal" if r.rom == "nominal" else Path(r.rom).name, controller_label(r),
            *[_fmt(v) for v in _values(r.from_truth)], _fmt(r.final_hold_max_dev_true_c), ratio,
            _fmt(r.virtual_error_final_hold_rms_c), str(len(r.alarms))]) + " |")
    return "\n".join(lines)


def robustness_page(*, command: str, bench: Any, pairs: Sequence[tuple[str, RunResult]],
                    cases: Sequence[Any]) -> str:
    """The markdown page of a robustness run (docs/robustness.md): the plants, the table, the alarms."""
    from rtmd import __version__
    from rtmd.daemon.config import ModelConfig

    out = [
        "# Robustness: the controllers on molds that differ from their model",
        "",
        f"Generated by `{command}` (rtmd {__version__}); do not edit by hand, rerun the command.",
        "",
        "Each run goes through the daemon's control loop against the high-fidelity plant with the overrides "
        "below; the controllers, the observer and their settings stay as configured for the nominal mold "
        f"(nothing is tuned per plant). ROM `nominal`: the shipped ROM of the default configuration "
        f"(`[model] rom = \"{ModelConfig().rom}\"`); otherwise the artifact named. Controller `+ field`: its cost "
        "weighs the cavity surface field (issue 17; by default on for the extended and symmetric MPC). "
        "Indicators (Eqs. RMSE_eq1..4) from the plant's true temperatures at the fitted sensors "
        "(S1: T1..T14, S2: T1..T6), C. Ratios to the tuned PID on the same plant and ROM; bold where above "
        f"issue 16's bar ({PID_RATIO_STAT:g}x on the stationary, {PID_RATIO_GLOBAL:g}x on the global indicators).",
        "",
        f"Bench: plant resolution `{bench.resolution}`, supervision every {bench.supervision_period_s:g} s, "
        f"sensor-noise seed {bench.seed}.",
        "",
        "## Plants",
        "",
        "| case | `--plant` overrides |",
        "|---|---|",
        *[f"| {c.name} | {' '.join(c.items) or '-'} |" for c in cases],
        "",
        "## Indicators",
        "",
        family_markdown(pairs),
        "",
    ]
    runs = list({id(r): r for _, r in pairs}.values())
    if any(r.surface_true is not None for r in runs):
        out += ["## Cavity surface (issue 17)", "",
                ("Both cavity faces, area-weighted (rtmd/plant/surface.py), from the plant's true field and from "
                 "the estimate (at the field map of the run's ROM), C; ROM as in the table above."), "",
                surface_family_markdown(pairs), ""]
    out += [
        "## Alarms raised by the safety layer during the runs",
        "",
        alarms_markdown(list({id(r): r for _, r in pairs}.values())),
        "",
    ]
    return "\n".join(out)
