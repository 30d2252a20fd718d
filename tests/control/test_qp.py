"""QP solvers: OSQP (+ exact refinement) against the pure Hildreth method and the closed form."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from rtmd.control.qp import ActiveSetRefiner, HildrethQP, OsqpQP, solve_unconstrained


def _instance(seed: int, n: int, n_rows: int, push: float):
    """A random strictly convex QP with box rows plus general rows, feasible by construction."""
    rng = np.random.default_rng(seed)
    Qm = np.linalg.qr(rng.normal(size=(n, n)))[0]
    P = Qm @ np.diag(rng.uniform(0.5, 5.0, n)) @ Qm.T
    G = rng.normal(size=(n_rows, n))
    A = np.vstack([np.eye(n), G])
    x_feas = rng.uniform(0.2, 0.8, n)
    l = np.concatenate([np.zeros(n), G @ x_feas - rng.uniform(0.05, 1.0, n_rows)])
    u = np.concatenate([np.ones(n), G @ x_feas + rng.uniform(0.05, 1.0, n_rows)])
    x_target = rng.normal(scale=push, size=n)  # far outside the box: many active constraints
    q = -P @ x_target
    return P, q, A, l, u


def _kkt_residuals(P, q, A, l, u, x, y):
    Ax = A @ x
    primal = max(np.max(Ax - u, initial=0), np.max(l - Ax, initial=0))
    dual = np.max(np.abs(P @ x + q + A.T @ y))
    # complementarity: y > 0 only at the upper bound, y < 0 only at the lower bound
    comp = max(np.max(np.where(y > 0, y * (u - Ax), 0), initial=0),
               np.max(np.where(y < 0, -y * (Ax - l), 0), initial=0))
    return primal, dual, comp


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 10), n_rows=st.integers(0, 8),
       push=st.sampled_from([0.5, 3.0, 30.0]))
def test_osqp_and_hildreth_agree(seed: int, n: int, n_rows: int, push: float) -> None:
    """Where Hildreth converges both give the optimum; where it does not (many more rows than
    variables: its dual is rank-deficient and coordinate ascent crawls, e.g. seed 4553, n 4, 8 rows),
    OSQP's answer must still satisfy the KKT conditions on its own."""
    P, q, A, l, u = _instance(seed, n, n_rows, push)
    s_osqp = OsqpQP(P, A, eps_abs=1e-7, eps_rel=1e-7).solve(q, l, u)
    s_hild = HildrethQP(P, A, max_sweeps=200000, tol=1e-13, refine=False).solve(q, l, u)
    assert s_osqp.solved
    if s_hild.solved:
        np.testing.assert_allclose(s_osqp.x, s_hild.x, atol=1e-4)
        assert abs(s_osqp.objective - s_hild.objective) <= 1e-6 * max(1.0, abs(s_hild.objective))
    else:
        assert A.shape[0] > 2 * n  # the only instances Hildreth was seen not to finish
        primal, dual, comp = _kkt_residuals(P, q, A, l, u, s_osqp.x, s_osqp.y)
        scale = 1 + np.abs(q).max()
        assert primal < 1e-6 and dual < 1e-6 * scale and comp < 1e-6 * scale


def test_osqp_answers_where_hildreth_crawls() -> None:
    """The instance hypothesis found (seed 4553, n 4, 8 general rows, push 30): OSQP certifies it."""
    P, q, A, l, u = _instance(4553, 4, 8, 30.0)
    s_osqp = OsqpQP(P, A, eps_abs=1e-7, eps_rel=1e-7).solve(q, l, u)
    primal, dual, comp = _kkt_residuals(P, q, A, l, u, s_osqp.x, s_osqp.y)
    assert s_osqp.solved and primal < 1e-6 and dual < 1e-6 * (1 + np.abs(q).max()) and comp < 1e-5


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 12), n_rows=st.integers(0, 8))
def test_refiner_certificate_holds(seed: int, n: int, n_rows: int) -> None:
    P, q, A, l, u = _instance(seed, n, n_rows, 30.0)
    x0 = np.clip(solve_unconstrained(P, q), 0, 1)
    x, y, ok, _ = ActiveSetRefiner(P, A).refine(q, l, u, x0, None)
    if ok:
        primal, dual, comp = _kkt_residuals(P, q, A, l, u, x, y)
        scale = 1 + np.abs(q).max()
        assert primal < 1e-8 and dual < 1e-9 * scale and comp < 1e-8 * scale


