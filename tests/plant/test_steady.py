"""The plant's own steady state and cavity surface (issue 17): stationary, affine at frozen convection."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.plant.surface import cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant

#: Cavity 400 x 300 mm, two faces, m2.
CAVITY_FACES_AREA_M2 = 2 * 0.400 * 0.300


def _plant(**kw: object) -> ThermalPlant:
    kw.setdefault("resolution", "coarse")
    return ThermalPlant(settings=PlantSettings(**kw))  # type: ignore[arg-type]


@pytest.mark.parametrize("convection", ["variable", "nominal"])
def test_steady_state_does_not_move_when_stepped(convection: str) -> None:
    p = _plant(convection=convection)
    u = np.random.default_rng(5).uniform(0.05, 0.6, p.n_heaters)
    T = p.steady_state(u)
    assert np.all(p.T == p.ambient_c)  # the plant is not changed
    p.T = T.copy()
    p.step(u, 5000.0)  # the time stepper (TR-BDF2 with the lagged convection) from the steady field
    assert np.max(np.abs(p.T - T)) < 1e-6
    # and it is not a trivial field: the heaters lift it well above ambient, non-uniformly
    assert T.min() > p.ambient_c + 30 and T.max() - T.min() > 1.0


def test_steady_state_is_affine_at_frozen_convection() -> None:
    p = _plant()
    rng = np.random.default_rng(11)
    T_conv = p.steady_state(np.full(p.n_heaters, 0.3))
    u1, u2 = rng.uniform(0, 1, p.n_heaters), rng.uniform(0, 1, p.n_heaters)
    cols = p.steady_state(np.column_stack([u1, u2, 0.5 * (u1 + u2)]), convection_at=T_conv)
    np.testing.assert_allclose(cols[:, 2], 0.5 * (cols[:, 0] + cols[:, 1]), atol=1e-9)
    # frozen at its own steady field, the affine solve reproduces the nonlinear steady state
    T1 = p.steady_state(u1)
    np.testing.assert_allclose(p.steady_state(u1, convection_at=T1), T1, atol=1e-8)


def test_steady_state_rejects_bad_duties() -> None:
    p = _plant()
    with pytest.raises(ValueError, match="outside 0..1"):
        p.steady_state(np.full(p.n_heaters, 1.5))
    with pytest.raises(ValueError, match="needs convection_at"):
        p.steady_state(np.zeros((p.n_heaters, 2)))


@pytest.mark.parametrize("resolution", ["coarse", "test", "paper"])
def test_cavity_surface_covers_both_faces_at_the_thermocouple_depth(resolution: str) -> None:
    p = ThermalPlant(settings=PlantSettings(resolution=resolution))
    s = cavity_surface(p.grid, p.mold)
    assert s.area_m2.sum() == pytest.approx(CAVITY_FACES_AREA_M2, rel=1e-12)
    assert np.sum(s.face == 0) == np.sum(s.face == 1) == s.shape[0] * s.shape[1]
    depth = p.mold.thermocouples.depth_mm
    z_face = p.mold.cavity.z_mm[1]
    np.testing.assert_allclose(np.abs(s.points_mm[:, 2]), z_face + depth)
    assert np.all(np.abs(s.points_mm[:, 0]) < 200) and np.all(np.abs(s.points_mm[:, 1]) < 150)
    # the selection reads the same values as the plant's trilinear interpolation at the node centres
    rng = np.random.default_rng(2)
    T = rng.normal(100, 5, p.T.size)
    np.testing.assert_allclose(s.selection(p.T.size) @ T, p.interpolation_matrix(s.points_mm) @ T, atol=1e-9)
    if resolution != "coarse":
        assert s.shape[0] >= 9 and s.shape[1] >= 7  # issue 17: at least 9 x 7 per face


def test_ramp_field_rises_uniformly_at_its_rate() -> None:
    p = _plant()
    rate = 2.0 / 60.0  # C/s
    u = np.full(p.n_heaters, 0.9)
    T = p.steady_state(u, ramp_c_per_s=rate)
    p.T = T.copy()
    dt = 100.0
    p.step(u, dt)
    rise = p.T - T
    # every cell rises by rate x dt = 3.3 C, to 1.5 % (the loss grows over the 3 C and the time step
    # is TR-BDF2's, not exact); the heat-weighted mean rise to 0.5 %
    np.testing.assert_allclose(rise, rate * dt, atol=0.05)
    assert float(p.capacity_j_k @ rise / p.capacity_j_k.sum()) == pytest.approx(rate * dt, rel=5e-3)
    # a hold at the same mean needs less power: the ramp field is not the hold field
    assert np.max(np.abs(T - p.steady_state(u))) > 1.0
