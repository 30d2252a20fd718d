"""PID tuning from measured data: FOPDT fits and the SIMC / lambda rules.

The decentralized PID baseline is tuned by rule, not by hand: each loop's
process is identified from a step test (of the mold, or of the ROM, which is
just another source of data) as a first-order-plus-dead-time model
K e^{-theta s} / (tau s + 1), then

- :func:`tune_zones_from_data` (the entry point for commissioning and for the
  controller itself): measured time series (t_s, duties (n, 20), readings
  (n, m)) -> one :class:`PidGains` per heater, with the feedforward that the
  recipe's ramps need (:func:`fit_fopdt_data`: an output-error least-squares
  fit of the whole record, so any step or staircase excitation works);

- SIMC (Skogestad 2003) with the "improved SIMC" derivative of Grimholt &
  Skogestad (2012): series PID Kc = (tau + theta/3) / (K (tau_c + theta)),
  tau_I = min(tau + theta/3, 4 (tau_c + theta)), tau_D = theta/3, converted to
  the ideal (parallel) form used by :mod:`rtmd.control.pid`; default
  tau_c = theta ("tight" control); without derivative the plain SIMC PI
  Kc = tau / (K (tau_c + theta)), tau_I = min(tau, 4 (tau_c + theta));
- lambda tuning: Kc = tau / (K (lambda + theta)), tau_I = tau, tau_D = 0,
  default lambda = tau.

Units: K in K per unit duty, times in s, Kc in duty per K.
The sampled controller adds Ts/2 of effective delay (zero-order hold), which
the fit includes.

Feedforward (what a heat-up needs): with the zone's model the duty that holds
the sensor on a reference r(t) is u_ff = (r - T_amb + T_ar dr/dt) / K, where
T_ar = tau + theta is the model's mean residence time (first moment of its
impulse response): the loss term (r - T_amb)/K and the heat-capacity term
(tau/K) dr/dt, the "heat capacity times rate plus losses" of a ramp. On a
steady ramp it makes the open-loop error zero to first order; the integrator
takes the rest (nonlinear losses, an ambient that differs).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from rtmd.model.statespace import AugmentedModel

__all__ = [
    "Fopdt",
    "PidGains",
    "step_response",
    "fit_fopdt",
    "simc_gains",
    "lambda_gains",
    "SMITH_FRACTIONS",
    "FopdtFit",
    "fit_fopdt_data",
    "zone_gains",
    "tune_zones_from_data",
    "common_mode_duty",
    "MIN_TAU_C_PERIODS",
    "UNIFORM_SAMPLING_RTOL",
]

#: Response fractions of the two-point (Smith) method: t28 and t63.
SMITH_FRACTIONS = (0.283, 0.632)
#: Default closed-loop time constant of :func:`zone_gains`, in control periods: tau_c =
#: max(theta, this x Ts). SIMC's "tight" tau_c = theta alone is below one period here (theta
#: is mostly the Ts/2 hold delay) and drives the sampled, interacting loops into a period-2
#: oscillation; sampling at least 4 times per closed-loop time constant is the usual
#: digital-control rule (Astrom & Wittenmark).
MIN_TAU_C_PERIODS = 4.0
#: Relative spread of the sample intervals :func:`fit_fopdt_data` accepts as uniform
#: (resample a jittery record onto a uniform grid first).
UNIFORM_SAMPLING_RTOL = 1e-3
#: Largest fraction of the record the fitted dead time may take (the rest identifies tau).
MAX_DELAY_FRACTION = 0.25
#: Bounds of the fitted time constant, in sample intervals (below: no dynamics; above: 1e6
#: samples, an integrator for any record).
TAU_BOUNDS_SAMPLES = (0.05, 1e6)


@dataclass(frozen=True)
class Fopdt:
    """First order plus dead time: gain K (K per duty), tau (s), theta (s)."""

    gain: float
    tau_s: float
    theta_s: float


@dataclass(frozen=True)
class PidGains:
    """Ideal-form PID gains of one loop, and its feedforward model.

    Attributes
    ----------
    kc : proportional gain, duty per K.
    tau_i_s : integral time, s.
    tau_d_s : derivative time, s (0: PI).
    ff_gain_k : the loop's process gain K, K per unit common duty, for the feedforward
        u_ff = (r - T_amb + (ff_lag_s - Ts) dr/dt) / K; None = no feedforward.
    ff_lag_s : the process's mean residence time tau + theta seen by the sampled loop
        (theta including the Ts/2 of the hold), s.
    """

    kc: float
    tau_i_s: float
    tau_d_s: float
    ff_gain_k: float | None = None
    ff_lag_s: float = 0.0

    def as_tuple(self) -> tuple[float, ...]:
        """(Kc, tau_I, tau_D) or, with feedforward, (Kc, tau_I, tau_D, K, lag): ``pid_gains`` entries."""
        base = (float(self.kc), float(self.tau_i_s), float(self.tau_d_s))
        return base if self.ff_gain_k is None else base + (float(self.ff_gain_k), float(self.ff_lag_s))

    @classmethod
    def from_tuple(cls, values: Sequence[float]) -> PidGains:
        """Inverse of :meth:`as_tuple` (3 or 5 numbers); raises ValueError otherwise."""
        v = [float(x) for x in values]
        if len(v) == 3:
            return cls(kc=v[0], tau_i_s=v[1], tau_d_s=v[2])
        if len(v) == 5:
            return cls(kc=v[0], tau_i_s=v[1], tau_d_s=v[2], ff_gain_k=v[3], ff_lag_s=v[4])
        raise ValueError(f"PID gains need 3 (Kc, tau_I, tau_D) or 5 (+ K, lag) numbers, got {len(v)}")


def _split(model: AugmentedModel) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    n_x = model.n_states - model.n_perturbations
    return model.A_m[:n_x, :n_x], model.B_m[:n_x], model.C_m[:, :n_x]


def step_response(model: AugmentedModel, du: NDArray[np.float64], n_steps: int) -> NDArray[np.float64]:
    """Output rises (n_steps + 1, n_y) in K after a duty step ``du`` at t = 0 from rest, P = 0."""
    A, B, C = _split(model)
    x = np.zeros(A.shape[0])
    out = [C @ x]
    Bu = B @ du
    for _ in range(n_steps):
        x = A @ x + Bu
        out.append(C @ x)
    return np.asarray(out)


def fit_fopdt(t_s: NDArray[np.float64], y: NDArray[np.float64], final: float, step: float,
              sample_time_s: float) -> Fopdt:
    """Two-point (Smith) FOPDT fit of a sampled step response.

    Parameters
    ----------
    t_s : sample times, s (first = the step). y : response, K, y[0] = 0.
    final : the response's final value, K. step : input step size, duty.
    sample_time_s : Ts; half of it is added to theta for the zero-order hold.

    Raises
    ------
    ValueError
        If the response does not reach 63 % of ``final`` within ``t_s`` or has the wrong sign.
    """
    if final * step <= 0:
        raise ValueError(f"step response final value {final} K has no usable sign for a step of {step}")
    frac = y / final
    times = []
    for f in SMITH_FRACTIONS:
        idx = np.flatnonzero(frac >= f)
        if idx.size == 0:
            raise ValueError(f"step response never reaches {f:.1%} of its final value within {t_s[-1]} s")
        k = int(idx[0])
        if k == 0:
            times.append(float(t_s[0]))
        else:
            w = (f - frac[k - 1]) / (frac[k] - frac[k - 1])
            times.append(float(t_s[k - 1] + w * (t_s[k] - t_s[k - 1])))
    t28, t63 = times
    tau = 1.5 * (t63 - t28)
    theta = max(t63 - tau, 0.0) + 0.5 * sample_time_s
    return Fopdt(gain=final / step, tau_s=tau, theta_s=theta)


def simc_gains(p: Fopdt, tau_c_s: float | None = None, *, derivative: bool = True) -> PidGains:
    """SIMC gains (improved-SIMC derivative when ``derivative``) in ideal form; tau_c default = theta."""
    tc = p.theta_s if tau_c_s is None else tau_c_s
    if not derivative:
        return PidGains(kc=p.tau_s / (p.gain * (tc + p.theta_s)), tau_i_s=min(p.tau_s, 4 * (tc + p.theta_s)),
                        tau_d_s=0.0)
    tau1 = p.tau_s + p.theta_s / 3.0
    kc_s = tau1 / (p.gain * (tc + p.theta_s))
    ti_s = min(tau1, 4 * (tc + p.theta_s))
    td_s = p.theta_s / 3.0
    # series -> ideal: Kc = Kc'(1 + tD'/tI'), tI = tI' + tD', tD = tI' tD' / (tI' + tD')
    return PidGains(kc=kc_s * (1 + td_s / ti_s), tau_i_s=ti_s + td_s, tau_d_s=ti_s * td_s / (ti_s + td_s))


def lambda_gains(p: Fopdt, lambda_s: float | None = None) -> PidGains:
    """Lambda (IMC) PI gains; lambda default = tau (closed loop as fast as open loop)."""
    lam = p.tau_s if lambda_s is None else lambda_s
    return PidGains(kc=p.tau_s / (p.gain * (lam + p.theta_s)), tau_i_s=p.tau_s, tau_d_s=0.0)


@dataclass(frozen=True)
class FopdtFit:
    """An FOPDT fitted to a record: the model, the output level at rest, the residual.

    Attributes
    ----------
    model : K (K per unit input), tau (s), theta (s, the data's own delay, no hold added).
    y0_c : the output at rest before the record's first input, C.
    u0 : the input at rest (the record's first input).
    rms_c : RMS of the free-run residual over the record, C.
    """

    model: Fopdt
    y0_c: float
    u0: float
    rms_c: float


def _uniform_dt(t_s: NDArray[np.float64]) -> float:
    if t_s.ndim != 1 or t_s.size < 8:
        raise ValueError(f"t_s must be 1-D with at least 8 samples, got shape {t_s.shape}")
    if not np.all(np.isfinite(t_s)):
        raise ValueError("t_s contains non-finite times")
    dt = np.diff(t_s)
    step = float(np.median(dt))
    if not step > 0 or np.max(np.abs(dt - step)) > UNIFORM_SAMPLING_RTOL * step:
        raise ValueError(f"t_s must be uniformly sampled and increasing (intervals {dt.min():g}..{dt.max():g} s)")
    return step


def _simulate(params: NDArray[np.float64], u: NDArray[np.float64], u0: float, dt: float) -> NDArray[np.float64]:
    """Free run of K e^{-theta s}/(tau s + 1) with a zero-order-hold input, exact for any theta.

    Over a sample interval the input delayed by theta = (d + f) dt is u[k-d-1] for f dt and
    u[k-d] for the rest, so x[k+1] = a x[k] + K (a^(1-f) - a) u[k-d-1] + K (1 - a^(1-f)) u[k-d],
    a = exp(-dt/tau), in deviations from the rest input ``u0``.
    """
    K, log_tau, theta, y0 = params
    a = math.exp(-dt / math.exp(log_tau))
    d = int(math.floor(theta / dt))
    f = theta / dt - d
    du = u - u0
    pad = np.concatenate([np.zeros(d + 1), du])
    n = u.size
    u_d = pad[1:n + 1]       # u[k - d]
    u_d1 = pad[:n]           # u[k - d - 1]
    af = a ** (1.0 - f)
    w = K * ((af - a) * u_d1 + (1.0 - af) * u_d)
    x = scipy.signal.lfilter([0.0, 1.0], [1.0, -a], w)
    response: NDArray[np.float64] = y0 + x
    return response


def fit_fopdt_data(t_s: ArrayLike, u: ArrayLike, y: ArrayLike, *, max_delay_s: float | None = None) -> FopdtFit:
    """Fit K e^{-theta s} / (tau s + 1) to a measured record by output-error least squares.

    The process is taken at rest at the record's start (input ``u[0]``, output ``y0``);
    K, tau, theta and y0 minimise the free-run error over the whole record. The start
    values come from an ARX(1) regression y[k+1] = a y[k] + b u[k-d] + c over a grid of
    delays d. Any excitation with a change of the input works: a step, a staircase, the
    levels of a commissioning profile.

    Parameters
    ----------
    t_s : (n,) uniformly spaced sample times, s.
    u : (n,) input held over each interval [t_k, t_k+1) (duty 0..1).
    y : (n,) output at t_k, C.
    max_delay_s : largest dead time tried, s (default a quarter of the record).

    Raises
    ------
    ValueError
        Non-uniform or too short sampling, shapes that differ, non-finite values, an input
        that never changes, or a fit with no positive gain.
    """
    t = np.asarray(t_s, dtype=np.float64)
    dt = _uniform_dt(t)
    uu = np.asarray(u, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    if uu.shape != t.shape or yy.shape != t.shape:
        raise ValueError(f"t_s, u and y must have the same shape; got {t.shape}, {uu.shape}, {yy.shape}")
    for name, arr in (("u", uu), ("y", yy)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{name} is not finite at samples {bad[:5].tolist()} (t = {t[bad[0]]:g} s)")
    u0 = float(uu[0])
    if np.ptp(uu) <= 0:
        raise ValueError("the input never changes: nothing to identify")
    n = t.size
    d_max = int(MAX_DELAY_FRACTION * n) if max_delay_s is None else min(int(max_delay_s / dt), n - 4)
    best: tuple[float, int, NDArray[np.floating[Any]]] | None = None
    for d in range(max(d_max, 0) + 1):
        X = np.column_stack([yy[d:-1], uu[: n - 1 - d], np.ones(n - 1 - d)])
        coef, *_ = np.linalg.lstsq(X, yy[d + 1:], rcond=None)
        sse = float(np.sum((X @ coef - yy[d + 1:]) ** 2))
        if best is None or sse < best[0]:
            best = (sse, d, coef)
    assert best is not None
    _, d0, (a0, b0, _c0) = best
    duration = float(t[-1] - t[0])
    if 0.0 < a0 < 1.0 and b0 / (1.0 - a0) > 0:
        tau0, K0 = -dt / math.log(a0), b0 / (1.0 - a0)
    else:  # a slow process seen over a short record: start from an integrator-like guess
        tau0 = duration
        K0 = max(float(np.ptp(yy)), 1e-6) / max(float(np.ptp(uu)), 1e-12) * 2.0
    tau_lo, tau_hi = TAU_BOUNDS_SAMPLES[0] * dt, TAU_BOUNDS_SAMPLES[1] * dt
    x0 = np.array([K0, math.log(min(max(tau0, tau_lo * 1.01), tau_hi * 0.99)),
                   min(d0 * dt, max(d_max, 0) * dt), float(yy[0])])
    lo = np.array([0.0, math.log(tau_lo), 0.0, -np.inf])
    hi = np.array([np.inf, math.log(tau_hi), max(d_max, 0) * dt + 1e-9, np.inf])
    x0 = np.clip(x0, lo + 1e-12, hi - 1e-12)

    def resid(p: NDArray[np.float64]) -> NDArray[np.float64]:
        return _simulate(p, uu, u0, dt) - yy

    sol = scipy.optimize.least_squares(resid, x0, bounds=(lo, hi), x_scale="jac", method="trf")
    K, log_tau, theta, y0 = (float(v) for v in sol.x)
    if not K > 0:
        raise ValueError("the fitted gain is not positive: the output does not rise with the input")
    rms = float(np.sqrt(np.mean(sol.fun ** 2)))
    return FopdtFit(Fopdt(gain=K, tau_s=math.exp(log_tau), theta_s=theta), y0_c=y0, u0=u0, rms_c=rms)


def zone_gains(p: Fopdt, sample_time_s: float, *, tau_c_s: float | None = None, derivative: bool = False,
               rule: str = "simc") -> PidGains:
    """Gains and feedforward of one sampled loop from its FOPDT (theta without the hold).

    The hold adds Ts/2 to theta. ``rule`` "simc": tau_c = ``tau_c_s`` or
    max(theta, :data:`MIN_TAU_C_PERIODS` Ts) and :func:`simc_gains`; "lambda":
    :func:`lambda_gains` (lambda = ``tau_c_s`` or tau). The feedforward carries K and the
    mean residence time tau + theta (hold included).
    """
    loop = replace(p, theta_s=p.theta_s + 0.5 * sample_time_s)
    if rule == "simc":
        tc = tau_c_s if tau_c_s is not None else max(loop.theta_s, MIN_TAU_C_PERIODS * sample_time_s)
        g = simc_gains(loop, tc, derivative=derivative)
    elif rule == "lambda":
        g = lambda_gains(loop, tau_c_s)
    else:
        raise ValueError(f"unknown tuning rule {rule!r}; expected 'simc' or 'lambda'")
    return replace(g, ff_gain_k=loop.gain, ff_lag_s=loop.tau_s + loop.theta_s)


def common_mode_duty(duties: ArrayLike, rated_w: ArrayLike | None = None) -> NDArray[np.float64]:
    """Rated-power-weighted mean duty of all heaters, (n,) from (n, n_heaters): the common mode."""
    u = np.asarray(duties, dtype=np.float64)
    if u.ndim != 2:
        raise ValueError(f"duties must be (n_samples, n_heaters), got shape {u.shape}")
    w = np.ones(u.shape[1]) if rated_w is None else np.asarray(rated_w, dtype=np.float64)
    if w.shape != (u.shape[1],) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError(f"rated_w must be {u.shape[1]} non-negative powers with a positive sum")
    weighted: NDArray[np.float64] = u @ (w / w.sum())
    return weighted


def tune_zones_from_data(t_s: ArrayLike, duties: ArrayLike, readings_c: ArrayLike, pairing: ArrayLike, *,
                         sample_time_s: float, rated_w: ArrayLike | None = None, tau_c_s: float | None = None,
                         derivative: bool = False, rule: str = "simc",
                         max_delay_s: float | None = None) -> list[PidGains]:
    """Per-heater PID gains and feedforward from a step test of the mold (the autotune of 4e).

    The test: the mold at rest, then the heaters' duties stepped together (a common-mode
    step, the way a recipe moves them; a staircase or any excitation of the common mode
    works as well), recorded at a uniform period. Each control sensor that a heater follows
    is fitted as an FOPDT from the rated-power-weighted mean duty (:func:`common_mode_duty`)
    to its reading (:func:`fit_fopdt_data`); its loops get :func:`zone_gains`.

    Parameters
    ----------
    t_s : (n,) sample times, s, uniform.
    duties : (n, n_heaters) duties in force over each sample interval, 0..1.
    readings_c : (n, m) thermocouple readings, C (only the paired columns are used; they
        must be finite).
    pairing : (n_heaters,) index of the column of ``readings_c`` each heater follows
        (:func:`rtmd.control.pid.pair_heaters_to_sensors`).
    sample_time_s : the controller's period Ts, s (adds Ts/2 of hold delay to each loop).
    rated_w : (n_heaters,) rated powers, W, for the common-mode weighting (None: equal).
    tau_c_s, derivative, rule : the tuning rule (:func:`zone_gains`).
    max_delay_s : largest dead time fitted, s (default a quarter of the record).

    Returns
    -------
    list of :class:`PidGains`, one per heater, in heater order (loops sharing a sensor share gains).

    Raises
    ------
    ValueError
        Shapes that do not agree, a pairing outside the readings' columns, a paired column
        with non-finite readings, or a record the fit cannot use (see :func:`fit_fopdt_data`).
    """
    t = np.asarray(t_s, dtype=np.float64)
    u = np.asarray(duties, dtype=np.float64)
    y = np.asarray(readings_c, dtype=np.float64)
    pair = np.asarray(pairing)
    if not sample_time_s > 0:
        raise ValueError(f"sample_time_s must be > 0, got {sample_time_s}")
    if u.ndim != 2 or u.shape[0] != t.size:
        raise ValueError(f"duties must be ({t.size}, n_heaters), got {u.shape}")
    if y.ndim != 2 or y.shape[0] != t.size:
        raise ValueError(f"readings_c must be ({t.size}, m), got {y.shape}")
    if pair.shape != (u.shape[1],) or not np.issubdtype(pair.dtype, np.integer):
        raise ValueError(f"pairing must be {u.shape[1]} integer column indices, got {pair.shape} {pair.dtype}")
    if np.any((pair < 0) | (pair >= y.shape[1])):
        raise ValueError(f"pairing indices {sorted(set(pair.tolist()))} outside the {y.shape[1]} reading columns")
    uc = common_mode_duty(u, rated_w)
    gains: dict[int, PidGains] = {}
    for s in sorted(set(pair.tolist())):
        col = y[:, s]
        if not np.all(np.isfinite(col)):
            raise ValueError(f"readings column {s} (a paired sensor) is not finite at samples "
                             f"{np.flatnonzero(~np.isfinite(col))[:5].tolist()}")
        try:
            fit = fit_fopdt_data(t, uc, col, max_delay_s=max_delay_s)
        except ValueError as exc:
            raise ValueError(f"readings column {s}: {exc}") from None
        gains[s] = zone_gains(fit.model, sample_time_s, tau_c_s=tau_c_s, derivative=derivative, rule=rule)
    return [gains[int(s)] for s in pair]
