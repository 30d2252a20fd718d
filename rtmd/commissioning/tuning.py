"""Step (e): PID tunings per zone from the commissioned model, as a plant engineer's autotune gives them.

A zone is a control thermocouple and the heaters that follow it
(:func:`rtmd.control.pid.pair_heaters_to_sensors`). Its process is the
commissioned ROM's response at the zone's sensor to a common-mode duty step
(every heater together, the way a recipe moves them), fitted as first order
plus dead time by the two-point method (:func:`rtmd.control.tuning.fit_fopdt`),
then tuned by SIMC (:func:`rtmd.control.tuning.simc_gains`) with the closed-loop
time constant tau_c = max(theta, MIN_TAU_C_PERIODS x Ts) of :mod:`rtmd.control.pid`.
The model is the one identified from the commissioning data, so the tunings
come from the mold's own response (its gains, losses), not the FE model's.

(The PID helper's ``tune_zones_from_data`` in :mod:`rtmd.control.tuning` was not
on main when this was written; this module does the per-zone FOPDT fit itself
with the existing FOPDT and SIMC functions.)

Units: K per unit duty, s, duty per K.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtmd.control.pid import MIN_TAU_C_PERIODS, STEP_RESPONSE_STEPS, pair_heaters_to_sensors
from rtmd.control.tuning import Fopdt, PidGains, fit_fopdt, simc_gains, step_response, steady_state_gain
from rtmd.model.rom import ReducedOrderModel
from rtmd.mold import Mold

__all__ = ["ZoneTuning", "tune_zones", "pid_gains_per_heater"]


@dataclass(frozen=True)
class ZoneTuning:
    """One zone: its sensor, heaters, FOPDT fit and SIMC PID gains (ideal form)."""

    sensor: str
    heaters: tuple[str, ...]
    process: Fopdt
    gains: PidGains

    def as_dict(self) -> dict:
        """JSON-serializable."""
        return {"sensor": self.sensor, "heaters": list(self.heaters), "gain_k_per_duty": self.process.gain,
                "tau_s": self.process.tau_s, "theta_s": self.process.theta_s, "kc_per_k": self.gains.kc,
                "tau_i_s": self.gains.tau_i_s, "tau_d_s": self.gains.tau_d_s}


def tune_zones(mold: Mold, rom: ReducedOrderModel, *, derivative: bool = True) -> list[ZoneTuning]:
    """Per-zone FOPDT + SIMC tunings from ``rom`` (module docstring)."""
    model = rom.augmented()
    pairing = pair_heaters_to_sensors(mold)
    du = np.ones(model.n_inputs)
    y = step_response(model, du, STEP_RESPONSE_STEPS)
    final = steady_state_gain(model, du)
    t = np.arange(y.shape[0]) * model.Ts_s
    out = []
    for s in sorted(set(pairing.tolist())):
        p = fit_fopdt(t, y[:, s], float(final[s]), 1.0, model.Ts_s)
        tau_c = max(p.theta_s, MIN_TAU_C_PERIODS * model.Ts_s)
        heaters = tuple(mold.heater_ids[j] for j in np.flatnonzero(pairing == s))
        out.append(ZoneTuning(sensor=mold.sensor_ids[s], heaters=heaters, process=p,
                              gains=simc_gains(p, tau_c, derivative=derivative)))
    return out


def pid_gains_per_heater(mold: Mold, zones: list[ZoneTuning]) -> list[list[float]]:
    """``[controller.settings] pid_gains``: [Kc, tau_I, tau_D] for every heater, from its zone."""
    by_heater = {h: z.gains for z in zones for h in z.heaters}
    return [[by_heater[h].kc, by_heater[h].tau_i_s, by_heater[h].tau_d_s] for h in mold.heater_ids]
