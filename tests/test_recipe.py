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


# ---- ramp holdback (guaranteed ramp) and bake-out ------------------------------------------------

HOLDBACK_RAMP = """
name = "hb"
holdback_band_c = 2.0
[[segments]]
kind = "ramp"
target_c = 50.0
rate_c_per_min = 3.0        # 0.05 C/s
[[segments]]
kind = "hold"
duration_s = 100.0
[[segments]]
kind = "end"
"""


def test_holdback_reference_stays_band_above_the_coldest_sensor() -> None:
    """Sensors at 0.03 C/s behind a 0.05 C/s ramp: the reference is pinned at coldest + band."""
    run = RecipeRunner(Recipe.from_toml(HOLDBACK_RAMP))
    run.start(0.0, 20.0)
    for t in (200.0, 300.0, 400.0):  # (at 100 s the plain ramp, 25 C, is just the band above 23 C)
        coldest = 20.0 + 0.03 * t
        st = run.advance(t, np.array([coldest + 1.0, coldest, np.nan, coldest + 4.0]))
        # the reference never ahead of the coldest valid reading by more than 2 C; the masked one ignored
        assert st.reference_c == pytest.approx(coldest + 2.0)
        assert st.held_back
        assert st.segment_elapsed_s == pytest.approx((coldest + 2.0 - 20.0) / 0.05)


def test_holdback_followed_ramp_is_the_plain_ramp() -> None:
    """Sensors within the band all along: the ramp is not delayed (600 s for 30 C at 0.05 C/s)."""
    run = RecipeRunner(Recipe.from_toml(HOLDBACK_RAMP))
    run.start(0.0, 20.0)
    for t in range(10, 601, 10):
        st = run.advance(float(t), np.full(3, 20.0 + 0.05 * t - 1.0))
        assert not st.held_back
    assert st.segment_index == 1 and run.segment_start_times()[1] == pytest.approx(600.0)


def test_holdback_waits_for_the_coldest_then_ends_late() -> None:
    """The coldest sensor stuck 5 C under the target: the ramp stops 2 C above it, then ends once it warms."""
    run = RecipeRunner(Recipe.from_toml(HOLDBACK_RAMP.replace("duration_s = 100.0", "duration_s = 1000.0")))
    run.start(0.0, 20.0)
    st = run.advance(1000.0, np.array([50.0, 45.0]))
    assert st.segment_index == 0 and st.reference_c == pytest.approx(47.0) and st.held_back
    st = run.advance(1200.0, np.array([50.0, 48.5]))
    # 48.5 + 2 >= 50: the ramp reaches its target in this interval, the hold begins
    assert st.segment_index == 1 and st.reference_c == pytest.approx(50.0)
    # held at 47 C = 540 s of ramp; the 60 s left of it would end at 1060 s, but the readings that let it
    # end are those of 1200 s: the hold starts then (with every zone within the band), its 1000 s from there
    assert run.segment_start_times()[1] == pytest.approx(1200.0)
    assert run.advance(2199.0, np.array([50.0])).segment_index == 1
    assert run.advance(2200.0, np.array([50.0])).segment_index == 2


def test_holdback_without_readings_waits_and_cooling_watches_the_warmest() -> None:
    r = Recipe.from_toml(HOLDBACK_RAMP.replace("target_c = 50.0", "target_c = 0.0"))
    run = RecipeRunner(r)
    run.start(0.0, 20.0)
    assert run.advance(100.0).reference_c == pytest.approx(20.0)          # no readings: no evidence, waits
    assert run.advance(200.0, np.array([np.nan])).reference_c == pytest.approx(20.0)
    st = run.advance(300.0, np.array([10.0, 15.0, 12.0]))   # warmest 15: >= 13 C, and 100 s at the rate: 15 C
    assert st.reference_c == pytest.approx(15.0) and not st.held_back
    st = run.advance(400.0, np.array([10.0, 15.0, 12.0]))   # the rate would give 10 C; the warmest holds it at 13
    assert st.reference_c == pytest.approx(13.0) and st.held_back


def test_holdback_segment_overrides_recipe_and_zero_turns_it_off() -> None:
    r = Recipe.from_toml(HOLDBACK_RAMP.replace('rate_c_per_min = 3.0', 'rate_c_per_min = 3.0\nholdback_band_c = 0'))
    assert r.holdback_band(0) is None
    run = RecipeRunner(r)
    run.start(0.0, 20.0)
    assert run.advance(200.0, np.array([20.0])).reference_c == pytest.approx(30.0)   # plain ramp
    r2 = Recipe.from_toml(HOLDBACK_RAMP.replace('rate_c_per_min = 3.0', 'rate_c_per_min = 3.0\nholdback_band_c = 5'))
    assert r2.holdback_band(0) == 5.0 and r2.holdback_band(1) is None


def test_holdback_projection_assumes_the_ramp_is_followed() -> None:
    run = RecipeRunner(Recipe.from_toml(HOLDBACK_RAMP))
    run.start(0.0, 20.0)
    run.advance(100.0, np.array([20.0]))          # held at 22 C
    traj = run.reference_trajectory(100.0, 3, 10.0)
    np.testing.assert_allclose(traj, [22.5, 23.0, 23.5])


