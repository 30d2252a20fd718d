"""Factorizations of the plant's step matrix M = C/dt + U0 + K (symmetric positive definite).

Backward Euler needs one solve with M per internal step; M changes only with
the step size and the cavity content, so it is factorized once and reused.
M is SPD (capacities, boundary conductances and the conduction Laplacian are
all symmetric with positive diagonal dominance), so a Cholesky factor is the
natural choice:

* ``"cholmod"`` (default): CHOLMOD's supernodal Cholesky, reached through
  cvxopt's binding. Supernodes turn the triangular solves into dense BLAS
  kernels; at the paper resolution (75,900 cells) a solve is about ten times
  faster than SuperLU's and the factorization six times (docs/benchmarks.md,
  ``benchmarks/bench_plant.py --solvers``).
* ``"superlu"``: scipy's SuperLU in symmetric mode (no pivoting, MMD on
  A + A'), kept as the independent reference the tests hold CHOLMOD against.

Units: M in W/K, right-hand sides in W, solutions in C.
"""
from __future__ import annotations

from typing import Callable, Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

__all__ = ["LinearSolver", "LINEAR_SOLVERS", "factorize_spd", "StepMatrixNotPositiveDefinite"]

LinearSolver = Literal["cholmod", "superlu"]
#: The factorization backends :func:`factorize_spd` knows.
LINEAR_SOLVERS: tuple[str, ...] = ("cholmod", "superlu")
#: Fill-reducing ordering for SuperLU on a symmetric matrix (half the fill of COLAMD).
SUPERLU_ORDERING = "MMD_AT_PLUS_A"


class StepMatrixNotPositiveDefinite(ValueError):
    """The step matrix is not symmetric positive definite (a bad capacity, conductance or step)."""


def _cholmod(M: sp.csc_matrix) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    from cvxopt import cholmod, matrix, spmatrix  # imported here: only this backend needs it

    lower = sp.tril(M, format="coo")
    A = spmatrix(matrix(lower.data.astype(float)), matrix(lower.row.astype(np.int64)),
                 matrix(lower.col.astype(np.int64)), M.shape)
    try:
        F = cholmod.symbolic(A, uplo="L")
        cholmod.numeric(A, F)
    except ArithmeticError as exc:
        raise StepMatrixNotPositiveDefinite(f"step matrix is not positive definite: {exc}") from None

    def solve(rhs: NDArray[np.float64]) -> NDArray[np.float64]:
        B = matrix(np.ascontiguousarray(rhs, dtype=float))
        cholmod.solve(F, B)
        return np.array(B, dtype=float).ravel()

    return solve


def _superlu(M: sp.csc_matrix) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    try:
        lu = spla.splu(M, permc_spec=SUPERLU_ORDERING, diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError as exc:  # "Factor is exactly singular"
        raise StepMatrixNotPositiveDefinite(f"step matrix is singular: {exc}") from None
    # Without pivoting, M is SPD exactly when every pivot (the diagonal of U) is positive.
    pivots = lu.U.diagonal()
    if np.any(pivots <= 0):
        raise StepMatrixNotPositiveDefinite(
            f"step matrix is not positive definite: {int(np.sum(pivots <= 0))} non-positive pivot(s)"
        )
    return lu.solve


def factorize_spd(M: sp.spmatrix, solver: LinearSolver = "cholmod") -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """Factorize the SPD step matrix ``M`` (W/K) once; return ``solve(rhs_W) -> T_C``.

    Raises
    ------
    ValueError
        ``solver`` unknown, ``M`` not square, or not finite.
    StepMatrixNotPositiveDefinite
        The factorization found ``M`` not positive definite.
    """
    if solver not in LINEAR_SOLVERS:
        raise ValueError(f"linear solver: unknown {solver!r}, expected one of {list(LINEAR_SOLVERS)}")
    M = sp.csc_matrix(M)
    if M.shape[0] != M.shape[1]:
        raise ValueError(f"step matrix must be square, got shape {M.shape}")
    if not np.all(np.isfinite(M.data)):
        raise ValueError("step matrix has non-finite entries")
    return _cholmod(M) if solver == "cholmod" else _superlu(M)
