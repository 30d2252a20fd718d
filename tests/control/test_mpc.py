"""The three MPC variants: closed form, solver agreement, exact constraints, symmetry, tracking, errors."""
from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtmd.control.base import ControlInputError, ControlInputs, ControllerSettings, build_controller
from rtmd.control.mpc import MPCController, symmetry_matrix
from rtmd.control.prediction import unconstrained_increments
from rtmd.estimation.estimate import ObserverEstimate
from rtmd.estimation.observer import PerturbationObserver
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold

AMBIENT_C = 23.0
NP = 6


def _estimate(model: AugmentedModel, x: np.ndarray, x_prev: np.ndarray) -> ObserverEstimate:
    n_y = model.n_outputs
    return ObserverEstimate(x_m=x, dx_m=x - x_prev, y_rise_k=model.C_m @ x, ambient_c=AMBIENT_C,
                            perturbation=x[model.n_states - model.n_perturbations:], innovation_c=np.zeros(n_y),
                            valid=np.ones(n_y, bool))


def _inputs(model: AugmentedModel, x, x_prev, ref, u_prev, umax) -> ControlInputs:
    return ControlInputs(estimate=_estimate(model, x, x_prev), readings_c=model.C_m @ x + AMBIENT_C,
                         valid=np.ones(model.n_outputs, bool), reference_c=np.asarray(ref, float),
                         u_prev=np.asarray(u_prev, float), umax=np.asarray(umax, float))


def _steady_state(model: AugmentedModel, u: np.ndarray) -> np.ndarray:
    return np.linalg.solve(np.eye(model.n_states) - model.A_m + _perturbation_hold(model), model.B_m @ u)


def _perturbation_hold(model: AugmentedModel) -> np.ndarray:
    """Pin the random-walk perturbation states to zero in the steady-state solve."""
    M = np.zeros_like(model.A_m)
    n_p = model.n_perturbations
    M[-n_p:, -n_p:] = np.eye(n_p)
    return M


@pytest.mark.parametrize("variant", ["standard", "extended"])
@pytest.mark.parametrize("solver", ["osqp", "hildreth"])
def test_matches_closed_form_when_unconstrained(mold: Mold, rom: AugmentedModel, variant: str, solver: str) -> None:
    r_weight = 10.0  # heavy move penalty: the optimum stays inside 0..1 from the uniform steady state
    ctrl = build_controller(variant, mold, rom, ControllerSettings(solver=solver, r_weight=r_weight, split_weight=0.0))
    assert isinstance(ctrl, MPCController)
    u0 = np.full(20, 0.5)
    x = _steady_state(rom, u0)
    ref = rom.C_m[0] @ x + AMBIENT_C + 0.01 * np.arange(1, NP + 1)  # gentle ramp: no bound reached
    res = ctrl.step(_inputs(rom, x, x, ref, u0, np.ones(20)))
    assert res.status == "solved"
    plan = np.asarray(ctrl.get_state()["plan"])
    dU = ctrl.T @ plan.ravel() - np.concatenate([u0, np.zeros(20 * (NP - 1))])
    rows = ctrl.prediction.output_rows(ctrl.output_indices)
    x_e = np.concatenate([np.zeros(rom.n_states), rom.C_m @ x])
    ref_rows = np.repeat(ref - AMBIENT_C, ctrl.output_indices.size)
    closed = unconstrained_increments(ctrl.prediction.F[rows], ctrl.prediction.G[rows], x_e, ref_rows,
                                      np.ones(rows.size), r_weight)
    assert np.all((plan > 1e-6) & (plan < 1 - 1e-6))
    np.testing.assert_allclose(dU, closed, atol=1e-7)


def _random_case(rom: AugmentedModel, seed: int):
    rng = np.random.default_rng(seed)
    u_prev = rng.uniform(0, 1, 20)
    x_prev = _steady_state(rom, rng.uniform(0, 1, 20))
    x = rom.A_m @ x_prev + rom.B_m @ u_prev
    level = rom.C_m[0] @ x + AMBIENT_C
    ref = level + rng.uniform(-20, 40) + rng.uniform(0, 8) * np.arange(1, NP + 1)
    umax = np.where(rng.uniform(size=20) < 0.15, 0.0, rng.uniform(0.3, 1.0, 20))
    return x, x_prev, ref, u_prev, umax, rng


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), variant=st.sampled_from(["standard", "extended", "symmetric"]),
       rate=st.sampled_from([None, 0.05, 0.3]), power=st.sampled_from([None, 5000.0]))
