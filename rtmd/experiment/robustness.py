"""Robustness: the controllers configured for the nominal mold, run on molds that differ from it.

Each :class:`RobustnessCase` is a set of ``--plant`` overrides (steel conductivity at
both ends of its range, ambient 15 and 30 C, calibration offsets of a few tenths on the
control thermocouples, heater powers -10 %, one cartridge failed open). The ROM, the
observer and the controller settings stay nominal: this is how a real mold differs from
its model. The verdict per case and scenario (:func:`robustness_verdicts`) is what the
issue asks of the symmetric MPC: the max deviation in the final hold within the RTM band
(3 C), and RMSE_avg,global below the PID's (both from the true temperatures).

Two sets (:data:`ROBUSTNESS_SETS`):

- ``faults`` (:data:`ROBUSTNESS_CASES`, issue 5): single changes and faults, the
  symmetric MPC against the PID; ``rtmd experiment all`` runs it;
- ``family`` (:data:`ROBUSTNESS_FAMILY`, issue 16 item 7): how a real mold differs
  from its model, one factor at a time and combined: conductivity 33 and 35.5,
  ambient 15 and 30 C, calibration offsets up to +-0.5 C of mixed signs on several
  control sensors, one belt and one cartridge 10 % under rated power, convection
  +-20 %, three combined cases; the symmetric and extended MPC and the tuned PID
  (:data:`FAMILY_CONTROLLERS`); ``rtmd experiment robustness`` runs it.

Nothing is tuned per plant. A ROM per plant (commissioned on it) comes in through
``rom_for_plant`` of :func:`run_robustness`: given the case and the scenario it
returns the ROM artifact's path (None: the shipped ROM).

Temperatures C.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rtmd.experiment.harness import BenchSettings, ProgressCallback, RunResult, run_closed_loop
from rtmd.experiment.overrides import PlantOverrides, parse_plant_overrides
from rtmd.experiment.scenarios import RTM_BAND_C, final_hold_index, get_scenario
from rtmd.mold import Mold, reference_mold
from rtmd.plant.budget import RampPowerBudget, ramp_power_budget_of
from rtmd.plant.thermal import CavityState, PlantSettings, ThermalPlant
from rtmd.recipe import RampSegment

__all__ = [
    "RobustnessCase",
    "ROBUSTNESS_CASES",
    "ROBUSTNESS_CONTROLLERS",
    "ROBUSTNESS_FAMILY",
    "FAMILY_CONTROLLERS",
    "ROBUSTNESS_SETS",
    "RomForPlant",
    "RobustnessVerdict",
    "RampPowerBudget",
    "ramp_power_budget",
    "robustness_verdicts",
    "run_robustness",
    "select_cases",
]


@dataclass(frozen=True)
class RobustnessCase:
    """A named set of plant overrides."""

    name: str
    items: tuple[str, ...]

    @property
    def overrides(self) -> PlantOverrides:
        """The parsed overrides."""
        return parse_plant_overrides(self.items)


#: The robustness set of the issue (mold: k 34 nominal, range 33..35.5 W/(m K); ambient 23 C).
ROBUSTNESS_CASES: tuple[RobustnessCase, ...] = (
    RobustnessCase("nominal", ()),
    RobustnessCase("steel k = 33 W/(m K)", ("k=33",)),
    RobustnessCase("steel k = 35.5 W/(m K)", ("k=35.5",)),
    RobustnessCase("ambient 15 C", ("ambient=15",)),
    RobustnessCase("ambient 30 C", ("ambient=30",)),
    RobustnessCase("offsets T1..T6 +-0.2..0.4 C", ("offsets=0.3,-0.2,0.4,-0.3,0.2,-0.4",)),
    RobustnessCase("heater power -10 %", ("power=-10%",)),
    RobustnessCase("cartridge U3 failed open", ("failed=U3",)),
)
#: Controllers the robustness report compares.
ROBUSTNESS_CONTROLLERS: tuple[str, ...] = ("symmetric", "pid")

#: The perturbed family of issue 16 item 7 (mold: k 34 nominal, ambient 23 C). The heaters
#: under rated: U12 (lower cartridge, follows T5) and U17 (belt y-, follows T3). Offsets on
#: T1..T6 in order, C. The combined cases put several changes of a real mold together.
ROBUSTNESS_FAMILY: tuple[RobustnessCase, ...] = (
    RobustnessCase("nominal", ()),
    RobustnessCase("steel k = 33 W/(m K)", ("k=33",)),
    RobustnessCase("steel k = 35.5 W/(m K)", ("k=35.5",)),
    RobustnessCase("ambient 15 C", ("ambient=15",)),
    RobustnessCase("ambient 30 C", ("ambient=30",)),
    RobustnessCase("offsets T1 +0.5, T3 -0.4, T5 +0.3, T6 -0.5 C", ("offsets=0.5,0,-0.4,0,0.3,-0.5",)),
    RobustnessCase("belt U17 and cartridge U12 -10 %", ("power=U17:-10%,U12:-10%",)),
    RobustnessCase("convection +20 %", ("hscale=+20%",)),
    RobustnessCase("convection -20 %", ("hscale=-20%",)),
    RobustnessCase("combined A: k 33, ambient 15, offsets, U3 and U18 -10 %",
                   ("k=33", "ambient=15", "offsets=0.4,-0.3,0,0.35,0,-0.2", "power=U3:-10%,U18:-10%")),
    RobustnessCase("combined B: k 35.5, ambient 30, convection -20 %, offsets",
                   ("k=35.5", "ambient=30", "hscale=-20%", "offsets=-0.5,0.3,0.4,0,-0.3,0")),
    RobustnessCase("combined C: k 33, convection +20 %, U12 and U17 -10 %, offsets",
                   ("k=33", "hscale=+20%", "power=U12:-10%,U17:-10%", "offsets=0,0.5,0,-0.5,0,0.3")),
)
#: Controllers of the family: the two MPCs that estimate the field and the tuned PID.
FAMILY_CONTROLLERS: tuple[str, ...] = ("symmetric", "extended", "pid")
#: The named robustness sets: (cases, controllers).
ROBUSTNESS_SETS: dict[str, tuple[tuple[RobustnessCase, ...], tuple[str, ...]]] = {
    "faults": (ROBUSTNESS_CASES, ROBUSTNESS_CONTROLLERS),
    "family": (ROBUSTNESS_FAMILY, FAMILY_CONTROLLERS),
}
#: ``rom_for_plant(case, scenario)``: the ROM artifact to run that plant with (None: the shipped ROM).
RomForPlant = Callable[[RobustnessCase, str], "str | Path | None"]


def ramp_power_budget(scenario: str, overrides: PlantOverrides, *, mold: Mold | None = None,
                      resolution: str = "test") -> RampPowerBudget:
    """The :class:`~rtmd.plant.budget.RampPowerBudget` of ``scenario``'s ramp into its final hold on the
    overridden plant (:func:`~rtmd.plant.budget.ramp_power_budget_of`)."""
    sc = get_scenario(scenario)
    recipe = sc.load_recipe()
    i = final_hold_index(recipe)
    ramp = recipe.segments[i - 1] if i > 0 else None
    if not isinstance(ramp, RampSegment) or ramp.rate_c_per_min is None:
        raise ValueError(f"scenario {scenario}: the final hold is not entered by a ramp at a given rate")
    mold = mold or reference_mold()
    cavity: CavityState = "empty" if sc.cavity == "empty" else "panel"  # the preform is impregnated by the last ramp
    plant = ThermalPlant(mold, overrides.apply(PlantSettings(resolution=resolution, cavity=cavity), mold))
    return ramp_power_budget_of(plant, ramp.rate_c_per_min, ramp.target_c)


@dataclass(frozen=True)
class RobustnessVerdict:
    """The symmetric MPC against the targets in one case and scenario (true temperatures).

    Attributes
    ----------
    case, scenario : which.
    final_hold_max_dev_c : symmetric MPC's max |T - T_ref| in the final hold, C.
    settled_max_dev_c : the same once one prediction horizon has passed in the hold, C.
    ramp_saturation : mean fraction of the heaters at full duty on the ramp before the hold.
    within_band : ``final_hold_max_dev_c <= RTM_BAND_C``.
    avg_global_c, pid_avg_global_c : RMSE_avg,global of the symmetric MPC and the PID, C (None: no PID run).
    below_pid : symmetric below PID on RMSE_avg,global (None: no PID run).
    ramp_budget : whether the heaters can follow the ramp into the hold at all (None: not computed).
    """

    case: str
    scenario: str
    final_hold_max_dev_c: float
    settled_max_dev_c: float
    ramp_saturation: float
    within_band: bool
    avg_global_c: float
    pid_avg_global_c: float | None
    below_pid: bool | None
    ramp_budget: RampPowerBudget | None = None


def robustness_verdicts(results: Sequence[tuple[str, RunResult]], *,
                        with_budget: bool = True) -> list[RobustnessVerdict]:
    """Verdicts for every (case, scenario) that has a symmetric run; ``results`` pairs case names and runs.

    ``with_budget`` adds each case's :class:`RampPowerBudget` (a plant build per case, about 0.1 s).
    """
    by_key = {(case, r.scenario, r.controller): r for case, r in results}
    out = []
    for (case, scenario, controller), r in by_key.items():
        if controller != "symmetric":
            continue
        pid = by_key.get((case, scenario, "pid"))
        hold = r.final_hold_max_dev_true_c
        avg = r.from_truth.rmse_avg_global_c
        pid_avg = None if pid is None else pid.from_truth.rmse_avg_global_c
        budget = ramp_power_budget(scenario, r.overrides, resolution=r.bench.resolution) if with_budget else None
        out.append(RobustnessVerdict(case, scenario, hold, r.settled_max_dev_true_c, r.ramp_saturation,
                                     hold <= RTM_BAND_C, avg, pid_avg,
                                     None if pid_avg is None else avg < pid_avg, budget))
    return out


def _run_one(args: tuple[str, str, PlantOverrides, BenchSettings | None, str | None, dict[str, Any] | None]
             ) -> RunResult:
    """One run in a worker process (:func:`run_robustness` with ``jobs`` > 1)."""
    from rtmd.daemon.structured_log import configure_logging

    scenario, controller, overrides, bench, rom_path, settings = args
    configure_logging("error")
    return run_closed_loop(scenario, controller, overrides=overrides, bench=bench, rom_path=rom_path,
                           controller_settings=settings)


def select_cases(cases: Sequence[RobustnessCase], patterns: Sequence[str]) -> tuple[RobustnessCase, ...]:
    """The cases whose name contains any of ``patterns`` (case-insensitive), in the set's order.

    No patterns: every case. Raises ValueError naming a pattern that matches no case, with the
    set's case names.
    """
    if not patterns:
        return tuple(cases)
    for pat in patterns:
        if not any(pat.lower() in c.name.lower() for c in cases):
            raise ValueError(f"--case {pat!r} matches no case; the cases are: " + "; ".join(c.name for c in cases))
    return tuple(c for c in cases if any(pat.lower() in c.name.lower() for pat in patterns))


def run_robustness(*, scenarios: Sequence[str] = ("S1", "S2"),
                   controllers: Sequence[str] = ROBUSTNESS_CONTROLLERS,
                   cases: Sequence[RobustnessCase] = ROBUSTNESS_CASES, bench: BenchSettings | None = None,
                   on_start: Callable[[str, str, str], ProgressCallback | None] | None = None,
                   on_done: Callable[[str, RunResult], None] | None = None,
                   known: Sequence[RunResult] = (), rom_for_plant: RomForPlant | None = None,
                   jobs: int = 1, mpc_settings: dict[str, Any] | None = None) -> list[tuple[str, RunResult]]:
    """Run every case x scenario x controller; return (case name, result) pairs in that order.

    ``on_start(case, scenario, controller)`` may return a progress callback for the run
    (in-process runs only); ``on_done(case, result)`` is called after each run. A run of
    ``known`` with the same scenario, controller, plant overrides, bench and ROM (and default
    controller settings) is reused instead of being run again. ``rom_for_plant(case,
    scenario)`` gives the ROM artifact of that plant (None or no hook: the shipped ROM), e.g.
    one commissioned on it. ``jobs`` > 1 runs that many closed loops at once in worker
    processes (each run is independent and seeded: the figures do not depend on ``jobs``).
    ``mpc_settings``: controller settings of the MPC variants (e.g. the field cost); the PID runs as it is.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    reuse = {(r.scenario, r.controller, r.overrides, r.rom): r for r in known
             if not r.controller_settings and r.bench == (bench or BenchSettings())}
    plan: list[tuple[str, str, str, PlantOverrides, str | None]] = []
    for case in cases:
        for scenario in scenarios:
            rom = rom_for_plant(case, scenario) if rom_for_plant is not None else None
            for controller in controllers:
                plan.append((case.name, scenario, controller, case.overrides, None if rom is None else str(rom)))
    def settings_of(controller: str) -> dict[str, Any] | None:
        return None if controller == "pid" or not mpc_settings else dict(mpc_settings)

    results: dict[int, RunResult] = {}
    todo = []
    for i, (_name, scenario, controller, overrides, rom) in enumerate(plan):
        hit = None if settings_of(controller) else reuse.get((scenario, controller, overrides,
                                                              "nominal" if rom is None else rom))
        if hit is not None:
            results[i] = hit
        else:
            todo.append(i)
    if jobs == 1:
        for i in todo:
            name, scenario, controller, overrides, rom = plan[i]
            progress = on_start(name, scenario, controller) if on_start is not None else None
            results[i] = run_closed_loop(scenario, controller, overrides=overrides, bench=bench,
                                         progress=progress, rom_path=rom, controller_settings=settings_of(controller))
            if on_done is not None:
                on_done(name, results[i])
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures: dict[Any, int] = {
                pool.submit(_run_one, (plan[i][1], plan[i][2], plan[i][3], bench, plan[i][4],
                                       settings_of(plan[i][2]))): i for i in todo}
            for fut, i in futures.items():
                results[i] = fut.result()
                if on_done is not None:
                    on_done(plan[i][0], results[i])
    return [(plan[i][0], results[i]) for i in range(len(plan))]
