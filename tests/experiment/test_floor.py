"""The homogeneity floor (issue 17): influence matrix, the mean-constrained QP, both optima."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from rtmd.experiment.floor import (
    floor_at,
    floor_markdown,
    optimal_duties,
    run_floor,
    steady_influence,
)
from rtmd.plant.surface import cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant

HOLD_C = 180.0


@pytest.fixture(scope="module")
def plant() -> ThermalPlant:
    return ThermalPlant(settings=PlantSettings(resolution="coarse", convection="variable"))


def test_influence_matrix_matches_a_direct_steady_solve(plant: ThermalPlant) -> None:
    surf = cavity_surface(plant.grid, plant.mold)
    S = surf.selection(plant.T.size)
    u = np.random.default_rng(7).uniform(0.0, 0.6, plant.n_heaters)
    T_direct = plant.steady_state(u)  # nonlinear convection, its own fixed point
    G, y0 = steady_influence(plant, S, T_direct)  # linearised at that field
    np.testing.assert_allclose(y0 + G @ u, S @ T_direct, atol=1e-7)
    # every cartridge and belt warms the surface (heat only)
    assert np.all(G > 0)


def test_optimal_duties_solve_the_constrained_least_squares() -> None:
    # a small synthetic problem against scipy's SLSQP on the same objective and constraints
    rng = np.random.default_rng(3)
    G = rng.uniform(5.0, 40.0, (12, 5))
    y0 = rng.uniform(20.0, 30.0, 12)
    w = rng.uniform(0.5, 1.5, 12)
    target = 50.0
    u = optimal_duties(G, y0, w, target, regularisation=0.0)
    wn = w / w.sum()

    def cost(x: np.ndarray) -> float:
        return float(wn @ (y0 + G @ x - target) ** 2)

    ref = minimize(cost, np.full(5, 0.5), method="SLSQP", bounds=[(0, 1)] * 5,
                   constraints=[{"type": "eq", "fun": lambda x: wn @ (y0 + G @ x) - target}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    assert wn @ (y0 + G @ u) == pytest.approx(target, abs=1e-6)
    assert np.all((u >= 0) & (u <= 1))
    assert cost(u) <= cost(ref.x) + 1e-8


def test_surface_optimum_is_flatter_than_the_14_point_optimum(plant: ThermalPlant) -> None:
    s = floor_at(plant, HOLD_C, "surface")
    p = floor_at(plant, HOLD_C, "points")
    # each optimum is best on its own objective
    assert s.surface_rms_c <= p.surface_rms_c
    assert p.points_rms_c <= s.points_rms_c
    # the mean constraint holds on the true steady state (not only on the affine model)
    assert s.surface_mean_c == pytest.approx(HOLD_C, abs=1e-3)
    assert p.points_mean_c == pytest.approx(HOLD_C, abs=1e-3)
    assert s.affine_error_c < 1e-3 and p.affine_error_c < 1e-3
    # the plant is left as it was
    assert np.all(plant.T == plant.ambient_c)
    # the steady power balances the loss of a mold near 180 C (about 1.7 kW, reference-mold.md)
    assert 1200.0 < s.power_w < 2200.0
    assert all(0.0 <= d <= 1.0 for d in s.duties + p.duties)


@pytest.mark.slow
def test_run_floor_writes_the_hold_and_its_ramp() -> None:
    res = run_floor((120.0,), resolution="coarse")
    md = floor_markdown(res, "rtmd experiment floor --hold 120 --resolution coarse")
    assert "Hold 120 C" in md and "14-point spread" in md and "on a 2 C/min ramp through 120 C" in md
    r = res[0]
    assert r.surface.surface_rms_c <= r.points.surface_rms_c
    # a ramp at 2 C/min needs most of the installed power and leaves a far less uniform surface
    assert r.ramp_surface is not None and r.ramp_surface.surface_rms_c > 3 * r.surface.surface_rms_c
    assert r.ramp_surface.power_w > 5 * r.surface.power_w
