"""The duties really applied to the heaters over time, for the observer's input of each period.

The observer (Eq. Kalman1) needs the duties applied over each control period. Between two cycles
they change on manual writes, trips, heater exclusions and shutdowns; across a restart the heaters
were off (or, after a kill, held by the station until its watchdog dropped them). An
:class:`AppliedDuties` keeps the piecewise-constant duty in force since the start of its window
and gives the time-weighted mean over each of n equal periods of that window (n > 1 after missed
cycles or a downtime). Times plant s, duties 0..1.
"""
from __future__ import annotations

from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["AppliedDuties"]


class AppliedDuties:
    """Piecewise-constant duties from ``t0_s`` on (the start of the window).

    Parameters
    ----------
    t0_s : start of the window, plant s.
    u0 : (n_u,) duties in force from ``t0_s``, 0..1.
    """

    def __init__(self, t0_s: float, u0: ArrayLike) -> None:
        u = np.asarray(u0, dtype=float)
        if u.ndim != 1:
            raise ValueError(f"AppliedDuties: duties must be a vector, got shape {u.shape}")
        self.n_u = u.size
        self.start_s = float(t0_s)
        self._t: list[float] = [float(t0_s)]
        self._u: list[NDArray[np.float64]] = [u.copy()]

    @property
    def current(self) -> NDArray[np.float64]:
        """The duties in force now (copy)."""
        return self._u[-1].copy()

    def set(self, t_s: float, u: ArrayLike) -> None:
        """From ``t_s`` on, ``u`` is in force (a time before the last change is taken as that change's time)."""
        a = np.asarray(u, dtype=float)
        if a.shape != (self.n_u,):
            raise ValueError(f"AppliedDuties.set: {self.n_u} duties expected, got shape {a.shape}")
        t = max(float(t_s), self._t[-1])
        if t == self._t[-1]:
            self._u[-1] = a.copy()
        else:
            self._t.append(t)
            self._u.append(a.copy())

    def period_means(self, t_end_s: float, n_periods: int) -> NDArray[np.float64]:
        """(n_periods, n_u) time-weighted mean duties over each of ``n_periods`` equal parts of [start, t_end].

        An empty window (``t_end_s`` <= start) gives the duties in force, in every row.
        """
        if n_periods < 1:
            raise ValueError(f"AppliedDuties.period_means: n_periods must be >= 1, got {n_periods}")
        span = float(t_end_s) - self.start_s
        if span <= 0:
            return np.tile(self._u[-1], (n_periods, 1))
        edges = self.start_s + span * np.arange(n_periods + 1) / n_periods
        seg_start = np.asarray(self._t)
        seg_end = np.append(seg_start[1:], np.inf)
        lo = np.maximum(edges[:-1, None], seg_start[None, :])
        hi = np.minimum(edges[1:, None], seg_end[None, :])
        overlap = np.clip(hi - lo, 0.0, None)                           # (n_periods, n_segments), s
        means = overlap @ np.vstack(self._u) / (span / n_periods)
        return np.clip(means, 0.0, 1.0)

    def restart(self, t_s: float) -> None:
        """Start a new window at ``t_s`` with the duties in force then (the later changes kept)."""
        t = float(t_s)
        times = np.asarray(self._t)
        k = max(0, int(np.searchsorted(times, t, side="right")) - 1)
        self._t = [t] + self._t[k + 1:]
        self._u = self._u[k:]
        self.start_s = t

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the window start and the changes (for a checkpoint)."""
        return {"start_s": self.start_s, "t_s": list(self._t), "u": [u.tolist() for u in self._u]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AppliedDuties:
        """Inverse of :meth:`to_dict`; raises ValueError on a malformed one."""
        try:
            t, u = [float(x) for x in d["t_s"]], [np.asarray(x, dtype=float) for x in d["u"]]
            start = float(d["start_s"])
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"applied duties: malformed ({err})") from None
        if not t or len(t) != len(u) or any(b < a for a, b in pairwise(t)) or len({x.shape for x in u}) != 1 \
                or (len(t) > 1 and start > t[1]):
            raise ValueError("applied duties: times must be non-decreasing from the start, one duty vector each")
        out = cls(start, u[0])
        out._t, out._u = t, u
        out._t[0] = start
        return out
