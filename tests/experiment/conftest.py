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
