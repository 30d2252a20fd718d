"""The estimated cavity surface field and its uncertainty, each cycle (issue 17).

From the observer's posterior (:class:`~rtmd.estimation.estimate.ObserverEstimate`, state X_m of
Eq. ROM_ss_eq_ext, covariance of the filter state) and the ROM's field map
(:class:`~rtmd.model.field.FieldMap`, F = C_f X): the field F = C_f X_m + ambient (C) and its
standard deviation sqrt(diag(C_f P C_f^T)) (C), with the area-weighted spread, the max - min and
the coldest and hottest node (:mod:`rtmd.core.indicators`). The observer itself is not changed:
this reads what it already gives.

Units: C, positions mm.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rtmd.core.indicators import (
    FieldExtremes,
    field_extremes,
    field_mean,
    field_range,
    field_spread,
)
from rtmd.estimation.estimate import ObserverEstimate
from rtmd.model.field import FieldMap

__all__ = [
    "METRIC_COLD_X_MM",
    "METRIC_COLD_Y_MM",
    "METRIC_RANGE",
    "METRIC_SPREAD",
    "FieldEstimate",
    "estimate_field",
    "field_metrics",
    "field_status_line",
]

#: Prometheus gauge names of the field (issue 17), for the daemon's exporter to publish.
METRIC_SPREAD = "rtmd_cavity_surface_spread_celsius"
METRIC_RANGE = "rtmd_cavity_surface_range_celsius"
METRIC_COLD_X_MM = "rtmd_cavity_surface_coldest_x_mm"
METRIC_COLD_Y_MM = "rtmd_cavity_surface_coldest_y_mm"


@dataclass(frozen=True)
class FieldEstimate:
    """The estimated surface field at one cycle.

    Attributes
    ----------
    temperatures_c : (n_nodes,) node temperatures, C.
    std_c : (n_nodes,) their standard deviation from the observer's covariance, C (None without it).
    mean_c : area-weighted mean, C.
    spread_c : area-weighted RMS spread around the mean, C.
    range_c : max - min over the nodes, C.
    extremes : coldest and hottest node (index, C, mm).
    """

    temperatures_c: NDArray[np.float64]
    std_c: NDArray[np.float64] | None
    mean_c: float
    spread_c: float
    range_c: float
    extremes: FieldExtremes


def estimate_field(field_map: FieldMap, estimate: ObserverEstimate,
                   covariance: NDArray[np.float64] | None = None) -> FieldEstimate:
    """The field of ``estimate`` through ``field_map``; ``covariance`` of the filter state [X_m; b] or X_m.

    Only the X_m block of ``covariance`` is read (its top-left n_x_m x n_x_m; calibration offsets,
    if the observer has them, do not move the field). Raises ValueError on mismatched sizes.
    """
    x = np.asarray(estimate.x_m, dtype=float)
    T = field_map.rises_k(x) + float(estimate.ambient_c)
    std: NDArray[np.float64] | None = None
    if covariance is not None:
        P = np.asarray(covariance, dtype=float)
        n = x.size
        if P.ndim != 2 or P.shape[0] < n or P.shape[1] < n:
            raise ValueError(f"covariance {P.shape} is smaller than the state ({n})")
        # diag(C_f P C_f^T): C_f is zero over the perturbation states, so only P's ROM block counts;
        # one matrix product and a row sum (BLAS), not a three-operand einsum loop.
        k = field_map.n_states
        variance = np.sum((field_map.C @ P[:k, :k]) * field_map.C, axis=1)
        std = np.sqrt(np.clip(variance, 0.0, None))
    w = field_map.area_m2
    return FieldEstimate(temperatures_c=T, std_c=std, mean_c=float(field_mean(T, w)),
                         spread_c=float(field_spread(T, w)), range_c=float(field_range(T)),
                         extremes=field_extremes(T, field_map.points_mm))


def field_metrics(fe: FieldEstimate) -> dict[str, float]:
    """Gauge values of one estimate by metric name: spread and range (C), coldest node x, y (mm).

    The coldest node's face is in :func:`field_status_line`; a gauge carries numbers only.
    """
    cold = fe.extremes.cold_mm
    return {METRIC_SPREAD: fe.spread_c, METRIC_RANGE: fe.range_c, METRIC_COLD_X_MM: cold[0],
            METRIC_COLD_Y_MM: cold[1]}


def field_status_line(fe: FieldEstimate) -> str:
    """One line for ``ctl status``: estimated spread, range and the cold and hot spots (C, mm, face)."""
    ex = fe.extremes

    def where(p: tuple[float, float, float]) -> str:
        return f"x {p[0]:+.0f} mm, y {p[1]:+.0f} mm, {'upper' if p[2] > 0 else 'lower'} face"

    std = "" if fe.std_c is None else f" (node std up to {float(np.max(fe.std_c)):.2f} C)"
    return (f"cavity surface (estimated): mean {fe.mean_c:.2f} C, spread {fe.spread_c:.2f} C RMS, "
            f"range {fe.range_c:.2f} C{std}; coldest {ex.cold_c:.2f} C at {where(ex.cold_mm)}; "
            f"hottest {ex.hot_c:.2f} C at {where(ex.hot_mm)}")
