"""Model health: Ljung-Box and windowed NIS against their chi-square laws (issue 16, item 6)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rtmd.estimation.estimate import ObserverEstimate
from rtmd.estimation.health import ModelHealth, ljung_box, ljung_box_columns

WINDOW, LAGS = 36, 3


def estimate(nu: np.ndarray) -> ObserverEstimate:
    """An estimate whose innovations are ``nu`` with unit innovation covariance (NIS = |nu|^2)."""
    m = nu.size
    return ObserverEstimate(x_m=np.zeros(1), dx_m=np.zeros(1), y_rise_k=np.zeros(m), ambient_c=23.0,
                            perturbation=np.zeros(0), innovation_c=nu, valid=np.ones(m, dtype=bool),
                            nis=float(nu @ nu), nis_dof=m, standardized_innovation=nu)


def test_ljung_box_of_white_noise_is_chi_square_with_lags_degrees() -> None:
    rng = np.random.default_rng(0)
    q = np.array([ljung_box(rng.standard_normal(200), LAGS) for _ in range(2000)])
    # E[chi2(L)] = L, its sample mean over 2000 series within 4 standard errors sqrt(2 L / 2000)
    assert abs(q.mean() - LAGS) < 4 * np.sqrt(2 * LAGS / 2000)
    # an AR(1) series with phi = 0.6 is not white: r_1 ~ 0.6, Q ~ N r_1^2 >> chi2 quantile
    x = np.zeros(200)
    e = rng.standard_normal(200)
    for k in range(1, 200):
        x[k] = 0.6 * x[k - 1] + e[k]
    assert ljung_box(x, LAGS) > stats.chi2.ppf(1 - 1e-3, LAGS)


def test_ljung_box_of_columns_is_each_column_s_own() -> None:
    """The window's channels tested together: Q of each column as the single-series form gives it,
    Q = N (N + 2) sum_l r_l^2 / (N - l), computed here from its definition; a flat channel is 0."""
    rng = np.random.default_rng(4)
    X = rng.standard_normal((36, 5))
    X[:, 2] = np.cumsum(X[:, 2])   # strongly autocorrelated
    X[:, 4] = 0.5                  # flat (exactly: its mean is 0.5): no autocorrelation
    n = X.shape[0]
    expected = []
    for col in X.T:
        d = col - col.mean()
        c0 = d @ d
        r = [(d[lag:] @ d[:-lag]) / c0 if c0 > 0 else 0.0 for lag in range(1, LAGS + 1)]
        expected.append(n * (n + 2) * sum(rl ** 2 / (n - lag) for lag, rl in enumerate(r, start=1)))
    got = ljung_box_columns(X, LAGS)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got, [ljung_box(col, LAGS) for col in X.T], rtol=1e-12, atol=1e-12)
    assert got[2] > stats.chi2.ppf(1 - 1e-3, LAGS) and got[4] == 0.0
    with pytest.raises(ValueError, match="too few"):
        ljung_box_columns(X[:LAGS + 1], LAGS)


def test_consistent_innovations_stay_quiet_and_inflated_ones_raise() -> None:
    rng = np.random.default_rng(1)
    h = ModelHealth(window=WINDOW, lags=LAGS, alpha=1e-3, nis_allowance=2.0)
    flags = [h.update(estimate(rng.standard_normal(6))).mismatch for _ in range(400)]
    assert not any(flags)
    assert h.last is not None and h.last.window_full
    assert abs(h.last.nis_mean - 1.0) < 4 * np.sqrt(2 / (6 * WINDOW))
    # innovations 2x the model's standard deviation: variance 4x, above the 2x allowance within one window
    big = [h.update(estimate(2.0 * rng.standard_normal(6))) for _ in range(WINDOW)]
    assert big[-1].mismatch and big[-1].nis_ratio > 2.0
    first = next(i for i, s in enumerate(big) if s.mismatch)
    assert first < WINDOW
    # masked updates (no readings) are not counted
    h.reset()
    gap = ObserverEstimate(x_m=np.zeros(1), dx_m=np.zeros(1), y_rise_k=np.zeros(6), ambient_c=23.0,
                           perturbation=np.zeros(0), innovation_c=np.full(6, np.nan), valid=np.zeros(6, dtype=bool))
    assert not h.update(gap).window_full and np.isnan(h.last.nis)


def test_bad_settings_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        ModelHealth(window=5)
    with pytest.raises(ValueError, match="alpha"):
        ModelHealth(alpha=0.0)
    with pytest.raises(ValueError, match="allowance"):
        ModelHealth(nis_allowance=0.5)
