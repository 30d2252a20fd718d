"""Kalman perturbation observer (Eqs. Kalman1..5) on the shipped ROM of the reference mold."""
from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg as sla

from rtmd.estimation.observer import PerturbationObserver
from rtmd.model.rom import reference_rom
from rtmd.model.statespace import AugmentedModel

AMBIENT_C = 23.0
CTRL = list(range(6))


@pytest.fixture(scope="module")
def aug() -> AugmentedModel:
    return reference_rom().augmented()


def steady_state(aug: AugmentedModel, u: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
    """Augmented steady state for duties u and perturbations p, computed from the blocks of A_m."""
    n_p = aug.n_perturbations
    n_x = aug.n_states - n_p
    p = np.zeros(n_p) if p is None else p
    A, Bp, B = aug.A_m[:n_x, :n_x], aug.A_m[:n_x, n_x:], aug.B_m[:n_x]
    return np.concatenate([sla.solve(np.eye(n_x) - A, B @ u + Bp @ p), p])


def duty_sequence(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(0.3 + 0.2 * rng.standard_normal((n, 20)), 0.0, 1.0)


def test_initialize_matches_readings_at_steady_state(aug: AugmentedModel) -> None:
    u = np.full(20, 0.2)
    x = steady_state(aug, u)
    y = aug.C_m @ x + AMBIENT_C
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    est = obs.initialize(y[CTRL], u)
    np.testing.assert_allclose(est.temperatures_c, y, atol=1e-8)
    np.testing.assert_allclose(est.perturbation, 0.0, atol=1e-8)
    # a steady state: predicting with the same duties changes nothing
    np.testing.assert_allclose(obs.predict(u), est.x_m, atol=1e-8)


def test_converges_from_wrong_initial_state(aug: AugmentedModel) -> None:
    n = 60  # 3.3 h of plant time, less than one S1 run
    us = duty_sequence(n, 1)
    x = steady_state(aug, us[0])
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    obs.initialize(aug.C_m[CTRL] @ x + AMBIENT_C + 8.0, us[0])  # every reading 8 K off at start
    first = None
    for k in range(n):
        x = aug.A_m @ x + aug.B_m @ us[k]
        est = obs.update(aug.C_m[CTRL] @ x + AMBIENT_C, us[k])
        err = np.abs(est.y_rise_k - aug.C_m @ x)
        first = err.max() if first is None else first
    assert first > 1.0
    assert err[CTRL].max() < 0.02
    # virtual nodes too, with no reading of their own: every P direction is seen by the sensors
    # (P-to-sensor gain condition ~250, docs/rom.md), so within the same 60 cycles the worst
    # virtual node is under 1 % of the initial offset
    assert err.max() < 0.01 * 8.0


def test_offset_free_under_constant_unmodelled_heat_loss(aug: AugmentedModel) -> None:
    """The truth loses 400 W at heaters U3 and U12 (not one of the modelled P groups), held constant."""
    n = 2000
    loss_duty = np.zeros(20)
    loss_duty[[2, 11]] = -200.0 / 500.0
    u = np.full(20, 0.15)
    x = steady_state(aug, u)
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C, steady_state=True)
    obs.initialize(aug.C_m[CTRL] @ x + AMBIENT_C, u)
    for _ in range(n):
        x_prior = obs.predict(u)
        x = aug.A_m @ x + aug.B_m @ (u + loss_duty)
        est = obs.update(aug.C_m[CTRL] @ x + AMBIENT_C, u)
    y_true = aug.C_m @ x
    drop = (aug.C_m @ steady_state(aug, u) - y_true)[CTRL]
    assert drop.min() > 3.0  # the loss is far from negligible
    np.testing.assert_allclose(est.y_rise_k[CTRL], y_true[CTRL], atol=1e-3)
    # and the one-step prediction the controller relies on has no offset either
    np.testing.assert_allclose((aug.C_m @ x_prior)[CTRL], y_true[CTRL], atol=1e-3)


def test_offset_free_fixed_point_is_exact(aug: AugmentedModel) -> None:
    """With the stationary gain K, the estimator's fixed point under any constant loss has zero innovation."""
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C, steady_state=True)
    K = obs._K_ss
    H = aug.C_m[CTRL]
    n = aug.n_states
    u = np.full(20, 0.15)
    d = np.zeros(20)
    d[[5, 16]] = -0.3
    x_true = steady_state(aug, u + d)
    z = H @ x_true
    # x = (I - K H)(A x + B u) + K z  ->  solve for x
    I_KH = np.eye(n) - K @ H
    x_hat = np.linalg.solve(np.eye(n) - I_KH @ aug.A_m, I_KH @ aug.B_m @ u + K @ z)
    np.testing.assert_allclose(H @ (aug.A_m @ x_hat + aug.B_m @ u), z, atol=1e-8 * np.abs(z).max())


