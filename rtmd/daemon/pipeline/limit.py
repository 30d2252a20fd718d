"""Limit: the one place where the duties of a cycle are clipped, rate limited and power limited.

Every duty the daemon writes passes :func:`limit_duties`: clipped to 0..1 and to the safety layer's
per-heater bound Umax (0 for an excluded open heater: never driven). The controller's duties are
also held within ``controller.duty_rate_limit`` of the duties in force (duty per control cycle)
and scaled down to the total power limit (``controller.settings.power_limit_w``, W; default the sum
of the rated powers). The operator's manual duties and a bake-out's fixed duty are applied as
given (within 0..Umax): the rate limit shapes the controller's moves, it does not delay an
operator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rtmd.daemon.pipeline.plan import DutySource

__all__ = ["DutyLimits", "limit_duties"]


@dataclass(frozen=True)
class DutyLimits:
    """The limits of the controller's duties.

    Attributes
    ----------
    rate_limit : largest duty change per control cycle, duty/cycle in (0, 1] (1: none).
    power_limit_w : total heater power allowed, W.
    rated_w : (n_heaters,) rated power of each heater, W.
    """

    rate_limit: float
    power_limit_w: float
    rated_w: NDArray[np.float64]

    def __post_init__(self) -> None:
        if not 0 < self.rate_limit <= 1:
            raise ValueError(f"rate_limit must be in (0, 1] duty per cycle, got {self.rate_limit}")
        if not self.power_limit_w > 0:
            raise ValueError(f"power_limit_w must be positive, got {self.power_limit_w} W")


def limit_duties(duties: NDArray[np.float64], source: DutySource, *, u_prev: NDArray[np.float64],
                 umax: NDArray[np.float64], limits: DutyLimits) -> NDArray[np.float64]:
    """The duties to write: 0..1, within Umax, and for the controller within the rate and power limits.

    Parameters
    ----------
    duties : (n_heaters,) planned duties (a NaN stays NaN: the actuate stage refuses it).
    source : where they come from (:class:`~rtmd.daemon.pipeline.plan.DutySource`).
    u_prev : (n_heaters,) duties in force, 0..1 (the rate limit's centre).
    umax : (n_heaters,) per-heater upper bound 0..1.
    """
    u: NDArray[np.float64] = np.asarray(duties, dtype=float)
    if source is DutySource.CONTROLLER:
        rate = limits.rate_limit
        u = np.clip(u, np.maximum(0.0, u_prev - rate), np.minimum(1.0, u_prev + rate))
    else:
        u = np.clip(u, 0.0, 1.0)
    u = np.minimum(u, umax)
    if source is DutySource.CONTROLLER:
        power = float(limits.rated_w @ u)
        if power > limits.power_limit_w:
            u = u * (limits.power_limit_w / power)
    return u
