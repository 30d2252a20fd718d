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

Sensor bias (issue 16): with ``bias_std_c`` set, the filter state is
[X_m; b], b one calibration offset per measured channel (a random constant:
prior N(``bias_prior_c``, ``bias_std_c``^2), random-walk variance
``cq_bias_k2`` per step), and a reading is z_i = C_m,i X_m + b_i + noise. With
T1..T6 alone a constant b is not separable from a perturbation P at a steady
state (both move the readings by a constant); what separates them is when it
shows: a calibration offset is there when the mold is at rest at ambient, where
no heat is flowing and the perturbation heat (the convection the nominal model
gets wrong, the exotherm) is zero. ``initialize(..., at_rest=True)`` is that
start: outputs at ambient within ``p0_rest_output_k2``, P within
``p0_rest_perturbation``, so the spread of the readings goes into b, and b,
known to about the sensor noise from then on, is not re-explained as heat when
the perturbations start to move. By default the offsets are then consider
states (Schmidt-Kalman, ``bias_learning=False``): the updates of a run do not
move them, since with as many sensors as perturbations any steady offset is
exactly explained by P and a run's model error would otherwise leak into them. Neighbours
separate them too: when T7..T14 are fitted they are measured channels like T1..T6 (``measured`` = every fitted
channel, the ``valid`` mask says which read this cycle), and a biased sensor
stands out against them. A commissioning run's offsets are carried in by
``bias_prior_c`` (and its covariance ``bias_cov_k2``). The controllers see the
model's part (``x_m``, and ``y_rise_k`` = C_m X_m: temperatures without the
offsets); the offsets are in ``ObserverEstimate.bias_c``.

Model health (issue 16, item 6): each update reports the normalized innovation
squared NIS = nu^T S^-1 nu (S = H P~ H^T + C_s over the valid channels), which
is chi-square with as many degrees of freedom as valid readings when the model
and its covariances are right (:mod:`rtmd.estimation.health` judges it over a
window), and the standardized innovations nu_i / sqrt(S_ii).

