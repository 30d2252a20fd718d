"""Decentralized multi-loop PID baseline: one loop per heater, slaved to its nearest control sensor.

What a plant engineer would run instead of the MPC (``shared/spec/scenarios.md``),
and the fallback controller when the MPC cannot run:

- pairing: a cartridge follows the nearest control thermocouple on its own
  block's cavity face (distance to the bore axis); a belt follows the control
  sensor lying furthest toward its face (the lateral-most one);
- tuned from a step test (:func:`rtmd.control.tuning.tune_zones_from_data`):
  of the mold itself when commissioning gives the gains (``pid_gains``), else
  of the ROM's simulated common-mode step (:func:`tune_from_model`), the same
  fit either way; SIMC PI by default;
- ramp feedforward from the same fit: u_ff = (r - T_amb + (T_ar - Ts) dr/dt) / K,
  the duty that holds the sensor on the ramp (heat capacity x rate + losses;
  :mod:`rtmd.control.tuning`), dr/dt from the reference preview, T_amb from
  the observer's estimate (else the mold's);
- ideal-form PID with setpoint weight 1 on P and I, derivative (when tuned in)
  on the measurement with a first-order filter tau_D/N;
- output limits 0..Umax per heater, the optional rate limit and the total
  power limit (a uniform scale-down, as a shared supply would impose);
- anti-windup by back-calculation on the limited output v -> u, tracking time
  T_t = sqrt(tau_I tau_D) (tau_I without derivative), Astrom & Hagglund:
  I <- I + Kc Ts/tau_I e + Ts/T_t (u - v). In saturation with T_t = tau_I the
  integrator settles at I* = u_lim - u_ff - D: the output never winds up past
  the limit (tests/control/test_pid.py derives the bound);
- bumpless transfer: whenever this controller was not the one in charge (first
  step after a build or reset, manual -> auto, a start from a running state, a
  sensor that comes back, the duties in force differ from what it last asked
  by more than :data:`TRACKING_TOL`), a loop's integrator takes the duty in
  force (``u_prev``) as the load it carries at the present reference:
  I = u_prev - u_ff,static(r(t)) - P - D, with u_ff,static(r) = (r - T_amb)/K.
  In a hold the first duty is then exactly the duty in force; on a ramp it is
  the duty in force plus what the ramp itself needs over the period,
  u_ff(r(t + Ts), dr/dt) - u_ff,static(r(t)), which nobody was giving (a start
  from rest on a ramp would otherwise spend that need winding the integrator up).

The feedback's setpoint is the reference at t (the last step's ``reference_c[0]``,
or on a first step ``reference_c[0]`` less one period of the preview's slope),
the time of the reading; the feedforward aims at ``reference_c[0]``, the
reference at t + Ts, the end of the period its duty is for. A loop whose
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
    ControllerSettings,
    ControlResult,
    validate_common_inputs,
)
from rtmd.control.tuning import PidGains, step_response, tune_zones_from_data
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold

__all__ = ["PIDController", "pair_heaters_to_sensors", "tune_from_model", "STEP_RESPONSE_STEPS",
           "TRACKING_TOL", "STATE_VERSION"]

#: Length of the ROM step test used for tuning, in control periods (the ROM's common mode
#: settles in about 5 tau = 100000 s = 500 periods; twice that leaves the tail to fix K).
STEP_RESPONSE_STEPS = 1000
#: Common-mode duty of the ROM step test (the fit is linear; any level in 0..1 gives the same gains).
STEP_TEST_DUTY = 0.5
#: The duties in force differ from the ones this controller last asked by more than this
#: (duty, the station's resolution is 1e-4): someone else was in charge; re-initialise bumplessly.
TRACKING_TOL = 1e-3
#: Version of :meth:`PIDController.get_state`; states without one (the integrator then held the
#: whole duty, before the feedforward) load with the integrator dropped (bumpless re-start).
STATE_VERSION = 2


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
    """Per-heater gains from the ROM's common-mode step test, fitted as the mold's would be.

    The ROM (perturbations at 0, rest at the mold's ambient) is stepped from 0 to
    :data:`STEP_TEST_DUTY` on every heater and sampled every Ts for
    :data:`STEP_RESPONSE_STEPS` periods; :func:`~rtmd.control.tuning.tune_zones_from_data`
    fits and tunes the paired sensors, with ``settings``' rule, tau_c and derivative.
    """
    n = STEP_RESPONSE_STEPS
    du = np.full(model.n_inputs, STEP_TEST_DUTY)
    # one sample at rest, then the step held from t = Ts: y[k + 1] = ambient + response after k periods
    duties = np.vstack([np.zeros(model.n_inputs), np.tile(du, (n, 1))])
    y = np.vstack([np.full(model.n_outputs, mold.ambient_c), step_response(model, du, n)[:n] + mold.ambient_c])
    t = np.arange(n + 1) * model.Ts_s
    return tune_zones_from_data(t, duties, y, pairing, sample_time_s=settings.sample_time_s or model.Ts_s,
                                rated_w=mold.rated_power_w, tau_c_s=settings.pid_tau_c_s,
                                derivative=settings.pid_derivative, rule=settings.pid_tuning)


class PIDController:
    """The decentralized PID baseline (see the module docstring).

    Parameters
    ----------
    mold : mold definition. model : ROM used for tuning (None only with ``settings.pid_gains``).
    settings : controller settings (``pid_*`` fields, rate and power limits, sample time).
    """

    #: no model: plain duties in and out (:class:`~rtmd.control.base.Controller`)
    model_based = False
    #: the PID follows the reference at the instants only (no corner cost)
    wants_intersample_reference = False

    def __init__(self, *, mold: Mold, model: AugmentedModel | None, settings: ControllerSettings) -> None:
        self.settings = settings
        self.n_inputs = len(mold.heaters)
        self.n_outputs = len(mold.thermocouples.channels)
        self.pairing = pair_heaters_to_sensors(mold)
        self.default_ambient_c = float(mold.ambient_c)
        if settings.sample_time_s is not None:
            self.Ts_s = settings.sample_time_s
        elif model is not None:
            self.Ts_s = model.Ts_s
        else:
            raise ValueError("PID without a model needs settings.sample_time_s")
        if settings.pid_gains is not None:
            if len(settings.pid_gains) != self.n_inputs:
                raise ValueError(f"pid_gains has {len(settings.pid_gains)} entries, "
                                 f"the mold has {self.n_inputs} heaters")
            gains = [PidGains.from_tuple(g) for g in settings.pid_gains]
            explicit = True
        elif model is not None:
            gains = tune_from_model(mold, model, settings, self.pairing)
            explicit = False
        else:
            raise ValueError("PID needs a model to tune from, or explicit settings.pid_gains")
        self.gains = gains
        self.kc = np.array([g.kc for g in gains])
        self.tau_i = np.array([g.tau_i_s for g in gains])
        self.tau_d = np.array([g.tau_d_s for g in gains]) if settings.pid_derivative or explicit else \
            np.zeros(self.n_inputs)
        self.tau_f = self.tau_d / settings.pid_derivative_filter_n
        self.tau_t = np.where(self.tau_d > 0, np.sqrt(self.tau_i * self.tau_d), self.tau_i)
        use_ff = settings.pid_feedforward
        self.ff_inv_gain = np.array([1.0 / g.ff_gain_k if (use_ff and g.ff_gain_k) else 0.0 for g in gains])
        self.ff_rate_s = np.array([max(g.ff_lag_s - self.Ts_s, 0.0) for g in gains])
        self.rated_w = np.asarray(mold.rated_power_w, dtype=np.float64)
        self.power_limit_w = float(settings.power_limit_w if settings.power_limit_w is not None
                                   else self.rated_w.sum())
        self.reset()

    def reset(self) -> None:
        """Forget integrators and derivative memory (next step starts bumplessly from the duty in force)."""
        self._integral: NDArray[np.float64] | None = None
        self._y_prev: NDArray[np.float64] | None = None
        self._d = np.zeros(self.n_inputs)
        self._u_out: NDArray[np.float64] | None = None
        self._ok_prev: NDArray[np.bool_] | None = None
        self._r_prev: float | None = None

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

    def _ambient_c(self, inputs: ControlInputs) -> float:
        """The observer's ambient when it has one, else the mold's, C."""
        if inputs.estimate is not None and np.isfinite(inputs.estimate.ambient_c):
            return float(inputs.estimate.ambient_c)
        return self.default_ambient_c

    def _reference_rate(self, inputs: ControlInputs, r: float) -> float:
        """dr/dt over the period the duty is for, [t, t + Ts], K/s.

        From r(t + Ts) = ``reference_c[0]`` and r(t), the setpoint of the last step; on a
        first step, from the preview's next period (``reference_c[1] - reference_c[0]``), else 0.
        """
        if self._r_prev is not None:
            return (r - self._r_prev) / self.Ts_s
        full = np.asarray(inputs.reference_c, dtype=np.float64).reshape(-1)
        if full.size >= 2 and np.isfinite(full[1]):
            return float(full[1] - full[0]) / self.Ts_s
        return 0.0

    def feedforward(self, reference_c: float, rate_k_s: float, ambient_c: float) -> NDArray[np.float64]:
        """Per-heater feedforward duty (unclipped): (r - T_amb + (T_ar - Ts) dr/dt) / K (0 without a model)."""
        return self.ff_inv_gain * (reference_c - ambient_c + self.ff_rate_s * rate_k_s)

    def _limit(self, v: NDArray[np.float64], u_prev: NDArray[np.float64], umax: NDArray[np.float64],
               notes: list[str]) -> NDArray[np.float64]:
        """v clipped to 0..umax, the rate limit around ``u_prev`` and the total power limit."""
        u = np.clip(v, 0.0, umax)
        if self.settings.rate_limit is not None:
            rate = self.settings.rate_limit
            u = np.clip(u, np.maximum(u_prev - rate, 0.0), np.maximum(np.minimum(u_prev + rate, umax), 0.0))
            u = np.minimum(u, umax)
        limit = self.power_limit_w * (1.0 - 1e-12)
        power = float(self.rated_w @ u)
        if power > limit:
            u = u * (limit / power)
            notes.append(f"total power {power:.0f} W scaled to the {self.power_limit_w:.0f} W limit")
        return u

    def prepare(self, inputs: ControlInputs) -> bool:
        """Nothing to ready ahead of a step: the PID's update is the same every cycle (False)."""
        return False

    def step(self, inputs: ControlInputs) -> ControlResult:
        """One PID update of all loops; raises ControlInputError on bad input."""
        t0 = time.perf_counter()
        ref, u_prev, umax = validate_common_inputs(inputs, n_outputs=self.n_outputs, n_inputs=self.n_inputs,
                                                   horizon=1)
        y, ok = self._measurements(inputs)
        r = float(ref[0])
        Ts = self.Ts_s
        ambient = self._ambient_c(inputs)
        rate = self._reference_rate(inputs, r)
        # feedback compares like with like: the reading at t with the reference at t (on a ramp,
        # r(t + Ts) - y(t) would carry one period's rise as a standing error)
        r_now = r - rate * Ts
        ff_static = self.feedforward(r_now, 0.0, ambient)  # the load that the duty in force carries
        ff = self.feedforward(r, rate, ambient)
        if self._y_prev is None:
            self._y_prev = np.where(ok, y, np.nan)
        e = np.where(ok, r_now - y, 0.0)
        p = self.kc * e
        dy = np.where(ok & np.isfinite(self._y_prev), y - self._y_prev, 0.0)
        # derivative on the measurement, backward Euler with filter tau_f
        self._d = np.where(ok, (self.tau_f * self._d - self.kc * self.tau_d * dy) / (self.tau_f + Ts), self._d)
        # bumpless transfer: where this controller was not in charge, start the loop from the duty in force
        if self._integral is None:
            fresh = np.ones(self.n_inputs, dtype=bool)
        else:
            fresh = np.zeros(self.n_inputs, dtype=bool) if self._ok_prev is None else ~self._ok_prev
        if self._u_out is not None:
            fresh |= np.abs(u_prev - self._u_out) > TRACKING_TOL
        integral = np.zeros(self.n_inputs) if self._integral is None else self._integral
        integral = np.where(ok & fresh, u_prev - ff_static - p - self._d, integral)
        v = np.where(ok, ff + p + integral + self._d, u_prev)
        notes: list[str] = []
        u = self._limit(v, u_prev, umax, notes)
        # back-calculation anti-windup on the limited output (v -> u)
        self._integral = np.where(ok, integral + self.kc * Ts / self.tau_i * e + Ts / self.tau_t * (u - v), integral)
        self._y_prev = np.where(ok, y, self._y_prev)
        self._ok_prev = ok
        self._u_out = u.copy()
        self._r_prev = r
        if not ok.all():
            notes.append(f"heaters {np.flatnonzero(~ok).tolist()} hold: their sensor is invalid")
        return ControlResult(duties=u, status=STATUS_SOLVED, iterations=0, solve_time_s=time.perf_counter() - t0,
                             predicted_c=None, cost=None, fallback=False, message="; ".join(notes))

    def get_state(self) -> dict[str, Any]:
        """JSON state: {"version", "integral", "y_prev", "d", "u_out", "ok_prev", "r_prev"} (None before a step)."""
        def vec(a: NDArray[np.float64] | None) -> list[float | None] | None:
            return None if a is None else [None if not np.isfinite(v) else float(v) for v in a]
        return {
            "version": STATE_VERSION,
            "integral": vec(self._integral),
            "y_prev": vec(self._y_prev),
            "d": self._d.tolist(),
            "u_out": vec(self._u_out),
            "ok_prev": None if self._ok_prev is None else [bool(v) for v in self._ok_prev],
            "r_prev": self._r_prev,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output; raises ValueError on a size mismatch or an unknown version.

        A state without a version (written before the feedforward, when the integrator held the
        whole duty) loads with its integrator dropped: the next step restarts bumplessly from the
        duty in force, with the derivative memory kept.
        """
        if not isinstance(state, dict):
            raise ValueError(f"PID state must be a mapping, got {type(state).__name__}")
        version = state.get("version")
        if version is not None and version != STATE_VERSION:
            raise ValueError(f"PID state version {version!r} is not supported (expected {STATE_VERSION})")
        n = self.n_inputs
        keys = ("integral", "y_prev", "d", "u_out", "ok_prev")
        for name in keys:
            v = state.get(name)
            if v is not None and len(v) != n:
                raise ValueError(f"PID state {name} has {len(v)} entries, expected {n}")

        def arr(v: Any) -> NDArray[np.float64] | None:
            return None if v is None else np.array([np.nan if x is None else x for x in v], dtype=np.float64)
        integral = arr(state.get("integral")) if version is not None else None
        if integral is not None and not np.all(np.isfinite(integral)):
            raise ValueError("PID state integral contains non-finite values")
        r_prev = state.get("r_prev") if version is not None else None
        self._integral = integral
        self._y_prev = arr(state.get("y_prev"))
        d = arr(state.get("d"))
        self._d = np.zeros(n) if d is None else np.nan_to_num(d)
        self._u_out = arr(state.get("u_out")) if version is not None else None
        ok_prev = state.get("ok_prev") if version is not None else None
        self._ok_prev = None if ok_prev is None or integral is None else np.asarray(ok_prev, dtype=bool)
        if self._integral is not None and self._ok_prev is None:
            self._ok_prev = np.ones(n, dtype=bool)
        self._r_prev = None if r_prev is None else float(r_prev)
