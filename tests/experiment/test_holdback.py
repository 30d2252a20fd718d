"""Ramp holdback in closed loop on a plant that cannot follow the ramp (heaters 10 % weak).

Plain S1 ramps end 5.45 C off at the final hold's start on this plant (docs/results.md, robustness:
2 C/min to 180 C needs 9.96 kW, the heaters give 9.54 kW). With a 2 C holdback band the final hold
starts later than the recipe's plan and within the RTM band (3 C) over the fitted thermocouples.
"""
from __future__ import annotations

from dataclasses import replace

import pytest

from rtmd.experiment.harness import run_closed_loop
from rtmd.experiment.overrides import parse_plant_overrides
from rtmd.experiment.scenarios import RTM_BAND_C, final_hold_index, get_scenario
from rtmd.recipe import plan_recipe

BAND_C = 2.0


@pytest.mark.slow
def test_holdback_on_weak_heaters_starts_the_hold_late_but_within_the_band() -> None:
    sc = get_scenario("S1")
    recipe = sc.load_recipe().with_holdback(BAND_C)
    r = run_closed_loop(replace(sc, recipe=recipe), "symmetric", overrides=parse_plant_overrides(["power=-10%"]))
    t0 = float(r.samples.t_s[0])
    planned = plan_recipe(recipe, float(r.samples.reference_c[0]))[final_hold_index(recipe)].start_s
    assert r.final_hold_s[0] - t0 > planned            # the ramp waited
    assert r.final_hold_max_dev_true_c <= RTM_BAND_C    # and the hold starts with every zone in the band
    assert r.final_hold_max_dev_readings_c <= RTM_BAND_C
