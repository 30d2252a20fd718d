"""Decentralized multi-loop PID baseline: one loop per heater, slaved to its nearest control sensor.

What a plant would buy instead of the MPC (``shared/spec/scenarios.md``):

- pairing: a cartridge follows the nearest control thermocouple on its own
  block's cavity face (distance to the bore axis); a belt follows the control
  sensor lying furthest toward its face (the lateral-most one);
- ideal-form PID with setpoint weight 1 on P and I, derivative on the
  measurement (no kick on recipe changes) with a first-order filter tau_D/N;
- output limits 0..Umax per heater, the optional rate limit and the total
  power limit (a uniform scale-down, as a shared supply would impose);
- anti-windup by back-calculation on the applied output, tracking time
  T_t = sqrt(tau_I tau_D) (tau_I without derivative), Astrom & Hagglund;
- bumpless start: the integrator starts at the previous duty;
- gains from a rule (:mod:`rtmd.control.tuning`) on a step response of the ROM:
  a common-mode step (all heaters together, the way the recipe moves them),
  read at each control sensor, fitted by the two-point FOPDT method.

The setpoint is ``reference_c[0]`` (the reference at t + Ts). A loop whose
sensor is invalid uses the observer's estimate of that point if given, else
holds its previous duty without integrating.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.control.base import (
    STATUS_SOLVED,
    ControlInputs,
    ControlResult,
    ControllerSettings,
    validate_common_inputs,
)
from rtmd.control.tuning import PidGains, fit_fopdt, lambda_gains, simc_gains, step_response, steady_state_gain
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold

__all__ = ["PIDController", "pair_heaters_to_sensors", "tune_from_model", "STEP_RESPONSE_STEPS",
           "MIN_TAU_C_PERIODS"]

#: Length of the ROM step response used for tuning, in control periods.
STEP_RESPONSE_STEPS = 2000
#: Default closed-loop time constant, in control periods, when ``pid_tau_c_s`` is None:
#: tau_c = max(theta, this x Ts). SIMC's "tight" tau_c = theta alone is below one period
#: here (theta is mostly the Ts/2 hold delay) and drives the sampled, interacting loops
#: into a period-2 oscillation on the ROM; sampling at least 4 times per closed-loop time
#: constant is the usual digital-control rule (Astrom & Wittenmark).
MIN_TAU_C_PERIODS = 4.0


def pair_heaters_to_sensors(mold: Mold) -> NDArray[np.int_]:
    """Index (into the mold's channels) of the control sensor each heater follows."""
    ctrl = list(mold.control_indices)
    ch = mold.thermocouples.channels
    depth = mold.thermocouples.depth_mm
    out = []
    for h in mold.heaters:
        if h.kind == "cartridge":
            assert h.x_mm is not None and h.z_mm is not None
            face = "upper" if h.z_mm > 0 else "lower"
            cand = [i for i in ctrl if ch[i].face == face] or ctrl
            z_s = {"upper": mold.cavity.z_mm[1] + depth, "lower": mold.cavity.z_mm[0] - depth}
            dist = [math.hypot(ch[i].x_mm - h.x_mm, z_s[ch[i].face] - h.z_mm) for i in cand]
            out.append(cand[int(np.argmin(dist))])
        else:
            axis = "x_mm" if h.face in ("x-", "x+") else "y_mm"
            sign = -1.0 if h.face in ("x-", "y-") else 1.0
            out.append(max(ctrl, key=lambda i: sign * getattr(ch[i], axis)))
    return np.asarray(out, dtype=int)


def tune_from_model(mold: Mold, model: AugmentedModel, settings: ControllerSettings,
                    pairing: NDArray[np.int_]) -> list[PidGains]:
    """Per-heater gains from the ROM's common-mode step response at each heater's sensor."""
    du = np.ones(model.n_inputs)
    y = step_response(model, du, STEP_RESPONSE_STEPS)
    final = steady_state_gain(model, du)
    t = np.arange(y.shape[0]) * model.Ts_s
    gains: dict[int, PidGains] = {}
    for s in sorted(set(pairing.tolist())):
        p = fit_fopdt(t, y[:, s], float(final[s]), 1.0, model.Ts_s)
        if settings.pid_tuning == "simc":
            tau_c = settings.pid_tau_c_s if settings.pid_tau_c_s is not None else \
                max(p.theta_s, MIN_TAU_C_PERIODS * model.Ts_s)
            gains[s] = simc_gains(p, tau_c, derivative=settings.pid_derivative)
        else:
            gains[s] = lambda_gains(p, settings.pid_tau_c_s)
    return [gains[int(s)] for s in pairing]


class PIDController:
    """The decentralized PID baseline (see the module docstring).

    Parameters
    ----------
    mold : mold definition. model : ROM used for tuning (None only with ``settings.pid_gains``).
    settings : controller settings (``pid_*`` fields, rate and power limits, sample time).
    """

    def __init__(self, *, mold: Mold, model: AugmentedModel | None, settings: ControllerSettings) -> None:
        self.settings = settings
        self.n_inputs = len(mold.heaters)
        self.n_outputs = len(mold.thermocouples.channels)
        self.pairing = pair_heaters_to_sensors(mold)
        if settings.sample_time_s is not None:
            self.Ts_s = settings.sample_time_s
        elif model is not None:
            self.Ts_s = model.Ts_s
        else:
            raise ValueError("PID without a model needs settings.sample_time_s")
        if settings.pid_gains is not None:
            if len(settings.pid_gains) != self.n_inputs:
                raise ValueError(f"pid_gains has {len(settings.pid_gains)} entries, the mold has {self.n_inputs} heaters")
            gains = [PidGains(kc=g[0], tau_i_s=g[1], tau_d_s=g[2]) for g in settings.pid_gains]
        elif model is not None:
            gains = tune_from_model(mold, model, settings, self.pairing)
        else:
            raise ValueError("PID needs a model to tune from, or explicit settings.pid_gains")
        self.gains = gains
        self.kc = np.array([g.kc for g in gains])
        self.tau_i = np.array([g.tau_i_s for g in gains])
        self.tau_d = np.array([g.tau_d_s for g in gains]) if settings.pid_derivative or settings.pid_gains else \
            np.zeros(self.n_inputs)
        self.tau_f = self.tau_d / settings.pid_derivative_filter_n
        self.tau_t = np.where(self.tau_d > 0, np.sqrt(self.tau_i * self.tau_d), self.tau_i)
        self.rated_w = np.asarray(mold.rated_power_w, dtype=np.float64)
        self.power_limit_w = float(settings.power_limit_w if settings.power_limit_w is not None
                                   else self.rated_w.sum())
        self.reset()

    def reset(self) -> None:
        """Forget integrators and derivative memory (next step starts bumplessly)."""
        self._integral: NDArray[np.float64] | None = None
        self._y_prev: NDArray[np.float64] | None = None
        self._d = np.zeros(self.n_inputs)

    def _measurements(self, inputs: ControlInputs) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        readings = np.asarray(inputs.readings_c, dtype=np.float64)
        valid = np.asarray(inputs.valid, dtype=bool)
        y = readings[self.pairing].copy()
        ok = valid[self.pairing].copy()
        if inputs.estimate is not None and not ok.all():
            est = inputs.estimate.temperatures_c[self.pairing]
            use = ~ok & np.isfinite(est)
            y[use] = est[use]
            ok |= use
        return y, ok

    def step(self, inputs: ControlInputs) -> ControlResult:
        """One PID update of all loops; raises ControlInputError on bad input."""
        t0 = time.perf_counter()
        ref, u_prev, umax = validate_common_inputs(inputs, n_outputs=self.n_outputs, n_inputs=self.n_inputs,
                                                   horizon=1)
        y, ok = self._measurements(inputs)
        r = float(ref[0])
        Ts = self.Ts_s
        if self._integral is None:
            self._integral = u_prev.copy()
            self._y_prev = np.where(ok, y, np.nan)
        assert self._y_prev is not None
        e = np.where(ok, r - y, 0.0)
        p = self.kc * e
        dy = np.where(ok & np.isfinite(self._y_prev), y - self._y_prev, 0.0)
        # derivative on the measurement, backward Euler with filter tau_f
        self._d = np.where(ok, (self.tau_f * self._d - self.kc * self.tau_d * dy) / (self.tau_f + Ts), self._d)
        v = np.where(ok, p + self._integral + self._d, u_prev)
        u = np.clip(v, 0.0, umax)
        notes = []
        if self.settings.rate_limit is not None:
            rate = self.settings.rate_limit
            u = np.clip(u, np.maximum(u_prev - rate, 0.0), np.maximum(np.minimum(u_prev + rate, umax), 0.0))
            u = np.minimum(u, umax)
        limit = self.power_limit_w * (1.0 - 1e-12)
        power = float(self.rated_w @ u)
        if power > limit:
            u = u * (limit / power)
            notes.append(f"total power {power:.0f} W scaled to the {self.power_limit_w:.0f} W limit")
        # back-calculation anti-windup on the applied output
        self._integral = np.where(
            ok, self._integral + self.kc * Ts / self.tau_i * e + Ts / self.tau_t * (u - v), self._integral)
        self._y_prev = np.where(ok, y, self._y_prev)
        if not ok.all():
            notes.append(f"heaters {np.flatnonzero(~ok).tolist()} hold: their sensor is invalid")
        return ControlResult(duties=u, status=STATUS_SOLVED, iterations=0, solve_time_s=time.perf_counter() - t0,
                             predicted_c=None, cost=None, fallback=False, message="; ".join(notes))

    def get_state(self) -> dict[str, Any]:
        """{"integral", "y_prev", "d"} as lists (None before the first step)."""
        return {
            "integral": None if self._integral is None else self._integral.tolist(),
            "y_prev": None if self._y_prev is None else [None if not np.isfinite(v) else float(v) for v in self._y_prev],
            "d": self._d.tolist(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output; raises ValueError on a size mismatch."""
        integral, y_prev, d = state.get("integral"), state.get("y_prev"), state.get("d")
        n = self.n_inputs
        for name, v in (("integral", integral), ("y_prev", y_prev), ("d", d)):
            if v is not None and len(v) != n:
                raise ValueError(f"PID state {name} has {len(v)} entries, expected {n}")
        self._integral = None if integral is None else np.asarray(integral, dtype=np.float64)
        self._y_prev = None if y_prev is None else np.array([np.nan if v is None else v for v in y_prev], dtype=np.float64)
        self._d = np.zeros(n) if d is None else np.asarray(d, dtype=np.float64)
