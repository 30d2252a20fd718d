"""The closed-loop harness on a shortened S1 at test resolution (about 15 s for both runs)."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.core.indicators import compute_indicators
from rtmd.experiment.harness import BenchSettings, RunResult, run_closed_loop
from tests.experiment.conftest import SHORT_HOLD_S, SHORT_T_F_S, SHORT_T_I_S


@pytest.fixture(scope="module")
def runs(short_s1) -> dict[str, RunResult]:
    """The shortened S1 with the symmetric MPC and with the PID baseline."""
    return {c: run_closed_loop(short_s1, c) for c in ("symmetric", "pid")}


def test_symmetric_mpc_beats_the_pid_on_global_homogeneity(runs) -> None:
    sym, pid = runs["symmetric"].from_truth, runs["pid"].from_truth
    assert sym.rmse_avg_global_c < pid.rmse_avg_global_c
    assert runs["symmetric"].from_readings.rmse_avg_global_c < runs["pid"].from_readings.rmse_avg_global_c


def test_window_samples_and_final_hold_follow_the_recipe(runs) -> None:
    r = runs["symmetric"]
    assert r.window_s == pytest.approx((SHORT_T_I_S, SHORT_T_F_S))
    assert r.final_hold_s == pytest.approx((SHORT_HOLD_S, SHORT_T_F_S))
    t = r.samples.t_s
    np.testing.assert_allclose(np.diff(t), BenchSettings().sample_period_s)
    assert t[0] == 0.0 and t[-1] >= SHORT_T_F_S
    assert r.from_truth.n_samples == int((SHORT_T_F_S - SHORT_T_I_S) / BenchSettings().sample_period_s) + 1
    assert r.n_cycles >= SHORT_T_F_S / 200.0 and r.n_fallbacks == 0


def test_indicators_agree_with_the_daemons_own_records(runs) -> None:
    """The daemon sampled the same readings into its records: its summary equals the harness's figures."""
    for r in runs.values():
        s = r.daemon_summary
        assert s is not None and (s["t_i_s"], s["t_f_s"]) == pytest.approx(r.window_s)
        for k in ("rmse_avg_stat_c", "rmse_ref_stat_c", "rmse_avg_global_c", "rmse_ref_global_c"):
            assert s[k] == pytest.approx(getattr(r.from_readings, k), abs=1e-9)
        # the daemon counts commanded duty x rated power; the plant ledger what the heaters drew
        assert s["energy_kwh"] == pytest.approx(r.energy_kwh, rel=0.01)


def test_truth_and_readings_differ_only_by_the_sensor_model(runs) -> None:
    """Without calibration offsets, readings are the true temperatures plus lag, 0.1 C noise and steps."""
    r = runs["symmetric"]
    s = r.samples
    sel = (s.t_s >= SHORT_HOLD_S) & (s.t_s <= SHORT_T_F_S)
    err = s.readings_c[sel] - s.true_c[sel]
    assert abs(float(np.mean(err))) < 0.05 and float(np.std(err)) < 0.2
    recomputed = compute_indicators(s.t_s, s.true_c, s.reference_c, *r.window_s)
    assert recomputed == r.from_truth


def test_power_and_energy_are_consistent(runs) -> None:
    r = runs["symmetric"]
    s = r.samples
    assert np.all((s.duties >= 0) & (s.duties <= 1))
    assert np.all(np.diff(s.energy_kwh) >= -1e-12)
    # energy is the integral of the power in force: duties x rated W over each 10 s sample (ZOH)
    integral_kwh = float(np.sum(s.duties[:-1] @ r.rated_w) * np.diff(s.t_s)[0]) / 3.6e6
    at_tf = int(np.flatnonzero(s.t_s <= SHORT_T_F_S)[-1])
    assert s.energy_kwh[-1] >= r.energy_kwh == pytest.approx(s.energy_kwh[at_tf])
    assert integral_kwh == pytest.approx(s.energy_kwh[-1], rel=0.02)


def test_settled_hold_and_ramp_saturation_are_within_their_definitions(runs) -> None:
    for r in runs.values():
        assert r.settled_max_dev_true_c <= r.final_hold_max_dev_true_c
        assert 0.0 <= r.ramp_saturation <= 1.0
    # a 2 C/min ramp from 60 to 80 C asks far less than full power of the symmetric MPC
    assert runs["symmetric"].ramp_saturation < 0.5


#: Issue 17's target for the estimated surface field against the truth in the holds, C RMS.
FIELD_ESTIMATE_TARGET_C = 0.25


def test_cavity_surface_is_sampled_judged_and_estimated(runs) -> None:
    r = runs["symmetric"]
    S = r.samples
    assert S.field_true_c is not None and S.field_est_c is not None and S.field_est_std_c is not None
    assert S.field_t_s is not None
    n = S.field_t_s.size
    assert S.field_true_c.shape == (n, 480) and S.field_est_c.shape == (n, 480)
    assert n >= r.n_cycles  # kept at the control cycles (and t_f)
    # the true spread at t_f, recomputed here from the samples (area weights of the grid)
    from rtmd.plant.surface import cavity_surface
    from rtmd.plant.thermal import ThermalPlant

    p = ThermalPlant()
    a = cavity_surface(p.grid, p.mold).area_m2
    k = int(np.flatnonzero(S.field_t_s <= SHORT_T_F_S + 1e-6)[-1])
    assert S.field_t_s[k] == S.t_s[int(np.flatnonzero(S.t_s <= SHORT_T_F_S + 1e-6)[-1])]
    f = S.field_true_c[k]
    m = float(a @ f / a.sum())
    assert r.surface_true is not None
    assert r.surface_true.spread_stat_c == pytest.approx(float(np.sqrt(a @ (f - m) ** 2 / a.sum())))
    assert r.surface_true.range_stat_c == pytest.approx(float(np.ptp(f)))
    # the 14 tips sample the same layer: the surface spread is at least of their order and not tiny
    assert r.surface_true.spread_global_c > 0.1
    # the estimate: a control cycle's field against the truth in the holds, and a finite, positive std
    assert r.field_error_holds_rms_c <= FIELD_ESTIMATE_TARGET_C
    fresh = S.field_est_fresh
    assert fresh is not None and fresh.sum() >= r.n_cycles - 1
    std = S.field_est_std_c[fresh]
    assert np.all(np.isfinite(std)) and np.all(std > 0)


def test_field_heatmap_is_written(runs, tmp_path) -> None:
    from rtmd.experiment.field_figures import plot_field
    from rtmd.mold import reference_mold

    path = plot_field(runs["symmetric"], tmp_path / "f.png", reference_mold())
    assert path is not None and path.stat().st_size > 10_000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_hold_windows_follow_the_recipe_segments() -> None:
    from rtmd.experiment.harness import hold_windows
    from rtmd.experiment.scenarios import get_scenario

    s2 = get_scenario("S2").load_recipe()  # ramp, wait, hold (injection), ramp, hold, end
    starts = [0.0, 2910.0, 6000.0, 6600.0, 8550.0, 15750.0]
    assert hold_windows(s2, starts, 15750.0) == [(2910.0, 6000.0), (6000.0, 6600.0), (8550.0, 15750.0)]
    # a segment not reached yet (None) is skipped, the last hold ends at t_end
    s1 = get_scenario("S1").load_recipe()
    assert hold_windows(s1, [0.0, 2910.0, 10000.0, None, None], 11000.0) == [(2910.0, 10000.0)]
