"""The surface field cost of the MPC (issue 17): QP blocks against the direct cost, option off = unchanged."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.control.base import ControllerSettings, build_controller
from rtmd.control.field_cost import FieldCost
from rtmd.control.mpc import MPCController, symmetry_matrix
from rtmd.model.field import reference_field_map
from rtmd.model.rom import reference_rom
from rtmd.mold import reference_mold


@pytest.fixture(scope="module")
def parts():
    rom = reference_rom()
    fm = reference_field_map(rom)
    assert fm is not None
    return rom.augmented(), fm


def test_qp_blocks_reproduce_the_direct_field_cost(parts) -> None:
    model, fm = parts
    Np, nc = 6, 3
    fc = FieldCost(model, fm, horizon=Np, nc=nc, spread_weight=7.0, mean_weight=2.0)
    mold = reference_mold()
    S, _ = symmetry_matrix(model.n_inputs, list(mold.mirror_pairs))
    t = fc.terms(S)
    rng = np.random.default_rng(0)
    x = rng.normal(100.0, 5.0, model.n_states)
    r = np.full(Np, 150.0)

    def J(z: np.ndarray) -> float:
        return fc.cost(x, z.reshape(nc, -1) @ S.T, r)

    z0 = np.zeros(nc * S.shape[1])
    for _ in range(3):
        z = rng.uniform(0, 1, z0.size)
        # J(z) - J(0) = z' P z + 2 q' z with q = Kx x - Kr r (the QP's J/2 = z'Pz/2 + q'z)
        q = t.Kx @ x - t.Kr @ r
        assert J(z) - J(z0) == pytest.approx(float(z @ t.P @ z + 2 * q @ z), rel=1e-9, abs=1e-6)
    assert np.all(np.linalg.eigvalsh(t.P) > -1e-9 * np.abs(t.P).max())


def test_spread_term_vanishes_for_a_uniform_field(parts) -> None:
    # a field map whose every node reads the same rise has zero spread: only the mean term remains
    model, fm = parts
    from rtmd.model.field import FieldMap

    flat = FieldMap(C=np.tile(fm.C[:1], (fm.n_nodes, 1)), points_mm=fm.points_mm, area_m2=fm.area_m2,
                    face=fm.face, shape=fm.shape, rom_sha256=fm.rom_sha256)
    fc = FieldCost(model, flat, horizon=4, nc=2, spread_weight=100.0, mean_weight=0.0)
    x = np.random.default_rng(1).normal(50, 3, model.n_states)
    assert fc.cost(x, np.full((2, model.n_inputs), 0.3), np.zeros(4)) == pytest.approx(0.0, abs=1e-9)


def test_option_off_builds_the_same_qp_and_on_adds_a_psd_block(parts) -> None:
    model, _ = parts
    mold = reference_mold()
    off = build_controller("symmetric", mold, model, ControllerSettings())
    on = build_controller("symmetric", mold, model, ControllerSettings(field_cost=True))
    assert isinstance(off, MPCController) and isinstance(on, MPCController)
    assert off._field is None and on._field is not None
    again = build_controller("symmetric", mold, model, ControllerSettings(field_cost=False))
    assert isinstance(again, MPCController)
    np.testing.assert_array_equal(off.P, again.P)
    assert np.all(np.linalg.eigvalsh(on.P - off.P) > -1e-8 * np.abs(on.P).max())
    assert on.A.shape == off.A.shape  # same constraints


def test_field_cost_refuses_a_map_of_another_rom(parts, tmp_path) -> None:
    model, fm = parts
    from rtmd.model.field import FieldMap

    FieldMap(C=fm.C, points_mm=fm.points_mm, area_m2=fm.area_m2, face=fm.face, shape=fm.shape,
             rom_sha256="0" * 64, model_sha256="1" * 64).save(tmp_path / "other")
    with pytest.raises(ValueError, match="field_cost: no field map"):
        build_controller("symmetric", reference_mold(), model,
                         ControllerSettings(field_cost=True, field_map_path=str(tmp_path / "other")))
