"""Step (b): the profile fits the budget and max-c; the guard cuts and gives back with hysteresis."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.commissioning.excitation import (
    GUARD_CUT_MARGIN_C,
    GUARD_RESUME_MARGIN_C,
    LEVEL_MARGIN_C,
    MIN_HOLD_PERIODS,
    ExcitationController,
    TemperatureGuard,
    plan_excitation,
)


@pytest.mark.parametrize("budget_h", [2.0, 6.0, 10.5])
def test_plan_fits_budget_and_stays_below_max(budget_h):
    d = plan_excitation(budget_s=budget_h * 3600, ambient_c=18.0, max_c=185.0, Ts_s=200.0)
    n = d.n_samples(18.0)
    assert n * 200.0 <= budget_h * 3600 + 1e-9
    assert max(d.levels_c) <= 185.0 - LEVEL_MARGIN_C + 1e-9 and min(d.levels_c) > 18.0
    assert d.hold_s >= MIN_HOLD_PERIODS * 200.0
    # the ramps and holds use the budget: less than one hold per level left over
    assert budget_h * 3600 - n * 200.0 < len(d.levels_c) * 200.0 + 1e-9


def test_plan_refuses_an_impossible_budget():
    with pytest.raises(ValueError, match="cannot ramp"):
        plan_excitation(budget_s=1200.0, ambient_c=20.0, max_c=185.0, Ts_s=200.0)
    with pytest.raises(ValueError, match="no room"):
        plan_excitation(budget_s=36000.0, ambient_c=20.0, max_c=40.0, Ts_s=200.0)


def test_controller_is_run_excitation_law_and_resumes():
    d = plan_excitation(budget_s=4 * 3600, ambient_c=20.0, max_c=185.0, Ts_s=200.0)
    a = ExcitationController.build(d, start_c=20.0, n_inputs=20, seed=3)
    b = ExcitationController.build(d, start_c=20.0, n_inputs=20, seed=3)
    ua = [a.next_duties(20.0 + 0.5 * k) for k in range(10)]
    b.set_state(ExcitationController.build(d, start_c=20.0, n_inputs=20, seed=3).get_state())
    for k in range(5):
        b.next_duties(20.0 + 0.5 * k)
    c = ExcitationController.build(d, start_c=20.0, n_inputs=20, seed=3)
    c.set_state(b.get_state())
    np.testing.assert_allclose([c.next_duties(20.0 + 0.5 * k) for k in range(5, 10)], ua[5:])
    # first period: PI on the error plus the perturbation, clipped
    err = a.reference_c[0] - 20.0
    np.testing.assert_allclose(ua[0], np.clip(min(max(d.kp_per_k * err, 0), d.max_base_duty) + a.perturbation[0], 0, 1))


def test_guard_hysteresis():
    g = TemperatureGuard(max_c=150.0)
    assert not g.update(np.array([100.0, np.nan]))
    assert g.update(np.array([150.0 - GUARD_CUT_MARGIN_C, 90.0]))
    assert g.update(np.array([150.0 - GUARD_RESUME_MARGIN_C + 0.1]))  # still latched
    assert not g.update(np.array([150.0 - GUARD_RESUME_MARGIN_C - 0.1]))
    assert g.cuts == 1 and g.hottest_c == pytest.approx(150.0 - GUARD_CUT_MARGIN_C)