def test_osqp_and_hildreth_mpc_agree(mold: Mold, rom: AugmentedModel, seed: int, variant: str,
                                     rate: float | None, power: float | None) -> None:
    # Rate-limited instances included: box and rate rows of a heater are dependent when both bind.
    x, x_prev, ref, u_prev, umax, _ = _random_case(rom, seed)
    out = {}
    for solver in ("osqp", "hildreth"):
        s = ControllerSettings(solver=solver, rate_limit=rate, power_limit_w=power, hildreth_max_sweeps=100)
        out[solver] = build_controller(variant, mold, rom, s).step(_inputs(rom, x, x_prev, ref, u_prev, umax))
    a, b = out["osqp"], out["hildreth"]
    assert a.status == b.status == "solved"
    np.testing.assert_allclose(a.duties, b.duties, atol=1e-4)
    assert abs(a.cost - b.cost) <= 1e-6 * max(1.0, abs(b.cost))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), variant=st.sampled_from(["standard", "extended", "symmetric"]),
       rate=st.sampled_from([None, 0.05, 0.3]), power=st.sampled_from([None, 3000.0, 8000.0]))
def test_constraints_hold_exactly(mold: Mold, rom: AugmentedModel, seed: int, variant: str,
                                  rate: float | None, power: float | None) -> None:
    x, x_prev, ref, u_prev, umax, _ = _random_case(rom, seed)
    ctrl = build_controller(variant, mold, rom, ControllerSettings(rate_limit=rate, power_limit_w=power))
    res = ctrl.step(_inputs(rom, x, x_prev, ref, u_prev, umax))
    U = res.duties
    rated = np.asarray(mold.rated_power_w)
    limit = power if power is not None else rated.sum()
    assert np.all(U >= 0) and np.all(U <= umax)
    assert np.all(U[umax == 0] == 0)
    assert float(np.sum(U * rated)) <= limit
    if rate is not None and "rate limit relaxed" not in res.message:
        assert np.all(U >= u_prev - rate) and np.all(U <= u_prev + rate)
    if variant == "symmetric":
        for i, j in mold.mirror_pairs:
            if (umax[i] == 0) == (umax[j] == 0):
                assert U[i] == U[j]  # bit for bit
            # else: the failed one is released from the pair (checked above: its duty is 0)


def test_symmetric_pairs_bitwise_over_a_run(mold: Mold, rom: AugmentedModel) -> None:
    ctrl = build_controller("symmetric", mold, rom, ControllerSettings(rate_limit=0.2))
    x = x_prev = np.zeros(rom.n_states)
    u = np.zeros(20)
    for k in range(15):
        ref = AMBIENT_C + 6.6 * (k + np.arange(1, NP + 1))
        res = ctrl.step(_inputs(rom, x, x_prev, ref, u, np.ones(20)))
        u = res.duties
        for i, j in mold.mirror_pairs:
            assert u[i] == u[j]
        x_prev, x = x, rom.A_m @ x + rom.B_m @ u


@pytest.mark.parametrize("solver", ["osqp", "hildreth"])
def test_failed_heater_releases_its_mirror_partner(mold: Mold, rom: AugmentedModel, solver: str) -> None:
    """U3 fails mid-ramp: U3 is 0, its partner U6 keeps heating, every other pair stays equal bit for bit."""
    failed = mold.heater_ids.index("U3")
    partner = next(j if i == failed else i for i, j in mold.mirror_pairs if failed in (i, j))
    assert mold.heater_ids[partner] == "U6"
    ctrl = build_controller("symmetric", mold, rom, ControllerSettings(solver=solver, rate_limit=0.3))
    x = x_prev = np.zeros(rom.n_states)
    u = np.zeros(20)
    umax = np.ones(20)
    for k in range(8):
        if k == 3:
            umax = umax.copy()
            umax[failed] = 0.0
        ref = AMBIENT_C + 6.6 * (k + np.arange(1, NP + 1))  # 2 C/min: every heater is needed
        res = ctrl.step(_inputs(rom, x, x_prev, ref, u, umax))
        assert res.status == "solved"
        u = res.duties
        if k >= 3:
            assert u[failed] == 0.0
            assert u[partner] > 0.1
            assert "released from their mirror pairs" in res.message
        for i, j in mold.mirror_pairs:
            if k < 3 or failed not in (i, j):
                assert u[i] == u[j]  # bit for bit
        x_prev, x = x, rom.A_m @ x + rom.B_m @ u


