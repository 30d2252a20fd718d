"""Factorizations of the plant's step matrix M = C/dt + U0 + K (symmetric positive definite).

Backward Euler needs one solve with M per internal step (TR-BDF2 two, with
the same M); M changes only with the step size and the cavity content, so it
is factorized once and reused. M is SPD (capacities, boundary conductances
and the conduction Laplacian are all symmetric with positive diagonal
dominance), so a Cholesky factor is the natural choice:

* ``"cholmod"`` (default): CHOLMOD's supernodal Cholesky, reached through
  cvxopt's binding. Supernodes turn the triangular solves into dense BLAS
  kernels; at the paper resolution (75,900 cells) a solve is about ten times
  faster than SuperLU's and the factorization six times (docs/benchmarks.md,
  ``benchmarks/bench_plant.py --solvers``).
* ``"superlu"``: scipy's SuperLU in symmetric mode (no pivoting, MMD on
  A + A'), kept as the independent reference the tests hold CHOLMOD against.

cvxopt (GPL-3) is an optional dependency (``pip install 'rtmd[sim]'``): the
daemon's own install has none. Without it, ``"cholmod"`` falls back to
SuperLU, with one warning log line per process (``cholmod_unavailable``):
the same solution to round-off, slower at the paper resolution.

Mirror decomposition (``mirror=``, either backend). On a structured grid
whose unknowns are numbered in C order, let P_a reverse the cell index along
axis a. When M commutes with P_a (checked numerically), every solution
splits into a part even and a part odd under P_a, and each part solves a
system on half the grid: with R restricting to the first half along a and E
extending a half vector by its mirror image times the sign s = +1 or -1,
M_s = R M E_s (SPD, symmetric because M commutes with P_a). For the two
mirror planes of the mold this gives four independent quarter systems, one
per class (s_x, s_y): a solve projects the right-hand side on each class,
b_s = R (I + s_x P_x)(I + s_y P_y) b / 4, solves M_s x_s = b_s with the
class's factor and assembles x = sum_s E_s x_s. Fill grows faster than
linearly with the size of a 3D problem, so the four quarter factors hold
about half the nonzeros of the full one (faster factorization and solve).
An axis with an odd cell count (a cell plane on the mirror) or along which M
is not mirror-symmetric (the resin front mid-fill, an asymmetric mold or
grid) is not split; with no axis left the full matrix is factorized.

A class whose projected right-hand side is at round-off level (below
:data:`NEGLIGIBLE_CLASS_REL` of the largest entry of the right-hand side,
as for mirror-symmetric heater duties on a mirror-symmetric field) is not
solved: its part of the solution is set to zero. That perturbs the
right-hand side by a relative 1e-13 at most, far below the 1e-12 already
allowed in the matrix's symmetry, and keeps a symmetric field exactly
symmetric (the S1 benchmark's uniform duties need one quarter solve of four).

Units: M in W/K, right-hand sides in W, solutions in C.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import product
from typing import Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import structlog
from numpy.typing import NDArray

__all__ = [
    "LinearSolver", "LINEAR_SOLVERS", "GridMirror", "factorize_spd", "mirror_axes_of",
    "StepMatrixNotPositiveDefinite", "MIRROR_SYMMETRY_RTOL", "NEGLIGIBLE_CLASS_REL", "cholmod_available",
]

LinearSolver = Literal["cholmod", "superlu"]
#: The factorization backends :func:`factorize_spd` knows.
LINEAR_SOLVERS: tuple[str, ...] = ("cholmod", "superlu")
#: Fill-reducing ordering for SuperLU on a symmetric matrix (half the fill of COLAMD).
SUPERLU_ORDERING = "MMD_AT_PLUS_A"
#: M counts as mirror-symmetric along an axis when max |P M P - M| <= this x max |M|.
MIRROR_SYMMETRY_RTOL = 1e-12
#: A symmetry class whose right-hand side is at most this x max |rhs| is not solved: about 450
#: machine epsilons, well above the round-off (a few epsilons) that the sparse products forming
#: a step's right-hand side leave in the odd classes of a mirror-symmetric field.
NEGLIGIBLE_CLASS_REL = 1e-13

Solve = Callable[[NDArray[np.float64]], NDArray[np.float64]]

log = structlog.get_logger("rtmd.plant")
#: Whether the fallback to SuperLU has been logged in this process (once, not once per factorization).
_fallback_logged = False


def cholmod_available() -> bool:
    """Whether CHOLMOD can be used: cvxopt (the optional ``rtmd[sim]`` extra) imports."""
    try:
        importlib.import_module("cvxopt")  # the package first, as an import statement does (it may be blocked)
        importlib.import_module("cvxopt.cholmod")
    except ImportError:
        return False
    return True


class StepMatrixNotPositiveDefinite(ValueError):
    """The step matrix is not symmetric positive definite (a bad capacity, conductance or step)."""


@dataclass(frozen=True)
class GridMirror:
    """Where the unknowns of a step matrix may be mirror-symmetric.

    Parameters
    ----------
    shape : cell counts of the structured grid, unknowns numbered in C order
        (flat index ``(i * ny + j) * nz + k`` for a 3D grid).
    axes : grid axes whose mirror plane (through the middle of the grid) may
        be a symmetry of the matrix; each is used only when its cell count is
        even and the matrix is found symmetric through it.
    """

    shape: tuple[int, ...]
    axes: tuple[int, ...] = (0, 1)

    def __post_init__(self) -> None:
        if not self.shape or any(int(n) != n or n < 1 for n in self.shape):
            raise ValueError(f"GridMirror.shape must be positive cell counts, got {self.shape!r}")
        bad = [a for a in self.axes if not 0 <= a < len(self.shape)]
        if bad or len(set(self.axes)) != len(self.axes):
            raise ValueError(f"GridMirror.axes must be distinct axes of a {len(self.shape)}-D grid, got {self.axes!r}")


def _cholmod(M: sp.csc_matrix) -> Solve:
    global _fallback_logged
    try:
        from cvxopt import cholmod, matrix, spmatrix  # imported here: only this backend needs it
    except ImportError as exc:
        if not _fallback_logged:
            _fallback_logged = True
            log.warning("cholmod_unavailable", error=str(exc), using="superlu",
                        hint="cvxopt is not installed (pip install 'rtmd[sim]'); the plant's step matrix is "
                             "factorized with scipy's SuperLU instead: the same solution, slower at fine resolution")
        return _superlu(M)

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


def _superlu(M: sp.csc_matrix) -> Solve:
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


_BACKENDS: dict[str, Callable[[sp.csc_matrix], Solve]] = {"cholmod": _cholmod, "superlu": _superlu}


def _cell_numbers(shape: Sequence[int]) -> NDArray[np.int64]:
    return np.arange(int(np.prod(shape))).reshape(tuple(shape))


def mirror_axes_of(M: sp.spmatrix, mirror: GridMirror) -> tuple[int, ...]:
    """The axes of ``mirror`` through which ``M`` is mirror-symmetric and that have an even cell count.

    ``M`` is symmetric through axis a when max |P_a M P_a - M| <= MIRROR_SYMMETRY_RTOL x max |M|.
    """
    n = int(np.prod(mirror.shape))
    if M.shape != (n, n):
        raise ValueError(f"step matrix of shape {M.shape} does not match the mirror grid {mirror.shape} ({n} cells)")
    M = sp.csr_matrix(M)
    scale = float(np.max(np.abs(M.data))) if M.nnz else 0.0
    cells = _cell_numbers(mirror.shape)
    found = []
    for a in mirror.axes:
        if mirror.shape[a] % 2:
            continue
        p = np.flip(cells, axis=a).ravel()
        diff = M[p][:, p] - M
        if (np.max(np.abs(diff.data)) if diff.nnz else 0.0) <= MIRROR_SYMMETRY_RTOL * scale:
            found.append(a)
    return tuple(found)


def _split(x: NDArray[np.float64], axes: tuple[int, ...]) -> list[NDArray[np.float64]]:
    """Even and odd halves along each axis in turn: 2**len(axes) arrays, class order of product((1, -1), ...)."""
    parts = [x]
    for a in axes:
        h = x.shape[a] // 2
        nxt = []
        for y in parts:
            lo = np.take(y, np.arange(h), axis=a)
            hi = np.flip(np.take(y, np.arange(h, 2 * h), axis=a), axis=a)
            nxt += [0.5 * (lo + hi), 0.5 * (lo - hi)]
        parts = nxt
    return parts


def _join(parts: list[NDArray[np.float64]], axes: tuple[int, ...]) -> NDArray[np.float64]:
    """Inverse of the assembly of :func:`_split`: x = sum_s E_s x_s."""
    for a in reversed(axes):
        parts = [np.concatenate([ev + od, np.flip(ev - od, axis=a)], axis=a)
                 for ev, od in zip(parts[0::2], parts[1::2], strict=False)]
    return parts[0]


def _mirrored(M: sp.csc_matrix, shape: tuple[int, ...], axes: tuple[int, ...],
              backend: Callable[[sp.csc_matrix], Solve]) -> Solve:
    cells = _cell_numbers(shape)
    half = tuple(slice(0, n // 2) if a in axes else slice(None) for a, n in enumerate(shape))
    rows = sp.csr_matrix(M)[cells[half].ravel()].tocsc()
    # columns of R M P_T for every subset T of the axes (P_T: reflection through every axis of T)
    subsets = list(product((False, True), repeat=len(axes)))
    blocks = {}
    for T in subsets:
        flipped = np.flip(cells, axis=tuple(a for a, t in zip(axes, T, strict=True) if t)) if any(T) else cells
        blocks[T] = rows[:, flipped[half].ravel()]
    solves = []
    for signs in product((1, -1), repeat=len(axes)):
        Ms = sum(np.prod([s for s, t in zip(signs, T, strict=True) if t]) * blocks[T] for T in subsets)
        solves.append(backend(sp.csc_matrix(Ms)))
    qshape = cells[half].shape

    def solve(rhs: NDArray[np.float64]) -> NDArray[np.float64]:
        b = np.asarray(rhs, dtype=float)
        parts = _split(b.reshape(shape), axes)
        tiny = NEGLIGIBLE_CLASS_REL * float(np.max(np.abs(b), initial=0.0))
        xs = [np.zeros(qshape) if float(np.max(np.abs(bs), initial=0.0)) <= tiny
              else s(bs.ravel()).reshape(qshape) for s, bs in zip(solves, parts, strict=True)]
        return _join(xs, axes).ravel()

    return solve


def factorize_spd(M: sp.spmatrix, solver: LinearSolver = "cholmod", *,
                  mirror: GridMirror | None = None) -> Solve:
    """Factorize the SPD step matrix ``M`` (W/K) once; return ``solve(rhs_W) -> T_C``.

    Parameters
    ----------
    M : the step matrix, W/K.
    solver : backend, one of :data:`LINEAR_SOLVERS`.
    mirror : the grid of the unknowns; when given, ``M`` is decomposed into
        one independent system per mirror-symmetry class on the axes through
        which it is symmetric (see the module notes), else factorized whole.

    Raises
    ------
    ValueError
        ``solver`` unknown, ``M`` not square, not finite, or not of the mirror grid's size.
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
    backend = _BACKENDS[solver]
    axes = mirror_axes_of(M, mirror) if mirror is not None else ()
    if mirror is None or not axes:
        return backend(M)
    return _mirrored(M, tuple(mirror.shape), axes, backend)
