"""Prediction matrices (Eqs. MPC_ss_ext, MPC_eq, MPC_optimalU) against direct simulation of the ROM."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.control.prediction import (
    extended_model,
    extended_state,
    prediction_matrices,
    unconstrained_increments,
)
from rtmd.model.statespace import AugmentedModel

NP = 6


def _simulate(model: AugmentedModel, x_prev, u_prev, dU: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll the augmented ROM forward; return (X_e at t, stacked Y_{t+1..t+Np})."""
    x = model.A_m @ x_prev + model.B_m @ u_prev
    x_e = extended_state(model, x, x - x_prev)
    u = u_prev.copy()
    ys = []
    for k in range(dU.shape[0]):
        u = u + dU[k]
        x = model.A_m @ x + model.B_m @ u
        ys.append(model.C_m @ x)
    return x_e, np.concatenate(ys)


def test_F_G_reproduce_simulation(rom: AugmentedModel, rng: np.random.Generator) -> None:
    pred = prediction_matrices(extended_model(rom), NP)
    x_prev = rng.normal(size=rom.n_states) * 10
    u_prev = rng.uniform(0, 1, rom.n_inputs)
    dU = rng.normal(scale=0.1, size=(NP, rom.n_inputs))
    x_e, y_sim = _simulate(rom, x_prev, u_prev, dU)
    y_pred = pred.F @ x_e + pred.G @ dU.ravel()
    np.testing.assert_allclose(y_pred, y_sim, rtol=1e-10, atol=1e-9)


def test_blocked_moves_hold_after_nc(rom: AugmentedModel, rng: np.random.Generator) -> None:
    nc = 2
    pred = prediction_matrices(extended_model(rom), NP)
    x_prev = rng.normal(size=rom.n_states)
    u_prev = rng.uniform(0, 1, rom.n_inputs)
    dU = np.zeros((NP, rom.n_inputs))
    dU[:nc] = rng.normal(scale=0.1, size=(nc, rom.n_inputs))
    x_e, y_sim = _simulate(rom, x_prev, u_prev, dU)
    y_pred = pred.F @ x_e + pred.G_blocked(nc) @ dU[:nc].ravel()
    np.testing.assert_allclose(y_pred, y_sim, rtol=1e-10, atol=1e-9)


def test_first_markov_block_is_CB(rom: AugmentedModel) -> None:
    ext = extended_model(rom)
    pred = prediction_matrices(ext, NP)
    n_y, m = rom.n_outputs, rom.n_inputs
    np.testing.assert_allclose(pred.G[:n_y, :m], rom.C_m @ rom.B_m)
    assert np.all(pred.G[:n_y, m:] == 0)
    assert ext.A_e.shape == (rom.n_states + n_y, rom.n_states + n_y)


def test_closed_form_is_stationary_point(rom: AugmentedModel, rng: np.random.Generator) -> None:
    pred = prediction_matrices(extended_model(rom), NP)
    x_e = rng.normal(size=pred.F.shape[1])
    ref = rng.normal(size=pred.F.shape[0]) * 5
    qd = rng.uniform(0.5, 2.0, pred.F.shape[0])
    r = 0.01
    du = unconstrained_increments(pred.F, pred.G, x_e, ref, qd, r)
    # gradient of J = (ref - F x - G du)' Q (...) + r du'du vanishes
    grad = -2 * pred.G.T @ (qd * (ref - pred.F @ x_e - pred.G @ du)) + 2 * r * du
    assert np.max(np.abs(grad)) < 1e-8 * max(1.0, np.max(np.abs(pred.G.T @ (qd * ref))))


def test_bad_state_rejected(rom: AugmentedModel) -> None:
    x = np.zeros(rom.n_states)
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="x_m contains NaN"):
        extended_state(rom, bad, x)
    with pytest.raises(ValueError, match="dx_m has"):
        extended_state(rom, x, x[:-1])
