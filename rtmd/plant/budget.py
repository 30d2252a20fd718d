"""The power a ramp needs against the power the heaters can give (W, C/min, C).

Shared by ``rtmd recipe check`` (every ramp of a recipe on the nominal mold) and the robustness
report (the ramp into the final hold on a perturbed mold, :mod:`rtmd.experiment.robustness`).
An energy balance of the whole mold held uniform: to follow a ramp of rate r the heaters must
store C_total r in the steel and the cavity content, plus the loss to ambient, at the ramp's
hardest instant, its end temperature (the loss grows with the temperature).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtmd.plant.thermal import ThermalPlant

__all__ = ["RampPowerBudget", "ramp_power_budget_of", "SECONDS_PER_MINUTE"]

#: Seconds per minute, for rates in C/min.
SECONDS_PER_MINUTE = 60.0


@dataclass(frozen=True)
class RampPowerBudget:
    """Can the mold follow the ramp at all? (W, C/min, C)

    ``needed_w`` is the heat capacity of the mold and its cavity content times the ramp rate plus
    the loss of the mold held uniformly at ``hold_c``, the ramp's end temperature (its last, hardest
    instant on a heating ramp); ``available_w`` is the power the heaters can give (rated x scale,
    failed heaters 0). No controller can hold the ramp when ``needed_w > available_w``: the mold
    then reaches the end temperature late, whatever the law. A cooling ramp (negative rate) faster
    than the loss alone cools the mold needs a negative power: the heaters are off and it still lags.
    """

    rate_c_per_min: float
    hold_c: float
    needed_w: float
    available_w: float

    @property
    def feasible(self) -> bool:
        """The heaters can deliver what the ramp needs at its end (and no cooling beyond the loss)."""
        return 0.0 <= self.needed_w <= self.available_w

    @property
    def fraction(self) -> float:
        """``needed_w`` as a fraction of ``available_w`` (inf with no heater left)."""
        return self.needed_w / self.available_w if self.available_w > 0 else math.inf


def ramp_power_budget_of(plant: ThermalPlant, rate_c_per_min: float, end_c: float) -> RampPowerBudget:
    """The :class:`RampPowerBudget` of a ramp at ``rate_c_per_min`` (C/min, signed) ending at ``end_c`` (C).

    The plant gives the heat capacity of the mold and its content (its cavity state), the loss at a
    uniform ``end_c`` (its convection laws and insulation) and the heater powers; its state is untouched.
    """
    if not (math.isfinite(rate_c_per_min) and math.isfinite(end_c)):
        raise ValueError(f"ramp rate {rate_c_per_min!r} C/min and end temperature {end_c!r} C must be finite")
    loss = plant.heat_loss_w(np.full_like(plant.T, float(end_c)))
    needed = plant.total_capacity_j_k * rate_c_per_min / SECONDS_PER_MINUTE + loss
    available = float(np.sum(plant.heater_power_w(np.ones(plant.n_heaters))))
    return RampPowerBudget(float(rate_c_per_min), float(end_c), float(needed), available)
