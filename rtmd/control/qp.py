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
from scipy.linalg.blas import dsyrk as _syrk
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs
from scipy.linalg.lapack import dtrtrs as _trtrs

from rtmd.control.solver_defaults import (
    OSQP_EPS_ABS,
    OSQP_EPS_REL,
    OSQP_MAX_ITER,
    OSQP_POLISHING,
    OSQP_TIME_LIMIT_S,
)

__all__ = ["QPSolution", "OsqpQP", "HildrethQP", "ActiveSetRefiner", "solve_unconstrained", "OSQP_INFINITY"]

#: OSQP treats bounds beyond this magnitude as infinite.
OSQP_INFINITY = 1e30
#: A general row bound is left out of the refiner's working sets when the bound rows keep
#: the row this far (relative to the bounds' scale) inside it: it cannot bind.
ROW_IMPLIED_REL = 1e-12
#: In the dual active-set phase a constraint whose curvature c' P^-1 c left after the
#: working set is below this fraction of its own is linearly dependent on the working set.
DEPENDENT_REL = 1e-10
#: Initial working set of the refinement: rows whose multiplier guess exceeds this fraction
#: of the largest one, or, without a multiplier guess, rows this close (relative to the
#: bounds' scale) to a bound at the primal guess.
GUESS_DUAL_REL = 1e-9
GUESS_GAP_REL = 1e-6
#: Without a previous plan, OsqpQP first tries the exact refinement from the unconstrained
#: optimum clipped to the bounds: COLD_PDAS_STEPS primal-dual active-set steps (each one
#: KKT solve; they find most of a large active set at once), then up to COLD_DUAL_STEPS
#: dual active-set steps (one added or dropped row each), before OSQP. With row removal
#: by downdating (no refactorisation) a dual step costs O(n_w^2 + n_c n_w): 234 steps
#: took ~25 ms on the 5x problem, against ~160 ms for OSQP's set-up and solve.
COLD_PDAS_STEPS = 5
COLD_DUAL_STEPS = 1000
#: Steps of iterative refinement of the final working set's multipliers (with the
#: factor kept up to date through the dual steps) before the certificate is checked.
CERTIFY_REFINEMENTS = 1
#: Dropping a working row re-factorises R's trailing block of this size or smaller directly
#: (two BLAS calls and LAPACK potrf, cheapest for small blocks); larger blocks are
#: re-triangularised by Givens rotations (scipy.linalg.qr_delete, O(m^2)).
DOWNDATE_REFACTOR_MAX = 40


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


def _cholesky_lower(S: NDArray[np.float64]) -> NDArray[np.float64]:
    """Lower Cholesky factor of a symmetric positive definite S (LAPACK potrf, no checks)."""
    L: NDArray[np.float64]
    L, info = _potrf(S, lower=1, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"matrix not positive definite (potrf info {info})")
    return L


