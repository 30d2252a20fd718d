"""Solvers of the MPC's quadratic programme: minimise 1/2 x'Px + q'x subject to l <= Ax <= u.

Two solvers share one interface (set up once with the constant P and A, then
``solve(q, l, u)`` each cycle):

- :class:`OsqpQP`, production: OSQP 1.x set up once per model and variant;
  each cycle only ``update(q=, l=, u=)`` (the KKT factorisation is kept), an
  optional warm start, tight tolerances, polishing and a wall-time limit;
- :class:`HildrethQP`, the paper's reference: Hildreth's dual coordinate
  ascent as in Wang (2009), "Model Predictive Control System Design and
  Implementation Using MATLAB", section 2.4: with E = P, F = q and the
  inequalities M x <= gamma, the dual variables are updated one at a time,
  lambda_i = max(0, w_i), w_i = -(K_i + sum_{j != i} H_ij lambda_j) / H_ii with
  H = M E^-1 M' and K = gamma + M E^-1 F, and x = -E^-1 (F + M' lambda).

Bounds of +-inf mean "no constraint" (a row with both infinite is ignored by
Hildreth). ``solve_unconstrained`` gives x = -P^-1 q for tests.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["QPSolution", "OsqpQP", "HildrethQP", "ActiveSetRefiner", "solve_unconstrained", "OSQP_INFINITY"]

#: OSQP treats bounds beyond this magnitude as infinite.
OSQP_INFINITY = 1e30


@dataclass(frozen=True)
class QPSolution:
    """Result of one QP solve.

    Attributes
    ----------
    x : primal solution (or the solver's last iterate when not solved).
    y : dual variables of the rows of A (OSQP sign convention), or None.
    solved : True only when the solver reports an optimal solution at its tolerance.
    status : the solver's status text.
    iterations : ADMM iterations (OSQP) or sweeps over all constraints (Hildreth).
    solve_time_s : wall time of the solve, s.
    objective : 1/2 x'Px + q'x at ``x``.
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64] | None
    solved: bool
    status: str
    iterations: int
    solve_time_s: float
    objective: float


def _as_dense(P: NDArray[np.float64] | sp.spmatrix) -> NDArray[np.float64]:
    return P.toarray() if sp.issparse(P) else np.asarray(P, dtype=np.float64)


def _objective(P: NDArray[np.float64], q: NDArray[np.float64], x: NDArray[np.float64]) -> float:
    return float(0.5 * x @ (P @ x) + q @ x)


