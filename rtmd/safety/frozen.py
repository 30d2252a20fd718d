"""How often a live, quantised, noisy sensor repeats its reading by chance (the frozen-sensor check).

The frozen-sensor check (:mod:`rtmd.safety.interlocks`) calls a channel stuck when
its reading is bit-identical over a window. A live channel at a steady
temperature can repeat by chance: each reading is ``round((T + n) / q) * q`` with
Gaussian noise ``n`` of standard deviation sigma and a reporting step ``q``.
With the reading in step ``b`` of probability ``p_b``, ``N`` readings in a row are
identical with probability ``sum_b p_b ** N``, largest when ``T`` sits on a step
(then ``p_0 = 2 Phi(q / (2 sigma)) - 1``, 0.383 for q = sigma = 0.1 C). A drifting
temperature only lowers it. ``docs/safety.md`` uses these numbers for the
``frozen_min_ticks`` default.

Pure Python and numpy; temperatures C.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["chance_repeat_probability", "expected_false_frozen_alarms"]

#: Reporting steps summed on each side of the true value (the tail beyond is below 1e-20 for sigma >= q/4).
STEPS_EACH_SIDE = 40
#: Positions of the true value within one reporting step searched for the worst case.
OFFSET_POINTS = 101


def _normal_cdf(x: NDArray[np.float64]) -> NDArray[np.float64]:
    cdf: NDArray[np.float64] = 0.5 * (1.0 + np.vectorize(math.erf)(x / math.sqrt(2.0)))
    return cdf


def chance_repeat_probability(n_readings: int, *, noise_sigma_c: float, resolution_c: float) -> float:
    """Worst-case probability that ``n_readings`` successive readings of a live channel are identical.

    Parameters
    ----------
    n_readings : readings in the frozen window (window / tick + 1), >= 2.
    noise_sigma_c : standard deviation of the independent reading noise, C (> 0).
    resolution_c : reporting step, C (> 0).

    Returns
    -------
    float
        max over the true temperature's position within a step of ``sum_b p_b ** n_readings``.
    """
    if n_readings < 2 or not (noise_sigma_c > 0 and resolution_c > 0):
        raise ValueError(f"need n_readings >= 2, noise_sigma_c > 0 and resolution_c > 0, got "
                         f"{n_readings}, {noise_sigma_c}, {resolution_c}")
    mu = np.linspace(0.0, resolution_c, OFFSET_POINTS)[:, None]          # true value above a step
    edges = (np.arange(-STEPS_EACH_SIDE, STEPS_EACH_SIDE + 2) - 0.5) * resolution_c
    cdf = _normal_cdf((edges[None, :] - mu) / noise_sigma_c)
    p = np.diff(cdf, axis=1)                                              # (offsets, steps)
    return float(np.max(np.sum(p ** n_readings, axis=1)))


def expected_false_frozen_alarms(n_readings: int, n_windows: float, *, noise_sigma_c: float,
                                 resolution_c: float) -> float:
    """Expected chance repeats over ``n_windows`` windows (ticks x channels), worst case; an upper bound
    on the false ``sensor_stuck`` alarms (each alarm latches, so a channel counts once)."""
    return n_windows * chance_repeat_probability(n_readings, noise_sigma_c=noise_sigma_c,
                                                 resolution_c=resolution_c)
