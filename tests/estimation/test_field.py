"""The estimated surface field and its uncertainty (issue 17) against direct formulas."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.estimation.estimate import ObserverEstimate
from rtmd.estimation.field import estimate_field
from rtmd.model.field import FieldMap


def _map(n_nodes: int = 6, n_x: int = 4, seed: int = 0) -> FieldMap:
    rng = np.random.default_rng(seed)
    pts = np.column_stack([np.arange(n_nodes) * 10.0, np.zeros(n_nodes), np.full(n_nodes, 2.5)])
    return FieldMap(C=rng.normal(0, 1, (n_nodes, n_x)), points_mm=pts, area_m2=rng.uniform(1, 2, n_nodes),
                    face=np.zeros(n_nodes, dtype=np.int64), shape=(n_nodes, 1), rom_sha256="x")


def _estimate(x_m: np.ndarray, ambient_c: float) -> ObserverEstimate:
    z = np.zeros(0)
    return ObserverEstimate(x_m=x_m, dx_m=np.zeros_like(x_m), y_rise_k=z, ambient_c=ambient_c,
                            perturbation=z, innovation_c=z, valid=np.zeros(0, dtype=bool))


def test_field_and_std_against_sampling() -> None:
    fm = _map()
    rng = np.random.default_rng(3)
    x = rng.normal(50, 5, 6)  # 4 ROM states + 2 perturbations
    L = rng.normal(0, 0.3, (7, 7))
    P = L @ L.T  # filter covariance [X_m; one offset]
    fe = estimate_field(fm, _estimate(x, 23.0), P)
    np.testing.assert_allclose(fe.temperatures_c, fm.C @ x[:4] + 23.0)
    # Monte Carlo of C_f X over X ~ N(x, P[:6, :6]) (the offset does not enter)
    draws = rng.multivariate_normal(x, P[:6, :6], size=40000)
    mc_std = np.std(draws[:, :4] @ fm.C.T, axis=0)
    assert fe.std_c is not None
    np.testing.assert_allclose(fe.std_c, mc_std, rtol=0.03)
    w = fm.area_m2 / fm.area_m2.sum()
    assert fe.mean_c == pytest.approx(float(w @ fe.temperatures_c))
    assert fe.spread_c == pytest.approx(float(np.sqrt(w @ (fe.temperatures_c - fe.mean_c) ** 2)))
    assert fe.range_c == pytest.approx(float(np.ptp(fe.temperatures_c)))
    assert fe.extremes.cold_index == int(np.argmin(fe.temperatures_c))


def test_bad_covariance_is_refused() -> None:
    fm = _map()
    with pytest.raises(ValueError, match="smaller than the state"):
        estimate_field(fm, _estimate(np.zeros(6), 23.0), np.eye(3))


def test_metrics_and_status_line_name_the_cold_spot() -> None:
    from rtmd.estimation.field import (
        METRIC_RANGE,
        METRIC_SPREAD,
        field_metrics,
        field_status_line,
    )

    fm = _map()
    x = np.array([1.0, -2.0, 0.5, 3.0, 0.0, 0.0])
    fe = estimate_field(fm, _estimate(x, 100.0), np.eye(6) * 0.01)
    m = field_metrics(fe)
    assert m[METRIC_SPREAD] == fe.spread_c and m[METRIC_RANGE] == fe.range_c
    i = int(np.argmin(fe.temperatures_c))
    assert m["rtmd_cavity_surface_coldest_x_mm"] == fm.points_mm[i, 0]
    line = field_status_line(fe)
    assert f"coldest {fe.temperatures_c[i]:.2f} C at x {fm.points_mm[i, 0]:+.0f} mm" in line
    assert "upper face" in line
