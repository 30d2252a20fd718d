"""MIMO ARX identification by least squares, and its state-space form (paper Eqs. ARX_eq, ROM_ss_eq).

Model (Eq. ARX_eq), outputs y as rises above ambient (K), inputs u as duties (0..1)::

    y(t+1) = sum_{i=0}^{r-1} a_i y(t-i) + sum_{i=0}^{s} b_i u(t-i)

with a_i (n_y x n_y) and b_i (n_y x n_u). There is no constant term: the model
is linear in the rise above ambient, so zero power keeps a mold at ambient.

The fit stacks every one-step regression of every experiment (never across
experiment boundaries), scales each regressor column to unit RMS, and solves
the ridge-regularised least-squares problem with ``scipy.linalg.lstsq`` on the
augmented system [Phi; sqrt(lambda) I] theta = [Y; 0] (no normal equations).

State space (Eq. ROM_ss_eq): X_t = [Y_t; ...; Y_{t-r+1}; U_{t-1}; ...; U_{t-s}],
X_{t+1} = A X_t + B U_t, Y_t = C X_t.

:func:`check_physical` refuses a model whose state matrix is not stable or
whose static gains are not physical (more heater power never cools a sensor).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

__all__ = [
    "ModelRefusedError",
    "ArxModel",
    "fit_arx",
    "arx_state_matrices",
    "static_gain",
    "check_physical",
    "DEFAULT_RIDGE",
    "STABILITY_MARGIN",
    "NEGATIVE_GAIN_TOLERANCE",
    "MIN_STATIC_GAIN_K",
]

#: Ridge weight on the scaled regressors (relative to unit-RMS columns); tiny, it only guards rank loss.
DEFAULT_RIDGE = 1e-6
#: A model is refused unless its spectral radius is below 1 - STABILITY_MARGIN.
STABILITY_MARGIN = 1e-6
#: The largest static gain must exceed this, K per unit duty (else no heater heats anything).
MIN_STATIC_GAIN_K = 1e-6
#: A static gain below -NEGATIVE_GAIN_TOLERANCE * (largest gain) means power cools a sensor: refused.
NEGATIVE_GAIN_TOLERANCE = 0.01


class ModelRefusedError(ValueError):
    """An identified model failed a physical check; the message says which and where."""


@dataclass(frozen=True)
class ArxModel:
    """MIMO ARX model of Eq. ARX_eq.

    Attributes
    ----------
    a : (r, n_y, n_y) output coefficients a_0..a_{r-1} (a_i multiplies y(t-i)).
    b : (s+1, n_y, n_u) input coefficients b_0..b_s (b_i multiplies u(t-i)), K per unit duty.
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]

    def __post_init__(self) -> None:
        if self.a.ndim != 3 or self.a.shape[1] != self.a.shape[2] or self.a.shape[0] < 1:
            raise ValueError(f"ArxModel.a must be (r >= 1, n_y, n_y), got {self.a.shape}")
        if self.b.ndim != 3 or self.b.shape[1] != self.a.shape[1] or self.b.shape[0] < 1:
            raise ValueError(f"ArxModel.b must be (s+1 >= 1, {self.a.shape[1]}, n_u), got {self.b.shape}")

    @property
    def r(self) -> int:
        """Output order r (number of output lags)."""
        return int(self.a.shape[0])

    @property
    def s(self) -> int:
        """Input order s (inputs u(t)..u(t-s), so s+1 input terms)."""
        return int(self.b.shape[0] - 1)

    @property
    def n_y(self) -> int:
        """Number of outputs."""
        return int(self.a.shape[1])

    @property
    def n_u(self) -> int:
        """Number of inputs."""
        return int(self.b.shape[2])

    @property
    def lag(self) -> int:
        """Samples of history a prediction needs: max(r - 1, s)."""
        return max(self.r - 1, self.s)

    def predict_one_step(self, y: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        """One-step predictions y(t+1 | data up to t) for t = lag..N-1, shape (N - lag, n_y).

        Parameters
        ----------
        y : (N, n_y) measured rises, K; u : (N, n_u) duties applied over [t, t+1).
        """
        phi = _regressors(np.asarray(y, float), np.asarray(u, float), self.r, self.s, last=len(y))
        return phi @ self.theta

    @property
    def theta(self) -> NDArray[np.float64]:
        """Stacked parameters, shape (r n_y + (s+1) n_u, n_y), rows in regressor order."""
        return np.vstack([*(ai.T for ai in self.a), *(bi.T for bi in self.b)])

    def simulate(self, y_init: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Free-run simulation (Eq. ARX_eq applied recursively), K.

        Parameters
        ----------
        y_init : (lag+1, n_y) outputs at t = 0..lag (rises, K).
        u : (N, n_u) duties over [t, t+1) for t = 0..N-1 (N > lag).

        Returns
        -------
        (N+1, n_y) outputs at t = 0..N; the first lag+1 rows are ``y_init``.
        """
        u = np.asarray(u, float)
        L = self.lag
        y = np.empty((u.shape[0] + 1, self.n_y))
        y[:L + 1] = y_init
        for t in range(L, u.shape[0]):
            acc = np.zeros(self.n_y)
            for i in range(self.r):
                acc += self.a[i] @ y[t - i]
            for i in range(self.s + 1):
                acc += self.b[i] @ u[t - i]
            y[t + 1] = acc
        return y


def _regressors(y: NDArray[np.float64], u: NDArray[np.float64], r: int, s: int, *, last: int) -> NDArray[np.float64]:
    """Rows phi(t) = [y(t), ..., y(t-r+1), u(t), ..., u(t-s)] for t = lag..last-1."""
    L = max(r - 1, s)
    t = np.arange(L, last)
    cols = [y[t - i] for i in range(r)] + [u[t - i] for i in range(s + 1)]
    return np.hstack(cols)


def fit_arx(experiments: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]], r: int, s: int, *,
            ridge: float = DEFAULT_RIDGE) -> ArxModel:
    """Least-squares MIMO ARX fit (Eq. ARX_eq) over one or more experiments.

    Parameters
    ----------
    experiments : sequence of (y, u): y (N+1, n_y) rises above ambient at samples 0..N (K),
        u (N, n_u) duties applied over [t, t+1) (0..1). Regressions never cross experiments.
    r : output order (>= 1); s : input order (>= 0).
    ridge : Tikhonov weight on the unit-RMS-scaled parameters.

    Returns
    -------
    ArxModel

    Raises
    ------
    ValueError
        Bad orders or shapes, or too few samples for the number of parameters.
    """
    if r < 1 or s < 0:
        raise ValueError(f"ARX orders must satisfy r >= 1 and s >= 0, got r={r}, s={s}")
    if not experiments:
        raise ValueError("fit_arx: no experiments given")
    phis, targets = [], []
    n_y = n_u = None
    for k, (y, u) in enumerate(experiments):
        y = np.asarray(y, float)
        u = np.asarray(u, float)
        if y.ndim != 2 or u.ndim != 2 or y.shape[0] != u.shape[0] + 1:
            raise ValueError(f"experiment {k}: need y (N+1, n_y) and u (N, n_u), got {y.shape} and {u.shape}")
        if n_y is None:
            n_y, n_u = y.shape[1], u.shape[1]
        elif (y.shape[1], u.shape[1]) != (n_y, n_u):
            raise ValueError(f"experiment {k}: {y.shape[1]} outputs / {u.shape[1]} inputs, expected {n_y} / {n_u}")
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
            raise ValueError(f"experiment {k}: non-finite samples")
        L = max(r - 1, s)
        if u.shape[0] <= L:
            continue
        phis.append(_regressors(y, u, r, s, last=u.shape[0]))
        targets.append(y[L + 1:u.shape[0] + 1])
    assert n_y is not None and n_u is not None
    n_par = r * n_y + (s + 1) * n_u
    n_rows = sum(p.shape[0] for p in phis)
    if n_rows < n_par:
        raise ValueError(f"fit_arx: {n_rows} regressions for {n_par} parameters per output (r={r}, s={s})")
    phi = np.vstack(phis)
    target = np.vstack(targets)
    scale = np.sqrt(np.mean(phi ** 2, axis=0))
    scale[scale == 0] = 1.0
    phi_s = phi / scale
    lhs = np.vstack([phi_s, np.sqrt(ridge * n_rows) * np.eye(n_par)]) if ridge > 0 else phi_s
    rhs = np.vstack([target, np.zeros((n_par, n_y))]) if ridge > 0 else target
    theta_s, *_ = sla.lstsq(lhs, rhs, lapack_driver="gelsd")
    theta = theta_s / scale[:, None]
    a = np.stack([theta[i * n_y:(i + 1) * n_y].T for i in range(r)])
    off = r * n_y
    b = np.stack([theta[off + i * n_u: off + (i + 1) * n_u].T for i in range(s + 1)])
    return ArxModel(a=a, b=b)


def arx_state_matrices(model: ArxModel) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A, B, C of Eq. ROM_ss_eq for X_t = [Y_t; ...; Y_{t-r+1}; U_{t-1}; ...; U_{t-s}].

    Returns
    -------
    A : (n_x, n_x), B : (n_x, n_u), C : (n_y, n_x) with n_x = r n_y + s n_u.
    """
    r, s, ny, nu = model.r, model.s, model.n_y, model.n_u
    n = r * ny + s * nu
    A = np.zeros((n, n))
    B = np.zeros((n, nu))
    for i in range(r):
        A[:ny, i * ny:(i + 1) * ny] = model.a[i]
    u0 = r * ny
    for i in range(1, s + 1):
        A[:ny, u0 + (i - 1) * nu:u0 + i * nu] = model.b[i]
    B[:ny] = model.b[0]
    for i in range(1, r):  # Y_{t-i+1} moves to the slot of Y_{t-i}
        A[i * ny:(i + 1) * ny, (i - 1) * ny:i * ny] = np.eye(ny)
    if s >= 1:
        B[u0:u0 + nu] = np.eye(nu)  # U_t becomes U_{(t+1)-1}
        for i in range(1, s):
            A[u0 + i * nu:u0 + (i + 1) * nu, u0 + (i - 1) * nu:u0 + i * nu] = np.eye(nu)
    C = np.zeros((ny, n))
    C[:, :ny] = np.eye(ny)
    return A, B, C


def static_gain(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64]) -> NDArray[np.float64]:
    """Steady-state gain C (I - A)^-1 B: K of rise per unit of input."""
    n = A.shape[0]
    gain: NDArray[np.float64] = C @ sla.solve(np.eye(n) - A, B)
    return gain


def check_physical(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64], *,
                   output_ids: Sequence[str], input_ids: Sequence[str],
                   stability_margin: float = STABILITY_MARGIN,
                   negative_gain_tolerance: float = NEGATIVE_GAIN_TOLERANCE) -> dict[str, Any]:
    """Refuse a model that is not stable or whose static gains are not physical.

    Checks, in order: all matrices finite; spectral radius of A below
    1 - ``stability_margin``; every static gain (output i, heater j) at least
    -``negative_gain_tolerance`` times the largest gain (more power never cools
    a sensor); every output heated by at least one heater.

    Returns
    -------
    dict with ``spectral_radius``, ``min_gain_k``, ``max_gain_k`` (K per unit duty).

    Raises
    ------
    ModelRefusedError
        Naming the failed test and, for gains, the output and heater concerned.
    """
    for name, M in (("A", A), ("B", B), ("C", C)):
        if not np.all(np.isfinite(M)):
            raise ModelRefusedError(f"model refused: matrix {name} has non-finite entries")
    rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
    if rho >= 1.0 - stability_margin:
        raise ModelRefusedError(
            f"model refused: unstable, spectral radius of A is {rho:.6f} (must be < {1.0 - stability_margin:.6f})")
    G = static_gain(A, B, C)
    gmax = float(G.max())
    if not gmax > MIN_STATIC_GAIN_K:
        raise ModelRefusedError(f"model refused: no positive static gain (largest {gmax:.4g} K per unit duty)")
    i, j = (int(k) for k in np.unravel_index(int(np.argmin(G)), G.shape))
    if G[i, j] < -negative_gain_tolerance * gmax:
        raise ModelRefusedError(
            f"model refused: static gain of {output_ids[i]} to heater {input_ids[j]} is {G[i, j]:.4g} K per "
            f"unit duty (more power would cool the sensor; tolerance {-negative_gain_tolerance * gmax:.4g})")
    row_max = G.max(axis=1)
    cold = np.flatnonzero(row_max <= 0)
    if cold.size:
        raise ModelRefusedError(f"model refused: output {output_ids[int(cold[0])]} is heated by no heater")
    return {"spectral_radius": rho, "min_gain_k": float(G.min()), "max_gain_k": gmax}
