"""Chance repeats of a live quantised sensor: against a Monte Carlo draw and the closed-form bound."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rtmd.safety.frozen import chance_repeat_probability, expected_false_frozen_alarms

Q = SIGMA = 0.1


@pytest.mark.parametrize("n", [2, 3, 4])
def test_matches_a_monte_carlo_draw_on_a_step(n):
    # a temperature right on a reporting step, 400k windows of n readings
    rng = np.random.default_rng(0)
    y = np.round((150.0 + rng.normal(0.0, SIGMA, (400_000, n))) / Q)
    mc = float(np.mean(np.all(y == y[:, :1], axis=1)))
    p = chance_repeat_probability(n, noise_sigma_c=SIGMA, resolution_c=Q)
    assert p == pytest.approx(mc, rel=0.03)


def test_bounded_by_the_central_step_and_falls_with_the_window():
    p0 = math.erf(Q / (2 * SIGMA) / math.sqrt(2))          # 2 Phi(q / 2 sigma) - 1 = 0.383
    ns = (2, 7, 61)
    ps = [chance_repeat_probability(n, noise_sigma_c=SIGMA, resolution_c=Q) for n in ns]
    for n, p in zip(ns, ps, strict=True):     # the central step alone <= P <= p0 ** (n - 1) (sum of p_b is 1)
        assert p0 ** n <= p <= p0 ** (n - 1), (n, p)
    assert ps[0] > ps[1] > ps[2]
    # a quieter channel repeats more (the check's assumption: noise not far below the step)
    assert chance_repeat_probability(61, noise_sigma_c=0.02, resolution_c=Q) > 0.1
    assert expected_false_frozen_alarms(7, 1000, noise_sigma_c=SIGMA, resolution_c=Q) == pytest.approx(1000 * ps[1])
    with pytest.raises(ValueError, match="n_readings"):
        chance_repeat_probability(1, noise_sigma_c=SIGMA, resolution_c=Q)