def test_masked_and_nan_sensors_keep_estimate_finite_and_bounded(aug: AugmentedModel) -> None:
    n = 100
    us = duty_sequence(n, 2)
    rng = np.random.default_rng(3)
    x = steady_state(aug, us[0])
    a = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    b = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    z0 = aug.C_m[CTRL] @ x + AMBIENT_C
    a.initialize(z0, us[0])
    b.initialize(z0, us[0])
    mask = np.array([True, False, True, True, False, True])
    for k in range(n):
        x = aug.A_m @ x + aug.B_m @ us[k]
        z = aug.C_m[CTRL] @ x + AMBIENT_C + 0.1 * rng.standard_normal(6)
        z_nan = np.where(mask, z, np.nan)
        ea = a.update(z_nan, us[k])                    # NaN readings
        eb = b.update(np.where(mask, z, 1e6), us[k], valid=mask)  # garbage behind a mask
        assert np.all(np.isfinite(ea.x_m)) and np.all(np.isfinite(ea.y_rise_k))
        np.testing.assert_allclose(ea.x_m, eb.x_m, rtol=1e-9, atol=1e-9)
        assert np.array_equal(ea.valid, mask) and np.all(np.isnan(ea.innovation_c[~mask]))
    assert np.max(np.abs(ea.y_rise_k - aug.C_m @ x)) < 2.0


def test_all_sensors_lost_runs_on_the_model(aug: AugmentedModel) -> None:
    u = np.full(20, 0.3)
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    obs.initialize(np.full(6, AMBIENT_C), np.zeros(20))
    prior = obs.predict(u)
    est = obs.update(np.full(6, np.nan), u)
    np.testing.assert_allclose(est.x_m, prior)
    assert not est.valid.any()


def test_steady_state_gain_is_the_limit_of_the_recursion(aug: AugmentedModel) -> None:
    n = 900
    us = duty_sequence(n, 4)
    tv = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    ss = PerturbationObserver(aug, ambient_c=AMBIENT_C, steady_state=True)
    x = steady_state(aug, us[0])
    for o in (tv, ss):
        o.initialize(aug.C_m[CTRL] @ x + AMBIENT_C, us[0])
    for k in range(n):
        x = aug.A_m @ x + aug.B_m @ us[k]
        z = aug.C_m[CTRL] @ x + AMBIENT_C
        et, es = tv.update(z, us[k]), ss.update(z, us[k])
    # same posterior covariance once converged, hence the same estimates
    np.testing.assert_allclose(tv.covariance, ss.covariance, rtol=1e-3, atol=1e-6 * np.abs(ss.covariance).max())
    np.testing.assert_allclose(et.y_rise_k, es.y_rise_k, atol=1e-3)
    # a masked step in steady-state mode falls back to the recursion and stays finite
    es = ss.update(np.where([True] * 5 + [False], z, np.nan), us[-1])
    assert np.all(np.isfinite(es.x_m))


def test_checkpoint_round_trip_through_json(aug: AugmentedModel) -> None:
    us = duty_sequence(30, 5)
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    x = steady_state(aug, us[0])
    obs.initialize(aug.C_m[CTRL] @ x + AMBIENT_C, us[0])
    for k in range(20):
        x = aug.A_m @ x + aug.B_m @ us[k]
        obs.update(aug.C_m[CTRL] @ x + AMBIENT_C, us[k])
    state = json.loads(json.dumps(obs.get_state()))
    twin = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    twin.set_state(state)
    for k in range(20, 30):
        x = aug.A_m @ x + aug.B_m @ us[k]
        z = aug.C_m[CTRL] @ x + AMBIENT_C
        np.testing.assert_array_equal(obs.update(z, us[k]).x_m, twin.update(z, us[k]).x_m)
    with pytest.raises(ValueError, match="lacks"):
        twin.set_state({"x": []})
    with pytest.raises(ValueError, match="states, this model has"):
        twin.set_state({**state, "n_states": 3})
    with pytest.raises(ValueError, match="non-finite"):
        twin.set_state({**state, "x": [float("nan")] * aug.n_states})


def test_bad_inputs_rejected(aug: AugmentedModel) -> None:
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    with pytest.raises(RuntimeError, match="initialize"):
        obs.update(np.zeros(6), np.zeros(20))
    obs.initialize(np.full(6, AMBIENT_C), np.zeros(20))
    with pytest.raises(ValueError, match="readings must have 6 entries"):
        obs.update(np.zeros(5), np.zeros(20))
    with pytest.raises(ValueError, match="u_applied must have 20 duties"):
        obs.update(np.zeros(6), np.zeros(19))
    with pytest.raises(ValueError, match="non-finite duties"):
        obs.update(np.zeros(6), np.full(20, np.nan))
    with pytest.raises(ValueError, match="boolean mask"):
        obs.update(np.zeros(6), np.zeros(20), valid=np.ones(6))
    with pytest.raises(ValueError, match="distinct in 0..13"):
        PerturbationObserver(aug, measured=[0, 0, 1], ambient_c=AMBIENT_C)
    with pytest.raises(ValueError, match="cs: diagonal must have 6 entries"):
        PerturbationObserver(aug, cs=np.ones(3), ambient_c=AMBIENT_C)
    with pytest.raises(ValueError, match="cq: must be positive semi-definite"):
        PerturbationObserver(aug, cq=-np.ones(aug.n_states), ambient_c=AMBIENT_C)


