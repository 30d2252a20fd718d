"""Recipes: validation naming the key, and references against hand-computed profiles."""
from __future__ import annotations

import json

import numpy as np
import pytest

from rtmd.recipe import Recipe, RecipeError, RecipeRunner, load_recipe, plan_recipe, shipped_recipes

# S1 from 23 C at 2 C/min = 1/30 C/s: 97 C take 2910 s; 120 -> 180 C take 1800 s.
S1_RAMP1_END_S = 2910.0


def s1_hand(t: float, start_c: float = 23.0) -> float:
    """S1 reference by hand: ramp 2 C/min to 120, hold to 10000 s, ramp to 180, hold to 20000 s."""
    if t <= (120.0 - start_c) * 30.0:
        return start_c + t / 30.0
    if t <= 10000.0:
        return 120.0
    return min(180.0, 120.0 + (t - 10000.0) / 30.0)


def test_shipped_recipes_load() -> None:
    assert {"S1", "S2"} <= set(shipped_recipes())
    s1 = load_recipe("S1")
    assert [s.kind for s in s1.segments] == ["ramp", "hold", "ramp", "hold", "end"]
    assert s1.indicators is not None and len(s1.indicators.fitted_sensors) == 14
    s2 = load_recipe("S2")
    assert s2.indicators is not None and s2.indicators.fitted_sensors == tuple(f"T{i}" for i in range(1, 7))


@pytest.mark.parametrize("t", [0.0, 600.0, 1500.0, 2909.0, 2910.0, 5000.0, 10000.0, 10300.0, 11800.0, 15000.0])
def test_s1_reference_matches_hand_profile(t: float) -> None:
    run = RecipeRunner(load_recipe("S1"))
    run.start(0.0, 23.0)
    assert run.advance(t).reference_c == pytest.approx(s1_hand(t), abs=1e-9)


def test_s1_segment_times_and_indicator_window() -> None:
    run = RecipeRunner(load_recipe("S1"))
    run.start(0.0, 23.0)
    for t in np.arange(200.0, 20001.0, 200.0):
        st = run.advance(float(t))
    assert st.finished and st.heaters_off
    assert run.segment_start_times() == [0.0, S1_RAMP1_END_S, 10000.0, 11800.0, 20000.0]
    assert run.indicator_window() == (10000.0, 20000.0)


def test_first_ramp_starts_from_the_mold_temperature() -> None:
    run = RecipeRunner(load_recipe("S1"))
    run.start(100.0, 30.0)  # caller clock offset 100 s, mold at 30 C: ramp lasts 90 * 30 = 2700 s
    assert run.advance(100.0 + 1350.0).reference_c == pytest.approx(75.0)
    st = run.advance(100.0 + 2700.0)
    assert st.segment_name == "hold 120" and st.reference_c == 120.0
    # the absolute hold time is recipe time: ends at caller time 10100
    assert run.advance(10099.0).segment_name == "hold 120"
    assert run.advance(10100.0).segment_name == "ramp to 180"


def test_one_advance_crosses_several_segments_with_exact_times() -> None:
    run = RecipeRunner(load_recipe("S1"))
    run.start(0.0, 23.0)
    st = run.advance(12000.0)
    starts = [(e.segment_index, e.t_s) for e in st.events if e.name == "segment_start"]
    assert starts == [(1, S1_RAMP1_END_S), (2, 10000.0), (3, 11800.0)]
    assert st.reference_c == 180.0


def test_reference_trajectory_anticipates_the_ramp() -> None:
    run = RecipeRunner(load_recipe("S1"))
    run.start(0.0, 23.0)
    run.advance(9800.0)
    traj = run.reference_trajectory(9800.0, 6, 200.0)
    expected = [s1_hand(9800.0 + 200.0 * k) for k in range(1, 7)]
    np.testing.assert_allclose(traj, expected, atol=1e-9)
    np.testing.assert_allclose(expected, [120.0, 120 + 20 / 3, 120 + 40 / 3, 140.0, 140 + 20 / 3, 140 + 40 / 3])
    # the projection does not move the runner
    assert run.state.reference_c == 120.0 and run.state.t_s == 9800.0


def test_s2_wait_release_injection_and_window() -> None:
    run = RecipeRunner(load_recipe("S2"))
    run.start(0.0, 23.0)
    st = run.advance(4000.0)
    assert st.waiting_for_operator and st.reference_c == 120.0
    # while waiting, the projection assumes the hold continues
    np.testing.assert_array_equal(run.reference_trajectory(4000.0, 6, 200.0), np.full(6, 120.0))
    run.advance(6000.0)
    run.release()
    st = run.advance(6200.0)
    assert st.segment_name == "resin injection"
    assert [(e.name, e.t_s) for e in st.events] == [("segment_start", 6000.0), ("resin_injection", 6000.0)]
    # ramp to 185 from 6600 s: 65 C at 2 C/min = 1950 s
    assert run.advance(6600.0 + 975.0).reference_c == pytest.approx(152.5)
    st = run.advance(16000.0)
    assert st.finished
    assert run.indicator_window() == (6600.0, 15750.0)


