"""Area-weighted field indicators (issue 17): spread, range, extremes against hand-computed values."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rtmd.core.indicators import field_extremes, field_mean, field_range, field_spread


def test_field_spread_against_a_hand_computed_case() -> None:
    # weights 1, 1, 2: mean (10 + 12 + 2 * 14) / 4 = 12.5; deviations -2.5, -0.5, 1.5
    f = np.array([10.0, 12.0, 14.0])
    w = np.array([1.0, 1.0, 2.0])
    assert field_mean(f, w) == pytest.approx(12.5)
    assert field_spread(f, w) == pytest.approx(math.sqrt((6.25 + 0.25 + 2 * 2.25) / 4))
    assert field_range(f) == pytest.approx(4.0)
    # equal weights give Eq. RMSE_eq1's population RMS (numpy std)
    assert field_spread(f, np.ones(3)) == pytest.approx(float(np.std(f)))


def test_field_functions_work_per_sample_row() -> None:
    rng = np.random.default_rng(1)
    F = rng.normal(150, 2, (5, 7))
    w = rng.uniform(0.5, 2.0, 7)
    s = field_spread(F, w)
    r = field_range(F)
    assert isinstance(s, np.ndarray) and s.shape == (5,)
    for k in range(5):
        assert s[k] == pytest.approx(field_spread(F[k], w))
        assert r[k] == pytest.approx(F[k].max() - F[k].min())
    # a uniform shift does not change the spread
    np.testing.assert_allclose(field_spread(F + 30.0, w), s)


def test_field_extremes_and_bad_input() -> None:
    f = np.array([3.0, 1.0, 5.0])
    pts = np.array([[0.0, 0, 2.5], [10, 20, -2.5], [30, 40, 2.5]])
    ex = field_extremes(f, pts)
    assert (ex.cold_index, ex.cold_c, ex.cold_mm) == (1, 1.0, (10.0, 20.0, -2.5))
    assert (ex.hot_index, ex.hot_c, ex.hot_mm) == (2, 5.0, (30.0, 40.0, 2.5))
    with pytest.raises(ValueError, match="weights"):
        field_spread(f, np.ones(2))
    with pytest.raises(ValueError, match="non-finite"):
        field_spread(np.array([1.0, np.nan, 2.0]), np.ones(3))


def test_standardised_field_error_against_a_hand_computed_case() -> None:
    from rtmd.core.indicators import field_error_rms, field_error_z_rms

    t = np.array([0.0, 10.0, 20.0])
    est = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    truth = est - np.array([[0.1, -0.2], [0.3, 0.0], [9.0, 9.0]])  # last sample outside the window
    std = np.array([[0.1, 0.1], [0.3, 0.5], [1.0, 1.0]])
    rms, mx = field_error_rms(t, est, truth, [(0.0, 10.0)])
    assert rms == pytest.approx(math.sqrt((0.01 + 0.04 + 0.09 + 0.0) / 4)) and mx == pytest.approx(0.3)
    z = field_error_z_rms(t, est, truth, std, [(0.0, 10.0)])
    assert z == pytest.approx(math.sqrt((1.0 + 4.0 + 1.0 + 0.0) / 4))
    assert math.isnan(field_error_z_rms(t, est, truth, std, [(0.0, 10.0)], mask=np.zeros(3, bool)))
