"""Scenarios S1/S2 against scenarios.md: recipes, fitted sensors, windows, final holds."""
from __future__ import annotations

import pytest

from rtmd.experiment.harness import projected_end_s
from rtmd.experiment.scenarios import PAPER_FIGURES, SCENARIOS, final_hold_index, get_scenario
from rtmd.recipe import RecipeRunner

#: scenarios.md: S1 t_f = 20000 s; S2 t_f = 6600 + 1950 + 7200 = 15750 s (from 23 C).
EXPECTED_END_S = {"S1": 20000.0, "S2": 15750.0}
#: Final holds: S1 "hold 180" from 10000 + 60/2 min = 11800 s; S2 "cure 185" from 6600 + 65/2 min = 8550 s.
EXPECTED_FINAL_HOLD = {"S1": ("hold 180", 11800.0), "S2": ("cure 185", 8550.0)}


@pytest.mark.parametrize("name", ["S1", "S2"])
def test_recipe_window_and_final_hold_follow_the_spec(name: str, mold) -> None:
    sc = get_scenario(name)
    recipe = sc.load_recipe()
    runner = RecipeRunner(recipe)
    runner.start(0.0, mold.ambient_c)
    assert projected_end_s(recipe, runner, sc.release_s) == pytest.approx(EXPECTED_END_S[name])
    seg_name, start = EXPECTED_FINAL_HOLD[name]
    assert recipe.segment_names[final_hold_index(recipe)] == seg_name
    # play the recipe to its end as the harness scripts it and read the window and hold start
    if sc.release_s is not None:
        runner.advance(sc.release_s)
        runner.release(sc.release_s)
    runner.advance(EXPECTED_END_S[name] + 1.0)
    t_i, t_f = runner.indicator_window()
    assert t_f == pytest.approx(EXPECTED_END_S[name])
    assert t_i == pytest.approx({"S1": 10000.0, "S2": 6600.0}[name])
    assert runner.segment_start_times()[final_hold_index(recipe)] == pytest.approx(start)


def test_fitted_sensors_are_all_fourteen_in_s1_and_the_control_six_in_s2(mold) -> None:
    assert SCENARIOS["S1"].fitted_indices(mold) == list(range(14))
    assert SCENARIOS["S2"].fitted_indices(mold) == list(mold.control_indices)


def test_paper_figures_are_the_papers_table() -> None:
    assert PAPER_FIGURES[("S1", "symmetric")] == (0.69, 0.76, 1.48, 2.95)
    assert PAPER_FIGURES[("S2", "symmetric")] == (0.27, 0.35, 1.17, 3.34)
    assert ("S1", "pid") not in PAPER_FIGURES


def test_unknown_scenario_is_named() -> None:
    with pytest.raises(ValueError, match="unknown scenario 'S3'"):
        get_scenario("S3")
