"""PID tuning from a step response: FOPDT fit (two-point method) and the SIMC / lambda rules.

The decentralized PID baseline is tuned by rule, not by hand: each loop's
process is identified from a step response of the ROM (or of the plant) as a
first-order-plus-dead-time model K e^{-theta s} / (tau s + 1), then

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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from rtmd.model.statespace import AugmentedModel

__all__ = [
    "Fopdt",
    "PidGains",
    "step_response",
    "steady_state_gain",
    "fit_fopdt",
    "simc_gains",
    "lambda_gains",
    "SMITH_FRACTIONS",
]

#: Response fractions of the two-point (Smith) method: t28 and t63.
SMITH_FRACTIONS = (0.283, 0.632)


@dataclass(frozen=True)
class Fopdt:
    """First order plus dead time: gain K (K per duty), tau (s), theta (s)."""

    gain: float
    tau_s: float
    theta_s: float


@dataclass(frozen=True)
class PidGains:
    """Ideal-form PID gains: Kc (duty per K), tau_I (s), tau_D (s)."""

    kc: float
    tau_i_s: float
    tau_d_s: float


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


def steady_state_gain(model: AugmentedModel, du: NDArray[np.float64]) -> NDArray[np.float64]:
    """Final output rises (n_y,) in K of the step ``du``: C (I - A)^-1 B du (perturbations at 0)."""
    A, B, C = _split(model)
    return C @ scipy.linalg.solve(np.eye(A.shape[0]) - A, B @ du)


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