def test_steady_state_refused_when_perturbations_undetectable(aug: AugmentedModel) -> None:
    with pytest.raises(ValueError, match="not detectable from outputs"):
        PerturbationObserver(aug, measured=[0, 1, 2], steady_state=True, ambient_c=AMBIENT_C)


#: Periods a resumed observer missed (50 min of downtime at Ts = 200 s, heaters off).
MISSED_PERIODS = 15


def test_resume_after_missed_periods_propagates_instead_of_one_ts(aug: AugmentedModel) -> None:
    """A converged observer, then MISSED_PERIODS periods of cool-down without readings: propagating
    them (Eqs. Kalman1-2 per period, heaters off) before the update lands on the plant; treating the
    gap as one Ts with the last duties (the old resume) is off by kelvins at the virtual nodes and
    in the perturbations; re-initialising from the readings assumes a steady state."""
    n_p = aug.n_perturbations
    p_true = np.full(n_p, -100.0)  # an unmodelled heat loss the observer has estimated
    u = np.full(20, 0.1)
    x = steady_state(aug, u, p_true)
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C)
    obs.initialize(aug.C_m[CTRL] @ x + AMBIENT_C, u)
    for _ in range(40):
        x = aug.A_m @ x + aug.B_m @ u
        obs.update(aug.C_m[CTRL] @ x + AMBIENT_C, u)
    assert np.abs(obs.estimate.y_rise_k - aug.C_m @ x).max() < 0.01  # converged before the downtime
    state = obs.get_state()
    for _ in range(MISSED_PERIODS):
        x = aug.A_m @ x  # heaters off: the truth cools down
    z = aug.C_m[CTRL] @ x + AMBIENT_C
    y = aug.C_m @ x

    def fresh() -> PerturbationObserver:
        o = PerturbationObserver(aug, ambient_c=AMBIENT_C)
        o.set_state(state)
        return o

    one_ts = fresh().update(z, u)
    honest_obs = fresh()
    pred = honest_obs.propagate(np.zeros((MISSED_PERIODS - 1, 20)))
    assert not pred.valid.any() and np.all(np.isnan(pred.innovation_c))
    # the covariance grew by C_q per missed period (the output and perturbation blocks)
    assert np.trace(honest_obs.covariance) > 2.0 * np.trace(np.asarray(state["P"]))
    honest = honest_obs.update(z, np.zeros(20))
    reinit = PerturbationObserver(aug, ambient_c=AMBIENT_C).initialize(z, np.zeros(20))
    err = {name: np.abs(e.y_rise_k - y)[6:].max() for name, e in
           [("one_ts", one_ts), ("honest", honest), ("reinit", reinit)]}
    assert err["honest"] < 0.05 and err["one_ts"] > 20 * err["honest"] and err["reinit"] > 10 * err["honest"], err
    np.testing.assert_allclose(honest.perturbation, p_true, atol=1.0)
    assert np.abs(one_ts.perturbation - p_true).max() > 100.0


def test_propagation_is_the_open_loop_model_and_the_stationary_gain_returns(aug: AugmentedModel) -> None:
    u = np.full(20, 0.2)
    x = steady_state(aug, u)
    obs = PerturbationObserver(aug, ambient_c=AMBIENT_C, steady_state=True)
    obs.initialize(aug.C_m[CTRL] @ x + AMBIENT_C, u)
    us = duty_sequence(5, 3)
    est = obs.propagate(us)
    xt = x.copy()
    for k in range(5):
        xt = aug.A_m @ xt + aug.B_m @ us[k]
    np.testing.assert_allclose(est.x_m, xt, atol=1e-9)
    assert obs.get_state()["off_stationary"]
    for _ in range(300):
        xt = aug.A_m @ xt + aug.B_m @ u
        obs.update(aug.C_m[CTRL] @ xt + AMBIENT_C, u)
    assert not obs.get_state()["off_stationary"]  # back on the DARE gain once P has converged
    assert obs.propagate(np.zeros((0, 20))).x_m.shape == xt.shape  # zero periods: nothing changes
    with pytest.raises(ValueError, match=r"u_periods must have shape \(n, 20\)"):
        obs.propagate(np.zeros(20))
