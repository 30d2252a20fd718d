"""Observe: the observer's update on the cycle's readings, masked by the safety layer's verdict on them.

The observer (Eq. Kalman1-2, :class:`~rtmd.estimation.observer.PerturbationObserver`) sees the
fitted, usable readings of its measured channels only (an unfitted channel reads garbage, a failed
one is masked). Control periods without a cycle (skipped cycles, a resumed downtime) are
propagated through the model alone with the duties applied over each.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from rtmd.estimation.estimate import ObserverEstimate

__all__ = ["Observation", "Observer", "observe", "observer_readings"]


class Observer(Protocol):
    """What the stage needs of the observer (:class:`~rtmd.estimation.observer.PerturbationObserver`)."""

    def propagate(self, u_periods: NDArray[np.float64]) -> object:
        """Advance the state over whole control periods with no reading (duties 0..1, one row each)."""

    def update(self, z: NDArray[np.float64], u: NDArray[np.float64], valid: NDArray[np.bool_]) -> ObserverEstimate:
        """One predict-correct step with readings ``z`` (C), the duties applied ``u`` and their mask."""


@dataclass(frozen=True)
class Observation:
    """The observer's posterior at this cycle, with the readings and the mask it was given.

    Attributes
    ----------
    t_s : plant time, s.
    estimate : the observer's posterior.
    readings_c : (n_channels,) the cycle's readings, C (as read, unmasked).
    usable : (n_channels,) readings the station says OK and the safety layer has not failed.
    periods : control periods the observer advanced (1 on the cycle grid).
    """

    t_s: float
    estimate: ObserverEstimate
    readings_c: NDArray[np.float64]
    usable: NDArray[np.bool_]
    periods: int


def observer_readings(readings_c: NDArray[np.float64], usable: NDArray[np.bool_], fitted: NDArray[np.bool_],
                      measured: NDArray[np.int_]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The observer's readings (C, NaN where not used) and mask: its measured channels that are fitted and usable."""
    ok = (usable & fitted)[measured]
    return np.where(ok, readings_c[measured], np.nan), ok


def observe(observer: Observer, t_s: float, readings_c: NDArray[np.float64], usable: NDArray[np.bool_], *,
            u_periods: NDArray[np.float64], fitted: NDArray[np.bool_], measured: NDArray[np.int_]) -> Observation:
    """Propagate over the periods without a cycle, then update on this cycle's readings.

    Parameters
    ----------
    u_periods : (n, n_heaters) mean duties (0..1) applied over each control period since the
        observer's state, n >= 1; the last row is this period's.
    fitted : (n_channels,) channels fitted now; ``measured``: the observer's output indices.
    """
    u = np.asarray(u_periods, dtype=float)
    if u.ndim != 2 or len(u) < 1:
        raise ValueError(f"u_periods must be (n >= 1, n_heaters), got shape {u.shape}")
    if len(u) > 1:
        observer.propagate(u[:-1])
    z, ok = observer_readings(readings_c, usable, fitted, measured)
    est = observer.update(z, u[-1], ok)
    return Observation(t_s=t_s, estimate=est, readings_c=readings_c, usable=usable, periods=len(u))