def solve_unconstrained(P: NDArray[np.float64] | sp.spmatrix, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """x = -P^-1 q (P positive definite), the unconstrained minimiser."""
    return -scipy.linalg.solve(_as_dense(P), np.asarray(q, dtype=np.float64), assume_a="pos")


class ActiveSetRefiner:
    """Exact finish of an approximate QP solution by a primal-dual active-set iteration.

    First-order methods (OSQP's ADMM, Hildreth's coordinate ascent) converge slowly on
    the MPC's QP: with 20 heaters for 6 sensors most heater splits are seen only by the
    small increment penalty R, so P's condition number reaches ~1e6 and duties from a
    residual-based stop differ by 1e-2 between solvers although the minimiser is
    unique. Given a guess of the active set (from the approximate solution's duals and
    bounds) this solves the equality-constrained KKT system exactly, then drops
    constraints whose multiplier has the wrong sign and adds violated ones
    (Hintermueller-Ito-Kunisch primal-dual active set), until the KKT conditions hold.
    A returned ``solved`` result therefore carries a certificate: primal feasible to
    ``tol``, multipliers of the right sign, stationarity to round-off.

    Parameters
    ----------
    P : (n, n) positive definite Hessian. A : (n_c, n) constraints.
    max_iter : KKT solves allowed before giving up.
    pdas_iter : the first ``pdas_iter`` steps change every offending constraint at once
        (fast when the guess is close); later steps change one at a time (the most
        violated constraint is added, else the most wrong-signed multiplier dropped),
        which does not cycle the way simultaneous changes can.
    tol : feasibility tolerance relative to the bounds' scale.
    time_limit_s : wall-time budget of one refinement, s (it then gives up, uncertified).
    """

    def __init__(self, P: NDArray[np.float64] | sp.spmatrix, A: NDArray[np.float64] | sp.spmatrix, *,
                 max_iter: int = 1000, pdas_iter: int = 12, tol: float = 1e-9,
                 time_limit_s: float = 1.0) -> None:
        self._P = _as_dense(P)
        self._A = sp.csr_matrix(A)
        self._Ad = self._A.toarray()
        self._chol = scipy.linalg.cho_factor(self._P)
        self._PinvAT = scipy.linalg.cho_solve(self._chol, self._Ad.T)
        self.max_iter = max_iter
        self.pdas_iter = pdas_iter
        self.tol = tol
        self.time_limit_s = time_limit_s

    def _kkt(self, q: NDArray[np.float64], W: NDArray[np.int_], b: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x_unc = -scipy.linalg.cho_solve(self._chol, q)
        if W.size == 0:
            return x_unc, np.zeros(0)
        AW = self._Ad[W]
        S = AW @ self._PinvAT[:, W]
        rhs = AW @ x_unc - b
        try:
            y = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S), rhs)
        except np.linalg.LinAlgError:
            y = scipy.linalg.lstsq(S, rhs)[0]  # dependent active rows: minimum-norm multipliers
        return x_unc - self._PinvAT[:, W] @ y, y

    def refine(self, q: NDArray[np.float64], l: NDArray[np.float64], u: NDArray[np.float64],
               x0: NDArray[np.float64], y0: NDArray[np.float64] | None,
               x_feasible: NDArray[np.float64] | None = None,
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], bool, int]:
        """Return (x, y, certified, iterations) starting from the guess (x0, y0) (OSQP signs: y > 0 at u).

        When the primal-dual phase does not certify and a feasible point ``x_feasible`` is
        given, a primal active-set method (Nocedal & Wright, Alg. 16.3) finishes from the
        feasible point nearest the guess on the segment x_feasible -> x0; it keeps
        feasibility and terminates with the exact optimum.
        """
        n_c = self._A.shape[0]
        finite_u, finite_l = u < OSQP_INFINITY, l > -OSQP_INFINITY
        scale = 1.0 + float(np.max(np.abs(np.concatenate([u[finite_u], l[finite_l], [0.0]]))))
        tol = self.tol * scale
        Ax0 = self._A @ x0
        gap = 1e-6 * scale
        y_guess = y0 if y0 is not None else np.zeros(n_c)
        up = finite_u & ((Ax0 >= u - gap) | (y_guess > 0))
        lo = finite_l & ~up & ((Ax0 <= l + gap) | (y_guess < 0))
        equal = finite_u & finite_l & (u - l <= tol)
        up |= equal
        lo &= ~equal
        y_full = np.zeros(n_c)
        x = x0
        for it in range(1, self.max_iter + 1):
            W = np.flatnonzero(up | lo)
            b = np.where(up[W], u[W], l[W])
            x, yW = self._kkt(q, W, b)
            y_full = np.zeros(n_c)
            y_full[W] = yW  # stationarity P x + q + A' y = 0, as OSQP: y > 0 at u, y < 0 at l
            Ax = self._A @ x
            wrong_up = up & (y_full < -tol) & ~equal
            wrong_lo = lo & (y_full > tol)
            viol_up = finite_u & ~up & (Ax > u + tol)
            viol_lo = finite_l & ~lo & (Ax < l - tol)
            feasible = bool(np.all(Ax[finite_u] <= u[finite_u] + tol) and np.all(Ax[finite_l] >= l[finite_l] - tol))
            if feasible and not (wrong_up.any() or wrong_lo.any()):
                return x, y_full, True, it
            if not (wrong_up.any() or wrong_lo.any() or viol_up.any() or viol_lo.any()):
                break  # inconsistent working set (dependent rows, least-squares multipliers): give up
            if it >= self.pdas_iter:
                break
            up = (up & ~wrong_up) | viol_up
            lo = (lo & ~wrong_lo) | viol_lo
        if x_feasible is not None:
            return self._primal(q, l, u, x0, x_feasible, tol)
        return x, y_full, False, self.max_iter


    def _primal(self, q: NDArray[np.float64], l: NDArray[np.float64], u: NDArray[np.float64],
                x_guess: NDArray[np.float64], x_feas: NDArray[np.float64], tol: float
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], bool, int]:
        n_c = self._A.shape[0]
        deadline = time.perf_counter() + self.time_limit_s
        finite_u, finite_l = u < OSQP_INFINITY, l > -OSQP_INFINITY
        x = self._along(x_feas, x_guess - x_feas, l, u, finite_u, finite_l)[0]
        Ax = self._A @ x
        up = finite_u & (Ax >= u - tol)
        lo = finite_l & ~up & (Ax <= l + tol)
        y_full = np.zeros(n_c)
        for it in range(1, self.max_iter + 1):
            if time.perf_counter() > deadline:
                return x, y_full, False, it
            W = np.flatnonzero(up | lo)
            x_star, yW = self._kkt(q, W, self._A[W] @ x if W.size else np.zeros(0))
            p = x_star - x
            if np.max(np.abs(p)) <= tol:
                y_full = np.zeros(n_c)
                y_full[W] = yW
                wrong = np.where(up, -y_full, 0.0) + np.where(lo, y_full, 0.0)
                bad = np.flatnonzero(wrong > tol)
                if bad.size == 0:
                    return x_star, y_full, True, it
                k = int(bad[0])  # lowest index (Bland's rule) against cycling on degenerate sets
                up[k] = lo[k] = False
                continue
            x, block, at_upper = self._along(x, p, l, u, finite_u & ~up & ~lo, finite_l & ~up & ~lo)
            if block >= 0:
                (up if at_upper else lo)[block] = True
        return x, y_full, False, self.max_iter

    def _along(self, x: NDArray[np.float64], p: NDArray[np.float64], l: NDArray[np.float64],
               u: NDArray[np.float64], check_u: NDArray[np.bool_], check_l: NDArray[np.bool_]
               ) -> tuple[NDArray[np.float64], int, bool]:
        """Largest step alpha in [0, 1] along p keeping the checked rows feasible (ratio test)."""
        Ax, Ap = self._A @ x, self._A @ p
        alpha, block, at_upper = 1.0, -1, False
        with np.errstate(divide="ignore", invalid="ignore"):
            ru = np.where(check_u & (Ap > 0), (u - Ax) / Ap, np.inf)
            rl = np.where(check_l & (Ap < 0), (l - Ax) / Ap, np.inf)
        ku, kl = int(np.argmin(ru)), int(np.argmin(rl))
        if ru[ku] < alpha:
            alpha, block, at_upper = max(float(ru[ku]), 0.0), ku, True
        if rl[kl] < alpha:
            alpha, block, at_upper = max(float(rl[kl]), 0.0), kl, False
        return x + alpha * p, block, at_upper


