"""The cavity surface field in the MPC's cost (issue 17): spread around its mean, mean on the reference.

With the field map F = C_f X_m (:mod:`rtmd.model.field`, rises above ambient in K at the n_f cavity
surface nodes, area weights w summing to 1), the field predicted k steps ahead from the observer's
X_m(t) and the absolute duties U(t+j) of the plan (held after the control horizon Nc) is

    F_k = C_f A_m^k X_m(t) + sum_{j<k} C_f A_m^(k-1-j) B_m U(t+j)     (Eq. ROM_ss_eq_ext, iterated),

and the MPC adds, over the prediction horizon k = 1..Np,

    J_f = sum_k [ q_s sum_i w_i (F_k,i - Fbar_k)^2 + q_m (Fbar_k - r_k)^2 ],   Fbar_k = w' F_k,

the area-weighted spread of the surface around its mean (q_s, per K^2) and the tracking of the
reference rise r_k by the surface mean (q_m, per K^2), next to the sensor terms Q and the move
terms R of :mod:`rtmd.control.mpc`, which are kept. J_f is quadratic in the plan with a constant
Hessian: J_f = F' (I kron M) F - 2 q_m r' (I kron w') F + const, M = q_s (diag w - w w') + q_m w w';
so it adds a constant block to the QP's P and a term linear in X_m and r to its q, and the QP keeps
its size, its constraints and its solver. Precomputed once per model: the n_f-row products are
reduced to (Nc m x Nc m), (Nc m x n_m) and (Nc m x Np) gains; the parametrisation U = S v of
the symmetric variant is applied to them per QP structure.

On a ramp the surface cannot be homogeneous (the steel between the heaters and the cavity lags;
docs/floor.md: the whole-ramp floor is about 5 C max-min), and weighing its spread there only pulls
the sensors apart (S2, T1..T6 avg,global +0.1 C with the full weight). So each predicted instant k
carries a factor c_k on both terms: 1 where the reference holds (r_{k+1} = r_k), ``ramp_factor``
where it moves (:func:`ramp_pattern`); the Hessian then depends on the pattern of the horizon, and
the blocks are precomputed per step and summed per pattern (a handful per ramp; cached by the MPC).

Units: rises K, duties 0..1, weights per K^2 (as Q).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rtmd.model.field import FieldMap
from rtmd.model.statespace import AugmentedModel

__all__ = ["FIELD_MEAN_WEIGHT", "FIELD_RAMP_FACTOR", "FIELD_SPREAD_WEIGHT", "REFERENCE_STEADY_TOL_C",
           "FieldCost", "FieldCostTerms", "ramp_pattern"]

#: q_s: weight on the squared area-weighted spread of the predicted surface, per K^2 per step.
#: Chosen once on S1 (docs/field.md, "Choosing the weights": of 10, 30, 100 and 300 the one that keeps the
#: 14-point indicators within +0.05 C of the variant without it), not per scenario.
FIELD_SPREAD_WEIGHT = 10.0
#: q_m: weight on the squared error of the surface mean against the reference, per K^2 per step
#: (the 14 sensor terms already weigh the mean of the points 14 times Q).
FIELD_MEAN_WEIGHT = 1.0
#: c_k at predicted instants where the reference moves (a ramp), against 1 where it holds. Chosen once
#: (docs/field.md, "The field cost on ramps"): of 0, 0.1, 0.3 and 1 on the nominal and the two combined
#: plants that were worst, S1 and S2, the largest that keeps every 14-point (S1) and T1..T6 (S2)
#: indicator within +0.05 C of the variant without the field cost (1: +0.12 C; 0.3: +0.06 C; 0.1: +0.04 C).
FIELD_RAMP_FACTOR = 0.1
#: Reference change between two control instants below which the reference counts as holding, C.
REFERENCE_STEADY_TOL_C = 1e-6


def ramp_pattern(reference_c: NDArray[np.float64], *, tol_c: float = REFERENCE_STEADY_TOL_C) -> tuple[bool, ...]:
    """Which predicted instants k = 1..Np are on a ramp: the reference moves from instant k to k+1
    (the last instant: from k-1 to k). ``reference_c`` (Np,) in C (or rises in K)."""
    r = np.asarray(reference_c, dtype=np.float64).reshape(-1)
    if r.size < 2:
        return (False,) * r.size
    step = np.abs(np.diff(r)) > tol_c
    return tuple(bool(b) for b in np.append(step, step[-1]))


@dataclass(frozen=True)
class FieldCostTerms:
    """The field cost in the QP's variables z = stacked v (U_k = S v_k): J_f / 2 = z' P z / 2 + q' z + c.

    Attributes
    ----------
    P : (Nc n_v, Nc n_v) Hessian block added to the QP's P.
    Kx : (Nc n_v, n_m) q gain on X_m. Kr : (Nc n_v, Np) q gain on the reference rises (q += Kx x - Kr r).
    """

    P: NDArray[np.float64]
    Kx: NDArray[np.float64]
    Kr: NDArray[np.float64]


class FieldCost:
    """J_f of the module docstring for one augmented ROM, field map, horizon and control horizon.

    Parameters
    ----------
    model : the augmented ROM (Eq. ROM_ss_eq_ext) the MPC predicts with.
    field_map : its surface field map (C_f over the ROM state; zeros over the perturbations).
    horizon, nc : Np and Nc (moves held after Nc).
    spread_weight, mean_weight : q_s and q_m, per K^2.
    """

    def __init__(self, model: AugmentedModel, field_map: FieldMap, *, horizon: int, nc: int,
                 spread_weight: float = FIELD_SPREAD_WEIGHT, mean_weight: float = FIELD_MEAN_WEIGHT,
                 ramp_factor: float = FIELD_RAMP_FACTOR) -> None:
        if not (np.isfinite(spread_weight) and spread_weight >= 0 and np.isfinite(mean_weight) and mean_weight >= 0):
            raise ValueError(f"field cost weights must be finite and >= 0, got q_s={spread_weight}, q_m={mean_weight}")
        if not (np.isfinite(ramp_factor) and 0 <= ramp_factor <= 1):
            raise ValueError(f"field cost ramp factor must be in 0..1, got {ramp_factor}")
        self.ramp_factor = float(ramp_factor)
        if not 1 <= nc <= horizon:
            raise ValueError(f"control horizon {nc} must be in 1..{horizon}")
        A, B = model.A_m, model.B_m
        n_m, m = A.shape[0], B.shape[1]
        Cf = field_map.augmented(n_m)
        w = field_map.weights
        self.horizon, self.nc, self.m = int(horizon), int(nc), int(m)
        self.spread_weight, self.mean_weight = float(spread_weight), float(mean_weight)
        self.n_nodes = field_map.n_nodes
        Mw = self.spread_weight * (np.diag(w) - np.outer(w, w)) + self.mean_weight * np.outer(w, w)
        # markov[k] = C_f A^k B (k = 0..Np-1), phi[k] = C_f A^(k+1) (k = 0..Np-1)
        CfA = Cf
        markov, phi = [], []
        for _ in range(horizon):
            markov.append(CfA @ B)
            CfA = CfA @ A
            phi.append(CfA)
        # Gamma block (k, j) for step k+1 and move j (moves >= Nc are the last one held)
        # per predicted instant k: its Hessian, X_m and reference blocks (summed with c_k per pattern)
        self._H_k = np.zeros((horizon, nc * m, nc * m))
        self._Kx_k = np.zeros((horizon, nc * m, n_m))
        self._Kr_k = np.zeros((horizon, nc * m))
        for k in range(horizon):
            G_k = np.zeros((self.n_nodes, nc * m))
            for j in range(k + 1):
                jj = min(j, nc - 1)
                G_k[:, jj * m:(jj + 1) * m] += markov[k - j]
            GM = G_k.T @ Mw
            self._H_k[k] = GM @ G_k
            self._Kx_k[k] = GM @ phi[k]
            self._Kr_k[k] = self.mean_weight * (G_k.T @ w)
        # the predictions themselves are run forward from A, B (:meth:`predicted_rises`): the stacked
        # C_f A^k and its plan response would hold 5 MB for the cost a cycle reports
        self._A, self._B = A, B
        self._Cf, self._w = Cf, w

    def step_factors(self, ramp: tuple[bool, ...] | None = None) -> NDArray[np.float64]:
        """c_k (Np,): 1 at holding instants, ``ramp_factor`` at ramp ones (``ramp`` None: all hold)."""
        if ramp is None:
            return np.ones(self.horizon)
        if len(ramp) != self.horizon:
            raise ValueError(f"ramp pattern has {len(ramp)} instants, the horizon {self.horizon}")
        return np.where(np.asarray(ramp, dtype=bool), self.ramp_factor, 1.0)

    def pattern_key(self, reference_rise: NDArray[np.float64]) -> tuple[bool, ...] | None:
        """The ramp pattern of this horizon's reference, or None when it cannot change the cost
        (``ramp_factor`` 1: one Hessian for every reference)."""
        if self.ramp_factor == 1.0:
            return None
        pattern = ramp_pattern(np.asarray(reference_rise, dtype=np.float64)[: self.horizon])
        return pattern if any(pattern) else None

    def terms(self, S: NDArray[np.float64], ramp: tuple[bool, ...] | None = None) -> FieldCostTerms:
        """The QP blocks for the parametrisation U_k = S v_k (S: m x n_v; the identity without symmetry)
        and the ramp pattern ``ramp`` of the horizon (None: every instant holds)."""
        if S.shape[0] != self.m:
            raise ValueError(f"S has {S.shape[0]} rows, the model {self.m} inputs")
        c = self.step_factors(ramp)
        H = np.einsum("k,kij->ij", c, self._H_k)
        Kx = np.einsum("k,kij->ij", c, self._Kx_k)
        Kr = (self._Kr_k * c[:, None]).T
        Sk = np.kron(np.eye(self.nc), S)
        P = Sk.T @ (0.5 * (H + H.T)) @ Sk
        return FieldCostTerms(P=np.asarray(0.5 * (P + P.T), dtype=np.float64),
                              Kx=np.asarray(Sk.T @ Kx, dtype=np.float64),
                              Kr=np.asarray(Sk.T @ Kr, dtype=np.float64))

    def predicted_rises(self, x_m: NDArray[np.float64], plan_u: NDArray[np.float64]) -> NDArray[np.float64]:
        """(Np, n_nodes) predicted field rises (K) from X_m and a plan of absolute duties (Nc, m)."""
        U = np.asarray(plan_u, dtype=float)
        if U.shape != (self.nc, self.m):
            raise ValueError(f"plan must be ({self.nc}, {self.m}) duties, got {U.shape}")
        x = np.asarray(x_m, dtype=float)
        X = np.empty((self.horizon, x.size))
        for k in range(self.horizon):   # X_m at instants 1..Np: x_{k+1} = A x_k + B U_min(k, Nc-1)
            x = self._A @ x + self._B @ U[min(k, self.nc - 1)]
            X[k] = x
        return np.asarray(X @ self._Cf.T, dtype=np.float64)

    def cost(self, x_m: NDArray[np.float64], plan_u: NDArray[np.float64], ref_rise: NDArray[np.float64]) -> float:
        """J_f of a plan (Nc, m) of absolute duties against the reference rises (Np,), K^2-weighted,
        with the c_k of the reference's ramp pattern."""
        F = self.predicted_rises(x_m, plan_u)
        mean = F @ self._w
        spread2 = ((F - mean[:, None]) ** 2) @ self._w
        r = np.asarray(ref_rise, dtype=float)[: self.horizon]
        c = self.step_factors(self.pattern_key(r))
        return float(np.sum(c * (self.spread_weight * spread2 + self.mean_weight * (mean - r) ** 2)))
