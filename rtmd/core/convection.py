"""Effective convection laws of the mold's insulated faces (paper Eqs. conv_ec1, conv_ec2).

h is in W/(m2 K) and dT = T_steel_surface - T_ambient in K, clamped to the fitted
range before use (the paper keeps the coefficients constant outside it).
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["convection_h", "ConvectionLawLike", "FACE_GROUPS"]

#: Face groups of the mold's outer surface, in the order the plant uses.
FACE_GROUPS = ("upper", "lower", "lateral")


class ConvectionLawLike(Protocol):
    """An effective convection law (:class:`rtmd.mold.ConvectionLaw`): its form and coefficients."""

    @property
    def law(self) -> str:
        """``power`` (Eq. conv_ec1) or ``exponential`` (Eq. conv_ec2)."""

    @property
    def a(self) -> float:
        """Coefficient a, W/(m2 K)."""

    @property
    def b(self) -> float:
        """Coefficient b (K for ``power``, dimensionless for ``exponential``)."""

    @property
    def c(self) -> float:
        """Coefficient c (dimensionless for ``power``, 1/K for ``exponential``)."""


def convection_h(law: ConvectionLawLike, dT_k: ArrayLike, dT_range_k: tuple[float, float]) -> NDArray[np.float64]:
    """Evaluate one law, W/(m2 K), at surface-to-ambient differences ``dT_k`` (K), clamped.

    ``power``: h = a (dT - b)^c (Eq. conv_ec1); ``exponential``: h = a (b - exp(-c dT)) (Eq. conv_ec2).
    """
    dT = np.clip(np.asarray(dT_k, dtype=float), dT_range_k[0], dT_range_k[1])
    h: NDArray[np.float64]
    if law.law == "power":
        h = law.a * np.power(np.maximum(dT - law.b, 0.0), law.c)
    else:
        h = law.a * (law.b - np.exp(-law.c * dT))
    return h
