"""Plan stage: the recipe's reference, then the mode's duties; a mode change during the cycle."""
from __future__ import annotations

import numpy as np

from rtmd.daemon.modes import Mode
from rtmd.daemon.pipeline.plan import (
    DutySource,
    Plan,
    advance_recipe,
    control_inputs,
    duties_without_controller,
    settle,
    source_of,
)
from rtmd.recipe import Recipe, RecipeRunner

RECIPE = Recipe.from_toml("""
name = "t"
[[segments]]
kind = "ramp"
name = "up"
target_c = 60.0
rate_c_per_min = 6.0
[[segments]]
kind = "end"
action = "heaters_off"
""", source="test")


def _state(t_s: float) -> tuple[RecipeRunner, object]:
    r = RecipeRunner(RECIPE)
    r.start(0.0, 20.0)
    return r, r.advance(t_s, np.full(2, 20.0 + t_s / 10.0))


def test_auto_runs_the_controller_until_the_recipe_ends_with_heaters_off() -> None:
    runner, st = _state(100.0)
    assert duties_without_controller(Mode.AUTO, st, None, np.ones(3)) is None       # the controller's turn
    assert duties_without_controller(Mode.PAUSED, st, None, np.ones(3)) is None
    runner, end = _state(1000.0)  # 40 K at 6 K/min: the ramp ended at 400 s
    plan = duties_without_controller(Mode.AUTO, end, None, np.ones(3))
    assert plan is not None and plan.source is DutySource.OFF and plan.recipe_ended_off
    np.testing.assert_array_equal(plan.duties, np.zeros(3))


def test_manual_applies_the_operator_duties_and_other_modes_are_off() -> None:
    manual = np.array([0.1, 0.2, 0.3])
    plan = duties_without_controller(Mode.MANUAL, None, manual, np.ones(3))
    assert plan is not None and plan.source is DutySource.MANUAL
    np.testing.assert_array_equal(plan.duties, manual)
    for mode in (Mode.IDLE, Mode.TRIPPED, Mode.STARTING):
        p = duties_without_controller(mode, None, manual, np.ones(3))
        assert p is not None and p.source is DutySource.OFF and not p.duties.any()


def test_a_mode_change_during_the_cycle_replans() -> None:
    u_prev, manual = np.array([0.4, 0.5]), np.array([0.9, 0.0])
    solved = Plan(np.array([0.7, 0.7]), DutySource.CONTROLLER)
    assert settle(solved, "controller", Mode.PAUSED, None, u_prev) is solved       # pause: same source
    held = settle(Plan(manual, DutySource.MANUAL), "manual", Mode.AUTO, None, u_prev)
    assert held.source is DutySource.HOLD                                          # manual -> auto: bumpless
    np.testing.assert_array_equal(held.duties, u_prev)
    to_manual = settle(solved, "controller", Mode.MANUAL, manual, u_prev)
    np.testing.assert_array_equal(to_manual.duties, manual)
    tripped = settle(solved, "controller", Mode.TRIPPED, None, u_prev)
    assert tripped.source is DutySource.OFF and not tripped.duties.any()
    assert [source_of(m) for m in (Mode.AUTO, Mode.PAUSED, Mode.MANUAL, Mode.IDLE)] == \
        ["controller", "controller", "manual", "off"]


def test_the_recipe_sees_only_usable_readings_and_the_controller_gets_them_masked() -> None:
    runner = RecipeRunner(RECIPE)
    runner.start(0.0, 20.0)
    readings = np.array([25.0, 999.0, 26.0])
    usable = np.array([True, False, True])
    st = advance_recipe(runner, 60.0, readings, usable, np.array([0, 1]))
    assert st.reference_c == 26.0  # 20 C + 6 K/min for one minute
    ci = control_inputs(None, readings, usable, np.array([27.0]), np.array([0.1]), np.array([1.0]))  # type: ignore[arg-type]
    assert np.isnan(ci.readings_c[1]) and ci.readings_c[0] == 25.0 and list(ci.valid) == [True, False, True]
