"""Increment-form prediction model of the MPC (Eqs. MPC_sv_ext, MPC_ss_ext, MPC_eq, MPC_optimalU).

From the augmented ROM X_m(t+1) = A_m X_m(t) + B_m U(t), Y_m = C_m X_m
(Eq. ROM_ss_eq_ext, rises above ambient in K, duties 0..1):

- extended state X_e = [dX_m; Y_m] (Eq. MPC_sv_ext) with
  A_e = [[A_m, 0], [C_m A_m, I]], B_e = [B_m; C_m B_m], C_e = [0, I] (Eq. MPC_ss_ext);
- stacked prediction Y = F X_e + G dU over Np steps (Eq. MPC_eq), with
  F = [C_e A_e; ...; C_e A_e^Np] and G the block lower-triangular Toeplitz
  matrix of the Markov parameters C_e A_e^k B_e (which are the step-response
  coefficients of the ROM);
- a control horizon Nc <= Np keeps the first Nc block columns of G (moves
  after Nc are blocked: dU_k = 0 for k >= Nc);
- the unconstrained optimum dU = (G'QG + R)^-1 G'Q (Ref - F X_e) (Eq. MPC_optimalU).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from rtmd.model.statespace import AugmentedModel

__all__ = [
    "ExtendedModel",
    "Prediction",
    "extended_model",
    "extended_state",
    "prediction_matrices",
    "unconstrained_increments",
]


@dataclass(frozen=True)
class ExtendedModel:
    """X_e(t+1) = A_e X_e(t) + B_e dU(t); Y_e = C_e X_e (Eq. MPC_ss_ext).

    Attributes
    ----------
    A_e : (n_m + n_y, n_m + n_y); B_e : (n_m + n_y, m); C_e : (n_y, n_m + n_y).
    n_m : number of augmented ROM states; n_y : outputs; m : inputs.
    """

    A_e: NDArray[np.float64]
    B_e: NDArray[np.float64]
    C_e: NDArray[np.float64]
    n_m: int
    n_y: int
    m: int


@dataclass(frozen=True)
class Prediction:
    """Prediction matrices of Eq. MPC_eq over ``horizon`` steps, all outputs.

    Attributes
    ----------
    F : (Np n_y, n_e), rows grouped by step (step 1 first), outputs in model order.
    G : (Np n_y, Np m), block (i, j) = C_e A_e^(i-j) B_e for i >= j, K per duty.
    horizon : Np; n_y : outputs; m : inputs.
    """

    F: NDArray[np.float64]
    G: NDArray[np.float64]
    horizon: int
    n_y: int
    m: int

    def G_blocked(self, nc: int) -> NDArray[np.float64]:
        """G restricted to the first ``nc`` moves (Nc <= Np, moves blocked after Nc)."""
        if not 1 <= nc <= self.horizon:
            raise ValueError(f"control horizon {nc} must be in 1..{self.horizon}")
        return self.G[:, : nc * self.m]

    def output_rows(self, output_indices: NDArray[np.int_] | list[int]) -> NDArray[np.int_]:
        """Row indices of F and G for the given outputs at every step (step-major)."""
        idx = np.asarray(output_indices, dtype=int)
        rows: NDArray[np.int_] = (np.arange(self.horizon)[:, None] * self.n_y + idx[None, :]).reshape(-1)
        return rows


def extended_model(model: AugmentedModel) -> ExtendedModel:
    """Build A_e, B_e, C_e of Eq. MPC_ss_ext from the augmented ROM."""
    A_m, B_m, C_m = model.A_m, model.B_m, model.C_m
    n_m, n_y, m = A_m.shape[0], C_m.shape[0], B_m.shape[1]
    A_e = np.block([[A_m, np.zeros((n_m, n_y))], [C_m @ A_m, np.eye(n_y)]])
    B_e = np.vstack([B_m, C_m @ B_m])
    C_e = np.hstack([np.zeros((n_y, n_m)), np.eye(n_y)])
    return ExtendedModel(A_e=A_e, B_e=B_e, C_e=C_e, n_m=n_m, n_y=n_y, m=m)


def extended_state(model: AugmentedModel, x_m: NDArray[np.float64], dx_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """X_e = [dX_m; Y_m] with Y_m = C_m X_m (Eq. MPC_sv_ext), rises in K.

    Raises
    ------
    ValueError
        If ``x_m`` or ``dx_m`` has the wrong length or is not finite.
    """
    x = np.asarray(x_m, dtype=np.float64).reshape(-1)
    dx = np.asarray(dx_m, dtype=np.float64).reshape(-1)
    n = model.n_states
    for name, v in (("x_m", x), ("dx_m", dx)):
        if v.shape != (n,):
            raise ValueError(f"estimate.{name} has {v.size} states, the model has {n}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"estimate.{name} contains NaN/inf at {np.flatnonzero(~np.isfinite(v)).tolist()}")
    return np.concatenate([dx, model.C_m @ x])


def prediction_matrices(ext: ExtendedModel, horizon: int) -> Prediction:
    """F and G of Eq. MPC_eq for ``horizon`` = Np steps (all outputs, all moves)."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    n_y, m = ext.n_y, ext.m
    rows = []  # C_e A_e^k for k = 1..Np
    markov = []  # C_e A_e^k B_e for k = 0..Np-1
    CA = ext.C_e
    for _ in range(horizon):
        markov.append(CA @ ext.B_e)
        CA = CA @ ext.A_e
        rows.append(CA)
    F = np.vstack(rows)
    G = np.zeros((horizon * n_y, horizon * m))
    for i in range(horizon):
        for j in range(i + 1):
            G[i * n_y:(i + 1) * n_y, j * m:(j + 1) * m] = markov[i - j]
    return Prediction(F=F, G=G, horizon=horizon, n_y=n_y, m=m)


def unconstrained_increments(
    F: NDArray[np.float64],
    G: NDArray[np.float64],
    x_e: NDArray[np.float64],
    ref: NDArray[np.float64],
    q_diag: NDArray[np.float64],
    r_weight: float,
) -> NDArray[np.float64]:
    """Closed form dU = (G'QG + R)^-1 G'Q (Ref - F X_e) of Eq. MPC_optimalU.

    Parameters
    ----------
    F, G : prediction matrices restricted to the weighted output rows (and to Nc moves).
    x_e : extended state, K. ref : stacked reference rises, K, one per row of F.
    q_diag : diagonal of Q per row, 1/K^2. r_weight : R = r I, per duty^2.

    Returns
    -------
    The stacked optimal duty increments (no constraints), duty fractions.
    """
    H = G.T @ (q_diag[:, None] * G) + r_weight * np.eye(G.shape[1])
    rhs = G.T @ (q_diag * (ref - F @ x_e))
    du: NDArray[np.float64] = scipy.linalg.solve(H, rhs, assume_a="pos")
    return du
