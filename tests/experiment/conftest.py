"""A shortened S1 for the closed-loop tests: the same shape (ramp, hold, ramp, hold) in 4800 s."""
from __future__ import annotations

import pytest

from rtmd.experiment.scenarios import SCENARIOS, Scenario
from rtmd.recipe import Recipe

SHORT_S1_RECIPE = Recipe.from_toml("""
name = "S1-short"
description = "S1 shortened: ramp 2 C/min to 60 C, hold until 2400 s, ramp 2 C/min to 80 C, hold until 4800 s"
[indicators]
fitted_sensors = ["T1", "T2", "T3", "T4", "T5", "T6", "T7", "T8", "T9", "T10", "T11", "T12", "T13", "T14"]
from_segment = "ramp to 80"
[[segments]]
kind = "ramp"
name = "ramp to 60"
target_c = 60.0
rate_c_per_min = 2.0
[[segments]]
kind = "hold"
name = "hold 60"
until_s = 2400.0
[[segments]]
kind = "ramp"
name = "ramp to 80"
target_c = 80.0
rate_c_per_min = 2.0
[[segments]]
kind = "hold"
name = "hold 80"
until_s = 4800.0
[[segments]]
kind = "end"
name = "end"
action = "heaters_off"
""")
#: Window of the short S1: t_i = 2400 s (ramp to 80), t_f = 4800 s; final hold from 2400 + 600 s.
SHORT_T_I_S, SHORT_T_F_S, SHORT_HOLD_S = 2400.0, 4800.0, 3000.0


@pytest.fixture(scope="session")
def short_s1() -> Scenario:
    """S1 with the shortened recipe (all 14 thermocouples, empty mold)."""
    base = SCENARIOS["S1"]
    return Scenario(name="S1", recipe=SHORT_S1_RECIPE, cavity=base.cavity, fitted=base.fitted, release_s=None,
                    inject_on_release=False, description=SHORT_S1_RECIPE.description)


def fake_run(scenario: str, controller: str, truth: tuple[float, float, float, float], *,
             hold_dev_c: float = 1.0, cure: float = 0.0, overrides=None, settings=None):
    """A RunResult with the given true-temperature indicators (readings 0.01 C higher), for report tests."""
    import numpy as np

    from rtmd.core.indicators import Indicators
    from rtmd.experiment.harness import RunResult, RunSamples
    from rtmd.experiment.overrides import PlantOverrides
    from rtmd.mold import reference_mold

    mold = reference_mold()
    k = 3
    samples = RunSamples(t_s=np.arange(k) * 10.0, readings_c=np.full((k, 14), 100.0), true_c=np.full((k, 14), 100.0),
                         reference_c=np.full(k, 100.0), duties=np.full((k, 20), 0.5), energy_kwh=np.arange(k) * 0.1,
                         degree_of_cure=np.full(k, cure))

    def ind(v: tuple[float, ...]) -> Indicators:
        return Indicators(*v, max_abs_deviation_c=2.0 * v[3], n_samples=k, t_i_s=0.0, t_f_s=20.0)

    fitted = SCENARIOS[scenario].fitted
    return RunResult(scenario=scenario, controller=controller, overrides=overrides or PlantOverrides(),
                     controller_settings=dict(settings or {}), window_s=(0.0, 20.0), final_hold_s=(10.0, 20.0),
                     fitted=fitted, from_readings=ind(tuple(x + 0.01 for x in truth)), from_truth=ind(truth),
                     final_hold_max_dev_readings_c=hold_dev_c + 0.01, final_hold_max_dev_true_c=hold_dev_c,
                     settled_max_dev_true_c=hold_dev_c / 2, ramp_saturation=0.5,
                     energy_kwh=0.2, degree_of_cure=cure, samples=samples,
                     rated_w=np.asarray(mold.rated_power_w, dtype=float), sensor_ids=tuple(mold.sensor_ids),
                     heater_ids=tuple(mold.heater_ids), daemon_summary=None, alarms=[], n_cycles=1, n_fallbacks=0,
                     max_solve_s=0.0, wall_s=1.0)