def test_release_with_explicit_time_and_release_refused_when_not_waiting() -> None:
    run = RecipeRunner(load_recipe("S2"))
    run.start(0.0, 23.0)
    with pytest.raises(RecipeError, match="not waiting"):
        run.release()
    run.advance(5800.0)
    run.release(6000.0)
    run.advance(6700.0)
    assert run.segment_start_times()[2:4] == [6000.0, 6600.0]


SOAK = """
name = "soak"
[[segments]]
kind = "ramp"
target_c = 50.0
duration_s = 100.0
[[segments]]
kind = "hold"
duration_s = 300.0
soak_band_c = 2.0
[[segments]]
kind = "end"
action = "hold"
"""


def test_guaranteed_soak_counts_only_in_band_time() -> None:
    run = RecipeRunner(Recipe.from_toml(SOAK))
    run.start(0.0, 20.0)
    assert run.advance(50.0).reference_c == pytest.approx(35.0)
    run.advance(100.0)  # hold starts at 100 s
    cold = np.array([45.0, 49.0, np.nan])  # one sensor 5 C low: out of band, masked one ignored
    warm = np.array([49.0, 51.5, np.nan])
    for t in (150.0, 200.0, 250.0, 300.0):
        st = run.advance(t, cold)
    assert st.segment_elapsed_s == 0.0
    t = 300.0
    while not st.finished:
        t += 50.0
        st = run.advance(t, warm)
    # 200 s out of band, then 300 s counted: ends at 600 s exactly
    assert run.segment_start_times()[2] == pytest.approx(600.0)
    assert not st.heaters_off and st.reference_c == 50.0


def test_soak_without_readings_does_not_count() -> None:
    run = RecipeRunner(Recipe.from_toml(SOAK))
    run.start(0.0, 20.0)
    st = run.advance(1000.0)
    assert st.segment_kind == "hold" and st.segment_elapsed_s == 0.0


def test_pause_freezes_reference_and_timers() -> None:
    run = RecipeRunner(Recipe.from_toml(SOAK))
    run.start(0.0, 20.0)
    run.pause(50.0)
    assert run.advance(120.0).reference_c == pytest.approx(35.0)
    np.testing.assert_allclose(run.reference_trajectory(120.0, 2, 10.0), [35.0, 35.0])
    run.resume(150.0)
    st = run.advance(175.0)
    assert st.reference_c == pytest.approx(42.5) and st.recipe_time_s == pytest.approx(75.0)


def test_descending_ramp_by_rate() -> None:
    rec = Recipe.from_toml("""
name = "cool"
[[segments]]
kind = "ramp"
target_c = 50.0
rate_c_per_min = 5.0
[[segments]]
kind = "end"
""")
    run = RecipeRunner(rec)
    run.start(0.0, 100.0)
    assert run.advance(300.0).reference_c == pytest.approx(75.0)
    assert run.advance(600.0).finished


def test_state_round_trip_continues_identically() -> None:
    a = RecipeRunner(load_recipe("S2"))
    a.start(0.0, 25.0)
    a.advance(3000.0)
    a.advance(6000.0)
    a.release()
    a.advance(6400.0)
    blob = json.dumps(a.get_state())
    b = RecipeRunner(load_recipe("S2"))
    b.set_state(json.loads(blob))
    for t in (6600.0, 7000.0, 9000.0, 16000.0):
        assert b.advance(t).reference_c == a.advance(t).reference_c
    assert b.indicator_window() == a.indicator_window()


def test_state_of_another_recipe_is_refused() -> None:
    a = RecipeRunner(load_recipe("S1"))
    a.start(0.0, 23.0)
    b = RecipeRunner(load_recipe("S2"))
    with pytest.raises(RecipeError, match="S1"):
        b.set_state(a.get_state())


