"""Limits checked together: recipe targets and ramps against the over-temperature limit and the mold."""
from __future__ import annotations

import pytest

from rtmd.limits import RecipeLimitError, RecipeLimits, check_recipe_limits, recipe_limit_errors
from rtmd.recipe import Recipe, load_recipe
from rtmd.safety.settings import SafetySettings

AMBIENT_C = 23.0


def _recipe(*segments: str) -> Recipe:
    body = "".join(f"[[segments]]\n{s}\n" for s in segments)
    return Recipe.from_toml(f'name = "t"\n{body}[[segments]]\nkind = "end"\n', source="t")


def test_default_limits_of_the_reference_mold(mold):
    lim = RecipeLimits.of(mold, SafetySettings())
    assert lim.max_target_c == 220.0 - 10.0
    assert lim.max_ramp_rate_c_per_min == 2.5 and lim.max_temperature_c == 230.0


@pytest.mark.parametrize("name", ["S1", "S2"])
def test_shipped_recipes_keep_within_the_default_limits(mold, name):
    assert recipe_limit_errors(load_recipe(name), RecipeLimits.of(mold, SafetySettings()),
                               start_temp_c=AMBIENT_C) == []


def test_a_target_above_the_limit_minus_the_margin_is_named_with_both_keys(mold):
    recipe = _recipe('kind = "ramp"\nname = "warm"\ntarget_c = 120.0\nrate_c_per_min = 2.0',
                     'kind = "ramp"\nname = "too hot"\ntarget_c = 300.0\nrate_c_per_min = 2.0')
    with pytest.raises(RecipeLimitError) as err:
        check_recipe_limits(recipe, RecipeLimits.of(mold, SafetySettings()), start_temp_c=AMBIENT_C, source="t.toml")
    assert str(err.value).splitlines() == [
        "recipe t (t.toml) breaks the limits:",
        "  segments[1] (too hot).target_c: 300 C is above 210 C, safety.overtemp_limit_c 220 C minus "
        "safety.recipe_margin_c 10 C"]


def test_the_margin_is_configurable(mold):
    # S2 cures at 185 C: with the limit at 195 C, a 10 C margin leaves exactly 185 C, 11 C does not
    s2 = load_recipe("S2")
    ok = RecipeLimits.of(mold, SafetySettings(overtemp_limit_c=195.0, recipe_margin_c=10.0))
    tight = RecipeLimits.of(mold, SafetySettings(overtemp_limit_c=195.0, recipe_margin_c=11.0))
    assert recipe_limit_errors(s2, ok, start_temp_c=AMBIENT_C) == []
    (err,) = recipe_limit_errors(s2, tight, start_temp_c=AMBIENT_C)
    assert err.startswith("segments[3] (ramp to 185).target_c: 185 C is above 184 C")


def test_a_ramp_faster_than_the_mold_allows_is_named_by_its_field(mold):
    lim = RecipeLimits.of(mold, SafetySettings())
    fast = _recipe('kind = "ramp"\ntarget_c = 100.0\nrate_c_per_min = 3.0')
    assert recipe_limit_errors(fast, lim, start_temp_c=AMBIENT_C) == [
        f"segments[0] (ramp 0).rate_c_per_min: ramps at 3 C/min, faster than mold {mold.name}'s "
        "limits.max_ramp_rate_c_per_min 2.5 C/min"]
    # the same ramp at the limit passes
    assert recipe_limit_errors(_recipe('kind = "ramp"\ntarget_c = 100.0\nrate_c_per_min = 2.5'), lim,
                               start_temp_c=AMBIENT_C) == []


def test_a_ramp_by_duration_is_judged_from_the_start_temperature(mold):
    # 100 C in 40 min is 2.5 C/min from 0 C (allowed), 77/40 = 1.9 C/min from 23 C, 3 C/min from -20 C
    lim = RecipeLimits.of(mold, SafetySettings())
    recipe = _recipe('kind = "ramp"\ntarget_c = 100.0\nduration_s = 2400.0')
    assert recipe_limit_errors(recipe, lim, start_temp_c=0.0) == []
    assert recipe_limit_errors(recipe, lim, start_temp_c=AMBIENT_C) == []
    (err,) = recipe_limit_errors(recipe, lim, start_temp_c=-20.0)
    assert err.startswith("segments[0] (ramp 0).duration_s: ramps at 3 C/min (-20 -> 100 C over 2400 s)")


def test_a_cooling_ramp_is_held_to_the_same_rate_and_a_zero_span_ramp_passes(mold):
    lim = RecipeLimits.of(mold, SafetySettings())
    down = _recipe('kind = "ramp"\ntarget_c = 100.0\nrate_c_per_min = 2.0',
                   'kind = "ramp"\ntarget_c = 50.0\nduration_s = 600.0',   # 5 C/min down
                   'kind = "ramp"\ntarget_c = 50.0\nduration_s = 600.0')   # no span: rate 0
    (err,) = recipe_limit_errors(down, lim, start_temp_c=AMBIENT_C)
    assert err.startswith("segments[1] (ramp 1).duration_s: ramps at 5 C/min (100 -> 50 C over 600 s)")


def test_holdback_and_bakeout_recipes_go_through_the_limits(mold):
    """A bake-out has no target or rate to check; a holdback ramp is checked at its nominal rate (a
    holdback only slows it), so a too-fast ramp is still named, its segment index after the bake-out."""
    lim = RecipeLimits.of(mold, SafetySettings())
    ok = _recipe('kind = "bakeout"\nduty = 0.1\nduration_s = 3600',
                 'kind = "ramp"\ntarget_c = 120\nrate_c_per_min = 2\nholdback_band_c = 2')
    assert recipe_limit_errors(ok, lim, start_temp_c=AMBIENT_C) == []
    fast = load_recipe("S1").with_holdback(2.0).with_bakeout(0.1, 600.0)
    fast = Recipe.from_dict({**fast.model_dump(mode="json"), "segments": [
        *fast.model_dump(mode="json")["segments"][:1],
        {"kind": "ramp", "name": "too fast", "target_c": 120.0, "rate_c_per_min": 3.0},
        *fast.model_dump(mode="json")["segments"][2:]]})
    errors = recipe_limit_errors(fast, lim, start_temp_c=AMBIENT_C)
    assert len(errors) == 1 and errors[0].startswith("segments[1] (too fast).rate_c_per_min: ramps at 3 C/min")
