"""Each heater's real power against its rating from its load current (rtmd.estimation.heater_power)."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.estimation.heater_power import (
    FORGET_SAMPLES,
    MIN_DUTY,
    MIN_SAMPLES,
    HeaterPowerEstimator,
)

#: Rated currents of four heaters, A (500 W and 250 W at 230 V).
RATED_A = np.array([500.0, 500.0, 250.0, 250.0]) / 230.0
#: Station current resolution, A (io-map: uint16, 0.01 A).
COUNT_A = 0.01


def _current(duty: np.ndarray, power_ratio: np.ndarray) -> np.ndarray:
    """What the station reports: the mean current at the duty, to its 0.01 A count."""
    return np.round(duty * power_ratio * RATED_A / COUNT_A) * COUNT_A


def test_a_weak_heater_is_found_from_its_current_and_the_rest_stay_at_their_rating() -> None:
    est = HeaterPowerEstimator(RATED_A)
    true = np.array([1.0, 0.9, 1.005, 1.08])  # one 10 % weak, one within tolerance, one 8 % strong
    rng = np.random.default_rng(0)
    for _ in range(MIN_SAMPLES - 1):
        d = rng.uniform(MIN_DUTY, 1.0, 4)
        est.observe(_current(d, true), d, np.ones(4, bool))
    np.testing.assert_array_equal(est.ratios, 1.0)  # not enough samples yet: the rating
    for _ in range(200):
        d = rng.uniform(MIN_DUTY, 1.0, 4)
        est.observe(_current(d, true), d, np.ones(4, bool))
    r = est.ratios
    assert r[0] == 1.0 and r[2] == 1.0  # within the deadband: the rating
    assert r[1] == pytest.approx(0.9, abs=0.005) and r[3] == pytest.approx(1.08, abs=0.005)
    # the controller's duties: v = rho d, and back within the bound
    v = est.to_rated(np.full(4, 0.5))
    np.testing.assert_allclose(v, 0.5 * r)
    np.testing.assert_allclose(est.from_rated(v, np.ones(4)), 0.5)
    # a rated-equivalent demand the weak heater cannot give is clipped at its bound, never above
    assert est.from_rated(np.full(4, 0.95), np.ones(4))[1] == 1.0


def test_low_duties_excluded_heaters_and_faults_give_no_sample() -> None:
    est = HeaterPowerEstimator(RATED_A)
    d = np.array([MIN_DUTY / 2, 0.5, 0.5, 0.5])
    usable = np.array([True, True, False, True])
    cur = _current(d, np.array([1.0, 1.0, 1.0, 0.0]))  # heater 4 draws nothing: open, the safety layer's
    assert est.observe(cur, d, usable) == 1  # only heater 2
    np.testing.assert_array_equal(est.samples, [0, 1, 0, 0])
    with pytest.raises(ValueError, match=r"must be \(4,\)"):
        est.observe(cur[:3], d, usable)


def test_the_estimate_follows_a_heater_that_ages_within_its_forgetting_horizon() -> None:
    est = HeaterPowerEstimator(RATED_A)
    d = np.full(4, 0.6)
    for _ in range(FORGET_SAMPLES):
        est.observe(_current(d, np.ones(4)), d, np.ones(4, bool))
    assert est.ratios[0] == 1.0
    aged = np.array([0.85, 1.0, 1.0, 1.0])
    for _ in range(3 * FORGET_SAMPLES):
        est.observe(_current(d, aged), d, np.ones(4, bool))
    assert est.ratios[0] == pytest.approx(0.85 + (1 - 0.85) * np.exp(-3), abs=0.01)  # 1/e per horizon


def test_state_round_trip_and_a_bad_state_is_refused_leaving_the_estimate() -> None:
    est = HeaterPowerEstimator(RATED_A)
    d = np.full(4, 0.5)
    for _ in range(MIN_SAMPLES):
        est.observe(_current(d, np.array([0.9, 1, 1, 1])), d, np.ones(4, bool))
    other = HeaterPowerEstimator(RATED_A)
    other.set_state(est.get_state())
    np.testing.assert_array_equal(other.ratios, est.ratios)
    for bad in ({"version": 99}, {**est.get_state(), "mean": [1.0]}, {**est.get_state(), "weight": [-1.0] * 4},
                {**est.get_state(), "mean": [float("nan")] * 4}):
        with pytest.raises(ValueError, match="heater power state"):
            other.set_state(bad)
    np.testing.assert_array_equal(other.ratios, est.ratios)
    with pytest.raises(ValueError, match="positive amperes"):
        HeaterPowerEstimator([1.0, 0.0])



def test_a_commissioned_prior_is_used_at_once_and_refined_by_the_currents() -> None:
    prior = np.array([0.9, np.nan, 1.01, 1.1])  # U2 not measured; U3 within the deadband
    est = HeaterPowerEstimator(RATED_A, prior=prior)
    np.testing.assert_allclose(est.ratios, [0.9, 1.0, 1.0, 1.1])  # no sample needed
    true = np.array([0.8, 1.0, 1.0, 1.1])  # U1 has aged further since commissioning
    for _ in range(2 * FORGET_SAMPLES):
        d = np.full(4, 0.6)
        est.observe(_current(d, true), d, np.ones(4, bool))
    assert est.ratios[0] == pytest.approx(0.8, abs=0.02)


def test_without_learning_the_prior_stays_whatever_the_currents_say() -> None:
    est = HeaterPowerEstimator(RATED_A, prior=np.array([0.9, 1.0, 1.0, 1.0]), learning=False)
    d = np.full(4, 0.6)
    for _ in range(MIN_SAMPLES * 2):
        assert est.observe(_current(d, np.full(4, 1.2)), d, np.ones(4, bool)) == 0
    np.testing.assert_allclose(est.ratios, [0.9, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="prior has"):
        HeaterPowerEstimator(RATED_A, prior=np.ones(3))
    with pytest.raises(ValueError, match="outside"):
        HeaterPowerEstimator(RATED_A, prior=np.array([0.5, 1.0, 1.0, 1.0]))  # an open heater is not a ratio
