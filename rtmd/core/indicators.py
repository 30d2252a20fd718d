"""The paper's indicators of a run (section "Experimental analysis", Eqs. RMSE_eq1..4).

Over the n fitted thermocouples, from temperatures sampled every 10 s
(readings as the paper, or the plant's true temperatures at the same points):

- Eq. RMSE_eq1, ``rmse_avg_stat_c``: spread of the n temperatures around their mean at t_f;
- Eq. RMSE_eq2, ``rmse_ref_stat_c``: the n temperatures against the reference at t_f;
- Eq. RMSE_eq3, ``rmse_avg_global_c``: spread around the mean over every sample in [t_i, t_f];
- Eq. RMSE_eq4, ``rmse_ref_global_c``: against the reference over every sample in [t_i, t_f];

plus ``max_abs_deviation_c``, the largest |T_i - T_ref| over the same samples.
A recipe says which sensors and which window (:class:`IndicatorWindow`, its ``[indicators]``
table); the daemon's run summary and the experiment's tables both come from
:func:`compute_indicators`, so they are the same numbers.
The sum over t of Eqs. RMSE_eq3/4 divided by (t_f - t_i) is, for samples at a
fixed period, the mean over the samples: that is what is computed. "At t_f" is
the last sample at or before t_f.

Pure numpy (and the pydantic model of the recipe's table); temperatures C, times s.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "Indicators",
    "IndicatorWindow",
    "INDICATOR_KEYS",
    "SUMMARY_KEYS",
    "compute_indicators",
    "usable_columns",
    "max_abs_deviation",
    "window_mask",
    "JOULES_PER_KWH",
    "field_mean",
    "field_spread",
    "field_range",
    "FieldExtremes",
    "field_extremes",
    "SurfaceIndicators",
    "compute_surface_indicators",
    "field_error_rms",
    "field_error_z_rms",
]

#: J per kWh.
JOULES_PER_KWH = 3.6e6
#: The four RMSE indicators of the paper's table, in its column order.
INDICATOR_KEYS: tuple[str, ...] = ("rmse_avg_stat_c", "rmse_ref_stat_c", "rmse_avg_global_c", "rmse_ref_global_c")
#: The indicator fields of a run summary: the four RMSE indicators and the max deviation, C.
SUMMARY_KEYS: tuple[str, ...] = (*INDICATOR_KEYS, "max_abs_deviation_c")
#: Slack on the window bounds, s (sample times are sums of float steps).
WINDOW_SLACK_S = 1e-6


class IndicatorWindow(BaseModel):
    """A recipe's ``[indicators]`` table: which sensors the run summary's indicators use, and where
    their window starts.

    ``from_segment``: name or 0-based index of the segment whose start is t_i;
    t_f is the time the recipe reaches its ``end`` segment.
    """

    # as every table of a recipe: finite numbers only, no unknown key
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    fitted_sensors: tuple[str, ...] = Field(min_length=1)
    from_segment: str | int


@dataclass(frozen=True)
class Indicators:
    """The paper's indicators of one run over one window, C.

    Attributes
    ----------
    rmse_avg_stat_c : Eq. RMSE_eq1, homogeneity at t_f.
    rmse_ref_stat_c : Eq. RMSE_eq2, tracking at t_f.
    rmse_avg_global_c : Eq. RMSE_eq3, homogeneity over [t_i, t_f].
    rmse_ref_global_c : Eq. RMSE_eq4, tracking over [t_i, t_f].
    max_abs_deviation_c : largest |T_i - T_ref| over [t_i, t_f].
    n_samples : samples in [t_i, t_f].
    t_i_s, t_f_s : the window, s.
    """

    rmse_avg_stat_c: float
    rmse_ref_stat_c: float
    rmse_avg_global_c: float
    rmse_ref_global_c: float
    max_abs_deviation_c: float
    n_samples: int
    t_i_s: float
    t_f_s: float

    def as_dict(self) -> dict[str, float | int]:
        """The indicators as a JSON-ready dict (keys named after the indicators)."""
        return asdict(self)


def _check(times_s: ArrayLike, temps_c: ArrayLike, reference_c: ArrayLike
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    t = np.asarray(times_s, dtype=float)
    y = np.asarray(temps_c, dtype=float)
    r = np.asarray(reference_c, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"times_s must be one-dimensional, got shape {t.shape}")
    if y.ndim != 2 or y.shape[0] != t.size:
        raise ValueError(f"temps_c must have shape ({t.size}, n_sensors), got {y.shape}")
    if y.shape[1] == 0:
        raise ValueError("temps_c has no sensor column")
    if r.shape != t.shape:
        raise ValueError(f"reference_c must have shape {t.shape}, got {r.shape}")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("times_s must be strictly increasing")
    return t, y, r


def window_mask(times_s: NDArray[np.float64], t_i_s: float, t_f_s: float) -> NDArray[np.bool_]:
    """Samples with t_i <= t <= t_f (bounds with a micro-second slack)."""
    if not t_f_s >= t_i_s:
        raise ValueError(f"indicator window must have t_f >= t_i, got [{t_i_s}, {t_f_s}] s")
    return (times_s >= t_i_s - WINDOW_SLACK_S) & (times_s <= t_f_s + WINDOW_SLACK_S)


def usable_columns(times_s: ArrayLike, temps_c: ArrayLike, t_i_s: float, t_f_s: float) -> NDArray[np.bool_]:
    """(n,) True for the sensor columns with a finite temperature at every sample of the window.

    The daemon records a masked reading (failed sensor, station fault status) as NaN; such a column
    is left out of the indicators rather than averaged as NaN. Window as :func:`window_mask`.
    """
    t = np.asarray(times_s, dtype=float)
    y = np.asarray(temps_c, dtype=float)
    if y.ndim != 2 or y.shape[0] != t.size:
        raise ValueError(f"temps_c must have shape ({t.size}, n_sensors), got {y.shape}")
    usable: NDArray[np.bool_] = np.all(np.isfinite(y[window_mask(t, t_i_s, t_f_s)]), axis=0)
    return usable


def compute_indicators(times_s: ArrayLike, temps_c: ArrayLike, reference_c: ArrayLike,
                       t_i_s: float, t_f_s: float, *, drop_masked: bool = False) -> Indicators:
    """The paper's indicators (Eqs. RMSE_eq1..4) and the max deviation from samples.

    Parameters
    ----------
    times_s : (k,) strictly increasing sample times, s.
    temps_c : (k, n) temperatures of the n fitted sensors, C (readings or true temperatures).
    reference_c : (k,) reference at the sample times, C.
    t_i_s, t_f_s : the window; the global indicators use every sample with t_i <= t <= t_f, the
        stationary ones the last sample at or before t_f, s.
    drop_masked : leave out the sensor columns with a masked (NaN) temperature in the window
        (:func:`usable_columns`; recorded readings) instead of refusing them.

    Raises
    ------
    ValueError
        Bad shapes, no sample in the window, or a non-finite temperature in it (a failed
        sensor must be left out of ``temps_c``, by the caller or by ``drop_masked``, not
        averaged as NaN); with ``drop_masked``, every sensor masked in the window.
    """
    t, y, r = _check(times_s, temps_c, reference_c)
    if drop_masked:
        keep = usable_columns(t, y, t_i_s, t_f_s)
        if not keep.any():
            raise ValueError(f"every sensor has a masked (NaN) reading in the indicator window [{t_i_s}, {t_f_s}] s")
        y = y[:, keep]
    sel = window_mask(t, t_i_s, t_f_s)
    if not sel.any():
        raise ValueError(f"no samples in the indicator window [{t_i_s}, {t_f_s}] s")
    yw, rw = y[sel], r[sel]
    bad = ~np.isfinite(yw)
    if bad.any():
        rows, cols = np.nonzero(bad)
        raise ValueError(f"non-finite temperature in the indicator window: sensor column {int(cols[0])} "
                         f"at t = {float(t[sel][rows[0]])} s")
    if not np.all(np.isfinite(rw)):
        raise ValueError("non-finite reference in the indicator window")
    e_avg = yw - yw.mean(axis=1, keepdims=True)   # Eqs. RMSE_eq1/eq3: against T_avg,t
    e_ref = yw - rw[:, None]                      # Eqs. RMSE_eq2/eq4: against T_ref,t
    return Indicators(
        rmse_avg_stat_c=float(np.sqrt(np.mean(e_avg[-1] ** 2))),
        rmse_ref_stat_c=float(np.sqrt(np.mean(e_ref[-1] ** 2))),
        rmse_avg_global_c=float(np.sqrt(np.mean(e_avg ** 2))),
        rmse_ref_global_c=float(np.sqrt(np.mean(e_ref ** 2))),
        max_abs_deviation_c=float(np.max(np.abs(e_ref))),
        n_samples=int(sel.sum()),
        t_i_s=float(t_i_s),
        t_f_s=float(t_f_s),
    )


def max_abs_deviation(times_s: ArrayLike, temps_c: ArrayLike, reference_c: ArrayLike,
                      t_from_s: float, t_to_s: float) -> float:
    """Largest |T_i - T_ref| over the samples in [t_from, t_to] (e.g. a final hold), C.

    Raises ValueError as :func:`compute_indicators`.
    """
    t, y, r = _check(times_s, temps_c, reference_c)
    sel = window_mask(t, t_from_s, t_to_s)
    if not sel.any():
        raise ValueError(f"no samples in [{t_from_s}, {t_to_s}] s")
    e = y[sel] - r[sel][:, None]
    if not np.all(np.isfinite(e)):
        raise ValueError(f"non-finite temperature or reference in [{t_from_s}, {t_to_s}] s")
    return float(np.max(np.abs(e)))


# --------------------------------------------------------------- surface field (issue 17)
def _field(values_c: ArrayLike, weights: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    f = np.asarray(values_c, dtype=float)
    w = np.asarray(weights, dtype=float)
    if f.ndim not in (1, 2) or f.shape[-1] == 0:
        raise ValueError(f"field must be (n_nodes,) or (n_samples, n_nodes), got shape {f.shape}")
    if w.shape != (f.shape[-1],):
        raise ValueError(f"weights must have shape ({f.shape[-1]},), got {w.shape}")
    if not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
        raise ValueError("weights must be finite, >= 0 and not all zero")
    if not np.all(np.isfinite(f)):
        raise ValueError("field has a non-finite temperature")
    return f, w / w.sum()


def field_mean(values_c: ArrayLike, weights: ArrayLike) -> NDArray[np.float64] | float:
    """Area-weighted mean of a surface field, C: sum w_i T_i / sum w_i (per row of a 2-D field)."""
    f, w = _field(values_c, weights)
    m = f @ w
    return float(m) if f.ndim == 1 else np.asarray(m)


def field_spread(values_c: ArrayLike, weights: ArrayLike) -> NDArray[np.float64] | float:
    """Area-weighted RMS spread of a surface field around its weighted mean, C.

    sqrt(sum w_i (T_i - Tbar)^2 / sum w_i) with Tbar the weighted mean: Eq. RMSE_eq1 of the paper
    with the n thermocouples replaced by the field's nodes and equal weights by their areas.
    ``values_c`` is (n_nodes,) (a float back) or (n_samples, n_nodes) (one spread per sample);
    ``weights`` (n_nodes,) areas (any unit) or fractions.
    """
    f, w = _field(values_c, weights)
    m = f @ w
    d = f - (m[..., None] if f.ndim == 2 else m)
    s = np.sqrt(np.maximum((d * d) @ w, 0.0))
    return float(s) if f.ndim == 1 else np.asarray(s)


def field_range(values_c: ArrayLike) -> NDArray[np.float64] | float:
    """Max - min of a surface field over its nodes, C (per row of a 2-D field)."""
    f = np.asarray(values_c, dtype=float)
    if f.ndim not in (1, 2) or f.shape[-1] == 0 or not np.all(np.isfinite(f)):
        raise ValueError(f"field must be a finite (n_nodes,) or (n_samples, n_nodes) array, got shape {f.shape}")
    r = f.max(axis=-1) - f.min(axis=-1)
    return float(r) if f.ndim == 1 else np.asarray(r)


@dataclass(frozen=True)
class FieldExtremes:
    """Coldest and hottest node of a surface field: index, temperature (C), position (mm)."""

    cold_index: int
    cold_c: float
    cold_mm: tuple[float, float, float]
    hot_index: int
    hot_c: float
    hot_mm: tuple[float, float, float]

    def as_dict(self) -> dict[str, object]:
        """JSON-ready dict."""
        return asdict(self)


def field_extremes(values_c: ArrayLike, points_mm: ArrayLike) -> FieldExtremes:
    """The coldest and the hottest node of one field sample (n_nodes,) at ``points_mm`` (n_nodes x 3, mm)."""
    f = np.asarray(values_c, dtype=float)
    p = np.asarray(points_mm, dtype=float)
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)):
        raise ValueError(f"field must be a finite (n_nodes,) array, got shape {f.shape}")
    if p.shape != (f.size, 3):
        raise ValueError(f"points_mm must have shape ({f.size}, 3), got {p.shape}")
    i, j = int(np.argmin(f)), int(np.argmax(f))
    return FieldExtremes(i, float(f[i]), (float(p[i, 0]), float(p[i, 1]), float(p[i, 2])),
                         j, float(f[j]), (float(p[j, 0]), float(p[j, 1]), float(p[j, 2])))


@dataclass(frozen=True)
class SurfaceIndicators:
    """Homogeneity of the cavity surface field of one run over its window, C (issue 17).

    Attributes
    ----------
    spread_stat_c : area-weighted RMS spread at t_f (Eq. RMSE_eq1 over the field).
    spread_global_c : sqrt of the mean squared spread over the samples in [t_i, t_f] (Eq. RMSE_eq3).
    range_stat_c : max - min at t_f.
    range_max_c : largest max - min over [t_i, t_f].
    range_max_ramp_c : largest max - min over [t_i, ramp_end] (the ramp into the final hold; NaN if empty).
    n_nodes : nodes of the field.
    """

    spread_stat_c: float
    spread_global_c: float
    range_stat_c: float
    range_max_c: float
    range_max_ramp_c: float
    n_nodes: int

    def as_dict(self) -> dict[str, float | int]:
        """JSON-ready dict."""
        return asdict(self)


def compute_surface_indicators(times_s: ArrayLike, field_c: ArrayLike, weights: ArrayLike,
                               t_i_s: float, t_f_s: float, ramp_end_s: float | None = None) -> SurfaceIndicators:
    """:class:`SurfaceIndicators` from field samples (k, n_nodes) at ``times_s`` (k,), C; weights (n_nodes,).

    "At t_f" is the last sample at or before t_f. Raises ValueError on shapes, an empty window or a
    non-finite field sample inside the window.
    """
    t = np.asarray(times_s, dtype=float)
    F = np.asarray(field_c, dtype=float)
    if F.ndim != 2 or F.shape[0] != t.size:
        raise ValueError(f"field_c must have shape ({t.size}, n_nodes), got {F.shape}")
    sel = window_mask(t, t_i_s, t_f_s)
    if not sel.any():
        raise ValueError(f"no samples in the indicator window [{t_i_s}, {t_f_s}] s")
    spreads = np.asarray(field_spread(F[sel], weights))
    ranges = np.asarray(field_range(F[sel]))
    ramp = float("nan")
    if ramp_end_s is not None and ramp_end_s >= t_i_s:
        rsel = window_mask(t, t_i_s, ramp_end_s)
        if rsel.any():
            ramp = float(np.max(field_range(F[rsel])))
    return SurfaceIndicators(
        spread_stat_c=float(spreads[-1]), spread_global_c=float(np.sqrt(np.mean(spreads ** 2))),
        range_stat_c=float(ranges[-1]), range_max_c=float(np.max(ranges)), range_max_ramp_c=ramp,
        n_nodes=int(F.shape[1]))


def field_error_rms(times_s: ArrayLike, estimate_c: ArrayLike, truth_c: ArrayLike,
                    windows_s: list[tuple[float, float]], mask: ArrayLike | None = None) -> tuple[float, float]:
    """(RMS, max |error|) of an estimated field against the truth over the samples in ``windows_s``, C.

    ``mask`` (k,) keeps only some samples (e.g. those taken when the estimate is fresh, at a control
    cycle, not one held up to a period old). Samples whose estimate is not finite (no estimate yet)
    are skipped; NaN when nothing is left.
    """
    t = np.asarray(times_s, dtype=float)
    E = np.asarray(estimate_c, dtype=float) - np.asarray(truth_c, dtype=float)
    if E.ndim != 2 or E.shape[0] != t.size:
        raise ValueError(f"fields must have shape ({t.size}, n_nodes), got {E.shape}")
    sel = np.zeros(t.size, dtype=bool)
    for a, b in windows_s:
        sel |= window_mask(t, a, b)
    sel &= np.all(np.isfinite(E), axis=1)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != t.shape:
            raise ValueError(f"mask must have shape {t.shape}, got {m.shape}")
        sel &= m
    if not sel.any():
        return float("nan"), float("nan")
    e = E[sel]
    return float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))


def field_error_z_rms(times_s: ArrayLike, estimate_c: ArrayLike, truth_c: ArrayLike, std_c: ArrayLike,
                      windows_s: list[tuple[float, float]], mask: ArrayLike | None = None) -> float:
    """RMS of the standardised field error (estimate - truth) / std over the samples kept as in
    :func:`field_error_rms` (dimensionless; about 1 when the stated uncertainty is right, below 1
    when it is conservative). NaN when no sample is left or a kept std is not positive.
    """
    t = np.asarray(times_s, dtype=float)
    E = np.asarray(estimate_c, dtype=float) - np.asarray(truth_c, dtype=float)
    S = np.asarray(std_c, dtype=float)
    if E.shape != S.shape or E.ndim != 2 or E.shape[0] != t.size:
        raise ValueError(f"fields and std must have shape ({t.size}, n_nodes), got {E.shape} and {S.shape}")
    sel = np.zeros(t.size, dtype=bool)
    for a, b in windows_s:
        sel |= window_mask(t, a, b)
    sel &= np.all(np.isfinite(E), axis=1) & np.all(np.isfinite(S), axis=1)
    if mask is not None:
        sel &= np.asarray(mask, dtype=bool)
    if not sel.any() or np.any(S[sel] <= 0):
        return float("nan")
    z = E[sel] / S[sel]
    return float(np.sqrt(np.mean(z * z)))