@pytest.mark.parametrize(
    ("toml", "where"),
    [
        ('[[segments]]\nkind = "ramp"\ntarget_c = 100.0\n[[segments]]\nkind = "end"', "segments[0] (ramp)"),
        ('[[segments]]\nkind = "ramp"\ntarget_c = 100.0\nrate_c_per_min = -2.0\n[[segments]]\nkind = "end"',
         "segments[0] (ramp).rate_c_per_min"),
        ('[[segments]]\nkind = "hold"\nduration_s = 10.0\nsoak_bnd_c = 1.0\n[[segments]]\nkind = "end"',
         "segments[0] (hold).soak_bnd_c"),
        ('[[segments]]\nkind = "hold"\nduration_s = 10.0\n[[segments]]\nkind = "ramp"\ntarget_c = 900.0\n'
         'duration_s = 5.0\n[[segments]]\nkind = "end"', "segments[1] (ramp).target_c"),
        ('[[segments]]\nkind = "hold"\nuntil_s = 10.0\nsoak_band_c = 1.0\n[[segments]]\nkind = "end"',
         "segments[0] (hold)"),
        ('[[segments]]\nkind = "hold"\nduration_s = 10.0', "segments[0].kind"),
        ('[[segments]]\nkind = "bake"\n[[segments]]\nkind = "end"', "segments[0]"),
        ('[indicators]\nfitted_sensors = ["T1"]\nfrom_segment = "nope"\n[[segments]]\nkind = "end"',
         "indicators.from_segment"),
    ],
)
def test_recipe_errors_name_the_segment_and_key(toml: str, where: str) -> None:
    with pytest.raises(RecipeError) as err:
        Recipe.from_toml('name = "bad"\n' + toml)
    assert where in str(err.value)


def test_unknown_recipe_name() -> None:
    with pytest.raises(FileNotFoundError, match="S1"):
        load_recipe("S9")


# ---------------------------------------------------------------- issue 14 item 6: finite numbers, timeline
@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
@pytest.mark.parametrize(("segment", "key"), [
    ('kind = "ramp"\ntarget_c = 100.0\nrate_c_per_min = {v}', "segments[0] (ramp).rate_c_per_min"),
    ('kind = "ramp"\ntarget_c = 100.0\nduration_s = {v}', "segments[0] (ramp).duration_s"),
    ('kind = "hold"\nduration_s = {v}', "segments[0] (hold).duration_s"),
    ('kind = "hold"\nuntil_s = {v}', "segments[0] (hold).until_s"),
])
def test_a_non_finite_number_is_refused_at_load_naming_the_key(tmp_path, value: str, segment: str, key: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f'name = "bad"\n[[segments]]\n{segment.format(v=value)}\n[[segments]]\nkind = "end"\n')
    with pytest.raises(RecipeError) as err:
        load_recipe(path)
    assert f"invalid recipe {path}:" in str(err.value)
    assert f"{key}: Input should be a finite number" in str(err.value)


def test_plan_of_s1_is_the_hand_computed_timeline() -> None:
    plan = plan_recipe(load_recipe("S1"), 23.0)
    assert [(p.kind, p.start_s, p.end_s, p.from_c, p.to_c) for p in plan] == [
        ("ramp", 0.0, S1_RAMP1_END_S, 23.0, 120.0), ("hold", S1_RAMP1_END_S, 10000.0, 120.0, 120.0),
        ("ramp", 10000.0, 11800.0, 120.0, 180.0), ("hold", 11800.0, 20000.0, 180.0, 180.0),
        ("end", 20000.0, None, 180.0, 180.0)]
    assert [p.rate_c_per_min for p in plan] == [2.0, None, 2.0, None, None]


def test_plan_agrees_with_the_runner_on_every_segment_start() -> None:
    # a descending ramp by duration, a duration hold, a wait released at once, an until hold
    recipe = Recipe.from_toml('name = "mix"\n'
                              '[[segments]]\nkind = "ramp"\ntarget_c = 80.0\nrate_c_per_min = 1.5\n'
                              '[[segments]]\nkind = "ramp"\ntarget_c = 50.0\nduration_s = 900.0\n'
                              '[[segments]]\nkind = "hold"\nduration_s = 300.0\n'
                              '[[segments]]\nkind = "wait_for_operator"\n'
                              '[[segments]]\nkind = "hold"\nuntil_s = 9000.0\n'
                              '[[segments]]\nkind = "end"\n')
    plan = plan_recipe(recipe, 20.0)
    assert plan[0].end_s == pytest.approx(60.0 / 1.5 * 60.0)            # 60 C at 1.5 C/min: 2400 s
    assert plan[1].rate_c_per_min == pytest.approx(-30.0 / 15.0)         # 30 C down in 15 min
    assert plan[3].open_ended and plan[3].start_s == plan[3].end_s
    run = RecipeRunner(recipe)
    run.start(0.0, 20.0)
    for p in plan[:3]:
        st = run.advance(p.start_s + 1e-6)
        assert st.segment_index == p.index and st.reference_c == pytest.approx(p.from_c, abs=1e-4)
    run.advance(plan[3].start_s + 1e-6)
    run.release()
    st = run.advance(8000.0)
    assert st.segment_index == 4 and plan[4].end_s == 9000.0
    assert run.advance(9000.0 + 1e-6).segment_index == plan[5].index
