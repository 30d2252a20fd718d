"""``rtmd recipe check FILE [--config FILE]``: a recipe against the mold and the limits, with its timeline.

Loads the recipe (a file, or a shipped name such as ``S1``), checks it against the mold's and the
safety layer's limits (:mod:`rtmd.limits`: targets at most ``safety.overtemp_limit_c -
safety.recipe_margin_c``, ramps at most the mold's ``limits.max_ramp_rate_c_per_min``), and prints
the segment timeline (start and end in recipe time, plant s; from and to, C; rate, C/min) with, for
each ramp, the power it needs at its end temperature against the installed power
(:mod:`rtmd.plant.budget`). The mold and the ``[safety]`` settings are those of ``--config``
(default: the shipped reference mold and the default settings).

Exit status 0: the recipe is valid; 2: it does not load or breaks a limit (each error names the
segment and the field; printed on stderr). A ramp that needs more than the installed power is
reported but valid: the mold then lags it, which is no danger.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, get_args

if TYPE_CHECKING:
    from rtmd.plant.budget import RampPowerBudget
    from rtmd.recipe import PlannedSegment

__all__ = ["register", "run_check", "format_timeline"]

#: Plant resolution the power budget is computed at (as the robustness report's).
BUDGET_RESOLUTION = "test"
#: Cavity content assumed by default: the impregnated panel, the heaviest (most power per C/min).
DEFAULT_CAVITY = "panel"
#: W per kW.
W_PER_KW = 1e3


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``recipe`` command and its ``check`` subcommand."""
    p = sub.add_parser("recipe", help="recipes: check one against the mold and the limits")
    rsub = p.add_subparsers(dest="recipe_command", metavar="SUBCOMMAND", required=True)
    c = rsub.add_parser("check", help="validate a recipe against the mold and the limits; print its timeline "
                                      "and the power each ramp needs")
    c.add_argument("file", help="recipe TOML file, or a shipped recipe name (S1, S2)")
    c.add_argument("--config", type=Path, default=None,
                   help="daemon configuration whose mold and [safety] limits apply (default: the reference "
                        "mold, default settings)")
    c.add_argument("--start-c", type=float, default=None,
                   help="temperature the recipe starts from, C (default: the mold's ambient_c)")
    c.add_argument("--cavity", default=DEFAULT_CAVITY,
                   help=f"cavity content of the power budget: empty, dry_preform or panel (default {DEFAULT_CAVITY})")
    c.set_defaults(func=run_check)


def format_timeline(plan: Sequence[PlannedSegment], budgets: Mapping[int, RampPowerBudget],
                    installed_w: float) -> list[str]:
    """The timeline table: one line per segment (times plant s, C, C/min), each ramp with its power budget (W)."""
    lines = [f"  {'#':>2}  {'segment':<24} {'kind':<17} {'start s':>9} {'end s':>9} {'from C':>7} {'to C':>7} "
             f"{'C/min':>6}  power needed (installed {installed_w / W_PER_KW:.2f} kW)"]
    for p in plan:
        end = "-" if p.end_s is None else f"{p.end_s:.0f}"
        rate = "" if p.rate_c_per_min is None else f"{p.rate_c_per_min:+.2f}"
        note = ""
        if p.open_ended:
            note = "waits for the operator (timeline: released at once)"
        b = budgets.get(p.index)
        if b is not None:
            if b.needed_w < 0:
                note = f"{b.needed_w / W_PER_KW:.2f} kW: cools faster than the loss alone, the mold will lag this ramp"
            else:
                note = f"{b.needed_w / W_PER_KW:.2f} kW ({100 * b.fraction:.0f} %)"
                if b.needed_w > b.available_w:
                    note += ": more than installed, the mold will lag this ramp"
        lines.append(f"  {p.index:>2}  {p.name[:24]:<24} {p.kind:<17} {p.start_s:>9.0f} {end:>9} {p.from_c:>7.1f} "
                     f"{p.to_c:>7.1f} {rate:>6}  {note}".rstrip())
    return lines


def run_check(args: argparse.Namespace) -> int:
    """``rtmd recipe check``: exit 0 valid, 2 invalid (errors on stderr, naming segment and field)."""
    from rtmd.commands import EXIT_USER_ERROR
    from rtmd.daemon.config import DaemonConfig, load_config
    from rtmd.limits import RecipeLimits, recipe_limit_errors
    from rtmd.mold import load_mold
    from rtmd.plant.budget import ramp_power_budget_of
    from rtmd.plant.thermal import CavityState, PlantSettings, ThermalPlant
    from rtmd.recipe import load_recipe, plan_recipe
    from rtmd.safety.settings import check_settings_for_mold

    if args.cavity not in get_args(CavityState):
        raise ValueError(f"--cavity {args.cavity!r}: expected one of {', '.join(get_args(CavityState))}")
    cfg = load_config(args.config) if args.config is not None else DaemonConfig()
    try:
        mold = load_mold(cfg.mold.path)
    except (ValueError, OSError) as err:
        raise ValueError(f"mold.path: {err}") from None
    check_settings_for_mold(cfg.safety, mold)
    recipe = load_recipe(args.file)
    start_c = float(mold.ambient_c if args.start_c is None else args.start_c)
    limits = RecipeLimits.of(mold, cfg.safety)
    plan = plan_recipe(recipe, start_c)
    plant = ThermalPlant(mold, PlantSettings(resolution=BUDGET_RESOLUTION, cavity=args.cavity))
    budgets = {p.index: ramp_power_budget_of(plant, p.rate_c_per_min, p.to_c)
               for p in plan if p.rate_c_per_min is not None}
    installed = float(sum(mold.rated_power_w))
    print(f"recipe {recipe.name} ({args.file}): {len(plan)} segments from {start_c:g} C on mold {mold.name}, "
          f"cavity {args.cavity}")
    print(f"limits: {limits.describe()}")
    for line in format_timeline(plan, budgets, installed):
        print(line)
    errors = recipe_limit_errors(recipe, limits, start_temp_c=start_c)
    if errors:
        for e in errors:
            print(f"rtmd recipe check: {args.file}: {e}", file=sys.stderr)
        print(f"invalid: {len(errors)} limit(s) broken")
        return EXIT_USER_ERROR
    print("valid: within the limits")
    return 0
