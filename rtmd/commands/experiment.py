"""``rtmd experiment``: the paper's experimental analysis in closed loop (issue 5).

    rtmd experiment S1|S2|all --controller pid|standard|extended|symmetric|all
                    [--json FILE] [--report docs/results.md] [--plant k=33 ...] [--resolution test]
    rtmd experiment robustness [--set family|faults] [--scenario S1 ...] [--jobs N] [--report docs/robustness.md]
    rtmd experiment reproducibility
    rtmd experiment floor [--hold 180 --hold 120] [--resolution test] [--whole-ramp] [--json FILE]
                          [--s2-ramp [--s2-ramp-temp 185 ...] [--s2-ramp-family] [--s2-ramp-only]]
                          [--report docs/floor.md]
                          (holds, and ramps at 2 C/min through them)

``S1``/``S2`` run one scenario with the chosen controllers; ``all`` runs both,
then the robustness set of faults and the solver reproducibility check (the full set).
``floor`` computes the homogeneity floor of issue 17 (rtmd/experiment/floor.py): the steady
duties minimising the cavity surface spread at each hold, beside those minimising the 14-point one;
``--s2-ramp`` adds the floor of T1..T6 on S2's final ramp with the filled cavity (issue 16).
``robustness`` runs a robustness set alone (default ``family``: the perturbed family of
issue 16, symmetric and extended MPC and the PID; ``faults``: the set ``all`` runs);
its ``--report`` is the robustness page.
Every run writes a CSV of its samples and two PNG figures under ``--out``; the
table (with the paper's figures beside) is printed; ``--json`` writes the
figures machine-readable; ``--report`` writes the results page and copies its
figures into ``figures/`` next to it. Fixed seeds: a rerun gives the same figures.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rtmd.core.atomic import write_text_atomic

__all__ = ["register", "run", "TARGETS"]

#: Positional targets of the command.
TARGETS = ("S1", "S2", "all", "robustness", "reproducibility", "floor")
#: Default folder of the per-run CSV and figures.
DEFAULT_OUT = Path("out/experiment")
#: Console width when the output is not a terminal (logs, pipes), characters.
CONSOLE_WIDTH = 140
#: Folder of the report's figures, relative to the report.
REPORT_FIGURES = "figures"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``experiment`` subcommand."""
    from rtmd.control.base import CONTROLLER_NAMES
    from rtmd.experiment.overrides import OVERRIDE_KEYS

    p = sub.add_parser("experiment", help="closed-loop S1/S2 with the paper's indicators, robustness, report",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", choices=TARGETS, help="scenario, 'all', 'robustness' or 'reproducibility'")
    p.add_argument("--controller", nargs="+", choices=[*CONTROLLER_NAMES, "all"], default=["all"],
                   help="controller(s) of S1/S2/all runs (default all); given with 'robustness', the "
                        "controllers run on the set's plants (default: the set's own, e.g. the family's "
                        "symmetric, extended and pid)")
    p.add_argument("--case", action="append", default=[], metavar="TEXT",
                   help="robustness: only the cases whose name contains TEXT (case-insensitive; repeatable)")
    p.add_argument("--plant", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="plant overrides of S1/S2/all runs: " + ", ".join(
                       f"{k} ({v})" for k, v in OVERRIDE_KEYS.items()).replace("%", "%%"))  # argparse formats help
    p.add_argument("--scenario", action="append", choices=["S1", "S2"],
                   help="scenarios of the robustness set (default S1 and S2)")
    p.add_argument("--set", dest="robustness_set", choices=["family", "faults"], default="family",
                   help="robustness set of the 'robustness' target (default family; 'all' runs faults)")
    p.add_argument("--jobs", type=int, default=1, help="closed loops run at once by 'robustness' (default 1)")
    p.add_argument("--commissioned", action="store_true",
                   help="robustness: also run every plant with a ROM commissioned on it (rtmd commission in "
                        "process, empty mold, within --commission-budget-h), beside the shipped ROM's rows")
    p.add_argument("--rom", type=Path, default=None, metavar="PATH",
                   help="robustness: also run every plant with this ROM artifact ([model] rom_path), beside the "
                        "shipped ROM's rows")
    p.add_argument("--commission-budget-h", type=float, default=12.0,
                   help="plant hours of each plant's commissioning (default 12)")
    p.add_argument("--commission-cache", type=Path, default=Path(".rtmd-commissioned"),
                   help="folder of the commissioned ROMs, one per plant, reused (default .rtmd-commissioned)")
    p.add_argument("--resolution", choices=["coarse", "test", "paper"], default="test",
                   help="plant resolution (the shipped ROM was identified at 'test')")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    field = p.add_mutually_exclusive_group()
    field.add_argument("--field-cost", action="store_true",
                       help="S1/S2/all/robustness: every MPC variant runs with the cavity surface field cost "
                            "(issue 17; controller setting field_cost = true, on the map beside the ROM; by "
                            "default the extended and symmetric MPC have it; the PID is unchanged)")
    field.add_argument("--no-field-cost", action="store_true",
                       help="S1/S2/all/robustness: the MPC controllers run without the field cost "
                            "(field_cost = false: the variant issue 17's +0.05 C rule compares with)")
    p.add_argument("--field-spread-weight", type=float, default=None, metavar="Q",
                   help="q_s of the field cost instead of the default (the weight sweep of docs/field.md)")
    p.add_argument("--field-ramp-factor", type=float, default=None, metavar="C",
                   help="the factor on the field cost's terms at ramp instants instead of the "
                        "default (0..1; docs/field.md)")
    p.add_argument("--corner-weight", type=float, default=None, metavar="Q",
                   help="the MPC's weight on the reference's corners between control instants "
                        "(ControllerSettings.corner_weight; default 1, the paper's Q; 0: off; "
                        "rtmd/control/corner_cost.py)")
    p.add_argument("--hold", type=float, action="append", default=None, metavar="C",
                   help="floor: a hold temperature, C (repeatable; default 180 and 120)")
    p.add_argument("--no-ramp", action="store_true", help="floor: holds only, no 2 C/min ramp rows")
    p.add_argument("--whole-ramp", action="store_true",
                   help="floor: also the floor of the scenarios' whole finite ramps on the plant (about a minute each)")
    p.add_argument("--s2-ramp", action="store_true",
                   help="floor: also the T1..T6 floor on S2's final 2 C/min ramp with the filled cavity "
                        "(at --s2-ramp-temp, default 150, 170 and 185 C)")
    p.add_argument("--s2-ramp-temp", type=float, action="append", default=None, metavar="C",
                   help="floor --s2-ramp: a temperature on the ramp, C (repeatable)")
    p.add_argument("--s2-ramp-family", action="store_true",
                   help="floor --s2-ramp: on every plant of the perturbed family, not only the nominal one")
    p.add_argument("--s2-ramp-only", action="store_true",
                   help="floor: only the --s2-ramp section (no holds, no ramps through them)")
    p.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    p.add_argument("--report", type=Path, default=None, help="write the results page (e.g. docs/results.md)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"CSV and figures per run (default {DEFAULT_OUT})")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def _progress() -> Any:
    from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    return Progress(SpinnerColumn(), TextColumn("{task.description:<44}"), BarColumn(),
                    TextColumn("{task.completed:>6.0f}/{task.total:.0f} plant s"), TimeElapsedColumn())


class _Runner:
    """Runs closed loops with a progress bar, writing each run's CSV and figures as it finishes."""

    def __init__(self, args: argparse.Namespace, progress: Any) -> None:
        from rtmd.experiment.harness import BenchSettings
        from rtmd.mold import reference_mold

        self.args = args
        self.progress = progress
        self.bench = BenchSettings(resolution=args.resolution, seed=args.seed)
        self.mold = reference_mold()
        self.figures: dict[str, list[Path]] = {}

    def callback(self, label: str) -> Callable[[float, float], None]:
        task = self.progress.add_task(label, total=1.0)

        def cb(done: float, total: float) -> None:
            self.progress.update(task, completed=done, total=total)
        return cb

    def finished(self, r: Any) -> None:
        from rtmd.experiment import figures as fig
        from rtmd.experiment.report import run_slug, write_run_csv

        slug = run_slug(r)
        out = self.args.out
        write_run_csv(r, out / f"{slug}.csv")
        if not self.args.no_figures:
            self.figures[slug] = [
                fig.plot_tracking(r, out / f"{slug}-tracking.png", self.mold.control_indices),
                fig.plot_final_hold(r, out / f"{slug}-final-hold.png", self.mold.control_indices,
                                    self.mold.auxiliary_indices)]
            from rtmd.experiment.field_figures import plot_field

            heat = plot_field(r, out / f"{slug}-field.png", self.mold)
            if heat is not None:
                self.figures[slug].append(heat)

    def one(self, scenario: str, controller: str, overrides: Any, settings: dict | None = None,
            label: str | None = None) -> Any:
        from rtmd.experiment.harness import run_closed_loop

        cb = self.callback(label or f"{scenario} {controller} ({overrides.label()})")
        r = run_closed_loop(scenario, controller, overrides=overrides, controller_settings=settings,
                            bench=self.bench, progress=cb)
        self.finished(r)
        return r


def _field_settings(args: argparse.Namespace) -> dict[str, Any] | None:
    """The MPC controller settings ``--field-cost`` / ``--no-field-cost``, the field weights and
    ``--corner-weight`` ask for (None: the defaults)."""
    settings: dict[str, Any] = {}
    if args.field_cost or args.no_field_cost:
        settings["field_cost"] = bool(args.field_cost)
    if args.field_spread_weight is not None:
        settings["field_spread_weight"] = args.field_spread_weight
    if args.field_ramp_factor is not None:
        settings["field_ramp_factor"] = args.field_ramp_factor
    if args.corner_weight is not None:
        settings["corner_weight"] = args.corner_weight
    return settings or None


def run(args: argparse.Namespace) -> int:
    """Run the requested target, print the tables and targets, write CSV/figures/JSON/report."""
    from rtmd.commands.run import _process_environment

    _process_environment()
    if args.target == "floor":
        return _floor(args)
    from rich.console import Console

    from rtmd.control.base import CONTROLLER_NAMES
    from rtmd.daemon.structured_log import configure_logging
    from rtmd.experiment import figures as fig
    from rtmd.experiment import report as rep
    from rtmd.experiment.harness import RunResult
    from rtmd.experiment.overrides import parse_plant_overrides
    from rtmd.experiment.reproducibility import reproducibility_spread, run_reproducibility
    from rtmd.experiment.robustness import ROBUSTNESS_SETS, robustness_verdicts, run_robustness, select_cases
    from rtmd.experiment.targets import check_targets

    overrides = parse_plant_overrides(args.plant)  # bad overrides fail before anything runs
    configure_logging("error", stream=sys.stderr)  # alarms go to the records and the report, not the console
    console = Console() if sys.stdout.isatty() else Console(width=CONSOLE_WIDTH)
    every_controller = "all" in args.controller
    controllers = list(CONTROLLER_NAMES) if every_controller else list(dict.fromkeys(args.controller))
    scenarios = {"S1": ["S1"], "S2": ["S2"], "all": ["S1", "S2"]}.get(args.target, [])
    set_name = args.robustness_set if args.target == "robustness" else "faults"
    cases, rob_controllers = ROBUSTNESS_SETS[set_name]
    if args.target == "robustness":  # a bad --case or --controller fails before anything runs
        cases = select_cases(cases, args.case)
        if not every_controller:  # the set's plants, with the controllers asked for
            rob_controllers = tuple(controllers)
    elif args.case:
        raise ValueError("--case selects robustness cases: give it with the 'robustness' target")
    results: list[Any] = []
    robustness: list[tuple[str, Any]] = []
    reproducibility: list[tuple[str, Any]] = []
    with _progress() as progress:
        runner = _Runner(args, progress)
        for sc in scenarios:
            for c in controllers:
                results.append(runner.one(sc, c, overrides, settings=None if c == "pid" else _field_settings(args)))
        if args.target in ("all", "robustness"):
            mpc_settings = _field_settings(args) if args.target == "robustness" else None

            def family(label: str, rom_for_plant: Any = None, known: Any = ()) -> list[tuple[str, RunResult]]:
                """The set on every plant, with ``rom_for_plant``'s ROM (None: the shipped one)."""
                return run_robustness(
                    scenarios=args.scenario or ("S1", "S2"), controllers=rob_controllers, cases=cases,
                    bench=runner.bench, known=known, jobs=max(1, args.jobs), mpc_settings=mpc_settings,
                    rom_for_plant=rom_for_plant,
                    on_start=lambda case, sc, c: runner.callback(f"{label} {sc} {c}: {case}"),
                    on_done=lambda case, r: runner.finished(r))

            robustness = family("robustness", known=results)
            if args.rom is not None:
                rom_path = args.rom
                robustness += family(f"ROM {rom_path.name}", lambda case, sc: rom_path)
            if args.commissioned:
                from rtmd.experiment.commissioned import CommissionBench, commissioned_rom_for

                cbench = CommissionBench(budget_h=args.commission_budget_h, resolution=args.resolution,
                                         cache_dir=args.commission_cache)
                robustness += family("commissioned", lambda case, sc: commissioned_rom_for(case, sc, bench=cbench))
        if args.target in ("all", "reproducibility"):
            def start(name: str) -> Callable[[float, float], None]:
                return runner.callback(f"S1 standard, {name}")
            reproducibility = run_reproducibility(bench=runner.bench, on_start=start, known=results)
            for _, r in reproducibility:
                if r not in results:
                    runner.finished(r)
    verdicts = robustness_verdicts(robustness) if robustness else []
    spread = reproducibility_spread([r for _, r in reproducibility]) if reproducibility else None
    for sc in scenarios:
        console.print(rep.rich_table(rep.table_rows([r for r in results if r.scenario == sc]),
                                     title=f"{sc}: indicators (C), paper beside", with_plant=not overrides.nominal))
        runs_sc = [r for r in results if r.scenario == sc and r.surface_true is not None]
        if runs_sc:
            console.print(f"{sc}: cavity surface (C)\n" + rep.surface_markdown(runs_sc), markup=False)
    if robustness:
        console.print(rep.rich_table(rep.table_rows([r for _, r in robustness], paper=False),
                                     title="robustness (C)", with_plant=True))
        if args.target == "robustness":
            console.print(rep.family_markdown(robustness))
    checks = check_targets(results, robustness=verdicts, reproducibility=spread)
    if args.target in ("all", "robustness", "reproducibility") or (args.target in ("S1", "S2") and
                                                                   every_controller):
        for c in checks:
            if c.passed is not None:
                console.print(f"[{'green' if c.passed else 'red'}]{'met' if c.passed else 'MISSED'}[/]: "
                              f"{c.name}. {c.detail}")
    console.print(f"CSV and figures: {args.out}/")
    if args.json is not None:
        extra = {"robustness": [dict(r.as_dict(), case=case) for case, r in robustness],
                 "reproducibility": [dict(r.as_dict(), solver=name) for name, r in reproducibility],
                 "targets": [{"name": c.name, "passed": c.passed, "detail": c.detail} for c in checks]}
        console.print(f"JSON: {rep.write_json(results, args.json, extra=extra)}")
    if args.report is not None and args.target == "robustness":
        command = "rtmd experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
            if len(sys.argv) > 2 and sys.argv[1] == "experiment" else "rtmd experiment robustness"
        page = rep.robustness_page(command=command, bench=runner.bench, pairs=robustness, cases=cases)
        console.print(f"report: {write_text_atomic(args.report, page)}")
    elif args.report is not None:
        page_dir = args.report.parent
        fig_dir = page_dir / REPORT_FIGURES
        rel: dict[str, list[str]] = {}
        comparison: dict[str, str] = {}
        if not args.no_figures:
            for r in results:
                slug = rep.run_slug(r)
                rel[slug] = []
                for src in runner.figures.get(slug, []):
                    dst = fig_dir / src.name
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    dst.write_bytes(src.read_bytes())
                    rel[slug].append(f"{REPORT_FIGURES}/{src.name}")
            for sc in scenarios:
                runs = [r for r in results if r.scenario == sc]
                if runs:
                    fig.plot_comparison(runs, fig_dir / f"{sc}-spread.png")
                    comparison[sc] = f"{REPORT_FIGURES}/{sc}-spread.png"
        command = "rtmd experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
            if len(sys.argv) > 2 and sys.argv[1] == "experiment" else f"rtmd experiment {args.target}"
        page = rep.results_page(command=command, bench=runner.bench, results=results, figures=rel,
                                comparison_figures=comparison, checks=checks, robustness=robustness,
                                verdicts=verdicts, reproducibility=reproducibility, spread=spread)
        console.print(f"report: {write_text_atomic(args.report, page)}")
    return 0


def _floor(args: argparse.Namespace) -> int:
    """``rtmd experiment floor``: print the floor, write its JSON and markdown page."""
    from rtmd.experiment import floor as fl

    command = "rtmd experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:]) \
        if len(sys.argv) > 2 and sys.argv[1] == "experiment" else "rtmd experiment floor"
    s2_only = bool(args.s2_ramp_only)
    results = [] if s2_only else fl.run_floor(
        tuple(args.hold) if args.hold else fl.FLOOR_HOLDS_C, resolution=args.resolution,
        ramp_c_per_min=None if args.no_ramp else fl.FLOOR_RAMP_C_PER_MIN)
    sections = [] if s2_only else [fl.floor_markdown(results, command)]
    whole = None
    if args.whole_ramp and not s2_only:
        from rtmd.experiment import ramp_floor as rf

        whole = [f for case in rf.RAMP_CASES for f in rf.ramp_floors(case, resolution=args.resolution)]
        sections.append(rf.ramp_floor_markdown(whole))
    s2 = None
    if args.s2_ramp or s2_only:
        from rtmd.experiment.robustness import ROBUSTNESS_FAMILY

        plants = ([(c.name, c.overrides) for c in ROBUSTNESS_FAMILY] if args.s2_ramp_family
                  else [("nominal", fl.PlantOverrides())])
        s2 = fl.run_s2_ramp_floor(tuple(args.s2_ramp_temp) if args.s2_ramp_temp else fl.S2_RAMP_TEMPS_C,
                                  resolution=args.resolution, plants=plants)
        sections.append(fl.s2_ramp_floor_markdown(s2, command))
    page = "\n".join(sections)
    print(page)
    if args.json is not None:
        fl.write_floor_json(results, args.json, whole_ramps=whole, s2_ramp=s2)
        print(f"JSON: {args.json}")
    if args.report is not None:
        print(f"report: {write_text_atomic(args.report, page + chr(10))}")
    return 0
