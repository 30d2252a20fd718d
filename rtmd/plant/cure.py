"""Kamal-Sourour cure kinetics of the resin (paper section "Continuous model").

d(alpha)/dt = (k1 + k2 alpha^m) (1 - alpha)^n with ki = Ai exp(-Ei / (R T)), T in K.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rtmd.mold import Resin

__all__ = ["GAS_CONSTANT_J_MOLK", "KELVIN_OFFSET", "cure_rate", "advance_cure", "heat_per_volume_j_m3"]

GAS_CONSTANT_J_MOLK = 8.314462618
KELVIN_OFFSET = 273.15
#: Sub-steps per call of :func:`advance_cure` (explicit RK2 on alpha).
CURE_SUBSTEPS = 4


def cure_rate(resin: Resin, alpha: NDArray[np.float64], temp_c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cure rate d(alpha)/dt in 1/s at degree of cure ``alpha`` and temperature ``temp_c`` (C)."""
    t_k = np.asarray(temp_c, dtype=float) + KELVIN_OFFSET
    k1 = resin.A1_per_s * np.exp(-resin.E1_j_mol / (GAS_CONSTANT_J_MOLK * t_k))
    k2 = resin.A2_per_s * np.exp(-resin.E2_j_mol / (GAS_CONSTANT_J_MOLK * t_k))
    a = np.clip(alpha, 0.0, 1.0)
    return (k1 + k2 * a**resin.m) * (1.0 - a) ** resin.n


def advance_cure(resin: Resin, alpha: NDArray[np.float64], temp_c: NDArray[np.float64],
                 dt_s: float) -> NDArray[np.float64]:
    """Integrate alpha over ``dt_s`` seconds at constant temperature (RK2 sub-steps), clipped to [0, 1]."""
    a = np.array(alpha, dtype=float)
    h = dt_s / CURE_SUBSTEPS
    for _ in range(CURE_SUBSTEPS):
        k1 = cure_rate(resin, a, temp_c)
        k2 = cure_rate(resin, np.clip(a + h * k1, 0.0, 1.0), temp_c)
        a = np.clip(a + 0.5 * h * (k1 + k2), 0.0, 1.0)
    return a


def heat_per_volume_j_m3(resin: Resin) -> float:
    """Heat released per panel volume per unit of alpha, J/m3 (resin density x fraction x total heat)."""
    return resin.density_kg_m3 * resin.volume_fraction * resin.total_heat_j_kg