def _cho_solve_lower(L: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve (L L') x = b for a lower Cholesky factor L (LAPACK potrs)."""
    x: NDArray[np.float64]
    x, _ = _potrs(L, b, lower=1)
    return x


def _cholesky_upper(S: NDArray[np.float64]) -> NDArray[np.float64]:
    """Upper Cholesky factor R (R'R = S) of a symmetric positive definite S (LAPACK potrf)."""
    R: NDArray[np.float64]
    R, info = _potrf(S, lower=0, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"matrix not positive definite (potrf info {info})")
    return R


def _tri_solve_upper(R: NDArray[np.float64], b: NDArray[np.float64], *, trans: bool) -> NDArray[np.float64]:
    """Solve R x = b (trans False) or R' x = b (trans True) for upper triangular R (LAPACK trtrs).

    R may be the first columns of a larger Fortran-ordered buffer: only its leading
    square block is read (LAPACK's leading dimension), so no copy is made.
    """
    x: NDArray[np.float64]
    x, _ = _trtrs(R, b, lower=0, trans=int(trans))
    return x


def _as_dense(P: NDArray[np.float64] | sp.spmatrix) -> NDArray[np.float64]:
    if isinstance(P, np.ndarray):
        return np.asarray(P, dtype=np.float64)
    dense: NDArray[np.float64] = P.toarray() if sp.issparse(P) else np.asarray(P, dtype=np.float64)
    return dense


def _objective(P: NDArray[np.float64], q: NDArray[np.float64], x: NDArray[np.float64]) -> float:
    return float(0.5 * x @ (P @ x) + q @ x)


def solve_unconstrained(P: NDArray[np.float64] | sp.spmatrix, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """x = -P^-1 q (P positive definite), the unconstrained minimiser."""
    x: NDArray[np.float64] = -scipy.linalg.solve(_as_dense(P), np.asarray(q, dtype=np.float64), assume_a="pos")
    return x


class ActiveSetRefiner:
    """Exact finish of an approximate QP solution: primal-dual active set, then a dual active-set method.

    First-order methods (OSQP's ADMM, Hildreth's coordinate ascent) converge slowly on
    the MPC's QP: with 20 heaters for 6 sensors most heater splits are seen only by the
    small increment penalty R, so P's condition number reaches ~1e6 and duties from a
    residual-based stop differ by 1e-2 between solvers although the minimiser is
    unique. This class finds the exact minimiser and returns it with a certificate:
    primal feasible to ``tol``, multipliers of the right sign (to ``tol``), stationarity
    to round-off.

    1. From a guess of the active set (the approximate solution's duals and bounds) a
       Hintermueller-Ito-Kunisch primal-dual active-set iteration solves the
       equality-constrained KKT system, then drops constraints whose multiplier has the
       wrong sign and adds violated ones, for at most ``pdas_iter`` steps (fast when the
       guess is close).
    2. If that does not certify (or is skipped), the dual active-set method of Goldfarb & Idnani (1983)
       finishes: it starts from a dual-feasible subset of the last working set (or the
       unconstrained minimiser), adds the most violated constraint each step and drops a
       constraint when its multiplier would turn negative. It terminates for any strictly
       convex QP, also when active rows are linearly dependent (a pure dual step then
       exchanges them). The dual-feasible start drops the most negative multiplier one at
       a time: dropping all negative ones at once cascades to a much smaller set.

    The KKT systems are solved in range space on the working set W with quantities
    computed once: P^-1 A' and the dual Hessian H = A P^-1 A', so S_W = H[W, W] is a
    sub-matrix. Phase 2 factorises S_W once, at its start; after that an added row extends
    the upper Cholesky factor R (R'R = S_W) by one column and a dropped row k only
    re-triangularises R's trailing block (see :class:`_WorkingSet`), so no dual step
    refactorises S_W. A step costs two triangular solves of size |W| and one product
    with the |W| working columns of H. The final working set's KKT system is solved with
    that factor plus one step of iterative refinement on the actual residual, and the
    certificate is checked on the result. Rows that are implied by the single-variable (bound) rows
    of A, such as the MPC's power rows when the box already keeps the power under the
    limit, are left out of the working sets: they cannot change the minimiser, and as
    dependent rows they would make the working set degenerate.

    Parameters
    ----------
    P : (n, n) positive definite Hessian. A : (n_c, n) constraints.
    max_iter : active-set steps allowed in phase 2 before giving up.
    pdas_iter : steps of phase 1. The default 0 goes straight to phase 2, which was faster
        from the MPC's warm guesses: simultaneous changes of phase 1 often wander away from
        a guess that is a few constraints off (``benchmarks/bench_mpc.py``).
    tol : feasibility and multiplier-sign tolerance relative to the bounds' scale.
    time_limit_s : wall-time budget of one refinement, s (it then gives up, uncertified).
    """

    def __init__(self, P: NDArray[np.float64] | sp.spmatrix, A: NDArray[np.float64] | sp.spmatrix, *,
                 max_iter: int = 1000, pdas_iter: int = 0, tol: float = 1e-9,
                 time_limit_s: float = 1.0) -> None:
        self._P = _as_dense(P)
        self._A = sp.csr_matrix(A)
        self._Ad = self._A.toarray()
        self._L_P = _cholesky_lower(self._P)
        self._PinvAT = _cho_solve_lower(self._L_P, self._Ad.T)  # (n, n_c)
        H = self._Ad @ self._PinvAT
        self._H = 0.5 * (H + H.T)  # dual Hessian A P^-1 A'
        nnz = np.diff(self._A.indptr)
        self._bound_rows = np.flatnonzero(nnz == 1)
        self._bound_var = self._A.indices[self._A.indptr[self._bound_rows]]
        self._bound_coef = self._A.data[self._A.indptr[self._bound_rows]]
        self._general_rows = np.flatnonzero(nnz > 1)
        self._one_bound_row = bool(np.unique(self._bound_var).size == self._bound_var.size)
        # the MPC's case: one row per variable, coefficient 1, in variable order (x_i's bounds are l_i, u_i)
        self._plain_box = bool(self._bound_var.size == self._A.shape[1]
                               and np.array_equal(self._bound_var, np.arange(self._A.shape[1]))
                               and np.all(self._bound_coef == 1.0))
        Ag = self._Ad[self._general_rows]
        self._Ag_pos, self._Ag_neg = np.maximum(Ag, 0.0), np.minimum(Ag, 0.0)
        n_c, n = self._Ad.shape
        self._n_c = n_c
        # Buffers of the dual phase's working set (independent rows: at most n of them):
        # its Cholesky factor and its columns of H
        cap = min(n_c, n) + 1
        self._Rbuf = np.zeros((cap, cap), order="F")
        self._HWbuf = np.zeros((n_c, cap), order="F")
        self.max_iter = max_iter
        self.pdas_iter = pdas_iter
        self.tol = tol
        self.time_limit_s = time_limit_s

    # ---- helpers ------------------------------------------------------------
    def _implied(self, l: NDArray[np.float64], u: NDArray[np.float64], tol: float
                 ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Masks of upper / lower row bounds that the bound rows already imply (never binding)."""
        n_c = self._n_c
        red_u, red_l = np.zeros(n_c, bool), np.zeros(n_c, bool)
        if self._general_rows.size == 0:
            return red_u, red_l
        xl, xu = self.variable_bounds(l, u)
        g = self._general_rows
        if np.all(np.isfinite(xl)) and np.all(np.isfinite(xu)):
            red_u[g] = self._Ag_pos @ xu + self._Ag_neg @ xl <= u[g] - tol
            red_l[g] = self._Ag_pos @ xl + self._Ag_neg @ xu >= l[g] + tol
            return red_u, red_l
        with np.errstate(invalid="ignore"):
            xu_f, xl_f = np.where(np.isfinite(xu), xu, 0.0), np.where(np.isfinite(xl), xl, 0.0)
            ub_inf = (self._Ag_pos != 0) & ~np.isfinite(xu) | (self._Ag_neg != 0) & ~np.isfinite(xl)
            lb_inf = (self._Ag_pos != 0) & ~np.isfinite(xl) | (self._Ag_neg != 0) & ~np.isfinite(xu)
            row_max = np.where(ub_inf.any(axis=1), np.inf, self._Ag_pos @ xu_f + self._Ag_neg @ xl_f)
            row_min = np.where(lb_inf.any(axis=1), -np.inf, self._Ag_pos @ xl_f + self._Ag_neg @ xu_f)
        g = self._general_rows
        red_u[g] = row_max <= u[g] - tol
        red_l[g] = row_min >= l[g] + tol
        return red_u, red_l

    def variable_bounds(self, l: NDArray[np.float64], u: NDArray[np.float64]
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per-variable bounds (xl, xu) that the single-variable rows of A impose (+-inf where none)."""
        n = self._Ad.shape[1]
        lb, ub = l[self._bound_rows], u[self._bound_rows]
        if self._plain_box:
            lo_b, hi_b = lb, ub
        else:
            c = self._bound_coef
            lo_b, hi_b = np.where(c > 0, lb, ub) / c, np.where(c > 0, ub, lb) / c
        lo_b[np.abs(lo_b) >= OSQP_INFINITY] = -np.inf
        hi_b[np.abs(hi_b) >= OSQP_INFINITY] = np.inf
        if self._plain_box:
            return lo_b, hi_b
        xl, xu = np.full(n, -np.inf), np.full(n, np.inf)
        if self._one_bound_row:
            xl[self._bound_var], xu[self._bound_var] = lo_b, hi_b
        else:
            np.maximum.at(xl, self._bound_var, lo_b)
            np.minimum.at(xu, self._bound_var, hi_b)
        return xl, xu

    def _eqp(self, x_unc: NDArray[np.float64], W: NDArray[np.int_], b: NDArray[np.float64]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Minimiser and multipliers (OSQP signs) with the rows W held at b."""
        if W.size == 0:
            return x_unc, np.zeros(0)
        S = self._H[W][:, W]
        rhs = self._Ad[W] @ x_unc - b
        try:
            y = _cho_solve_lower(_cholesky_lower(S), rhs)
        except np.linalg.LinAlgError:
            y = scipy.linalg.lstsq(S, rhs)[0]  # dependent active rows: minimum-norm multipliers
        return x_unc - self._PinvAT[:, W] @ y, y

    # ---- public -------------------------------------------------------------
    def refine(self, q: NDArray[np.float64], l: NDArray[np.float64], u: NDArray[np.float64],
               x0: NDArray[np.float64], y0: NDArray[np.float64] | None,
               x_feasible: NDArray[np.float64] | None = None, *, max_steps: int | None = None,
               pdas_steps: int | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64], bool, int]:
        """Return (x, y, certified, iterations) starting from the guess (x0, y0) (OSQP signs: y > 0 at u).

        ``x_feasible`` is accepted for compatibility and not needed: phase 2 (dual active
        set) starts from a dual-feasible point, which always exists. ``max_steps`` lowers
        the dual phase's step limit (``max_iter``) for this call; ``pdas_steps`` replaces
        ``pdas_iter`` for this call.
        """
        deadline = time.perf_counter() + self.time_limit_s
        n_c = self._Ad.shape[0]
        q = np.asarray(q, dtype=np.float64)
        finite_u, finite_l = u < OSQP_INFINITY, l > -OSQP_INFINITY
        scale = 1.0 + float(np.max(np.abs(np.concatenate([u[finite_u], l[finite_l], [0.0]]))))
        tol = self.tol * scale
        red_u, red_l = self._implied(l, u, ROW_IMPLIED_REL * scale)
        cand_u, cand_l = finite_u & ~red_u, finite_l & ~red_l
        x_unc = -_cho_solve_lower(self._L_P, q)
        Ax_unc = self._A @ x_unc
        Ax0 = self._A @ x0
        if y0 is not None:
            # rows whose multiplier has a sign; a row at its bound with a zero multiplier is
            # left out (the dual method adds it if it binds): guessing it in only to drop it
            # again costs a refactorisation each.
            y_min = GUESS_DUAL_REL * (1.0 + float(np.max(np.abs(y0), initial=0.0)))
            up = cand_u & (y0 > y_min)
            lo = cand_l & ~up & (y0 < -y_min)
        else:
            gap = GUESS_GAP_REL * scale
            up = cand_u & (Ax0 >= u - gap)
            lo = cand_l & ~up & (Ax0 <= l + gap)
        equal = finite_u & finite_l & (u - l <= tol)
        up |= equal
        lo &= ~equal
        it = 0
        for it in range(1, (self.pdas_iter if pdas_steps is None else pdas_steps) + 1):
            W = np.flatnonzero(up | lo)
            b = np.where(up[W], u[W], l[W])
            x, yW = self._eqp(x_unc, W, b)
            y_full = np.zeros(n_c)
            y_full[W] = yW  # stationarity P x + q + A' y = 0, as OSQP: y > 0 at u, y < 0 at l
            Ax = self._A @ x
            wrong_up = up & (y_full < -tol) & ~equal
            wrong_lo = lo & (y_full > tol)
            viol_up = cand_u & ~up & (Ax > u + tol)
            viol_lo = cand_l & ~lo & (Ax < l - tol)
            feasible = bool(np.all(Ax[finite_u] <= u[finite_u] + tol) and np.all(Ax[finite_l] >= l[finite_l] - tol))
            at_bound = bool(np.all(np.abs(Ax[W] - b) <= tol))
            if feasible and at_bound and not (wrong_up.any() or wrong_lo.any()):
                return x, y_full, True, it
            if not (wrong_up.any() or wrong_lo.any() or viol_up.any() or viol_lo.any()):
                break  # inconsistent working set (dependent rows, least-squares multipliers)
            up = (up & ~wrong_up) | viol_up
            lo = (lo & ~wrong_lo) | viol_lo
        limit = self.max_iter if max_steps is None else min(self.max_iter, max_steps)
        x, y_full, ok, n3 = self._dual_active_set(l, u, x_unc, Ax_unc, cand_u, cand_l, up, lo, equal, tol,
                                                  deadline, limit)
        return x, y_full, ok, it + n3


    @staticmethod
    def _independent_factor(S: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """Rows of a working set to keep and the upper Cholesky factor R (R'R = S) on them.

        S = C P^-1 C' is singular when the rows are dependent (an MPC power row with every
        heater of its block at a bound, for instance); Cholesky may then still succeed with
        a tiny pivot and give meaningless multipliers. A pivot below DEPENDENT_REL of its
        diagonal entry marks that; the rows are then taken one by one and a row dependent
        on those already kept is left out.
        """
        k = S.shape[0]
        if k == 0:
            return np.ones(0, bool), np.zeros((0, 0))
        try:
            R = _cholesky_upper(S)
            if np.all(np.diag(R) ** 2 > DEPENDENT_REL * np.diag(S)):
                return np.ones(k, bool), R
        except np.linalg.LinAlgError:
            pass
        keep = np.zeros(k, bool)
        R = np.zeros((k, k), order="F")
        n_w = 0
        sel: list[int] = []
        for i in range(k):
            w = _tri_solve_upper(R[:, :n_w], S[sel, i], trans=True) if n_w else np.zeros(0)
            d = float(S[i, i] - w @ w)
            if d > DEPENDENT_REL * float(S[i, i]):
                R[:n_w, n_w] = w
                R[n_w, n_w] = np.sqrt(d)
                n_w += 1
                sel.append(i)
                keep[i] = True
        return keep, R[:n_w, :n_w]

    def _dual_active_set(self, l: NDArray[np.float64], u: NDArray[np.float64], x_unc: NDArray[np.float64],
                         Ax_unc: NDArray[np.float64], cand_u: NDArray[np.bool_], cand_l: NDArray[np.bool_],
                         up: NDArray[np.bool_], lo: NDArray[np.bool_], equal: NDArray[np.bool_], tol: float,
                         deadline: float, max_steps: int) -> tuple[NDArray[np.float64], NDArray[np.float64], bool, int]:
        """Goldfarb-Idnani dual active set from a dual-feasible subset of (up, lo); see the class docstring.

        Working rows are held as c_i x <= d_i with c_i = s_i a_i (s = +1 at u, -1 at l) and
        multipliers lam_i >= 0 (free for equality rows, l = u); OSQP's y is s * lam.
        """
        n_c = self._n_c
        H = self._H
        rows = np.flatnonzero(up | lo)
        sign = np.where(up[rows], 1.0, -1.0)
        keep, R = self._independent_factor(H[np.ix_(rows, rows)] * np.outer(sign, sign))
        rows, sign = rows[keep], sign[keep]
        ws = _WorkingSet(self._Rbuf, self._HWbuf, rows, sign, R, H)
        # Dual-feasible start: drop the most negative multiplier, one at a time, until none
        # is left (dropping all at once cascades to a much smaller set); each drop is a
        # downdate of R, not a refactorisation.
        rhs = sign * (Ax_unc[rows] - np.where(sign > 0, u[rows], l[rows]))
        lam = ws.solve(rhs)
        any_equal = bool(equal.any())
        while ws.n:
            lam_in = np.where(equal[ws.rows[:ws.n]], 0.0, lam) if any_equal else lam  # equality rows: free sign
            k = int(lam_in.argmin())
            if lam_in[k] >= 0.0:
                break
            ws.drop(k)
            rhs = np.concatenate((rhs[:k], rhs[k + 1:]))
            lam = ws.solve(rhs)
        ws.lam[:ws.n] = lam
        # Violations of the rows not in the working set, as D + [-t; t] with t = sum_i lam_i
        # s_i H[:, r_i]: D[0] = A x_unc - u (upper side), D[1] = l - A x_unc (lower side),
        # -inf for a side that is not a candidate or a row in the working set.
        D = np.stack([np.where(cand_u, Ax_unc - u, -np.inf), np.where(cand_l, l - Ax_unc, -np.inf)])
        D[:, ws.rows[:ws.n]] = -np.inf
        side_sign = np.array([[-1.0], [1.0]])
        ineq = ~equal
        HW, lam_buf = ws.HW, ws.lam
        steps = 0
        while steps < max_steps:
            if time.perf_counter() > deadline:
                break
            n_w = ws.n
            V = D + side_sign * (HW[:, :n_w] @ lam_buf[:n_w]) if n_w else D
            idx = int(V.argmax())
            v = float(V.flat[idx])
            if v <= tol:
                return self._certify(x_unc, Ax_unc, ws, l, u, equal, tol, steps)
            side, p = divmod(idx, n_c)
            s_p = 1.0 if side == 0 else -1.0
            t_p = 0.0
            h_pp = float(H[p, p])
            while True:
                steps += 1
                n_w = ws.n
                w, r = ws.direction(p, s_p)
                kappa = h_pp - float(w @ w)
                t2 = v / kappa if kappa > DEPENDENT_REL * h_pp else np.inf
                lam = lam_buf[:n_w]
                r_in = r * ineq[ws.rows[:n_w]] if any_equal else r  # equality rows never block
                t1, k = np.inf, -1
                if n_w:
                    with np.errstate(divide="ignore", invalid="ignore"):
                        ratios = np.where(r_in > 0.0, lam / r_in, np.inf)  # blocking rows: r_i > 0
                    k = int(ratios.argmin())
                    t1 = float(ratios[k])
                if not (t1 < np.inf or t2 < np.inf):
                    return self._certify(x_unc, Ax_unc, ws, l, u, equal, tol, steps, feasible_problem=False)
                t = min(t1, t2)
                if n_w:
                    lam -= t * r
                t_p += t
                v -= t * kappa
                if t2 <= t1:
                    ws.add(p, s_p, w, kappa, t_p)
                    D[0, p] = D[1, p] = -np.inf
                    break
                # partial step: row k's multiplier reached zero, drop it and keep adding p
                j = int(ws.rows[k])
                D[0, j] = Ax_unc[j] - u[j] if cand_u[j] else -np.inf
                D[1, j] = l[j] - Ax_unc[j] if cand_l[j] else -np.inf
                lam[k] = 0.0
                ws.drop(k)
                if steps >= max_steps:
                    break
        return x_unc, np.zeros(n_c), False, steps

    def _certify(self, x_unc: NDArray[np.float64], Ax_unc: NDArray[np.float64], ws: _WorkingSet,
                 l: NDArray[np.float64],
                 u: NDArray[np.float64], equal: NDArray[np.bool_], tol: float, steps: int,
                 feasible_problem: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64], bool, int]:
        """Exact KKT solve on the final working set (with one step of iterative refinement) and the certificate.

        The certificate: every row within ``tol`` of its bounds, every working row at its
        bound to ``tol`` (complementarity), multipliers of the right sign (to ``tol``);
        stationarity holds by construction, x = -P^-1 (q + A' y).
        """
        n_w = ws.n
        rows, sign = ws.rows[:n_w].copy(), ws.sign[:n_w].copy()
        b = np.where(sign > 0, u[rows], l[rows])
        PW = self._PinvAT[:, rows]
        y = np.zeros(self._n_c)
        x = x_unc
        if n_w:
            # S lam = C x_unc - d, then refine with the residual C x - d of the computed x
            lam = ws.solve(sign * (Ax_unc[rows] - b))
            for _ in range(CERTIFY_REFINEMENTS):
                x = x_unc - PW @ (sign * lam)
                lam = lam + ws.solve(sign * ((self._A @ x)[rows] - b))
            yW = sign * lam
            x = x_unc - PW @ yW
            y[rows] = yW
        Ax = self._A @ x
        finite_u, finite_l = u < OSQP_INFINITY, l > -OSQP_INFINITY
        feasible = bool(np.all(Ax[finite_u] <= u[finite_u] + tol) and np.all(Ax[finite_l] >= l[finite_l] - tol))
        at_bound = bool(np.all(np.abs(Ax[rows] - b) <= tol)) if n_w else True
        signs_ok = bool(np.all((sign * y[rows] >= -tol) | equal[rows])) if n_w else True
        return x, y, feasible and at_bound and signs_ok and feasible_problem, steps


class _WorkingSet:
    """The dual active-set method's working set, with its factor kept up to date.

    Holds, for n working rows c_i = s_i a_i: the row indices and signs, the multipliers,
    the upper Cholesky factor R of S = C P^-1 C' (R'R = S) and the columns s_i H[:, r_i]
    of the dual Hessian, all in preallocated Fortran buffers (top-left blocks). Adding a
    row appends a column to R; dropping row k re-triangularises only R's trailing block
    (Givens rotations, ``scipy.linalg.qr_delete``), so no step refactorises S.
    """

    __slots__ = ("R", "HW", "rows", "sign", "lam", "n", "_H")

    def __init__(self, Rbuf: NDArray[np.float64], HWbuf: NDArray[np.float64], rows: NDArray[np.int_],
                 sign: NDArray[np.float64], R: NDArray[np.float64], H: NDArray[np.float64]) -> None:
        cap = Rbuf.shape[0]
        n = rows.size
        self.R, self.HW, self._H = Rbuf, HWbuf, H
        self.rows = np.zeros(cap, dtype=np.intp)
        self.sign = np.zeros(cap)
        self.lam = np.zeros(cap)
        self.rows[:n], self.sign[:n] = rows, sign
        self.n = n
        if n:
            Rbuf[:n, :n] = R
            np.multiply(H[rows].T, sign, out=HWbuf[:, :n])  # columns s_i H[:, r_i] (H symmetric)

    def solve(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """S^-1 b for the current working set (two triangular solves)."""
        if not self.n:
            return np.zeros(0)
        Rv = self.R[:, :self.n]
        return _tri_solve_upper(Rv, _tri_solve_upper(Rv, b, trans=True), trans=False)

    def direction(self, p: int, s_p: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(w, r) with R' w = C P^-1 c_p and r = S^-1 C P^-1 c_p for the row c_p = s_p a_p."""
        n = self.n
        if not n:
            return np.zeros(0), np.zeros(0)
        Rv = self.R[:, :n]
        w = _tri_solve_upper(Rv, self.HW[p, :n] if s_p > 0 else -self.HW[p, :n], trans=True)
        return w, _tri_solve_upper(Rv, w, trans=False)

    def add(self, p: int, s_p: float, w: NDArray[np.float64], kappa: float, lam_p: float) -> None:
        """Append row p (sign s_p) with multiplier lam_p; w and kappa from :meth:`direction`."""
        n = self.n
        self.R[:n, n] = w
        self.R[n, n] = np.sqrt(kappa)
        self.HW[:, n] = self._H[p] if s_p > 0 else -self._H[p]
        self.rows[n], self.sign[n], self.lam[n] = p, s_p, lam_p
        self.n = n + 1

    def drop(self, k: int) -> None:
        """Remove working row k: shift the later columns left and re-triangularise R's trailing block."""
        n = self.n
        R = self.R
        m = n - k  # trailing block R[k:n, k:n]
        if m > 1:
            if m <= DOWNDATE_REFACTOR_MAX:
                # small block: factor T'T + rr' (T = R[k+1:n, k+1:n], r = R[k, k+1:n]) directly
                T = R[k + 1:n, k + 1:n]
                S = _syrk(1.0, T, trans=1, lower=0)
                S = _syrk(1.0, R[k:k + 1, k + 1:n], beta=1.0, c=S, trans=1, lower=0, overwrite_c=1)
                tail = _cholesky_upper(S)
            else:
                tail = scipy.linalg.qr_delete(np.eye(m), R[k:n, k:n], 0, 1, which="col",
                                              overwrite_qr=False, check_finite=False)[1][:m - 1]
            R[:k, k:n - 1] = R[:k, k + 1:n]
            R[k:n - 1, k:n - 1] = tail
            self.HW[:, k:n - 1] = self.HW[:, k + 1:n]
            self.rows[k:n - 1] = self.rows[k + 1:n]
            self.sign[k:n - 1] = self.sign[k + 1:n]
            self.lam[k:n - 1] = self.lam[k + 1:n]
        self.n = n - 1


class OsqpQP:
    """OSQP set up once for constant P and A; each solve updates q, l, u only.

    Parameters
    ----------
    P : (n, n) positive definite Hessian (dense or sparse; only its upper triangle is used).
    A : (n_c, n) constraint matrix (dense or sparse).
    eps_abs, eps_rel, time_limit_s, max_iter, polishing : OSQP's tolerances, wall-time limit per
        solve (s), ADMM iteration limit and own polish; defaults: :mod:`rtmd.control.solver_defaults`.
    warm_starting : let OSQP start from a given (or its previous) iterate; when False,
        every solve is a cold start from zero.
    skip_if_unconstrained : return the unconstrained minimiser -P^-1 q (exact, no OSQP call)
        when it satisfies every constraint. Besides saving the solve, this avoids OSQP 1.x
        printing "Polishing not needed" to stdout on every solve with an empty active set
        (osqp/osqp#785).
    refine : finish a solved result exactly with :class:`ActiveSetRefiner` (the ADMM
        iterate then only has to identify the active set; see that class for why).
    warm_active_set : when a dual guess ``y0`` is given (the MPC passes the previous cycle's
        multipliers shifted one step, i.e. its active set) and this instance's previous
        solve returned solved, first run the exact refinement from (x0, y0); if that
        certifies, the result is the exact optimum and OSQP is not called this cycle. The
        first solve after a restored state or a failed solve goes through OSQP.
    cold_active_set : without a previous plan (``x0`` None), first try the refinement's
        dual active-set method from the unconstrained optimum for ``COLD_DUAL_STEPS``
        steps; OSQP solves only if that does not certify (needs ``refine``). Otherwise OSQP
        solves and its iterate seeds the refinement as usual. Needs ``refine`` and ``warm_starting``.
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
        eps_abs: float = OSQP_EPS_ABS,
        eps_rel: float = OSQP_EPS_REL,
        time_limit_s: float = OSQP_TIME_LIMIT_S,
        max_iter: int = OSQP_MAX_ITER,
        polishing: bool = OSQP_POLISHING,
        warm_starting: bool = True,
        skip_if_unconstrained: bool = True,
        kkt_tol: float = 1e-5,
        refine: bool = True,
        warm_active_set: bool = True,
        cold_active_set: bool = False,
    ) -> None:
        self._P_dense = _as_dense(P)
        self._refiner = ActiveSetRefiner(self._P_dense, A, time_limit_s=time_limit_s) if refine else None
        self._L_P = _cholesky_lower(self._P_dense)
        self.skip_if_unconstrained = skip_if_unconstrained
        self.warm_active_set = warm_active_set
        self.cold_active_set = cold_active_set
        self._own_previous = False  # the last solve of this instance returned solved
        self.kkt_tol = kkt_tol
        self.n = self._P_dense.shape[0]
        self._A = sp.csc_matrix(A)
        self._AT = self._A.T.tocsr()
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
        y_guess: NDArray[np.float64] | None = None,
    ) -> QPSolution:
        """Update q, l, u, optionally warm start from (x0, y0), solve; never raises on failure.

        ``x_feasible`` (a point satisfying the constraints) is passed on to the refinement.
        ``y_guess``: multipliers (OSQP signs) whose nonzero pattern is the working-set guess
        of the warm shortcut (``warm_active_set``); default ``y0``. The MPC passes the previous
        cycle's multipliers unshifted: in a ramp the bounds active at a move index stay active
        at that index, and this guess needed far fewer active-set steps than the shifted one
        (``benchmarks/bench_mpc.py``).
        """
        sol = self._solve(q, l, u, x0=x0, y0=y0, x_feasible=x_feasible,
                          y_guess=y0 if y_guess is None else y_guess)
        self._own_previous = sol.solved
        return sol

    def continue_from(self, previous: OsqpQP) -> None:
        """Carry ``previous``'s last outcome over to this solver for the warm shortcut.

        The MPC switches to this solver's QP (the same variables and constraint rows, another
        Hessian: a ramp pattern of the field cost) right after ``previous`` solved a cycle, and
        warm starts it from that cycle's plan and multipliers. A ramp pattern changes the cost's
        weights, not which bounds bind, so the exact refinement from them usually certifies at
        once; if it does not, OSQP solves (and is set up) as on any first solve. The result is
        certified on this QP either way (KKT check), so nothing of ``previous``'s QP is assumed.
        """
        self._own_previous = previous._own_previous and (previous.n, previous.n_c) == (self.n, self.n_c)

    def _solve(
        self,
        q: NDArray[np.float64],
        l: NDArray[np.float64],
        u: NDArray[np.float64],
        *,
        x0: NDArray[np.float64] | None,
        y0: NDArray[np.float64] | None,
        x_feasible: NDArray[np.float64] | None,
        y_guess: NDArray[np.float64] | None,
    ) -> QPSolution:
        t0 = time.perf_counter()
        q = np.asarray(q, dtype=np.float64)
        if self.skip_if_unconstrained:
            x_unc = -_cho_solve_lower(self._L_P, q)
            Ax = self._A @ x_unc
            if np.all(Ax <= u) and np.all(Ax >= l):
                return QPSolution(x=x_unc, y=np.zeros(self.n_c), solved=True,
                                  status="solved (unconstrained optimum feasible)", iterations=0,
                                  solve_time_s=time.perf_counter() - t0,
                                  objective=_objective(self._P_dense, q, x_unc))
        l_c = np.clip(l, -OSQP_INFINITY, OSQP_INFINITY)
        u_c = np.clip(u, -OSQP_INFINITY, OSQP_INFINITY)
        if self.cold_active_set and self._refiner is not None and x0 is None:
            # cold start: the dual active-set method from the unconstrained optimum, within a step
            # budget (OSQP is cheaper when very many rows bind; it takes over past the budget)
            x_unc = -_cho_solve_lower(self._L_P, q)
            xl, xu = self._refiner.variable_bounds(l_c, u_c)
            xr, yr, certified, n_ref = self._refiner.refine(q, l_c, u_c, np.clip(x_unc, xl, xu), None,
                                                            max_steps=COLD_DUAL_STEPS, pdas_steps=COLD_PDAS_STEPS)
            if certified and self._kkt_ok(xr, yr, q, l, u)[0]:
                return QPSolution(x=xr, y=yr, solved=True, iterations=0,
                                  status=f"solved exactly from the unconstrained optimum ({n_ref} active-set steps)",
                                  solve_time_s=time.perf_counter() - t0,
                                  objective=_objective(self._P_dense, q, xr))
        if (self.warm_active_set and self.warm_starting and self._refiner is not None and self._own_previous
                and x0 is not None and y_guess is not None):
            xr, yr, certified, n_ref = self._refiner.refine(q, l_c, u_c, x0, y_guess, x_feasible)
            if certified and self._kkt_ok(xr, yr, q, l, u)[0]:
                return QPSolution(x=xr, y=yr, solved=True, iterations=0,
                                  status=f"solved exactly from the previous active set ({n_ref} active-set steps)",
                                  solve_time_s=time.perf_counter() - t0,
                                  objective=_objective(self._P_dense, q, xr))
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
        elapsed = time.perf_counter() - t0  # update + solve + refinement + check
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
            dual = float(np.max(np.abs(grad + self._AT @ y)))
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
        for sweep in range(1, self.max_sweeps + 1):
            sweeps = sweep  # reported as the iterations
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
