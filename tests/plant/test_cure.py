"""Kamal-Sourour kinetics against the spec's isothermal figures and a closed form."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rtmd.plant.cure import advance_cure, cure_rate

TWO_HOURS_S = 7200.0


def _isothermal(mold, temp_c: float, duration_s: float, step_s: float = 20.0) -> float:
    a = np.zeros(1)
    for _ in range(int(duration_s / step_s)):
        a = advance_cure(mold.resin, a, np.array([temp_c]), step_s)
    return float(a[0])


def test_isothermal_cure_at_185c_exceeds_0p9_in_two_hours(mold):
    assert _isothermal(mold, 185.0, TWO_HOURS_S) > 0.9


def test_resin_stays_workable_at_120c(mold):
    assert _isothermal(mold, 120.0, TWO_HOURS_S) < 0.1


@pytest.mark.parametrize("temp_c", [120.0, 160.0, 185.0])
def test_integration_matches_a_reference_ode_solver(mold, temp_c):
    sol = solve_ivp(lambda t, a: cure_rate(mold.resin, a, np.array([temp_c])), (0, TWO_HOURS_S), [0.0],
                    rtol=1e-10, atol=1e-12)
    assert _isothermal(mold, temp_c, TWO_HOURS_S) == pytest.approx(sol.y[0, -1], abs=2e-3)


def test_rate_vanishes_when_fully_cured(mold):
    assert cure_rate(mold.resin, np.array([1.0]), np.array([185.0]))[0] == 0.0