class OsqpQP:
    """OSQP set up once for constant P and A; each solve updates q, l, u only.

    Parameters
    ----------
    P : (n, n) positive definite Hessian (dense or sparse; only its upper triangle is used).
    A : (n_c, n) constraint matrix (dense or sparse).
    eps_abs, eps_rel : OSQP tolerances (the default 1e-3 is too loose to compare with Hildreth).
    time_limit_s : wall-time limit per solve, s.
    max_iter : ADMM iteration limit.
    polishing : refine the solution on the detected active set.
    warm_starting : let OSQP start from a given (or its previous) iterate; when False,
        every solve is a cold start from zero.
    skip_if_unconstrained : return the unconstrained minimiser -P^-1 q (exact, no OSQP call)
        when it satisfies every constraint. Besides saving the solve, this avoids OSQP 1.x
        printing "Polishing not needed" to stdout on every solve with an empty active set
        (osqp/osqp#785).
    refine : finish a solved result exactly with :class:`ActiveSetRefiner` (the ADMM
        iterate then only has to identify the active set; see that class for why).
    kkt_tol : a "solved" result is re-checked: the primal violation and the dual residual
        ||Px + q + A'y||_inf must be below ``kkt_tol`` times the problem scale, otherwise it
        is reported as not solved (guards against a bad polish, osqp/osqp#790).

    Notes
    -----
    The OSQP set-up (scaling, factorisation) happens once, at the first solve, with that
    cycle's q, l, u; later cycles only ``update`` them. The finiteness pattern of l and u
    must stay the same from cycle to cycle (it does in the MPC).
    ``solve`` returns ``solved=True`` only for ``OSQP_SOLVED`` (never for
    ``OSQP_SOLVED_INACCURATE``, a time or iteration limit) and a passing KKT check.
    """

    def __init__(
        self,
        P: NDArray[np.float64] | sp.spmatrix,
        A: NDArray[np.float64] | sp.spmatrix,
        *,
        eps_abs: float = 1e-7,
        eps_rel: float = 1e-7,
        time_limit_s: float = 1.0,
        max_iter: int = 20000,
        polishing: bool = True,
        warm_starting: bool = True,
        skip_if_unconstrained: bool = True,
        kkt_tol: float = 1e-5,
        refine: bool = True,
    ) -> None:
        self._P_dense = _as_dense(P)
        self._refiner = ActiveSetRefiner(self._P_dense, A, time_limit_s=time_limit_s) if refine else None
        self._chol = scipy.linalg.cho_factor(self._P_dense)
        self.skip_if_unconstrained = skip_if_unconstrained
        self.kkt_tol = kkt_tol
        self.n = self._P_dense.shape[0]
        self._A = sp.csc_matrix(A)
        self.n_c = self._A.shape[0]
        if self._A.shape[1] != self.n:
            raise ValueError(f"A has {self._A.shape[1]} columns, P has {self.n}")
        self.warm_starting = warm_starting
        self._settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, time_limit=time_limit_s, max_iter=max_iter,
                              polishing=polishing, warm_starting=warm_starting, verbose=False)
        self._P_upper = sp.triu(sp.csc_matrix(self._P_dense), format="csc")
        self._solver: osqp.OSQP | None = None  # set up on the first solve, with real q, l, u

    def solve(
        self,
        q: NDArray[np.float64],
        l: NDArray[np.float64],
        u: NDArray[np.float64],
        *,
        x0: NDArray[np.float64] | None = None,
        y0: NDArray[np.float64] | None = None,
        x_feasible: NDArray[np.float64] | None = None,
    ) -> QPSolution:
        """Update q, l, u, optionally warm start from (x0, y0), solve; never raises on failure.

        ``x_feasible``, a point known to satisfy the constraints, lets the exact refinement
        fall back to its primal active-set phase.
        """
        t0 = time.perf_counter()
        q = np.asarray(q, dtype=np.float64)
        if self.skip_if_unconstrained:
            x_unc = -scipy.linalg.cho_solve(self._chol, q)
            Ax = self._A @ x_unc
            if np.all(Ax <= u) and np.all(Ax >= l):
                return QPSolution(x=x_unc, y=np.zeros(self.n_c), solved=True,
                                  status="solved (unconstrained optimum feasible)", iterations=0,
                                  solve_time_s=time.perf_counter() - t0,
                                  objective=_objective(self._P_dense, q, x_unc))
        l_c = np.clip(l, -OSQP_INFINITY, OSQP_INFINITY)
        u_c = np.clip(u, -OSQP_INFINITY, OSQP_INFINITY)
        if self._solver is None:
            # OSQP classifies rows (loose / inequality / equality) and scales the problem at
            # setup; set up with placeholder infinite bounds and updated later, it can stall
            # at a non-optimal point, so the first real cycle does the setup.
            self._solver = osqp.OSQP()
            self._solver.setup(self._P_upper, q, self._A, l_c, u_c, **self._settings)
        else:
            self._solver.update(q=q, l=l_c, u=u_c)
        if self.warm_starting and x0 is not None:
            if y0 is not None:
                self._solver.warm_start(x=x0, y=y0)
            else:
                self._solver.warm_start(x=x0)
        res = self._solver.solve(raise_error=False)
        elapsed = time.perf_counter() - t0
        solved = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        x = np.asarray(res.x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            solved = False
            x = np.zeros(self.n)
        y = np.asarray(res.y, dtype=np.float64) if res.y is not None else None
        status = str(res.info.status)
        if solved and self._refiner is not None:
            xr, yr, certified, n_ref = self._refiner.refine(q, l_c, u_c, x, y, x_feasible)
            if certified:
                x, y = xr, yr
                status = f"{status}, refined exactly ({n_ref} active-set steps)"
            else:
                status = f"{status}, active-set refinement did not certify; ADMM solution kept"
        if solved:
            ok, detail = self._kkt_ok(x, y, q, l, u)
            if not ok:
                solved, status = False, f"{status} but KKT check failed ({detail})"
        return QPSolution(
            x=x, y=y, solved=bool(solved), status=status, iterations=int(res.info.iter),
            solve_time_s=elapsed, objective=_objective(self._P_dense, q, x),
        )


    def _kkt_ok(self, x: NDArray[np.float64], y: NDArray[np.float64] | None, q: NDArray[np.float64],
                l: NDArray[np.float64], u: NDArray[np.float64]) -> tuple[bool, str]:
        Ax = self._A @ x
        finite_u, finite_l = np.abs(u) < OSQP_INFINITY, np.abs(l) < OSQP_INFINITY
        scale = 1.0 + max(float(np.max(np.abs(u[finite_u]), initial=0.0)),
                          float(np.max(np.abs(l[finite_l]), initial=0.0)), float(np.max(np.abs(Ax))))
        viol = max(float(np.max((Ax - u)[finite_u], initial=0.0)), float(np.max((l - Ax)[finite_l], initial=0.0)))
        if viol > self.kkt_tol * scale:
            return False, f"primal violation {viol:.2e}"
        if y is not None:
            grad = self._P_dense @ x + q
            dual = float(np.max(np.abs(grad + self._A.T @ y)))
            gscale = 1.0 + float(np.max(np.abs(q)))
            if dual > self.kkt_tol * gscale:
                return False, f"dual residual {dual:.2e}"
        return True, ""


class HildrethQP:
    """Hildreth's quadratic programming procedure (Wang 2009, sec. 2.4), the reference solver.

    Parameters
    ----------
    P : (n, n) positive definite Hessian E.
    A : (n_c, n) constraint matrix; each finite upper bound gives a row a_i x <= u_i and each
        finite lower bound a row -a_i x <= -l_i of M.
    max_sweeps : limit on full passes over the dual variables.
    tol : convergence tolerance on the largest dual change of a sweep (relative to
        max(1, max lambda)) and on the largest primal constraint violation.
    refine : after the sweeps (converged or not), finish exactly with
        :class:`ActiveSetRefiner` from Hildreth's multipliers; ``solved`` then means
        "KKT certified". False keeps the pure method (the independent reference in tests).

    Notes
    -----
    The dual Hessian H = M E^-1 M' is never formed whole: its diagonal is computed
    once and a column is computed (and cached) the first time its dual variable
    becomes non-zero, so the work per sweep is one scalar test per inequality
    plus one vector update per change of an active one.
    """

    def __init__(
        self,
        P: NDArray[np.float64] | sp.spmatrix,
        A: NDArray[np.float64] | sp.spmatrix,
        *,
        max_sweeps: int = 20000,
        tol: float = 1e-11,
        refine: bool = False,
    ) -> None:
        self._P = _as_dense(P)
        self._refiner = ActiveSetRefiner(self._P, A) if refine else None
        self.n = self._P.shape[0]
        self._A = sp.csr_matrix(A)
        self.n_c = self._A.shape[0]
        if self._A.shape[1] != self.n:
            raise ValueError(f"A has {self._A.shape[1]} columns, P has {self.n}")
        self.max_sweeps = max_sweeps
        self.tol = tol
        self._chol = scipy.linalg.cho_factor(self._P)
        self._AEinvT = scipy.linalg.cho_solve(self._chol, self._A.T.toarray())  # E^-1 A', (n, n_c)
        self._diag = np.asarray(self._A.multiply(self._AEinvT.T).sum(axis=1)).reshape(-1)  # diag(A E^-1 A')
        self._columns: dict[int, NDArray[np.float64]] = {}

    def _column(self, row: int) -> NDArray[np.float64]:
        col = self._columns.get(row)
        if col is None:
            col = self._A @ self._AEinvT[:, row]
            self._columns[row] = col
        return col

    def solve(self, q: NDArray[np.float64], l: NDArray[np.float64], u: NDArray[np.float64], *,
              x_feasible: NDArray[np.float64] | None = None) -> QPSolution:
        """Solve with the given q, l, u (cold start, lambda = 0, as in Wang 2009).

        ``x_feasible`` is passed to the exact refinement (see :class:`ActiveSetRefiner`).
        """
        t0 = time.perf_counter()
        q = np.asarray(q, dtype=np.float64)
        l = np.asarray(l, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        x_unc = -scipy.linalg.cho_solve(self._chol, q)
        Ax = self._A @ x_unc
        up = np.flatnonzero(np.isfinite(u) & (u < OSQP_INFINITY))
        lo = np.flatnonzero(np.isfinite(l) & (l > -OSQP_INFINITY))
        rows = np.concatenate([up, lo])
        sign = np.concatenate([np.ones(up.size), -np.ones(lo.size)])
        gamma = np.concatenate([u[up], -l[lo]])
        # K = gamma + M E^-1 F = gamma - M x_unc; g = K + H lambda, maintained incrementally.
        g = gamma - sign * Ax[rows]
        scale = 1.0 + float(np.max(np.abs(gamma))) if gamma.size else 1.0
        if gamma.size == 0 or np.all(g >= -self.tol * scale):
            return QPSolution(x=x_unc, y=None, solved=True, status="solved (unconstrained optimum feasible)",
                              iterations=0, solve_time_s=time.perf_counter() - t0,
                              objective=_objective(self._P, q, x_unc))
        hd = self._diag[rows]
        lam = np.zeros(rows.size)
        active: set[int] = set()
        solved = False
        sweeps = 0
        x = x_unc
        rows_l = rows.tolist()
        sign_l = sign.tolist()
        hd_l = hd.tolist()
        for sweeps in range(1, self.max_sweeps + 1):
            max_change = 0.0
            for i in range(rows.size):
                li = lam[i]
                gi = g[i]
                if li == 0.0 and gi >= 0.0:
                    continue  # w_i = -g_i/H_ii <= 0 keeps lambda_i at 0
                new = li - gi / hd_l[i]
                if new < 0.0:
                    new = 0.0
                delta = new - li
                if delta != 0.0:
                    lam[i] = new
                    s = sign_l[i]
                    g += (delta * s) * (sign * self._column(rows_l[i])[rows])
                    active.add(i)
                    if abs(delta) > max_change:
                        max_change = abs(delta)
            if max_change <= self.tol * max(1.0, float(lam.max())):
                idx = np.fromiter(active, dtype=int)
                x = x_unc - self._AEinvT[:, rows[idx]] @ (sign[idx] * lam[idx])
                Axs = self._A @ x
                viol = max(float(np.max(Axs[up] - u[up], initial=0.0)), float(np.max(l[lo] - Axs[lo], initial=0.0)))
                if viol <= self.tol * scale * 10:
                    solved = True
                    break
        if not solved:
            idx = np.fromiter(active, dtype=int)
            x = x_unc - self._AEinvT[:, rows[idx]] @ (sign[idx] * lam[idx]) if idx.size else x_unc
        y = np.zeros(self.n_c)
        np.add.at(y, rows, sign * lam)
        status = "solved" if solved else "max sweeps reached"
        if self._refiner is not None:
            l_c = np.clip(l, -OSQP_INFINITY, OSQP_INFINITY)
            u_c = np.clip(u, -OSQP_INFINITY, OSQP_INFINITY)
            xr, yr, certified, n_ref = self._refiner.refine(q, l_c, u_c, x, y, x_feasible)
            if certified:
                x, y, solved = xr, yr, True
                status = f"{status}, refined exactly ({n_ref} active-set steps)"
            elif not solved:
                status = f"{status}; active-set refinement did not certify"
        return QPSolution(
            x=x, y=y, solved=solved, status=status,
            iterations=sweeps, solve_time_s=time.perf_counter() - t0, objective=_objective(self._P, q, x),
        )