def test_symmetry_matrix_release() -> None:
    S, col = symmetry_matrix(4, [(0, 2), (1, 3)], released=(2,))
    np.testing.assert_array_equal(S, [[1, 0], [0, 1], [0, 0], [0, 1]])  # U3 = 0, U1 alone in its column
    assert col.tolist() == [0, 1, -1, 1]
    with pytest.raises(ValueError, match="cannot be released"):
        symmetry_matrix(4, [(0, 2), (1, 3)], released=(0, 2))


def test_solver_failure_falls_back_to_shifted_plan(mold: Mold, rom: AugmentedModel) -> None:
    good = build_controller("standard", mold, rom, ControllerSettings())
    x, x_prev, ref, u_prev, umax, _ = _random_case(rom, 5)
    good.step(_inputs(rom, x, x_prev, ref, u_prev, np.ones(20)))
    state = good.get_state()
    bad = build_controller("standard", mold, rom, ControllerSettings(osqp_max_iter=1))
    bad.set_state(json.loads(json.dumps(state)))
    res = bad.step(_inputs(rom, x, x_prev, ref, u_prev, umax))
    assert res.fallback and res.status == "fallback"
    expected = np.clip(np.asarray(state["plan"])[1], 0, umax)
    power_ok = np.sum(expected * np.asarray(mold.rated_power_w)) <= sum(mold.rated_power_w)
    if power_ok:
        np.testing.assert_array_equal(res.duties, expected)
    assert np.all(res.duties <= umax)


def test_offset_free_with_unmodelled_loss(mold: Mold, rom: AugmentedModel) -> None:
    """ROM as plant plus a constant loss the model lacks; Kalman observer on all 14 outputs."""
    ctrl = build_controller("standard", mold, rom, ControllerSettings())
    obs = PerturbationObserver(rom, measured=range(14), ambient_c=AMBIENT_C)
    loss = -0.4 * np.ones(rom.n_outputs)  # K per step at every node
    n_x = rom.n_states - rom.n_perturbations
    x = np.zeros(rom.n_states)
    u = np.zeros(20)
    est = obs.initialize(rom.C_m @ x + AMBIENT_C, u)
    target = 90.0
    for _ in range(160):
        res = ctrl.step(ControlInputs(estimate=est, readings_c=rom.C_m @ x + AMBIENT_C, valid=np.ones(14, bool),
                                      reference_c=np.full(NP, target), u_prev=u, umax=np.ones(20)))
        u = res.duties
        x = rom.A_m @ x + rom.B_m @ u
        x[:n_x] += loss
        est = obs.update(rom.C_m @ x + AMBIENT_C, u)
    y = rom.C_m @ x + AMBIENT_C
    assert np.max(np.abs(y[mold.control_indices] - target)) < 0.05


def test_bad_inputs_raise_and_emit_nothing(mold: Mold, rom: AugmentedModel) -> None:
    ctrl = build_controller("extended", mold, rom, ControllerSettings())
    x = np.zeros(rom.n_states)
    ok = dict(ref=np.full(NP, 50.0), u_prev=np.zeros(20), umax=np.ones(20))
    bad_x = x.copy()
    bad_x[0] = np.nan
    good = _inputs(rom, x, x, **ok)
    with pytest.raises(ControlInputError, match="x_m contains NaN"):
        ctrl.step(ControlInputs(_estimate(rom, bad_x, x), good.readings_c, good.valid, good.reference_c,
                                good.u_prev, good.umax))
    with pytest.raises(ControlInputError, match="reference_c contains NaN"):
        ctrl.step(_inputs(rom, x, x, np.array([50, np.nan, 50, 50, 50, 50.0]), ok["u_prev"], ok["umax"]))
    with pytest.raises(ControlInputError, match="reference_c has 3 steps"):
        ctrl.step(_inputs(rom, x, x, np.full(3, 50.0), ok["u_prev"], ok["umax"]))
    inp = _inputs(rom, x, x, **ok)
    with pytest.raises(ControlInputError, match="needs an observer estimate"):
        ctrl.step(ControlInputs(None, inp.readings_c, inp.valid, inp.reference_c, inp.u_prev, inp.umax))
    assert ctrl.get_state()["plan"] is None  # nothing was computed or stored


