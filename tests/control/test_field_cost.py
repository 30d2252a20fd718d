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
from tests.control.conftest import synthetic_estimate


@pytest.fixture(scope="module")
def parts():
    rom = reference_rom()
    fm = reference_field_map(rom)
    assert fm is not None
    return rom.augmented(), fm


def test_qp_blocks_reproduce_the_direct_field_cost(parts) -> None:
    model, fm = parts
    Np, nc = 6, 3
    fc = FieldCost(model, fm, horizon=Np, nc=nc, spread_weight=7.0, mean_weight=2.0, ramp_factor=1.0)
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


def test_ramp_pattern_marks_the_instants_whose_reference_moves() -> None:
    from rtmd.control.field_cost import ramp_pattern

    # ramp 180 -> 185 ending between instants 2 and 3, then the hold
    assert ramp_pattern(np.array([176.7, 180.0, 185.0, 185.0, 185.0, 185.0])) == (True, True, False, False, False,
                                                                                   False)
    # a hold that a ramp follows: the last holding instant leads into the ramp
    assert ramp_pattern(np.array([120.0, 120.0, 126.7, 133.3])) == (False, True, True, True)
    assert ramp_pattern(np.full(6, 150.0)) == (False,) * 6


@pytest.mark.parametrize("factor", [0.0, 0.25])
def test_ramp_factor_weighs_the_ramp_instants_of_the_direct_cost(parts, factor: float) -> None:
    model, fm = parts
    Np, nc = 6, 3
    fc = FieldCost(model, fm, horizon=Np, nc=nc, spread_weight=7.0, mean_weight=2.0, ramp_factor=factor)
    full = FieldCost(model, fm, horizon=Np, nc=nc, spread_weight=7.0, mean_weight=2.0, ramp_factor=1.0)
    S = np.eye(model.n_inputs)
    r = np.array([140.0, 146.7, 150.0, 150.0, 150.0, 150.0])  # two ramp instants, then the hold
    pattern = fc.pattern_key(r)
    assert pattern == (True, True, False, False, False, False)
    assert full.pattern_key(r) is None  # factor 1: one Hessian whatever the reference
    t = fc.terms(S, pattern)
    rng = np.random.default_rng(3)
    x = rng.normal(100.0, 5.0, model.n_states)
    w = fm.weights

    def direct(z: np.ndarray) -> float:
        # J_f by hand from the predicted field, the ramp instants weighed by the factor
        F = fc.predicted_rises(x, z.reshape(nc, -1))
        mean = F @ w
        per_k = 7.0 * (((F - mean[:, None]) ** 2) @ w) + 2.0 * (mean - r) ** 2
        return float(np.sum(np.array([factor, factor, 1, 1, 1, 1]) * per_k))

    z0 = np.zeros(nc * model.n_inputs)
    q = t.Kx @ x - t.Kr @ r
    for _ in range(3):
        z = rng.uniform(0, 1, z0.size)
        assert direct(z) - direct(z0) == pytest.approx(float(z @ t.P @ z + 2 * q @ z), rel=1e-9, abs=1e-6)
        assert fc.cost(x, z.reshape(nc, -1), r) == pytest.approx(direct(z), rel=1e-12)
    # the holding instants' blocks alone: the full-weight Hessian minus the ramp instants' share
    assert np.all(np.linalg.eigvalsh(full.terms(S).P - t.P) > -1e-8 * np.abs(t.P).max())


def test_mpc_switches_its_qp_with_the_ramp_pattern_and_keeps_the_cost_consistent(parts) -> None:
    model, _ = parts
    mold = reference_mold()
    ctl = build_controller("symmetric", mold, model, ControllerSettings(field_cost=True, field_ramp_factor=0.1))
    assert isinstance(ctl, MPCController)
    hold_P = ctl.P.copy()
    prob = ctl.formulate(_inputs(model, np.array([60.0, 66.7, 73.3, 80.0, 86.7, 93.3])))
    assert prob.ramp == (True,) * 6
    assert not np.allclose(ctl.P, hold_P)  # the ramp structure weighs the field less
    z = np.random.default_rng(5).uniform(0, 1, ctl.P.shape[0])
    plan = z.reshape(ctl.nc, ctl.n_v)
    # the QP's objective difference equals the controller's own cost difference (J = 2 (z'Pz/2 + q'z) + c)
    _, j1 = ctl.predict(prob, plan)
    _, j0 = ctl.predict(prob, np.zeros_like(plan))
    assert j1 - j0 == pytest.approx(float(z @ ctl.P @ z + 2 * prob.q @ z), rel=1e-8, abs=1e-6)
    prob_h = ctl.formulate(_inputs(model, np.full(6, 60.0)))
    assert prob_h.ramp is None
    np.testing.assert_array_equal(ctl.P, hold_P)  # back on the holding structure, built once


def test_a_new_ramp_structure_starts_from_the_last_active_set_and_agrees_with_a_cold_solve(parts) -> None:
    """Across a ramp's end the horizon's pattern changes every cycle: each new structure's first solve
    is the exact shortcut from the previous cycle's active set (no OSQP set-up on the control path),
    and its optimum is the one a solver set up cold on that very QP finds."""
    from rtmd.control.qp import OsqpQP

    model, _ = parts
    mold = reference_mold()
    ctl = build_controller("symmetric", mold, model, ControllerSettings(field_cost=True, field_ramp_factor=0.1))
    assert isinstance(ctl, MPCController)
    ramp_end, ts = 4, 200.0
    u_prev = np.full(model.n_inputs, 0.3)
    statuses = []
    for k in range(ramp_end + 2):
        t = (k + 1 + np.arange(ctl.horizon)) * ts
        ref = np.minimum(60.0 + 2.0 / 60.0 * t, 60.0 + 2.0 / 60.0 * ramp_end * ts)
        inputs = _inputs(model, ref)
        inputs = type(inputs)(**{**inputs.__dict__, "u_prev": u_prev})
        prob = ctl.formulate(inputs)
        res = ctl.step(inputs)
        statuses.append((prob.ramp, res.message))
        cold = OsqpQP(ctl.P, ctl.A, warm_active_set=False)
        ref_sol = cold.solve(prob.q, prob.l, prob.u)
        assert ref_sol.solved
        np.testing.assert_allclose(res.duties, ctl.duties_from_v(ref_sol.x.reshape(ctl.nc, ctl.n_v)[0]),
                                   atol=1e-6)
        u_prev = res.duties
    switches = [m for (p0, _), (p1, m) in zip(statuses, statuses[1:], strict=False) if p1 != p0]
    assert len(switches) >= 3, statuses
    assert all("previous active set" in m for m in switches), switches


def _inputs(model, ref: np.ndarray):
    from rtmd.control.base import ControlInputs

    est, readings = synthetic_estimate(model, mean_k=30.0, std_k=1.0, seed=7)
    return ControlInputs(estimate=est, readings_c=readings, valid=np.ones(model.n_outputs, bool),
                         reference_c=np.asarray(ref, float), u_prev=np.full(model.n_inputs, 0.3),
                         umax=np.ones(model.n_inputs))
