"""Kalman perturbation observer on the augmented ROM (paper Eqs. ROM_ss_eq_ext, Kalman1..5).

The observer runs once per control period Ts on the augmented model
X_m = [X; P] (the perturbations P are random walks). Each call to
:meth:`PerturbationObserver.update` takes the readings at time t and the duties
that were applied over the last period [t-1, t):

1. prediction, Eq. Kalman1: X~ = A_m X^(t-1) + B_m U(t-1);
2. prediction covariance, Eq. Kalman2: P~ = A_m P A_m^T + C_q;
3. gain, Eq. Kalman3: K = P~ H^T (H P~ H^T + C_s)^-1, with H the rows of C_m
   of the valid measured channels only;
4. update, Eq. Kalman4: X^ = X~ + K (z - H X~);
5. covariance, Eq. Kalman5: P = (I - K H) P~ (evaluated in the Joseph form
   (I - K H) P~ (I - K H)^T + K C_s K^T, equal for this K and symmetric
   positive semi-definite in floating point).

A reading that is NaN or masked is left out of H, z and C_s for that step, so
it never reaches the state; with no valid reading the posterior is the
prediction. All 14 outputs (T1..T14) come out of C_m X^, so the virtual nodes
(T7..T14) are estimated from the control sensors alone.

``steady_state=True`` replaces steps 2, 3 and 5 by the stationary gain of the
discrete algebraic Riccati equation (``scipy.linalg.solve_discrete_are``)
while every measured channel is valid; when some are masked the time-varying
recursion runs from the stationary covariance, and the fixed gain returns as
soon as all channels are valid again.

Periods without a reading (cycles that did not run, a daemon restarted from a
checkpoint after a downtime): :meth:`PerturbationObserver.propagate` applies
steps 1 and 2 alone, once per missed period, with the duties applied over each
(heaters off during a downtime). This is the Kalman filter's own answer to
missing measurements (the posterior of a step without data is its prediction),
so the next :meth:`~PerturbationObserver.update` corrects a prior that is at the
right time and whose covariance has grown by C_q per missed period: the
measured outputs are pulled to the readings, and the unmeasured virtual nodes
and the perturbations follow the model's cool-down instead of being held at
their values of the last cycle. Re-initialising from the readings instead would
assume a steady state (wrong after a cool-down) and drop the perturbation
estimate. After a propagation the time-varying recursion runs until the
covariance is back within :data:`STATIONARY_RETURN_RTOL` of the stationary one.

Units: readings C; the state holds rises above ``ambient_c`` in K, duties
0..1 and the perturbation powers (W for the ROMs of :mod:`rtmd.model.rom`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike, NDArray

from rtmd.estimation.estimate import ObserverEstimate
from rtmd.model.statespace import AugmentedModel

__all__ = [
    "PerturbationObserver",
    "DEFAULT_CQ_OUTPUT_K2",
    "DEFAULT_CQ_PERTURBATION",
    "DEFAULT_CS_K2",
    "DEFAULT_P0_OUTPUT_K2",
    "DEFAULT_P0_PERTURBATION",
    "DETECTABILITY_TOL",
    "STATIONARY_RETURN_RTOL",
]

#: Model uncertainty of the one-step output prediction, K^2 per step (diagonal of C_q on Y_t):
#: the shipped ROM's held-out one-step RMS error is 0.13 K with 0.105 K of sensor noise in it,
#: leaving about 0.08 K of model error (``rtmd identify`` order table).
DEFAULT_CQ_OUTPUT_K2 = 0.08 ** 2
#: Random-walk variance of each perturbation state per step (W^2 for P in W).
DEFAULT_CQ_PERTURBATION = 5.0 ** 2
#: Sensor variance, K^2: noise sigma 0.1 C plus the 0.1 C reporting step (0.1^2 / 12).
DEFAULT_CS_K2 = 0.1 ** 2 + 0.1 ** 2 / 12.0
#: Initial variance of the current outputs, K^2 (unmeasured virtual nodes are uncertain at start).
DEFAULT_P0_OUTPUT_K2 = 2.0 ** 2
#: Initial variance of each perturbation state (W^2 for P in W).
DEFAULT_P0_PERTURBATION = 100.0 ** 2
#: Modes of A_m with modulus above 1 - this are checked for detectability (PBH test).
DETECTABILITY_TOL = 1e-9
#: After a propagation, the stationary gain returns once ||P - P_ss|| <= this x ||P_ss|| (Frobenius).
STATIONARY_RETURN_RTOL = 1e-3
#: State keys of :meth:`PerturbationObserver.get_state`.
_STATE_KEYS = ("x", "x_prev", "P", "ambient_c", "n_states", "measured")


def _as_covariance(value: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """A scalar (times I), a diagonal (n,) or a full (n, n) covariance, checked symmetric PSD-ish."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.ndim == 1:
        if a.shape != (n,):
            raise ValueError(f"{name}: diagonal must have {n} entries, got {a.shape[0]}")
        a = np.diag(a)
    if a.shape != (n, n):
        raise ValueError(f"{name}: must be a scalar, ({n},) or ({n}, {n}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values")
    if not np.allclose(a, a.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{name}: must be symmetric")
    if np.min(np.linalg.eigvalsh(a)) < -1e-9 * max(1.0, float(np.abs(a).max())):
        raise ValueError(f"{name}: must be positive semi-definite")
    return a


class PerturbationObserver:
    """Kalman filter of Eqs. Kalman1..5 on an :class:`AugmentedModel`.

    Parameters
    ----------
    model : the augmented ROM (Eq. ROM_ss_eq_ext); outputs are rises above ambient, K.
    measured : output indices that have a sensor (default T1..T6, indices 0..5).
    cq : model covariance C_q: a full (n, n) matrix or its (n,) diagonal over the augmented
        state. None builds it from ``cq_output_k2`` on the current outputs (the rows of C_m)
        and ``cq_perturbation`` on each perturbation state (the lag states are exact shifts).
    cs : sensor covariance C_s, K^2: scalar, (n_meas,) or (n_meas, n_meas). None: 0.1 C noise + 0.1 C step.
    steady_state : use the stationary (DARE) gain while all measured channels are valid.
    ambient_c : ambient temperature the rises are relative to, C.
    cq_output_k2, cq_perturbation : the structured default of ``cq`` (K^2, and the P units squared).
    p0_output_k2, p0_perturbation : initial covariance on the current outputs and on P.
    """

    def __init__(self, model: AugmentedModel, *, measured: Sequence[int] = range(6),
                 cq: ArrayLike | None = None, cs: ArrayLike | None = None, steady_state: bool = False,
                 ambient_c: float, cq_output_k2: float = DEFAULT_CQ_OUTPUT_K2,
                 cq_perturbation: float = DEFAULT_CQ_PERTURBATION,
                 p0_output_k2: float = DEFAULT_P0_OUTPUT_K2,
                 p0_perturbation: float = DEFAULT_P0_PERTURBATION) -> None:
        self.model = model
        n, n_p = model.n_states, model.n_perturbations
        self.measured = np.asarray(list(measured), dtype=int)
        if self.measured.size == 0:
            raise ValueError("PerturbationObserver: at least one measured output is required")
        if np.any(self.measured < 0) or np.any(self.measured >= model.n_outputs) \
                or np.unique(self.measured).size != self.measured.size:
            raise ValueError(f"PerturbationObserver.measured: indices must be distinct in 0..{model.n_outputs - 1}, "
                             f"got {self.measured.tolist()}")
        if not np.isfinite(ambient_c):
            raise ValueError(f"PerturbationObserver.ambient_c must be finite, got {ambient_c}")
        self.ambient_c = float(ambient_c)
        self.n_meas = int(self.measured.size)
        self._A = model.A_m
        self._B = model.B_m
        self._C = model.C_m
        self._H = model.C_m[self.measured]
        out_diag = np.clip(np.diag(self._C.T @ self._C), 0.0, 1.0)
        p_diag = np.zeros(n)
        p_diag[n - n_p:] = 1.0
        self.cq = (_as_covariance(cq, n, "cq") if cq is not None
                   else np.diag(cq_output_k2 * out_diag + cq_perturbation * p_diag))
        self.cs = _as_covariance(DEFAULT_CS_K2 if cs is None else cs, self.n_meas, "cs")
        # Initial uncertainty: an unknown level per output, shared by its current value and all its
        # delayed copies (a steady state with unknown temperatures), plus the perturbations.
        V = self._output_lag_indicator()
        self._P0 = p0_output_k2 * (V @ V.T) + np.diag(p0_perturbation * p_diag)
        self.steady_state = bool(steady_state)
        self._K_ss: NDArray[np.float64] | None = None
        self._P_ss: NDArray[np.float64] | None = None
        if self.steady_state:
            self._check_detectable()
            try:
                P_prior = sla.solve_discrete_are(self._A.T, self._H.T, self.cq, self.cs)
            except (np.linalg.LinAlgError, ValueError) as err:
                raise ValueError(f"PerturbationObserver: no stationary Kalman gain for this model and "
                                 f"sensor set (not detectable from outputs {self.measured.tolist()}?): {err}") from None
            S = self._H @ P_prior @ self._H.T + self.cs
            self._K_ss = sla.solve(S, self._H @ P_prior, assume_a="pos").T
            I_KH = np.eye(n) - self._K_ss @ self._H
            self._P_ss = I_KH @ P_prior @ I_KH.T + self._K_ss @ self.cs @ self._K_ss.T
        self._x: NDArray[np.float64] | None = None
        self._x_prev: NDArray[np.float64] | None = None
        self._P: NDArray[np.float64] | None = None
        self._off_stationary = False  # a propagation moved P off P_ss: time-varying until it is back
        self.estimate: ObserverEstimate | None = None

    # ------------------------------------------------------------ helpers
    def _check_detectable(self) -> None:
        """PBH test: every mode of A_m with |lambda| >= 1 must be seen by the measured outputs."""
        n = self.n_states
        lam = np.linalg.eigvals(self._A)
        marginal = lam[np.abs(lam) >= 1.0 - DETECTABILITY_TOL]
        for mu in np.unique(np.round(marginal, 9)):
            M = np.vstack([mu * np.eye(n) - self._A, self._H])
            if np.linalg.matrix_rank(M) < n:
                raise ValueError(f"PerturbationObserver: no stationary Kalman gain, the mode at {mu:.6g} of the "
                                 f"augmented model is not detectable from outputs {self.measured.tolist()} "
                                 f"({self.model.n_perturbations} perturbations need at least as many "
                                 f"independent sensors)")

    def _output_lag_indicator(self) -> NDArray[np.float64]:
        """(n, n_outputs) indicator of each output's state and of its delayed copies in X_m.

        An output's current value is the state C_m selects; a delayed copy is a row of
        A_m that is a unit vector onto the previous one, with no input (Eq. ROM_ss_eq's
        shift blocks).
        """
        n = self.n_states
        V = np.zeros((n, self.model.n_outputs))
        A, B = self._A, self._B
        unit = (np.count_nonzero(A, axis=1) == 1) & (np.count_nonzero(B, axis=1) == 0)
        source = np.where(unit, np.argmax(A != 0, axis=1), -1)
        shift = unit & (A[np.arange(n), np.maximum(source, 0)] == 1.0)
        for k in range(self.model.n_outputs):
            nz = np.flatnonzero(self._C[k])
            if nz.size != 1:
                continue
            chain = [int(nz[0])]
            while True:
                nxt = np.flatnonzero(shift & (source == chain[-1]))
                if nxt.size != 1 or int(nxt[0]) in chain:
                    break
                chain.append(int(nxt[0]))
            V[chain, k] = 1.0
        return V

    @property
    def n_states(self) -> int:
        """Augmented state dimension."""
        return self.model.n_states

    @property
    def initialized(self) -> bool:
        """Whether :meth:`initialize` or :meth:`set_state` has run."""
        return self._x is not None

    @property
    def covariance(self) -> NDArray[np.float64]:
        """Posterior state covariance P (copy)."""
        self._require_init()
        assert self._P is not None
        return self._P.copy()

    def _require_init(self) -> None:
        if self._x is None:
            raise RuntimeError("PerturbationObserver: call initialize() or set_state() first")

    def _check_readings(self, z_c: ArrayLike, valid: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        z = np.asarray(z_c, dtype=float)
        if z.shape != (self.n_meas,):
            raise ValueError(f"readings must have {self.n_meas} entries (outputs {self.measured.tolist()}), "
                             f"got shape {z.shape}")
        ok = np.isfinite(z)
        if valid is not None:
            v = np.asarray(valid)
            if v.shape != (self.n_meas,) or v.dtype != np.bool_:
                raise ValueError(f"valid must be a boolean mask of {self.n_meas} entries, got {v.dtype} {v.shape}")
            ok &= v
        return np.where(ok, z - self.ambient_c, 0.0), ok

    def _check_duties(self, u: ArrayLike, name: str) -> NDArray[np.float64]:
        a = np.asarray(u, dtype=float)
        if a.shape != (self.model.n_inputs,):
            raise ValueError(f"{name} must have {self.model.n_inputs} duties, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains non-finite duties")
        return a

    def _make_estimate(self, innovation_k: NDArray[np.float64], ok: NDArray[np.bool_]) -> ObserverEstimate:
        assert self._x is not None and self._x_prev is not None
        n_p = self.model.n_perturbations
        est = ObserverEstimate(
            x_m=self._x.copy(), dx_m=self._x - self._x_prev, y_rise_k=self._C @ self._x,
            ambient_c=self.ambient_c, perturbation=self._x[self.n_states - n_p:].copy(),
            innovation_c=np.where(ok, innovation_k, np.nan), valid=ok.copy(),
        )
        self.estimate = est
        return est

    # --------------------------------------------------------- life cycle
    def initialize(self, readings_c: ArrayLike, u_prev: ArrayLike, valid: ArrayLike | None = None) -> ObserverEstimate:
        """Start at the steady state of the model that matches the readings.

        With duties ``u_prev`` held, the perturbations P are the Bayesian least-squares
        fit (readings weighted by C_s, P by its initial covariance) of the steady-state
        outputs to the valid readings; the whole state is the steady state with that P.

        Parameters
        ----------
        readings_c : (n_meas,) readings of the measured channels, C (NaN = unavailable).
        u_prev : (n_u,) duties held before the start, 0..1.
        valid : optional boolean mask of usable readings.
        """
        z, ok = self._check_readings(readings_c, valid)
        u = self._check_duties(u_prev, "u_prev")
        n, n_p = self.n_states, self.model.n_perturbations
        n_x = n - n_p
        A, Bp, B = self._A[:n_x, :n_x], self._A[:n_x, n_x:], self._B[:n_x]
        M = np.eye(n_x) - A
        x_u = sla.solve(M, B @ u)
        x_p = sla.solve(M, Bp) if n_p else np.zeros((n_x, 0))
        H = self._C[self.measured][:, :n_x]
        p = np.zeros(n_p)
        if ok.any() and n_p:
            # Bayesian least squares: readings weighted by C_s^-1, P pulled to 0 by its initial
            # covariance, so directions the sensors barely see are not fitted to noise.
            G = H[ok] @ x_p
            R = self.cs[np.ix_(ok, ok)]
            P0p = self._P0[n_x:, n_x:]
            S = G @ P0p @ G.T + R
            p = P0p @ G.T @ sla.solve(S, z[ok] - H[ok] @ x_u, assume_a="pos")
        x = np.concatenate([x_u + x_p @ p, p])
        self._off_stationary = False
        self._x = x
        self._x_prev = x.copy()
        self._P = self._P_ss.copy() if self._P_ss is not None else self._P0.copy()
        return self._make_estimate(np.where(ok, z - self._H @ x, 0.0), ok)

    def predict(self, u_applied: ArrayLike) -> NDArray[np.float64]:
        """Prior X~ for the next update (Eq. Kalman1), without changing the observer."""
        self._require_init()
        return self._A @ self._x + self._B @ self._check_duties(u_applied, "u_applied")

    def propagate(self, u_periods: ArrayLike) -> ObserverEstimate:
        """Periods without readings: steps 1 and 2 (Eqs. Kalman1, Kalman2) alone, once per row.

        Parameters
        ----------
        u_periods : (n, n_u) duties applied over each missed period, in order, 0..1 (n may be 0).

        Returns
        -------
        ObserverEstimate
            The prediction after the last period (no innovation: every reading is reported invalid).
        """
        self._require_init()
        assert self._x is not None and self._P is not None
        U = np.asarray(u_periods, dtype=float)
        if U.ndim != 2 or U.shape[1] != self.model.n_inputs:
            raise ValueError(f"u_periods must have shape (n, {self.model.n_inputs}), got {U.shape}")
        for k in range(U.shape[0]):
            u = self._check_duties(U[k], f"u_periods[{k}]")
            self._x_prev = self._x
            self._x = self._A @ self._x + self._B @ u                        # Eq. Kalman1
            self._P = self._A @ self._P @ self._A.T + self.cq                # Eq. Kalman2
        if U.shape[0] and self._K_ss is not None:
            self._off_stationary = True
        if not (np.all(np.isfinite(self._x)) and np.all(np.isfinite(self._P))):
            raise FloatingPointError("PerturbationObserver: non-finite state after the propagation")
        ok = np.zeros(self.n_meas, dtype=bool)
        return self._make_estimate(np.zeros(self.n_meas), ok)

    def update(self, z_c: ArrayLike, u_applied: ArrayLike, valid: ArrayLike | None = None) -> ObserverEstimate:
        """One observer cycle: predict with the duties of the last period, correct with the valid readings.

        Parameters
        ----------
        z_c : (n_meas,) readings now, C; NaN entries are ignored.
        u_applied : (n_u,) duties applied over the last period, 0..1.
        valid : optional boolean mask; False entries are ignored (failed sensors).

        Returns
        -------
        ObserverEstimate
        """
        self._require_init()
        assert self._x is not None and self._P is not None
        z, ok = self._check_readings(z_c, valid)
        u = self._check_duties(u_applied, "u_applied")
        x_prior = self._A @ self._x + self._B @ u                       # Eq. Kalman1
        innovation = z - self._H @ x_prior
        all_valid = bool(ok.all())
        if self._K_ss is not None and all_valid and not self._off_stationary:
            x_post = x_prior + self._K_ss @ innovation                   # Eq. Kalman4 (stationary gain)
            assert self._P_ss is not None
            P_post = self._P_ss
        else:
            P_prior = self._A @ self._P @ self._A.T + self.cq            # Eq. Kalman2
            if ok.any():
                H, R = self._H[ok], self.cs[np.ix_(ok, ok)]
                S = H @ P_prior @ H.T + R
                K = sla.solve(S, H @ P_prior, assume_a="pos").T          # Eq. Kalman3
                x_post = x_prior + K @ innovation[ok]                    # Eq. Kalman4
                I_KH = np.eye(self.n_states) - K @ H
                P_post = I_KH @ P_prior @ I_KH.T + K @ R @ K.T           # Eq. Kalman5 (Joseph form)
                P_post = 0.5 * (P_post + P_post.T)
            else:
                x_post, P_post = x_prior, P_prior
        if not (np.all(np.isfinite(x_post)) and np.all(np.isfinite(P_post))):
            raise FloatingPointError("PerturbationObserver: non-finite state after the update")
        if self._off_stationary and self._P_ss is not None and \
                np.linalg.norm(P_post - self._P_ss) <= STATIONARY_RETURN_RTOL * np.linalg.norm(self._P_ss):
            self._off_stationary = False
        self._x_prev = self._x
        self._x = x_post
        self._P = P_post
        return self._make_estimate(innovation, ok)

    # -------------------------------------------------------- checkpoints
    def get_state(self) -> dict:
        """Plain, JSON-serializable snapshot (lists and floats) for a daemon checkpoint."""
        self._require_init()
        assert self._x is not None and self._x_prev is not None and self._P is not None
        return {"x": self._x.tolist(), "x_prev": self._x_prev.tolist(), "P": self._P.tolist(),
                "ambient_c": self.ambient_c, "n_states": self.n_states, "measured": self.measured.tolist(),
                "off_stationary": self._off_stationary}

    def set_state(self, state: dict) -> None:
        """Restore a snapshot of :meth:`get_state`; refuses one of another model or sensor set."""
        if not isinstance(state, dict):
            raise ValueError("observer state must be a dict")
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ValueError(f"observer state lacks {', '.join(missing)}")
        n = self.n_states
        if int(state["n_states"]) != n:
            raise ValueError(f"observer state has {state['n_states']} states, this model has {n}")
        if list(state["measured"]) != self.measured.tolist():
            raise ValueError(f"observer state was for outputs {state['measured']}, this observer measures "
                             f"{self.measured.tolist()}")
        x = np.asarray(state["x"], dtype=float)
        x_prev = np.asarray(state["x_prev"], dtype=float)
        P = np.asarray(state["P"], dtype=float)
        if x.shape != (n,) or x_prev.shape != (n,) or P.shape != (n, n):
            raise ValueError(f"observer state arrays have shapes {x.shape}, {x_prev.shape}, {P.shape}; "
                             f"expected ({n},), ({n},), ({n}, {n})")
        amb = float(state["ambient_c"])
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(x_prev)) and np.all(np.isfinite(P))
                and np.isfinite(amb)):
            raise ValueError("observer state contains non-finite values")
        self._x, self._x_prev, self._P = x, x_prev, P
        self._off_stationary = bool(state.get("off_stationary", False))  # absent in older checkpoints
        self.ambient_c = amb
        self._make_estimate(np.zeros(self.n_meas), np.ones(self.n_meas, dtype=bool))
