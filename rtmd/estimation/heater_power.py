"""Each heater's real power against its rating, from the load currents the station reports (issue 16).

A heater's resistance has a tolerance (a few percent, up to 10 % on an aged cartridge): at the
supply voltage V its power is V I instead of its rating P_r, and its current I = d P / V at duty d
shows it. The ratio of one heater

    rho_j = I_j / (d_j I_r,j),   I_r,j = P_r,j / V,

is sampled at every supervision tick whose current window saw constant outputs (no write inside
it, the enable on, the contactor closed: the station's current is then the mean of that duty) and
whose duty is at least :data:`MIN_DUTY` (below it the 0.01 A count of the station is a large part
of the reading). The estimate is the running mean of the samples with exponential forgetting
over :data:`FORGET_SAMPLES` (it follows an ageing heater, a few samples do not move it), used
once it holds :data:`MIN_SAMPLES`; a ratio within :data:`DEADBAND` of 1 is taken as 1 (the
rating, and what the current count resolves), and it is bounded to :data:`RATIO_BOUNDS` (an open
or shorted heater is the safety layer's, which excludes it; this estimate never explains a fault).

The daemon plans and observes in *rated-power-equivalent duties* v = rho d (the ROM was identified
with rated heaters): the controller and the observer see the heat the heater really gives, and the
symmetric MPC's equal actuation of mirror heaters means equal power, not equal duty.

Units: currents A, duties 0..1, ratios 1.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["HeaterPowerEstimator", "MIN_DUTY", "MIN_SAMPLES", "FORGET_SAMPLES", "DEADBAND", "RATIO_BOUNDS",
           "effective_ratios", "checked_prior"]

#: Lowest duty a current sample is taken at: the 0.01 A count is then at most ~1 % of the reading.
MIN_DUTY = 0.2
#: Samples a heater needs before its ratio is used (at 10 s supervision: 5 min at that duty).
MIN_SAMPLES = 30
#: Forgetting horizon of the running mean, samples (a weight of 1/e after this many).
FORGET_SAMPLES = 360
#: A ratio within this of 1 is the rating (the current count's resolution and a heater within tolerance).
DEADBAND = 0.02
#: The estimate is bounded to this range; outside it the heater is a fault, the safety layer's.
RATIO_BOUNDS = (0.7, 1.3)
#: State layout version of :meth:`HeaterPowerEstimator.get_state`.
STATE_VERSION = 1


def effective_ratios(ratios: ArrayLike) -> NDArray[np.float64]:
    """Measured power ratios as the model uses them: 1 within :data:`DEADBAND` of 1 and where not
    finite (not measured), bounded to :data:`RATIO_BOUNDS`. Shared by the daemon's estimate and by
    commissioning, so that both mean the same by a rated-power-equivalent duty."""
    r = np.asarray(ratios, dtype=float)
    r = np.where(np.isfinite(r), r, 1.0)
    r = np.where(np.abs(r - 1.0) <= DEADBAND, 1.0, r)
    return np.asarray(np.clip(r, *RATIO_BOUNDS), dtype=np.float64)


def checked_prior(prior: ArrayLike, n_heaters: int) -> NDArray[np.float64]:
    """Ratios measured before (NaN: not measured) as an (n,) array; ValueError naming what is wrong
    when there are not ``n_heaters`` of them or a measured one lies outside :data:`RATIO_BOUNDS`."""
    p = np.asarray(prior, dtype=float)
    if p.shape != (n_heaters,):
        raise ValueError(f"heater power prior has {p.shape} ratios for {n_heaters} heaters")
    if np.any(np.isfinite(p) & ((p < RATIO_BOUNDS[0]) | (p > RATIO_BOUNDS[1]))):
        raise ValueError(f"heater power prior outside {RATIO_BOUNDS}: {p.tolist()}")
    return np.asarray(p, dtype=np.float64)


class HeaterPowerEstimator:
    """Per-heater power ratio rho = real / rated power from the load currents (module docstring).

    Parameters
    ----------
    rated_current_a : (n,) each heater's current at full duty and rated power, P_r / V, A.
    prior : (n,) ratios measured before (a commissioned ROM's ``heater_power_ratio``; NaN: not
        measured): the estimate starts from them, used at once, as if from :data:`MIN_SAMPLES`
        samples; the daemon's own samples then refine them (or, with ``learning`` off, they stay).
    learning : take samples (:meth:`observe`); off, the ratios stay at the prior (1 without one).
    """

    def __init__(self, rated_current_a: ArrayLike, *, prior: ArrayLike | None = None, learning: bool = True) -> None:
        rated = np.asarray(rated_current_a, dtype=float)
        if rated.ndim != 1 or rated.size == 0 or not np.all(np.isfinite(rated) & (rated > 0)):
            raise ValueError(f"rated currents must be a non-empty vector of positive amperes, got {rated!r}")
        self.rated_a = rated
        self.learning = bool(learning)
        self._mean = np.ones(rated.size)
        self._weight = np.zeros(rated.size)
        self._count = np.zeros(rated.size, dtype=np.int64)
        if prior is not None:
            p = checked_prior(prior, rated.size)
            known = np.isfinite(p)
            self._mean[known] = p[known]
            self._weight[known] = float(MIN_SAMPLES)
            self._count[known] = MIN_SAMPLES

    @property
    def n_heaters(self) -> int:
        """Number of heaters."""
        return int(self.rated_a.size)

    def observe(self, currents_a: ArrayLike, duties: ArrayLike, usable: ArrayLike) -> int:
        """Take one tick's currents (A) at the constant ``duties`` (0..1) of its window; ``usable`` (n,)
        marks the heaters whose outputs were steady and that no alarm excludes. Returns the samples taken."""
        if not self.learning:
            return 0
        cur = np.asarray(currents_a, dtype=float)
        d = np.asarray(duties, dtype=float)
        ok = np.asarray(usable, dtype=bool)
        if cur.shape != (self.n_heaters,) or d.shape != cur.shape or ok.shape != cur.shape:
            raise ValueError(f"currents {cur.shape}, duties {d.shape} and mask {ok.shape} must be ({self.n_heaters},)")
        take = ok & np.isfinite(cur) & np.isfinite(d) & (d >= MIN_DUTY)
        if not take.any():
            return 0
        ratio = cur[take] / (d[take] * self.rated_a[take])
        inside = (ratio >= RATIO_BOUNDS[0]) & (ratio <= RATIO_BOUNDS[1])  # a fault is not a tolerance
        idx = np.flatnonzero(take)[inside]
        keep = 1.0 - 1.0 / FORGET_SAMPLES
        w = self._weight[idx] * keep + 1.0
        self._mean[idx] += (ratio[inside] - self._mean[idx]) / w
        self._weight[idx] = w
        self._count[idx] += 1
        return int(idx.size)

    @property
    def ratios(self) -> NDArray[np.float64]:
        """(n,) real / rated power of each heater: 1 until it has :data:`MIN_SAMPLES`, 1 within the deadband."""
        return effective_ratios(np.where(self._count >= MIN_SAMPLES, self._mean, 1.0))

    @property
    def samples(self) -> NDArray[np.int64]:
        """(n,) samples taken of each heater."""
        return self._count.copy()

    # ------------------------------------------------------------- duties
    def to_rated(self, duties: ArrayLike) -> NDArray[np.float64]:
        """Duties (0..1) as rated-power-equivalent duties v = rho d (what the ROM's inputs mean)."""
        return np.asarray(np.asarray(duties, dtype=float) * self.ratios, dtype=np.float64)

    def from_rated(self, v: ArrayLike, umax: ArrayLike) -> NDArray[np.float64]:
        """Rated-power-equivalent duties back to duties d = v / rho, within [0, umax]."""
        d = np.asarray(v, dtype=float) / self.ratios
        return np.asarray(np.clip(d, 0.0, np.asarray(umax, dtype=float)), dtype=np.float64)

    # ----------------------------------------------------------- checkpoints
    def get_state(self) -> dict[str, Any]:
        """JSON-serializable state for the daemon's checkpoint."""
        return {"version": STATE_VERSION, "mean": self._mean.tolist(), "weight": self._weight.tolist(),
                "count": self._count.tolist()}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state`; ValueError naming what is wrong (the estimator is then unchanged)."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            raise ValueError(f"heater power state: expected version {STATE_VERSION}")
        try:
            mean = np.asarray(state["mean"], dtype=float)
            weight = np.asarray(state["weight"], dtype=float)
            count = np.asarray(state["count"], dtype=np.int64)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"heater power state: {err}") from None
        n = self.n_heaters
        if mean.shape != (n,) or weight.shape != (n,) or count.shape != (n,):
            raise ValueError(f"heater power state: arrays of {mean.shape}, {weight.shape}, {count.shape}; "
                             f"expected ({n},)")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(weight)) and np.all(weight >= 0)
                and np.all(count >= 0)):
            raise ValueError("heater power state: non-finite or negative values")
        self._mean, self._weight, self._count = mean, weight, count
