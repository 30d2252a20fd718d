"""FOPDT fit and tuning rules against hand-computed numbers."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.control.tuning import Fopdt, fit_fopdt, lambda_gains, simc_gains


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