def test_model_not_matching_mold_rejected(mold: Mold, rom: AugmentedModel) -> None:
    short = AugmentedModel(A_m=rom.A_m, B_m=rom.B_m[:, :19], C_m=rom.C_m, n_perturbations=rom.n_perturbations,
                           Ts_s=rom.Ts_s, output_ids=rom.output_ids, input_ids=rom.input_ids[:19])
    with pytest.raises(ValueError, match="19 inputs but the mold has 20 heaters"):
        build_controller("standard", mold, short, ControllerSettings())
    renamed = AugmentedModel(A_m=rom.A_m, B_m=rom.B_m, C_m=rom.C_m, n_perturbations=rom.n_perturbations,
                             Ts_s=rom.Ts_s, output_ids=tuple(reversed(rom.output_ids)), input_ids=rom.input_ids)
    with pytest.raises(ValueError, match="output_ids"):
        build_controller("symmetric", mold, renamed, ControllerSettings())


def test_state_roundtrip_is_json(mold: Mold, rom: AugmentedModel) -> None:
    ctrl = build_controller("symmetric", mold, rom, ControllerSettings())
    x, x_prev, ref, u_prev, umax, _ = _random_case(rom, 9)
    ctrl.step(_inputs(rom, x, x_prev, ref, u_prev, umax))
    state = json.loads(json.dumps(ctrl.get_state()))
    other = build_controller("symmetric", mold, rom, ControllerSettings())
    other.set_state(state)
    assert other.get_state() == state
    with pytest.raises(ValueError, match="variant"):
        build_controller("standard", mold, rom, ControllerSettings()).set_state(state)


def s1_reference_c(t_s: np.ndarray) -> np.ndarray:
    """S1 recipe (scenarios.md): 2 C/min to 120 C, hold to 10000 s, 2 C/min to 180 C."""
    first = np.minimum(AMBIENT_C + t_s / 30.0, 120.0)
    second = np.minimum(120.0 + (t_s - 10000.0) / 30.0, 180.0)
    return np.where(t_s < 10000.0, first, second)


def _s1_iterations(mold: Mold, rom: AugmentedModel, warm: bool, n_steps: int) -> int:
    ctrl = build_controller("standard", mold, rom, ControllerSettings(warm_start=warm))
    x = x_prev = np.zeros(rom.n_states)
    u = np.zeros(20)
    total = 0
    for k in range(n_steps):
        ref = s1_reference_c(rom.Ts_s * (k + np.arange(1, NP + 1)))
        res = ctrl.step(_inputs(rom, x, x_prev, ref, u, np.ones(20)))
        assert res.status == "solved"
        total += res.iterations
        u = res.duties
        x_prev, x = x, rom.A_m @ x + rom.B_m @ u
    return total


@pytest.mark.slow
def test_warm_start_needs_fewer_iterations_over_s1(mold: Mold, rom: AugmentedModel) -> None:
    n_steps = 70  # through the first hold into the second ramp
    warm, cold = _s1_iterations(mold, rom, True, n_steps), _s1_iterations(mold, rom, False, n_steps)
    print(f"S1 OSQP iterations warm {warm} cold {cold} ratio {warm / cold:.2f}")
    assert warm < cold


@pytest.mark.slow
def test_offset_free_on_reference_rom(mold: Mold) -> None:
    """The shipped ROM as the plant, with a constant loss it does not model; observer on T1..T6."""
    from rtmd.model.rom import reference_rom

    rom = reference_rom().augmented()
    ctrl = build_controller("standard", mold, rom, ControllerSettings())
    obs = PerturbationObserver(rom, measured=range(6), ambient_c=AMBIENT_C)
    n_x = rom.n_states - rom.n_perturbations
    loss = np.zeros(n_x)
    loss[: rom.n_outputs] = -0.3  # K per step on the current outputs of the ARX state
    x = np.zeros(rom.n_states)
    u = np.zeros(20)
    est = obs.initialize((rom.C_m @ x + AMBIENT_C)[:6], u)
    target = 100.0
    for _ in range(150):
        y = rom.C_m @ x + AMBIENT_C
        res = ctrl.step(ControlInputs(estimate=est, readings_c=y, valid=np.ones(14, bool),
                                      reference_c=np.full(NP, target), u_prev=u, umax=np.ones(20)))
        u = res.duties
        x = rom.A_m @ x + rom.B_m @ u
        x[:n_x] += loss
        est = obs.update((rom.C_m @ x + AMBIENT_C)[:6], u)
    y = rom.C_m @ x + AMBIENT_C
    assert np.max(np.abs(y[mold.control_indices] - target)) < 0.05