Units: readings C; the state holds rises above ``ambient_c`` in K, duties
0..1, the perturbation powers (W for the ROMs of :mod:`rtmd.model.rom`) and
the offsets b in K.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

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
    "DEFAULT_BIAS_STD_C",
    "DEFAULT_CQ_BIAS_K2",
    "DEFAULT_P0_REST_OUTPUT_K2",
    "DEFAULT_P0_REST_PERTURBATION",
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
#: Prior standard deviation of a thermocouple's calibration offset, C (a good thermocouple on a real
#: mold is calibrated to +-0.5 C, issue 16: that bound is taken as one standard deviation).
DEFAULT_BIAS_STD_C = 0.5
#: Random-walk variance of each offset per step, K^2: 0.05 C of drift over a day of 200 s steps.
DEFAULT_CQ_BIAS_K2 = 0.05 ** 2 / (86400.0 / 200.0)
#: Initial variance of the outputs at a start at rest, K^2: a mold at rest sits at ambient within the
#: noise of one reading (0.1 C).
DEFAULT_P0_REST_OUTPUT_K2 = 0.1 ** 2
#: Initial variance of each perturbation at a start at rest, W^2: no heat flows at ambient, so the
#: heat the nominal model gets wrong is ~0 (1 W against the ~100 W the groups carry in a hold).
DEFAULT_P0_REST_PERTURBATION = 1.0 ** 2
#: Modes of A_m with modulus above 1 - this are checked for detectability (PBH test).
DETECTABILITY_TOL = 1e-9
#: After a propagation, the stationary gain returns once ||P - P_ss|| <= this x ||P_ss|| (Frobenius).
STATIONARY_RETURN_RTOL = 1e-3
#: State keys of :meth:`PerturbationObserver.get_state`.
_STATE_KEYS = ("x", "x_prev", "P", "ambient_c", "n_states", "measured")
#: Layout version of :meth:`PerturbationObserver.get_state` (absent: the model states only, no offsets).
STATE_VERSION = 2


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
    """Kalman filter of Eqs. Kalman1..5 on an :class:`AugmentedModel`, optionally with sensor offsets.

    Parameters
    ----------
    model : the augmented ROM (Eq. ROM_ss_eq_ext); outputs are rises above ambient, K.
    measured : output indices that have a sensor (default T1..T6, indices 0..5); every fitted channel
        belongs here, the ``valid`` mask of each update says which ones read.
    cq : model covariance C_q: a full (n, n) matrix or its (n,) diagonal over the augmented
        state. None builds it from ``cq_output_k2`` on the current outputs (the rows of C_m)
        and ``cq_perturbation`` on each perturbation state (the lag states are exact shifts).
    cs : sensor covariance C_s, K^2: scalar, (n_meas,) or (n_meas, n_meas). None: 0.1 C noise + 0.1 C step.
    steady_state : use the stationary (DARE) gain while all measured channels are valid.
    ambient_c : ambient temperature the rises are relative to, C.
    cq_output_k2, cq_perturbation : the structured default of ``cq`` (K^2, and the P units squared).
    p0_output_k2, p0_perturbation : initial covariance on the current outputs and on P.
    bias_std_c : prior standard deviation of each measured channel's calibration offset, C; None: no
        offset states (the paper's filter).
    bias_prior_c : (n_meas,) prior mean of the offsets, C (a commissioning run's); None: zeros.
    bias_cov_k2 : prior covariance of the offsets, K^2 (scalar, (n_meas,) or full); None: bias_std_c^2.
    cq_bias_k2 : random-walk variance of each offset per step, K^2.
    p0_rest_output_k2, p0_rest_perturbation : initial variances of a start at rest (``initialize``).
    bias_learning : the updates correct the offsets too (Kalman); False (default): the offsets are
        consider states (Schmidt-Kalman, the gain's rows of b are zero and the covariance is the
        Joseph form of that gain): their uncertainty enters every gain of X_m, but only a start at
        rest or ``bias_prior_c`` sets them, so a run's model error (a ramp the heaters cannot
        follow) is never turned into offsets. Measured on the perturbed family (docs/rom.md):
        as good in S1, better in S2 and on every plant with 10 % less heater power.
    """

    def __init__(self, model: AugmentedModel, *, measured: Sequence[int] = range(6),
                 cq: ArrayLike | None = None, cs: ArrayLike | None = None, steady_state: bool = False,
                 ambient_c: float, cq_output_k2: float = DEFAULT_CQ_OUTPUT_K2,
                 cq_perturbation: float = DEFAULT_CQ_PERTURBATION,
                 p0_output_k2: float = DEFAULT_P0_OUTPUT_K2,
                 p0_perturbation: float = DEFAULT_P0_PERTURBATION,
                 bias_std_c: float | None = None, bias_prior_c: ArrayLike | None = None,
                 bias_cov_k2: ArrayLike | None = None, cq_bias_k2: float = DEFAULT_CQ_BIAS_K2,
                 p0_rest_output_k2: float = DEFAULT_P0_REST_OUTPUT_K2,
                 p0_rest_perturbation: float = DEFAULT_P0_REST_PERTURBATION,
                 bias_learning: bool = False) -> None:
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
        self._kwargs = dict(measured=self.measured.tolist(), cq=cq, cs=cs, steady_state=steady_state,
                            ambient_c=float(ambient_c), cq_output_k2=cq_output_k2,
                            cq_perturbation=cq_perturbation, p0_output_k2=p0_output_k2,
                            p0_perturbation=p0_perturbation, bias_std_c=bias_std_c, bias_prior_c=bias_prior_c,
                            bias_cov_k2=bias_cov_k2, cq_bias_k2=cq_bias_k2, p0_rest_output_k2=p0_rest_output_k2,
                            p0_rest_perturbation=p0_rest_perturbation, bias_learning=bias_learning)
        self.bias_learning = bool(bias_learning)
        self.ambient_c = float(ambient_c)
        self.n_meas = int(self.measured.size)
        m = self.n_meas
        # offset states: one per measured channel, or none
        has_bias = bias_std_c is not None or bias_prior_c is not None or bias_cov_k2 is not None
        self.n_bias = m if has_bias else 0
        nb = self.n_bias
        if has_bias:
            if bias_cov_k2 is None:
                std = DEFAULT_BIAS_STD_C if bias_std_c is None else float(bias_std_c)
                if not (np.isfinite(std) and std > 0):
                    raise ValueError("PerturbationObserver.bias_std_c must be a positive number of C, "
                                     f"got {bias_std_c}")
                bias_cov_k2 = std ** 2
            self._bias_cov0 = _as_covariance(bias_cov_k2, m, "bias_cov_k2")
            b0 = np.zeros(m) if bias_prior_c is None else np.asarray(bias_prior_c, dtype=float)
            if b0.shape != (m,) or not np.all(np.isfinite(b0)):
                raise ValueError(f"PerturbationObserver.bias_prior_c must be {m} finite offsets in C (outputs "
                                 f"{self.measured.tolist()}), got {np.asarray(bias_prior_c).tolist()}")
            self._bias0 = b0
            if not (np.isfinite(cq_bias_k2) and cq_bias_k2 >= 0):
                raise ValueError(f"PerturbationObserver.cq_bias_k2 must be >= 0, got {cq_bias_k2}")
        else:
            self._bias_cov0 = np.zeros((0, 0))
            self._bias0 = np.zeros(0)
        self._n_f = n + nb                                   # filter state [X_m; b]
        self._Am = model.A_m
        self._C = model.C_m
        self._A = sla.block_diag(model.A_m, np.eye(nb)) if nb else model.A_m
        self._B = np.vstack([model.B_m, np.zeros((nb, model.n_inputs))]) if nb else model.B_m
        self._H = np.hstack([model.C_m[self.measured], np.eye(m)]) if nb else model.C_m[self.measured]
        out_diag = np.clip(np.diag(self._C.T @ self._C), 0.0, 1.0)
        p_diag = np.zeros(n)
        p_diag[n - n_p:] = 1.0
        cq_m = (_as_covariance(cq, n, "cq") if cq is not None
                else np.diag(cq_output_k2 * out_diag + cq_perturbation * p_diag))
        self.cq = sla.block_diag(cq_m, cq_bias_k2 * np.eye(nb)) if nb else cq_m
        self.cs = _as_covariance(DEFAULT_CS_K2 if cs is None else cs, self.n_meas, "cs")
        # Initial uncertainty: an unknown level per output, shared by its current value and all its
        # delayed copies (a steady state with unknown temperatures), plus the perturbations.
        V = self._output_lag_indicator()
        self._V = V
        self._p_diag = p_diag
        self._P0 = self._pad_bias(p0_output_k2 * (V @ V.T) + np.diag(p0_perturbation * p_diag))
        self._P0_rest = self._pad_bias(p0_rest_output_k2 * (V @ V.T) + np.diag(p0_rest_perturbation * p_diag))
        self.steady_state = bool(steady_state)
        self._K_ss: NDArray[np.float64] | None = None
        self._P_ss: NDArray[np.float64] | None = None
        self._S_ss: NDArray[np.float64] | None = None
        if self.steady_state:
            self._check_detectable()
            try:
                P_prior = sla.solve_discrete_are(self._A.T, self._H.T, self.cq, self.cs)
            except (np.linalg.LinAlgError, ValueError) as err:
                raise ValueError(f"PerturbationObserver: no stationary Kalman gain for this model and "
                                 f"sensor set (not detectable from outputs {self.measured.tolist()}?): {err}") from None
            S = self._H @ P_prior @ self._H.T + self.cs
            self._S_ss = 0.5 * (S + S.T)
            self._K_ss = sla.solve(S, self._H @ P_prior, assume_a="pos").T
            I_KH = np.eye(self._n_f) - self._K_ss @ self._H
            self._P_ss = I_KH @ P_prior @ I_KH.T + self._K_ss @ self.cs @ self._K_ss.T
        self._x: NDArray[np.float64] | None = None
        self._x_prev: NDArray[np.float64] | None = None
        self._P: NDArray[np.float64] | None = None
        self._off_stationary = False  # a propagation moved P off P_ss: time-varying until it is back
        self.estimate: ObserverEstimate | None = None

    # ------------------------------------------------------------ helpers
    def construction_kwargs(self) -> dict[str, Any]:
        """The keyword arguments this observer was built with (to build a twin with some changed)."""
        return {**self._kwargs, "ambient_c": self.ambient_c}

    def _pad_bias(self, P_m: NDArray[np.float64]) -> NDArray[np.float64]:
        return sla.block_diag(P_m, self._bias_cov0) if self.n_bias else P_m

    def _check_detectable(self) -> None:
        """PBH test: every mode of the filter model with |lambda| >= 1 must be seen by the measured outputs."""
        n = self._n_f
        lam = np.linalg.eigvals(self._A)
        marginal = lam[np.abs(lam) >= 1.0 - DETECTABILITY_TOL]
        for mu in np.unique(np.round(marginal, 9)):
            M = np.vstack([mu * np.eye(n) - self._A, self._H])
            if np.linalg.matrix_rank(M) < n:
                raise ValueError(f"PerturbationObserver: no stationary Kalman gain, the mode at {mu:.6g} of the "
                                 f"augmented model is not detectable from outputs {self.measured.tolist()} "
                                 f"({self.model.n_perturbations} perturbations"
                                 f"{f' and {self.n_bias} offsets' if self.n_bias else ''} need at least as many "
                                 f"independent sensors)")

    def _output_lag_indicator(self) -> NDArray[np.float64]:
        """(n, n_outputs) indicator of each output's state and of its delayed copies in X_m.

        An output's current value is the state C_m selects; a delayed copy is a row of
        A_m that is a unit vector onto the previous one, with no input (Eq. ROM_ss_eq's
        shift blocks).
        """
        n = self.n_states
        V = np.zeros((n, self.model.n_outputs))
        A, B = self.model.A_m, self.model.B_m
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
        """Augmented model state dimension (X_m, without the offsets)."""
        return self.model.n_states

    @property
    def initialized(self) -> bool:
        """Whether :meth:`initialize` or :meth:`set_state` has run."""
        return self._x is not None

    @property
    def covariance(self) -> NDArray[np.float64]:
        """Posterior covariance of the filter state [X_m; b] (copy)."""
        self._require_init()
        assert self._P is not None
        return self._P.copy()

    @property
    def bias_c(self) -> NDArray[np.float64]:
        """(n_meas,) estimated calibration offsets of the measured channels, C (zeros without offset states)."""
        self._require_init()
        assert self._x is not None
        return self._x[self.n_states:].copy() if self.n_bias else np.zeros(self.n_meas)

    @property
    def bias_std_c(self) -> NDArray[np.float64]:
        """(n_meas,) posterior standard deviation of the offsets, C (zeros without offset states)."""
        self._require_init()
        assert self._P is not None
        n = self.n_states
        return np.sqrt(np.clip(np.diag(self._P)[n:], 0.0, None)) if self.n_bias else np.zeros(self.n_meas)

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

    def _make_estimate(self, innovation_k: NDArray[np.float64], ok: NDArray[np.bool_],
                       S: NDArray[np.float64] | None = None) -> ObserverEstimate:
        """The estimate of the current state; ``S`` is the innovation covariance over the ``ok`` channels."""
        assert self._x is not None and self._x_prev is not None
        n = self.n_states
        n_p = self.model.n_perturbations
        nis = float("nan")
        std = np.full(self.n_meas, np.nan)
        if S is not None and ok.any():
            nu = innovation_k[ok]
            nis = float(nu @ sla.solve(S, nu, assume_a="pos"))
            std[ok] = nu / np.sqrt(np.diag(S))
        x_m = self._x[:n]
        est = ObserverEstimate(
            x_m=x_m.copy(), dx_m=x_m - self._x_prev[:n], y_rise_k=self._C @ x_m,
            ambient_c=self.ambient_c, perturbation=x_m[n - n_p:].copy(),
            innovation_c=np.where(ok, innovation_k, np.nan), valid=ok.copy(),
            bias_c=self._x[n:].copy() if self.n_bias else np.zeros(self.n_meas),
            measured=tuple(int(i) for i in self.measured), nis=nis, nis_dof=int(ok.sum()) if S is not None else 0,
            standardized_innovation=std,
        )
        self.estimate = est
        return est

    # --------------------------------------------------------- life cycle
    def initialize(self, readings_c: ArrayLike, u_prev: ArrayLike, valid: ArrayLike | None = None, *,
                   at_rest: bool = False) -> ObserverEstimate:
        """Start at the steady state of the model that matches the readings.

        With duties ``u_prev`` held, the perturbations P (and the offsets b, with offset states) are
        the Bayesian least-squares fit (readings weighted by C_s, P and b by their prior covariances)
        of the steady-state outputs to the valid readings; the whole state is the steady state with
        that P.

        Parameters
        ----------
        readings_c : (n_meas,) readings of the measured channels, C (NaN = unavailable).
        u_prev : (n_u,) duties held before the start, 0..1.
        valid : optional boolean mask of usable readings.
        at_rest : the mold has been at rest at ``ambient_c`` (heaters off, readings close together and
            steady; the daemon's cold start): P starts within ``p0_rest_perturbation`` of 0 and the
            outputs within ``p0_rest_output_k2`` of ambient, so the spread of the readings is taken as
            the channels' offsets (with offset states) rather than as heat.
        """
        z, ok = self._check_readings(readings_c, valid)
        u = self._check_duties(u_prev, "u_prev")
        n, n_p, nb = self.n_states, self.model.n_perturbations, self.n_bias
        n_x = n - n_p
        A, Bp, B = self._Am[:n_x, :n_x], self._Am[:n_x, n_x:], self.model.B_m[:n_x]
        M = np.eye(n_x) - A
        x_u = sla.solve(M, B @ u)
        x_p = sla.solve(M, Bp) if n_p else np.zeros((n_x, 0))
        H = self._C[self.measured][:, :n_x]
        P0 = self._P0_rest if at_rest else self._P0
        # unknowns theta = [P; b] with prior N([0; b0], blockdiag(P0_P, P0_b)); readings
        # z = H x_u + [G, I] theta + v, v ~ N(0, C_s + the output-level spread of a start at rest)
        G_full = np.hstack([H @ x_p, np.eye(self.n_meas)[:, :nb]])
        idx = np.r_[np.arange(n_x, n), np.arange(n, n + nb)]
        Pth = P0[np.ix_(idx, idx)]
        th0 = np.concatenate([np.zeros(n_p), self._bias0])
        theta = th0.copy()
        Pth_post = Pth.copy()
        if ok.any() and theta.size:
            G = G_full[ok]
            R = self.cs[np.ix_(ok, ok)]
            if at_rest:
                # the outputs themselves are known to p0_rest_output_k2 only (a mold at rest is not
                # exactly uniform); that spread is noise on the offsets' fit
                R = R + self._kwargs["p0_rest_output_k2"] * np.eye(int(ok.sum()))
            S = G @ Pth @ G.T + R
            Kth = sla.solve(S, G @ Pth, assume_a="pos").T
            theta = th0 + Kth @ (z[ok] - H[ok] @ x_u - G @ th0)
            Pth_post = Pth - Kth @ G @ Pth
            Pth_post = 0.5 * (Pth_post + Pth_post.T)
        p, b = theta[:n_p], theta[n_p:]
        x = np.concatenate([x_u + x_p @ p, p, b])
        self._off_stationary = False
        self._x = x
        self._x_prev = x.copy()
        if self._P_ss is not None and not at_rest:
            self._P = self._P_ss.copy()
        else:
            P_init = P0.copy()
            if nb:
                # the offsets leave the fit known as well as the readings told
                bi = np.arange(n, n + nb)
                P_init[np.ix_(bi, bi)] = Pth_post[n_p:, n_p:]
            self._P = P_init
            self._off_stationary = self._P_ss is not None
        return self._make_estimate(np.where(ok, z - self._H @ x, 0.0), ok)

    def set_ambient(self, ambient_c: float) -> None:
        """Move the operating point to a new ambient, C, keeping the estimated temperatures.

        The state holds rises above ambient: every output level and its delayed copies shift by
        old - new ambient; the model's rise then decays towards the new ambient.
        """
        if not np.isfinite(ambient_c):
            raise ValueError(f"ambient_c must be finite, got {ambient_c}")
        if self._x is not None:
            assert self._x_prev is not None
            shift = np.zeros(self._n_f)
            shift[:self.n_states] = self._V.sum(axis=1) * (self.ambient_c - float(ambient_c))
            self._x = self._x + shift
            self._x_prev = self._x_prev + shift
        self.ambient_c = float(ambient_c)

    def predict(self, u_applied: ArrayLike) -> NDArray[np.float64]:
        """Prior X~ for the next update (Eq. Kalman1), without changing the observer (X_m part)."""
        self._require_init()
        assert self._x is not None
        return (self._A @ self._x + self._B @ self._check_duties(u_applied, "u_applied"))[:self.n_states]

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
        valid : optional boolean mask; False entries are ignored (failed or unfitted sensors).

        Returns
        -------
        ObserverEstimate
            With the NIS and the standardized innovations of this update (model health).
        """
        self._require_init()
        assert self._x is not None and self._P is not None
        z, ok = self._check_readings(z_c, valid)
        u = self._check_duties(u_applied, "u_applied")
        x_prior = self._A @ self._x + self._B @ u                       # Eq. Kalman1
        innovation = z - self._H @ x_prior
        all_valid = bool(ok.all())
        S_used: NDArray[np.float64] | None = None
        if self._K_ss is not None and all_valid and not self._off_stationary:
            x_post = x_prior + self._K_ss @ innovation                   # Eq. Kalman4 (stationary gain)
            assert self._P_ss is not None
            P_post = self._P_ss
            S_used = self._S_ss
        else:
            P_prior = self._A @ self._P @ self._A.T + self.cq            # Eq. Kalman2
            if ok.any():
                H, R = self._H[ok], self.cs[np.ix_(ok, ok)]
                HP = H @ P_prior                                         # (m, n): every product below is O(m n^2)
                S = HP @ H.T + R
                S = 0.5 * (S + S.T)
                S_used = S
                K = sla.solve(S, HP, assume_a="pos").T                   # Eq. Kalman3
                if self.n_bias and not self.bias_learning:
                    K[self.n_states:] = 0.0  # Schmidt-Kalman: the offsets are considered, not estimated
                x_post = x_prior + K @ innovation[ok]                    # Eq. Kalman4
                # Eq. Kalman5, the Joseph form (I - KH) P (I - KH)' + K R K' expanded: P - K HP - (K HP)' + K S K'
                # (S = H P H' + R). It holds for any gain, so for the Schmidt gain above too, and costs
                # O(m n^2) against the two O(n^3) products of the factored form.
                KHP = K @ HP
                P_post = P_prior - KHP - KHP.T + (K @ S) @ K.T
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
        return self._make_estimate(innovation, ok, S_used)

    # -------------------------------------------------------- checkpoints
    def get_state(self, *, arrays: bool = False) -> dict[str, Any]:
        """Snapshot for a daemon checkpoint: plain and JSON-serializable (lists and floats), or with
        ``arrays`` its vectors and matrices as float64 copies (the checkpoint packs those exactly
        without a round trip through Python lists: the covariance is ~10^4 floats every cycle).

        ``x``, ``x_prev`` and ``P`` are the model part (X_m); the offsets, their covariance and
        their cross-covariance with X_m are ``bias``, ``bias_P`` and ``bias_cross`` (one per
        channel of ``measured``).
        """
        self._require_init()
        assert self._x is not None and self._x_prev is not None and self._P is not None
        n = self.n_states

        def out(a: NDArray[np.float64]) -> Any:
            return np.array(a, dtype=np.float64) if arrays else a.tolist()

        return {"version": STATE_VERSION, "x": out(self._x[:n]), "x_prev": out(self._x_prev[:n]),
                "P": out(self._P[:n, :n]), "ambient_c": self.ambient_c, "n_states": n,
                "measured": self.measured.tolist(), "off_stationary": self._off_stationary,
                "bias": out(self._x[n:]), "bias_P": out(self._P[n:, n:]),
                "bias_cross": out(self._P[:n, n:])}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a snapshot of :meth:`get_state`; refuses one of another model.

        A snapshot without offsets (an older checkpoint, or an observer without offset states)
        restores X_m and starts the offsets at their prior. The offsets are kept per output
        channel: a channel measured in the snapshot and here keeps its estimate, one new here
        starts at its prior; a snapshot of another sensor set is accepted (X_m is the model's).
        """
        if not isinstance(state, dict):
            raise ValueError("observer state must be a dict")
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ValueError(f"observer state lacks {', '.join(missing)}")
        n = self.n_states
        if int(state["n_states"]) != n:
            raise ValueError(f"observer state has {state['n_states']} states, this model has {n}")
        old_meas = [int(i) for i in state["measured"]]
        x = np.asarray(state["x"], dtype=float)
        x_prev = np.asarray(state["x_prev"], dtype=float)
        P = np.asarray(state["P"], dtype=float)
        if x.shape != (n,) or x_prev.shape != (n,) or P.shape != (n, n):
            raise ValueError(f"observer state arrays have shapes {x.shape}, {x_prev.shape}, {P.shape}; "
                             f"expected ({n},), ({n},), ({n}, {n})")
        amb = float(state["ambient_c"])
        ob = np.asarray(state.get("bias", []), dtype=float).reshape(-1)
        if ob.size not in (0, len(old_meas)):
            raise ValueError(f"observer state has {ob.size} offsets for {len(old_meas)} measured outputs")
        obP = np.asarray(state.get("bias_P", np.zeros((0, 0))), dtype=float)
        obX = np.asarray(state.get("bias_cross", np.zeros((n, 0))), dtype=float)
        if obP.size != ob.size ** 2 or obX.size != n * ob.size:
            raise ValueError(f"observer state: bias_P and bias_cross must be ({ob.size}, {ob.size}) and "
                             f"({n}, {ob.size}), got {obP.shape} and {obX.shape}")
        obP, obX = obP.reshape(ob.size, ob.size), obX.reshape(n, ob.size)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(x_prev)) and np.all(np.isfinite(P))
                and np.isfinite(amb) and np.all(np.isfinite(ob)) and np.all(np.isfinite(obP))
                and np.all(np.isfinite(obX))):
            raise ValueError("observer state contains non-finite values")
        nb = self.n_bias
        bias, bias_prev = self._bias0.copy(), self._bias0.copy()
        Pf = self._pad_bias(P)
        if nb and ob.size:
            here = [k for k, ch in enumerate(self.measured.tolist()) if ch in old_meas]
            there = [old_meas.index(self.measured[k]) for k in here]
            hi = n + np.asarray(here, dtype=int)
            bias[here] = ob[there]
            bias_prev[here] = ob[there]
            Pf[np.ix_(hi, hi)] = obP[np.ix_(there, there)]
            Pf[:n, hi] = obX[:, there]
            Pf[hi, :n] = obX[:, there].T
        self._x = np.concatenate([x, bias]) if nb else x
        self._x_prev = np.concatenate([x_prev, bias_prev]) if nb else x_prev
        self._P = Pf
        self._off_stationary = bool(state.get("off_stationary", False))  # absent in older checkpoints
        if self._K_ss is not None and (old_meas != self.measured.tolist() or ob.size != nb):
            self._off_stationary = True
        self.ambient_c = amb
        self._make_estimate(np.zeros(self.n_meas), np.ones(self.n_meas, dtype=bool))
