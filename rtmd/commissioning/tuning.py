"""Step (e): PID tunings per zone from the commissioned model, as a plant engineer's autotune gives them.

A zone is a control thermocouple and the heaters that follow it
(:func:`rtmd.control.pid.pair_heaters_to_sensors`). Its process is the
commissioned ROM's response at the zone's sensor to a common-mode duty step
(every heater together, the way a recipe moves them, :data:`rtmd.control.pid.STEP_TEST_DUTY`),
sampled every Ts and fitted as first order plus dead time by output-error least
squares (:func:`rtmd.control.tuning.fit_fopdt_data`), then tuned per sampled loop
by :func:`rtmd.control.tuning.zone_gains` (SIMC PI with the hold's Ts/2 of delay,
and the ramp feedforward's K and residence time): the same step test and rule the
PID baseline runs on its own ROM (:func:`rtmd.control.pid.tune_from_model`). The
model is the one identified from the commissioning data, so the tunings come from
the mold's own response (its gains, losses), not the FE model's.

Units: K per unit duty, s, duty per K.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtmd.control.pid import STEP_RESPONSE_STEPS, STEP_TEST_DUTY, pair_heaters_to_sensors
from rtmd.control.tuning import Fopdt, PidGains, common_mode_duty, fit_fopdt_data, step_response, zone_gains
from rtmd.model.rom import ReducedOrderModel
from rtmd.mold import Mold

__all__ = ["ZoneTuning", "tune_zones", "pid_gains_per_heater"]


@dataclass(frozen=True)
class ZoneTuning:
    """One zone: its sensor, heaters, FOPDT fit and PID gains (ideal form, with feedforward)."""

    sensor: str
    heaters: tuple[str, ...]
    process: Fopdt
    gains: PidGains

    def as_dict(self) -> dict:
        """JSON-serializable."""
        return {"sensor": self.sensor, "heaters": list(self.heaters), "gain_k_per_duty": self.process.gain,
                "tau_s": self.process.tau_s, "theta_s": self.process.theta_s, "kc_per_k": self.gains.kc,
                "tau_i_s": self.gains.tau_i_s, "tau_d_s": self.gains.tau_d_s,
                "ff_gain_k": self.gains.ff_gain_k, "ff_lag_s": self.gains.ff_lag_s}


def tune_zones(mold: Mold, rom: ReducedOrderModel, *, derivative: bool = False) -> list[ZoneTuning]:
    """Per-zone FOPDT + SIMC tunings from ``rom``'s common-mode step test (module docstring)."""
    model = rom.augmented()
    pairing = pair_heaters_to_sensors(mold)
    n = STEP_RESPONSE_STEPS
    du = np.full(model.n_inputs, STEP_TEST_DUTY)
    duties = np.vstack([np.zeros(model.n_inputs), np.tile(du, (n, 1))])
    y = np.vstack([np.zeros(model.n_outputs), step_response(model, du, n)[:n]])
    t = np.arange(n + 1) * model.Ts_s
    uc = common_mode_duty(duties, mold.rated_power_w)
    out = []
    for s in sorted(set(pairing.tolist())):
        fit = fit_fopdt_data(t, uc, y[:, s])
        heaters = tuple(mold.heater_ids[j] for j in np.flatnonzero(pairing == s))
        out.append(ZoneTuning(sensor=mold.sensor_ids[s], heaters=heaters, process=fit.model,
                              gains=zone_gains(fit.model, model.Ts_s, derivative=derivative)))
    return out


def pid_gains_per_heater(mold: Mold, zones: list[ZoneTuning]) -> list[list[float]]:
    """``[controller.settings] pid_gains``: [Kc, tau_I, tau_D, K, lag] for every heater, from its zone."""
    by_heater = {h: z.gains for z in zones for h in z.heaters}
    return [list(by_heater[h].as_tuple()) for h in mold.heater_ids]