def test_shipped_recipes_keep_plain_ramps_and_their_fingerprints() -> None:
    """S1/S2 as in the paper: no holdback; the new optional key does not change the fingerprint."""
    s1 = load_recipe("S1")
    assert s1.holdback_band_c is None and all(s1.holdback_band(i) is None for i in range(len(s1.segments)))
    # the fingerprint the S1 of before holdback existed had (a checkpoint of it still resumes)
    assert s1.fingerprint() == "5646e6ada2a07e90b65ffbc5ec41637f3f97ca3785b766b0492e4319caac532b"
    hb = s1.with_holdback(2.0)
    assert hb.fingerprint() != s1.fingerprint() and hb.holdback_band(2) == 2.0


def test_with_holdback_and_state_round_trip() -> None:
    r = load_recipe("S1").with_holdback(1.5)
    run = RecipeRunner(r)
    run.start(0.0, 23.0)
    run.advance(600.0, np.full(6, 30.0))
    other = RecipeRunner(Recipe.from_dict(r.model_dump(mode="json")))
    other.set_state(run.get_state())
    assert other.state.reference_c == pytest.approx(run.state.reference_c) == pytest.approx(31.5)


BAKEOUT = """
name = "bake"
[[segments]]
kind = "bakeout"
duty = 0.1
duration_s = 1800.0
[[segments]]
kind = "ramp"
target_c = 60.0
rate_c_per_min = 2.0
[[segments]]
kind = "end"
"""


def test_bakeout_segment_gives_its_duty_for_its_duration() -> None:
    r = Recipe.from_toml(BAKEOUT)
    run = RecipeRunner(r)
    run.start(0.0, 20.0)
    st = run.advance(1000.0, np.array([24.0]))
    assert st.segment_kind == "bakeout" and st.bakeout_duty == 0.1 and st.reference_c == 20.0
    st = run.advance(1800.0 + 300.0, np.array([25.0]))
    # the ramp starts at 1800 s from the reference the bake-out kept (20 C): 300 s at 2 C/min = +10 C
    assert st.segment_kind == "ramp" and st.bakeout_duty is None and st.reference_c == pytest.approx(30.0)
    plan = plan_recipe(r, 20.0)
    assert (plan[0].start_s, plan[0].end_s, plan[1].end_s) == (0.0, 1800.0, 1800.0 + 1200.0)


def test_with_bakeout_prepends_and_keeps_the_indicator_segment() -> None:
    s1 = load_recipe("S1")
    b = s1.with_bakeout(0.15, 3600.0)
    assert b.segments[0].kind == "bakeout" and [x.kind for x in b.segments[1:]] == [x.kind for x in s1.segments]
    # the holds until absolute recipe times move with the bake-out: every segment starts 3600 s later
    assert [p.start_s - 3600.0 for p in plan_recipe(b, 23.0)[1:]] == [p.start_s for p in plan_recipe(s1, 23.0)]
    assert b.segment_names[b.indicator_segment_index] == "ramp to 180"  # type: ignore[index]
    assert plan_recipe(b, 23.0)[-1].start_s == 3600.0 + 20000.0


@pytest.mark.parametrize("body, where", [
    ('kind = "bakeout"\nduty = 0.9\nduration_s = 10', "segments[0] (bakeout).duty"),
    ('kind = "bakeout"\nduty = 0.1', "segments[0] (bakeout).duration_s"),
    ('kind = "bakeout"\nduty = 0.1\nduration_s = -1', "segments[0] (bakeout).duration_s"),
    ('kind = "ramp"\ntarget_c = 50\nrate_c_per_min = 1\nholdback_band_c = -1', "segments[0] (ramp).holdback_band_c"),
    ('kind = "ramp"\ntarget_c = 50\nrate_c_per_min = 1\nholdback_band_c = "x"', "segments[0] (ramp).holdback_band_c"),
])
def test_new_segment_fields_errors_name_the_field(body: str, where: str) -> None:
    with pytest.raises(RecipeError) as err:
        Recipe.from_toml(f'name = "x"\n[[segments]]\n{body}\n[[segments]]\nkind = "end"\n')
    assert where in str(err.value)


def test_recipe_level_holdback_error_names_the_field() -> None:
    with pytest.raises(RecipeError, match=r"holdback_band_c"):
        Recipe.from_toml('name = "x"\nholdback_band_c = 0\n[[segments]]\nkind = "end"\n')


def test_holdback_on_a_flat_ramp_by_duration_is_a_hold() -> None:
    """A ramp to the temperature it starts from over 300 s has nothing to follow: it lasts 300 s."""
    r = Recipe.from_toml('name = "flat"\nholdback_band_c = 1.0\n[[segments]]\nkind = "ramp"\ntarget_c = 20.0\n'
                         'duration_s = 300.0\n[[segments]]\nkind = "end"\n')
    run = RecipeRunner(r)
    run.start(0.0, 20.0)
    assert run.advance(300.0, np.array([5.0])).finished
