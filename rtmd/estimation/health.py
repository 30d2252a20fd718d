"""Model health online (issue 16, item 6): is the ROM still explaining the mold?

Two statistics of the observer's innovations over a sliding window of N updates:

- **NIS**: when the model and its covariances are right, each update's
  normalized innovation squared nu^T S^-1 nu is chi-square with d degrees of
  freedom (d = readings used), independent from update to update, so the sum
  over the window is chi-square with sum(d) degrees of freedom. The window's
  mean NIS per reading is reported; above the (1 - alpha) quantile of that
  chi-square (divided by sum(d)) the innovations are larger than the model says.
- **Whiteness**: innovations of a right model are white. Per channel, the
  Ljung-Box statistic of the standardized innovations nu_i / sqrt(S_ii),
  Q_i = N (N + 2) sum_{l=1..L} r_l^2 / (N - l), is chi-square with L degrees
  of freedom; the channels' Q_i add up to a chi-square with L n_channels. A model
  whose dynamics are wrong leaves its error in the innovations for several
  periods (the random-walk perturbations follow it with a lag): correlated.

The alarm test is the NIS one, with an allowance: a full window whose NIS sum
exceeds ``nis_allowance`` times the (1 - alpha) chi-square quantile means the
innovations' variance is more than ``nis_allowance`` times what the model's
covariances say: the ROM no longer explains the mold, :meth:`ModelHealth.update`
returns ``mismatch=True`` and the daemon raises the ``model_mismatch`` warning
(advice: re-commission). The allowance is there because a ROM is never exact:
the shipped one, on the nominal plant (variable convection, where the ROM was
identified with a constant h), runs at a window NIS of up to 1.1 times the strict
threshold in S1 and 1.4 times in S2 (also with k = 33, ambient 15 C or offsets),
and at 10 to 21 times it with 10 % less heater power
(``benchmarks/observer_family.py``, docs/rom.md); 2 sits between with a margin
on both sides. The whiteness statistic is reported beside it (a model
whose dynamics are wrong shows there first) but does not raise the alarm: with
the random-walk perturbations following every ramp with a lag, the shipped ROM
on its own plant is not white (up to 2.1 times its strict threshold). Both are
reported as ratios to their strict thresholds (1 = the threshold, no allowance).
"""
from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import special

from rtmd.estimation.estimate import ObserverEstimate

__all__ = ["HealthStatus", "ModelHealth", "ljung_box", "ljung_box_columns", "DEFAULT_WINDOW", "DEFAULT_LAGS",
           "DEFAULT_ALPHA", "DEFAULT_NIS_ALLOWANCE", "MISMATCH_ADVICE"]


@functools.lru_cache(maxsize=64)
def _chi2_quantile(p: float, dof: float) -> float:
    """The chi-square quantile of probability ``p`` with ``dof`` degrees of freedom: ``scipy.stats.chi2.ppf``'s
    own formula, 2 P^-1(dof/2, p) (the regularized lower incomplete gamma inverted), from scipy.special
    (scipy.stats would add about 45 MB to the daemon's memory)."""
    return float(2.0 * special.gammaincinv(dof / 2.0, p))


#: Updates in the window (36 periods of 200 s: 2 h of plant time).
DEFAULT_WINDOW = 36
#: Lags of the Ljung-Box statistic.
DEFAULT_LAGS = 3
#: False-alarm probability of each window's test under a right model.
DEFAULT_ALPHA = 1e-3
#: Fewest valid innovations a channel needs in the window to enter the whiteness statistic.
MIN_CHANNEL_SAMPLES = 12
#: Factor on the strict NIS threshold before a window is a mismatch (the innovations' variance may be
#: up to this many times the model's before the ROM is said not to explain the mold; module docstring).
DEFAULT_NIS_ALLOWANCE = 2.0
#: What the operator is told when the model does not explain the mold.
MISMATCH_ADVICE = "the ROM no longer explains the mold: re-commission it (rtmd commission)"


