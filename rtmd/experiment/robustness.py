"""Robustness: the controllers configured for the nominal mold, run on molds that differ from it.

Each :class:`RobustnessCase` is a set of ``--plant`` overrides (steel conductivity at
both ends of its range, ambient 15 and 30 C, calibration offsets of a few tenths on the
control thermocouples, heater powers -10 %, one cartridge failed open). The ROM, the
observer and the controller settings stay nominal: this is how a real mold differs from
its model. The verdict per case and scenario (:func:`robustness_verdicts`) is what the
issue asks of the symmetric MPC: the max deviation in the final hold within the RTM band
(3 C), and RMSE_avg,global below the PID's (both from the true temperatures).

Temperatures C.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

from rtmd.experiment.harness import BenchSettings, ProgressCallback, RunResult, run_closed_loop
from rtmd.experiment.overrides import PlantOverrides, parse_plant_overrides
from rtmd.experiment.scenarios import RTM_BAND_C, final_hold_index, get_scenario
from rtmd.mold import Mold, reference_mold
from rtmd.plant.budget import RampPowerBudget, ramp_power_budget_of
from rtmd.plant.thermal import PlantSettings, ThermalPlant
from rtmd.recipe import RampSegment

__all__ = [
    "RobustnessCase",
    "ROBUSTNESS_CASES",
    "ROBUSTNESS_CONTROLLERS",
    "RobustnessVerdict",
    "RampPowerBudget",
    "ramp_power_budget",
    "robustness_verdicts",
    "run_robustness",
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
    cavity = "empty" if sc.cavity == "empty" else "panel"  # the preform is impregnated by the last ramp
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


def run_robustness(*, scenarios: Sequence[str] = ("S1", "S2"),
                   controllers: Sequence[str] = ROBUSTNESS_CONTROLLERS,
                   cases: Sequence[RobustnessCase] = ROBUSTNESS_CASES, bench: BenchSettings | None = None,
                   on_start: Callable[[str, str, str], ProgressCallback | None] | None = None,
                   on_done: Callable[[str, RunResult], None] | None = None,
                   known: Sequence[RunResult] = ()) -> list[tuple[str, RunResult]]:
    """Run every case x scenario x controller; return (case name, result) pairs in that order.

    ``on_start(case, scenario, controller)`` may return a progress callback for the run;
    ``on_done(case, result)`` is called after each run. A run of ``known`` with the same
    scenario, controller, plant overrides and bench (and default controller settings) is
    reused instead of being run again.
    """
    reuse = {(r.scenario, r.controller, r.overrides): r for r in known
             if not r.controller_settings and r.bench == (bench or BenchSettings())}
    out: list[tuple[str, RunResult]] = []
    for case in cases:
        for scenario in scenarios:
            for controller in controllers:
                hit = reuse.get((scenario, controller, case.overrides))
                if hit is not None:
                    out.append((case.name, hit))
                    continue
                progress = on_start(case.name, scenario, controller) if on_start is not None else None
                r = run_closed_loop(scenario, controller, overrides=case.overrides, bench=bench, progress=progress)
                out.append((case.name, r))
                if on_done is not None:
                    on_done(case.name, r)
    return out
