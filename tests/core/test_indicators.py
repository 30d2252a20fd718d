"""The paper's indicators (Eqs. RMSE_eq1..4) against values worked out by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rtmd.core.indicators import INDICATOR_KEYS, compute_indicators, max_abs_deviation, usable_columns

# two sensors, three samples 10 s apart
T = np.array([0.0, 10.0, 20.0])
Y = np.array([[1.0, 3.0], [2.0, 2.0], [4.0, 8.0]])
REF = np.array([2.0, 2.0, 5.0])


def test_hand_computed_window_of_the_last_two_samples() -> None:
    ind = compute_indicators(T, Y, REF, 10.0, 20.0)
    # at t_f (row 2): mean 6, deviations from the mean (-2, 2), from the reference (-1, 3)
    assert ind.rmse_avg_stat_c == pytest.approx(2.0)
    assert ind.rmse_ref_stat_c == pytest.approx(math.sqrt((1 + 9) / 2))
    # window rows 1..2: deviations from the mean (0, 0, -2, 2), from the reference (0, 0, -1, 3)
    assert ind.rmse_avg_global_c == pytest.approx(math.sqrt(8 / 4))
    assert ind.rmse_ref_global_c == pytest.approx(math.sqrt(10 / 4))
    assert ind.max_abs_deviation_c == pytest.approx(3.0)
    assert ind.n_samples == 2 and (ind.t_i_s, ind.t_f_s) == (10.0, 20.0)


def test_stationary_indicators_use_the_last_sample_at_or_before_t_f() -> None:
    ind = compute_indicators(T, Y, REF, 0.0, 15.0)
    # t_f = 15 s falls between samples: the sample at 10 s (2, 2) against 2: all zero
    assert ind.rmse_avg_stat_c == 0.0 and ind.rmse_ref_stat_c == 0.0
    # window rows 0..1: from the mean (-1, 1, 0, 0), from the reference (-1, 1, 0, 0)
    assert ind.rmse_avg_global_c == pytest.approx(math.sqrt(2 / 4))
    assert ind.rmse_ref_global_c == pytest.approx(math.sqrt(2 / 4))
    assert ind.n_samples == 2


def test_max_abs_deviation_over_a_sub_window() -> None:
    assert max_abs_deviation(T, Y, REF, 0.0, 10.0) == pytest.approx(1.0)
    assert max_abs_deviation(T, Y, REF, 20.0, 20.0) == pytest.approx(3.0)


@settings(max_examples=50, deadline=None)
@given(offset=st.floats(-20, 20), level=st.floats(20, 200), n=st.integers(1, 14))
def test_a_uniform_offset_is_pure_tracking_error(offset: float, level: float, n: int) -> None:
    t = np.arange(5) * 10.0
    ref = level + np.arange(5) * 0.5
    y = np.repeat((ref + offset)[:, None], n, axis=1)
    ind = compute_indicators(t, y, ref, 0.0, 40.0)
    assert ind.rmse_avg_stat_c == pytest.approx(0.0, abs=1e-9)
    assert ind.rmse_avg_global_c == pytest.approx(0.0, abs=1e-9)
    for k in ("rmse_ref_stat_c", "rmse_ref_global_c", "max_abs_deviation_c"):
        assert getattr(ind, k) == pytest.approx(abs(offset), abs=1e-9)


def test_the_dict_is_keyed_after_the_indicators() -> None:
    d = compute_indicators(T, Y, REF, 10.0, 20.0).as_dict()
    assert set(INDICATOR_KEYS) <= set(d) and d["max_abs_deviation_c"] == pytest.approx(3.0)


@pytest.mark.parametrize("args, match", [
    ((T, Y, REF, 30.0, 40.0), "no samples"),
    ((T, Y, REF, 20.0, 10.0), "t_f >= t_i"),
    ((T, Y[:2], REF, 0.0, 20.0), "temps_c must have shape"),
    ((T, Y, REF[:2], 0.0, 20.0), "reference_c must have shape"),
    ((T[::-1], Y, REF, 0.0, 20.0), "strictly increasing"),
    ((T, np.where(Y == 8.0, np.nan, Y), REF, 0.0, 20.0), "sensor column 1 at t = 20.0 s"),
])
def test_bad_input_is_named(args, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        compute_indicators(*args)


def test_recorded_readings_by_hand() -> None:
    # two samples, two sensors: at t=0 readings (99, 101) ref 100; at t=10 readings (100, 104) ref 101
    t = np.array([0.0, 10.0])
    y = np.array([[99.0, 101.0], [100.0, 104.0]])
    r = np.array([100.0, 101.0])
    ind = compute_indicators(t, y, r, 0.0, 10.0, drop_masked=True).as_dict()
    assert ind["rmse_avg_stat_c"] == pytest.approx(2.0)            # mean 102: deviations -2, +2
    assert ind["rmse_ref_stat_c"] == pytest.approx(math.sqrt((1 + 9) / 2))
    assert ind["rmse_avg_global_c"] == pytest.approx(math.sqrt((1 + 1 + 4 + 4) / 4))
    assert ind["rmse_ref_global_c"] == pytest.approx(math.sqrt((1 + 1 + 1 + 9) / 4))
    assert ind["max_abs_deviation_c"] == 3.0
    with pytest.raises(ValueError, match="no samples"):
        compute_indicators(t, y, r, 20.0, 30.0, drop_masked=True)


def test_masked_sensor_left_out_of_the_indicators() -> None:
    # three sensors; the third masked (NaN) at t=10: the indicators are those of the first two
    # (the hand numbers of test_indicators_by_hand), not NaN
    t = np.array([0.0, 10.0])
    y = np.array([[99.0, 101.0, 150.0], [100.0, 104.0, np.nan]])
    r = np.array([100.0, 101.0])
    ind = compute_indicators(t, y, r, 0.0, 10.0, drop_masked=True).as_dict()
    assert ind["rmse_avg_stat_c"] == pytest.approx(2.0)
    assert ind["rmse_ref_global_c"] == pytest.approx(math.sqrt((1 + 1 + 1 + 9) / 4))
    assert ind["max_abs_deviation_c"] == 3.0 and ind["n_samples"] == 2
    # masked only outside the window: the column counts (window [0, 0]: one sample, 99/101/150)
    assert usable_columns(t, y, 0.0, 0.0).tolist() == [True, True, True]
    assert compute_indicators(t, y, r, 0.0, 0.0, drop_masked=True).max_abs_deviation_c == 50.0
    with pytest.raises(ValueError, match="every sensor has a masked"):
        compute_indicators(t, np.full((2, 2), np.nan), r, 0.0, 10.0, drop_masked=True)
    with pytest.raises(ValueError, match="non-finite temperature in the indicator window: sensor column 2"):
        compute_indicators(t, y, r, 0.0, 10.0)  # without drop_masked a masked reading is refused