@dataclass(frozen=True)
class HealthStatus:
    """The model-health figures after one update.

    Attributes
    ----------
    nis : this update's NIS (NaN without readings).
    nis_dof : its degrees of freedom.
    nis_mean : the window's sum of NIS / its degrees of freedom (1 expected), NaN before any data.
    nis_ratio : the window's NIS sum / its chi-square threshold (> 1: too large), NaN until the window is full.
    whiteness_q : the window's summed Ljung-Box statistic (NaN until the window is full).
    whiteness_ratio : whiteness_q / its chi-square threshold (> 1: correlated), NaN until the window is full.
    window_full : whether N updates with readings are in the window.
    mismatch : a full window whose NIS ratio is above the allowance.
    """

    nis: float
    nis_dof: int
    nis_mean: float
    nis_ratio: float
    whiteness_q: float
    whiteness_ratio: float
    window_full: bool
    mismatch: bool

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN -> None)."""
        def f(v: float) -> float | None:
            return None if not np.isfinite(v) else float(v)
        return {"nis": f(self.nis), "nis_dof": self.nis_dof, "nis_mean": f(self.nis_mean),
                "nis_ratio": f(self.nis_ratio), "whiteness_q": f(self.whiteness_q),
                "whiteness_ratio": f(self.whiteness_ratio), "window_full": self.window_full,
                "mismatch": self.mismatch}


def ljung_box(x: NDArray[np.float64], lags: int) -> float:
    """Ljung-Box Q = N (N + 2) sum_{l=1..L} r_l^2 / (N - l) of a series (its sample autocorrelations r_l)."""
    return float(ljung_box_columns(np.asarray(x, dtype=float).reshape(-1, 1), lags)[0])


def ljung_box_columns(X: NDArray[np.float64], lags: int) -> NDArray[np.float64]:
    """:func:`ljung_box` of each column of ``X`` (N samples x channels, all finite) at once; 0 for a
    constant column."""
    X = np.asarray(X, dtype=float)
    n = X.shape[0]
    if n <= lags + 1:
        raise ValueError(f"ljung_box: {n} samples are too few for {lags} lags")
    D = X - X.mean(axis=0)
    c0 = np.einsum("ij,ij->j", D, D)
    q = np.zeros(X.shape[1])
    for lag in range(1, lags + 1):
        q += np.einsum("ij,ij->j", D[lag:], D[:-lag]) ** 2 / (n - lag)
    live = c0 > 0.0
    out = np.zeros(X.shape[1])
    out[live] = n * (n + 2) * q[live] / c0[live] ** 2
    return out


class ModelHealth:
    """Sliding-window NIS and whiteness tests of the observer's innovations (module docstring).

    Parameters
    ----------
    window : updates in the window, N.
    lags : Ljung-Box lags, L.
    alpha : false-alarm probability of each test under a right model.
    nis_allowance : factor on the strict NIS threshold before a window is a mismatch (>= 1).
    """

    def __init__(self, *, window: int = DEFAULT_WINDOW, lags: int = DEFAULT_LAGS,
                 alpha: float = DEFAULT_ALPHA, nis_allowance: float = DEFAULT_NIS_ALLOWANCE) -> None:
        if not (np.isfinite(nis_allowance) and nis_allowance >= 1.0):
            raise ValueError(f"ModelHealth: nis_allowance must be >= 1, got {nis_allowance}")
        self.nis_allowance = float(nis_allowance)
        if window < MIN_CHANNEL_SAMPLES or lags < 1 or lags >= window // 2:
            raise ValueError(f"ModelHealth: need window >= {MIN_CHANNEL_SAMPLES} and 1 <= lags < window / 2, "
                             f"got window {window}, lags {lags}")
        if not (0.0 < alpha < 1.0):
            raise ValueError(f"ModelHealth: alpha must be in (0, 1), got {alpha}")
        self.window, self.lags, self.alpha = int(window), int(lags), float(alpha)
        self._nis: deque[tuple[float, int]] = deque(maxlen=self.window)
        self._std: deque[NDArray[np.float64]] = deque(maxlen=self.window)
        self.last: HealthStatus | None = None

    def reset(self) -> None:
        """Forget the window (a new model, a restart of the observer)."""
        self._nis.clear()
        self._std.clear()
        self.last = None

    def update(self, est: ObserverEstimate) -> HealthStatus:
        """Add one update's innovations and test the window."""
        nis, dof = float(est.nis), int(est.nis_dof)
        if dof > 0 and np.isfinite(nis) and est.standardized_innovation is not None:
            self._nis.append((nis, dof))
            self._std.append(np.asarray(est.standardized_innovation, dtype=float))
        full = len(self._nis) == self.window
        tot = sum(v for v, _ in self._nis)
        tot_dof = sum(d for _, d in self._nis)
        nis_mean = tot / tot_dof if tot_dof else float("nan")
        nis_ratio = q = q_ratio = float("nan")
        if full:
            nis_ratio = tot / _chi2_quantile(1.0 - self.alpha, tot_dof)
            widths = {s.size for s in self._std}
            if len(widths) == 1:
                Z = np.vstack(list(self._std))
                finite = np.isfinite(Z)
                whole = finite.all(axis=0)   # channels valid over the whole window: tested together
                qs = list(ljung_box_columns(Z[:, whole], self.lags))
                qs += [ljung_box(col[ok], self.lags) for col, ok in zip(Z.T[~whole], finite.T[~whole], strict=True)
                       if ok.sum() >= MIN_CHANNEL_SAMPLES]
                if qs:
                    q = float(sum(qs))
                    q_ratio = q / _chi2_quantile(1.0 - self.alpha, self.lags * len(qs))
        mismatch = full and bool(np.isfinite(nis_ratio) and nis_ratio > self.nis_allowance)
        self.last = HealthStatus(nis=nis if dof > 0 else float("nan"), nis_dof=dof, nis_mean=nis_mean,
                                 nis_ratio=nis_ratio, whiteness_q=q, whiteness_ratio=q_ratio, window_full=full,
                                 mismatch=bool(mismatch))
        return self.last
