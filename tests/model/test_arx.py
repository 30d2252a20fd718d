"""ARX least squares (Eq. ARX_eq), its state-space form (Eq. ROM_ss_eq) and the physical checks."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.model.arx import (
    ArxModel,
    ModelRefusedError,
    arx_state_matrices,
    check_physical,
    fit_arx,
    static_gain,
)

N_Y, N_U = 3, 2
OUT = [f"T{i + 1}" for i in range(N_Y)]
INP = [f"U{i + 1}" for i in range(N_U)]


def known_model(r: int = 2, s: int = 1) -> ArxModel:
    """A stable, positive-gain ARX system (diagonally dominant, poles well inside the unit circle)."""
    rng = np.random.default_rng(7)
    a = np.stack([0.5 / (i + 1) * np.eye(N_Y) + 0.05 * rng.standard_normal((N_Y, N_Y)) for i in range(r)])
    b = np.stack([0.3 * rng.uniform(0.2, 1.0, (N_Y, N_U)) for _ in range(s + 1)])
    return ArxModel(a=a, b=b)


def simulate_with_equation_noise(m: ArxModel, n: int, sigma: float, seed: int):
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, 1.0, (n, N_U))
    y = np.zeros((n + 1, N_Y))
    e = sigma * rng.standard_normal((n + 1, N_Y))
    for t in range(m.lag, n):
        y[t + 1] = sum(m.a[i] @ y[t - i] for i in range(m.r)) + sum(m.b[i] @ u[t - i] for i in range(m.s + 1)) \
            + e[t + 1]
    return y, u


def test_recovers_known_system_exactly_from_noiseless_data() -> None:
    true = known_model()
    y, u = simulate_with_equation_noise(true, 400, 0.0, seed=1)
    fit = fit_arx([(y, u)], true.r, true.s, ridge=0.0)
    np.testing.assert_allclose(fit.a, true.a, atol=1e-9)
    np.testing.assert_allclose(fit.b, true.b, atol=1e-9)


def test_recovers_known_system_within_standard_errors_from_noisy_data() -> None:
    true = known_model()
    sigma = 0.02
    y, u = simulate_with_equation_noise(true, 4000, sigma, seed=2)
    fit = fit_arx([(y, u)], true.r, true.s, ridge=0.0)
    # standard error of each LS coefficient: sigma * sqrt(diag((Phi^T Phi)^-1)), from the regressors
    L = true.lag
    t = np.arange(L, u.shape[0])
    phi = np.hstack([y[t - i] for i in range(true.r)] + [u[t - i] for i in range(true.s + 1)])
    se = sigma * np.sqrt(np.diag(np.linalg.inv(phi.T @ phi)))
    err = np.abs(fit.theta - true.theta)
    assert np.all(err < 5.0 * se[:, None]), f"worst error {np.max(err / se[:, None]):.1f} standard errors"
    assert np.max(err) > 0  # the noise did change the estimate


def test_experiments_are_not_chained_across_boundaries() -> None:
    true = known_model()
    y1, u1 = simulate_with_equation_noise(true, 200, 0.0, seed=3)
    y2, u2 = simulate_with_equation_noise(true, 200, 0.0, seed=4)
    # the second run restarts at rest: regressions spanning the two would not satisfy the model
    fit = fit_arx([(y1, u1), (y2, u2)], true.r, true.s, ridge=0.0)
    np.testing.assert_allclose(fit.theta, true.theta, atol=1e-9)


@pytest.mark.parametrize("r,s", [(1, 0), (1, 2), (3, 1), (2, 3)])
def test_state_space_reproduces_arx_recursion_step_for_step(r: int, s: int) -> None:
    m = known_model(r, s)
    rng = np.random.default_rng(5)
    n = 30
    u = rng.uniform(0, 1, (n, N_U))
    L = m.lag
    A, B, C = arx_state_matrices(m)
    assert A.shape == (r * N_Y + s * N_U,) * 2
    x = np.zeros(A.shape[0])  # at rest: zero outputs and zero inputs before t = 0
    y_ss = [C @ x]
    for k in range(n):
        x = A @ x + B @ u[k]
        y_ss.append(C @ x)
    y_ss = np.asarray(y_ss)
    # ARX recursion from t=0 with zero history (pre-sample inputs zero)
    y_ref = np.zeros((n + 1, N_Y))
    for t in range(n):
        acc = sum(m.a[i] @ y_ref[t - i] for i in range(r) if t - i >= 0)
        acc = acc + sum(m.b[i] @ u[t - i] for i in range(s + 1) if t - i >= 0)
        y_ref[t + 1] = acc
    np.testing.assert_allclose(y_ss, y_ref, atol=1e-12)
    # and the model's own simulate agrees once its history is the same
    np.testing.assert_allclose(m.simulate(y_ref[:L + 1], u)[L + 1:], y_ref[L + 1:], atol=1e-12)


def test_static_gain_matches_arx_steady_state() -> None:
    m = known_model(2, 2)
    A, B, C = arx_state_matrices(m)
    G = static_gain(A, B, C)
    expected = np.linalg.solve(np.eye(N_Y) - m.a.sum(axis=0), m.b.sum(axis=0))
    np.testing.assert_allclose(G, expected, rtol=1e-10)


def test_physical_model_accepted() -> None:
    info = check_physical(*arx_state_matrices(known_model()), output_ids=OUT, input_ids=INP)
    assert 0 < info["spectral_radius"] < 1
    assert info["min_gain_k"] > 0


def test_unstable_model_refused() -> None:
    m = known_model(1, 1)
    a = m.a.copy()
    a[0] = 1.02 * np.eye(N_Y)
    with pytest.raises(ModelRefusedError, match="unstable, spectral radius of A is 1.02"):
        check_physical(*arx_state_matrices(ArxModel(a=a, b=m.b)), output_ids=OUT, input_ids=INP)


def test_cooling_gain_refused_naming_output_and_heater() -> None:
    m = known_model(1, 0)
    b = m.b.copy()
    b[0, 2, 1] = -0.5  # heater U2 cools T3
    with pytest.raises(ModelRefusedError, match="static gain of T3 to heater U2 is -"):
        check_physical(*arx_state_matrices(ArxModel(a=m.a, b=b)), output_ids=OUT, input_ids=INP)


def test_non_finite_and_unheated_models_refused() -> None:
    m = known_model(1, 0)
    A, B, C = arx_state_matrices(m)
    B_nan = B.copy()
    B_nan[0, 0] = np.nan
    with pytest.raises(ModelRefusedError, match="matrix B has non-finite"):
        check_physical(A, B_nan, C, output_ids=OUT, input_ids=INP)
    B_zero_row = B.copy()
    B_zero_row[1] = 0.0
    A_diag = np.diag(np.diag(A))  # decouple so T2 is heated by nothing
    with pytest.raises(ModelRefusedError, match="output T2 is heated by no heater"):
        check_physical(A_diag, B_zero_row, C, output_ids=OUT, input_ids=INP)


def test_fit_rejects_bad_orders_shapes_and_too_little_data() -> None:
    y, u = simulate_with_equation_noise(known_model(), 50, 0.0, seed=6)
    with pytest.raises(ValueError, match="r >= 1 and s >= 0"):
        fit_arx([(y, u)], 0, 1)
    with pytest.raises(ValueError, match=r"need y \(N\+1, n_y\) and u \(N, n_u\)"):
        fit_arx([(y[:-1], u)], 1, 1)
    with pytest.raises(ValueError, match="regressions for"):
        fit_arx([(y[:6], u[:5])], 2, 1)
    y_bad = y.copy()
    y_bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        fit_arx([(y_bad, u)], 1, 1)
