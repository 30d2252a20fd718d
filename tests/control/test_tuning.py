"""FOPDT fit and tuning rules against hand-computed numbers."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.control.tuning import (
    Fopdt,
    PidGains,
    fit_fopdt,
    fit_fopdt_data,
    lambda_gains,
    simc_gains,
    tune_zones_from_data,
    zone_gains,
)


def test_two_point_fit_recovers_fopdt() -> None:
    K, tau, theta, Ts = 60.0, 8000.0, 600.0, 50.0
    t = np.arange(0, 80000, Ts)
    y = np.where(t > theta, K * (1 - np.exp(-(t - theta) / tau)), 0.0)
    p = fit_fopdt(t, y, K, 1.0, sample_time_s=0.0)
    assert p.gain == pytest.approx(K)
    assert p.tau_s == pytest.approx(tau, rel=0.01)
    assert p.theta_s == pytest.approx(theta, abs=Ts)


def test_fit_adds_half_sample_for_the_hold() -> None:
    t = np.arange(0, 1e5, 10.0)
    y = 1 - np.exp(-t / 5000.0)
    assert fit_fopdt(t, y, 1.0, 1.0, 200.0).theta_s == pytest.approx(100.0, abs=15.0)


def test_simc_and_lambda_formulas() -> None:
    p = Fopdt(gain=2.0, tau_s=1000.0, theta_s=100.0)
    pi = simc_gains(p, 100.0, derivative=False)
    assert pi.kc == pytest.approx(1000 / (2 * 200)) and pi.tau_i_s == pytest.approx(800) and pi.tau_d_s == 0
    pid = simc_gains(p, 100.0)
    kc_s, ti_s, td_s = (1000 + 100 / 3) / (2 * 200), 800.0, 100 / 3
    assert pid.kc == pytest.approx(kc_s * (1 + td_s / ti_s))
    assert pid.tau_i_s == pytest.approx(ti_s + td_s)
    assert pid.tau_d_s == pytest.approx(ti_s * td_s / (ti_s + td_s))
    lam = lambda_gains(p)
    assert lam.kc == pytest.approx(1000 / (2 * 1100)) and lam.tau_i_s == 1000


def test_response_that_never_rises_is_rejected() -> None:
    t = np.arange(0, 1000.0, 10.0)
    with pytest.raises(ValueError, match="never reaches"):
        fit_fopdt(t, np.zeros_like(t) + 0.1, 1.0, 1.0, 10.0)


# ---- tuning from measured data (issue 16 items 4e, 5) ----

def _fopdt_staircase(t: np.ndarray, u: np.ndarray, K: float, tau: float, theta: float, y0: float) -> np.ndarray:
    """Exact continuous response of K e^{-theta s}/(tau s + 1) to a zero-order-hold input (superposed steps)."""
    y = np.full(t.shape, y0)
    du = np.diff(u, prepend=u[0])
    for j in np.flatnonzero(du):
        lag = t - t[j] - theta
        y += np.where(lag > 0, K * du[j] * (1.0 - np.exp(-np.clip(lag, 0, None) / tau)), 0.0)
    return y


def test_data_fit_recovers_a_known_fopdt_with_a_fractional_delay() -> None:
    K, tau, theta, dt = 700.0, 15000.0, 437.0, 10.0
    t = np.arange(0.0, 30000.0, dt)
    u = np.where(t >= 600.0, 0.5, 0.0) + np.where(t >= 12000.0, 0.2, 0.0)  # a two-level staircase
    y = _fopdt_staircase(t, u, K, tau, theta, 23.0)
    fit = fit_fopdt_data(t, u, y)
    assert fit.model.gain == pytest.approx(K, rel=1e-6)
    assert fit.model.tau_s == pytest.approx(tau, rel=1e-6)
    assert fit.model.theta_s == pytest.approx(theta, abs=1e-3)
    assert fit.y0_c == pytest.approx(23.0, abs=1e-6) and fit.rms_c < 1e-6


def test_data_fit_under_noise_and_quantisation() -> None:
    K, tau, theta, dt = 700.0, 15000.0, 300.0, 10.0
    t = np.arange(0.0, 12 * 3600.0, dt)  # a 12-hour commissioning budget
    u = np.where(t >= 600.0, 0.3, 0.0)
    rng = np.random.default_rng(7)
    y = np.round(_fopdt_staircase(t, u, K, tau, theta, 23.0) + rng.normal(0.0, 0.05, t.size), 1)
    fit = fit_fopdt_data(t, u, y)
    assert fit.model.gain == pytest.approx(K, rel=0.01)
    assert fit.model.tau_s == pytest.approx(tau, rel=0.02)
    assert fit.model.theta_s == pytest.approx(theta, abs=2 * dt)
    assert fit.rms_c == pytest.approx(np.hypot(0.05, 0.1 / np.sqrt(12)), rel=0.15)


def test_tune_zones_from_data_gives_each_loop_its_sensors_model() -> None:
    """Two zones with different FOPDTs: each heater gets zone_gains of its own sensor's model, with feedforward."""
    dt, Ts = 10.0, 200.0
    t = np.arange(0.0, 40000.0, dt)
    step = np.where(t >= 1000.0, 0.4, 0.0)
    duties = np.tile(step[:, None], (1, 4))
    models = {0: Fopdt(800.0, 18000.0, 150.0), 2: Fopdt(650.0, 12000.0, 400.0)}
    readings = np.full((t.size, 3), np.nan)  # column 1 is not fitted: it is never read
    for col, p in models.items():
        readings[:, col] = _fopdt_staircase(t, step, p.gain, p.tau_s, p.theta_s, 20.0)
    pairing = np.array([0, 0, 2, 2])
    gains = tune_zones_from_data(t, duties, readings, pairing, sample_time_s=Ts)
    for g, s in zip(gains, pairing, strict=True):
        want = zone_gains(models[int(s)], Ts)
        assert g.kc == pytest.approx(want.kc, rel=1e-4)
        assert g.tau_i_s == pytest.approx(want.tau_i_s, rel=1e-4)
        assert g.ff_gain_k == pytest.approx(models[int(s)].gain, rel=1e-5)
        assert g.ff_lag_s == pytest.approx(models[int(s)].tau_s + models[int(s)].theta_s + Ts / 2, rel=1e-5)
    # SIMC PI by hand for zone 0: theta_loop = 150 + 100, tau_c = max(250, 4 x 200) = 800
    p = models[0]
    assert gains[0].kc == pytest.approx(p.tau_s / (p.gain * (800.0 + 250.0)), rel=1e-4)
    assert gains[0].tau_i_s == pytest.approx(min(p.tau_s, 4 * (800.0 + 250.0)), rel=1e-4)
    assert PidGains.from_tuple(gains[0].as_tuple()) == gains[0]


def test_tune_zones_from_data_rejects_bad_records() -> None:
    t = np.arange(0.0, 1000.0, 10.0)
    duties = np.tile(np.where(t >= 100, 0.5, 0.0)[:, None], (1, 2))
    y = np.tile((20 + np.clip(t - 100, 0, None) * 0.01)[:, None], (1, 2))
    bad = y.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="readings column 1 .* not finite at samples \\[5\\]"):
        tune_zones_from_data(t, duties, bad, np.array([0, 1]), sample_time_s=200.0)
    jitter = t.copy()
    jitter[3] += 4.0
    with pytest.raises(ValueError, match="uniformly sampled"):
        tune_zones_from_data(jitter, duties, y, np.array([0, 1]), sample_time_s=200.0)
    with pytest.raises(ValueError, match="input never changes"):
        tune_zones_from_data(t, np.zeros_like(duties), y, np.array([0, 1]), sample_time_s=200.0)
    with pytest.raises(ValueError, match="outside the 2 reading columns"):
        tune_zones_from_data(t, duties, y, np.array([0, 2]), sample_time_s=200.0)