def test_many_active_constraints_counted() -> None:
    P, q, A, l, u = _instance(7, 10, 6, 30.0)
    sol = OsqpQP(P, A).solve(q, l, u)
    Ax = A @ sol.x
    active = np.sum((np.abs(Ax - u) < 1e-7) | (np.abs(Ax - l) < 1e-7))
    assert sol.solved and active >= 5


def test_unconstrained_optimum_when_bounds_are_loose() -> None:
    rng = np.random.default_rng(3)
    n = 6
    M = rng.normal(size=(n, n))
    P = M @ M.T + np.eye(n)
    q = rng.normal(size=n)
    A = sp.identity(n, format="csc")
    l, u = np.full(n, -1e3), np.full(n, 1e3)
    x_closed = np.linalg.solve(P, -q)
    for sol in (OsqpQP(P, A, skip_if_unconstrained=False).solve(q, l, u), HildrethQP(P, A).solve(q, l, u)):
        assert sol.solved
        np.testing.assert_allclose(sol.x, x_closed, rtol=1e-6, atol=1e-8)


def test_osqp_failure_is_reported_not_solved() -> None:
    P, q, A, l, u = _instance(11, 8, 4, 30.0)
    sol = OsqpQP(P, A, max_iter=1, skip_if_unconstrained=False).solve(q, l, u)
    assert not sol.solved and "maximum iterations" in sol.status


def test_working_set_downdate_matches_direct_factor() -> None:
    """Adding and dropping rows keeps R'R equal to S = H[W, W] (signed) formed directly, small and large blocks."""
    from rtmd.control.qp import DOWNDATE_REFACTOR_MAX, _WorkingSet

    rng = np.random.default_rng(4)
    n, n_c = 90, 120
    M = rng.normal(size=(n_c, n))
    H = M @ M.T / n  # a dual Hessian of full rank n (rows beyond n would be dependent)
    cap = n + 1
    Rbuf, HWbuf = np.zeros((cap, cap), order="F"), np.zeros((n_c, cap), order="F")
    rows0 = np.arange(70)
    sign0 = rng.choice([-1.0, 1.0], size=rows0.size)
    S0 = H[np.ix_(rows0, rows0)] * np.outer(sign0, sign0)
    ws = _WorkingSet(Rbuf, HWbuf, rows0, sign0, np.linalg.cholesky(S0).T, H)
    trailing = []
    for k in (0, 3, 40, -1, 10):  # -1: the last row
        k = ws.n - 1 if k < 0 else k
        trailing.append(ws.n - k)
        ws.drop(k)
    assert max(trailing) > DOWNDATE_REFACTOR_MAX >= min(t for t in trailing if t > 1)  # both downdate paths
    for p in (80, 85):  # add rows through the direction/add path
        w, _ = ws.direction(p, -1.0)
        ws.add(p, -1.0, w, float(H[p, p] - w @ w), 0.0)
    rows, sign = ws.rows[:ws.n], ws.sign[:ws.n]
    S = H[np.ix_(rows, rows)] * np.outer(sign, sign)
    R = Rbuf[:ws.n, :ws.n]
    np.testing.assert_allclose(np.triu(R).T @ np.triu(R), S, atol=1e-10 * np.abs(S).max())
    np.testing.assert_allclose(HWbuf[:, :ws.n], H[:, rows] * sign, rtol=0, atol=0)
    b = rng.normal(size=ws.n)
    np.testing.assert_allclose(S @ ws.solve(b), b, atol=1e-9)
