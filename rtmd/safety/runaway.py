"""Loop-break and thermal-runaway windows derived from the mold's own dynamics.

Heating-rate checks tuned for printer hotends (2 C in 20-60 s) trip falsely on
a 400 kg mold that heats at 2.4 C/min at full power. Here the window and the
expected rise come from a thermal step response of *this* mold:

- :func:`mold_thermal_dynamics` condenses the mold definition into a lumped
  model: heat capacity C (J/K), installed power (W), the loss to ambient L(T) (W)
  from the insulation and the convection laws, and the lag between a heater and
  the control sensors (conduction over the heater-to-sensor distance plus the
  sensor's own lag);
- :func:`step_response_lumped` and :func:`step_response_from_model` give the
  mean control-sensor rise after a power step, from that lumped model or from a
  ROM (:class:`rtmd.model.statespace.AugmentedModel`, Eq. ROM_ss_eq_ext);
- :func:`derive_runaway_window` turns a step response into the window W: long
  enough that the rise the weakest "high" power gives, net of the largest loss,
  is ``detect_factor`` times the largest departure of the sensors from the
  energy balance (their lag behind, or lead on, the mean steel), so a healthy mold never
  looks broken and a broken loop shows within one window.

Units: C, K (rises), W, J/K, s; power fractions 0..1 of the installed power.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rtmd.core.convection import convection_h
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold

__all__ = [
    "ThermalDynamics", "StepResponse", "RunawayWindow",
    "mold_thermal_dynamics", "step_response_lumped", "step_response_from_model", "derive_runaway_window",
]

MM = 1e-3
#: Temperature grid on which the loss L(T) is tabulated, C (ambient is prepended).
LOSS_TABLE_STEP_C = 10.0
LOSS_TABLE_MAX_C = 400.0
#: Fraction of a step response (its tail) over which its heating rate is fitted.
ASYMPTOTE_TAIL_FRACTION = 0.25
#: Default length and step of a lumped step response, s.
STEP_DURATION_S = 1200.0
STEP_DT_S = 1.0


@dataclass(frozen=True)
class ThermalDynamics:
    """The lumped thermal dynamics of a mold as the safety layer uses them.

    Attributes
    ----------
    heat_capacity_j_k : total heat capacity of the steel, J/K.
    rated_power_w : (n_heaters,) rated power per heater, W.
    ambient_c : ambient temperature, C.
    loss_table_c, loss_table_w : loss to ambient L(T) (W) of the mold at uniform temperature T (C).
    conduction_lag_s : lag from a heater to the control sensors by conduction, s.
    sensor_lag_s : first-order lag of the thermocouples, s.
    """

    heat_capacity_j_k: float
    rated_power_w: NDArray[np.float64]
    ambient_c: float
    loss_table_c: NDArray[np.float64]
    loss_table_w: NDArray[np.float64]
    conduction_lag_s: float
    sensor_lag_s: float

    @property
    def installed_power_w(self) -> float:
        """Sum of the rated powers, W."""
        return float(self.rated_power_w.sum())

    @property
    def lag_s(self) -> float:
        """Total heater-to-reading lag, s."""
        return self.conduction_lag_s + self.sensor_lag_s

    def loss_w(self, temperature_c: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Loss to ambient at mean temperature ``temperature_c`` (C), W (0 at or below ambient)."""
        return np.asarray(np.interp(temperature_c, self.loss_table_c, self.loss_table_w, left=0.0), dtype=np.float64)

    def full_power_rate_c_per_s(self, temperature_c: float) -> float:
        """Heating rate of the mold at full power and the given mean temperature, C/s."""
        return float((self.installed_power_w - self.loss_w(temperature_c)) / self.heat_capacity_j_k)


@dataclass(frozen=True)
class StepResponse:
    """Mean rise of the control sensors (K) after all heaters step to ``power_fraction`` at t = 0."""

    times_s: NDArray[np.float64]
    rise_k: NDArray[np.float64]
    power_fraction: float
    source: str

    def __post_init__(self) -> None:
        t, y = self.times_s, self.rise_k
        if t.ndim != 1 or t.shape != y.shape or t.size < 8:
            raise ValueError("step response needs matching 1-D times and rises (>= 8 samples), "
                             f"got {t.shape}, {y.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y)) and np.all(np.diff(t) > 0)):
            raise ValueError("step response times must be finite and increasing, rises finite")
        if not 0 < self.power_fraction <= 1:
            raise ValueError(f"step power_fraction must be in (0, 1], got {self.power_fraction}")


@dataclass(frozen=True)
class RunawayWindow:
    """What :func:`derive_runaway_window` derives.

    Attributes
    ----------
    window_s : loop-break / runaway window, s.
    rate_c_per_s : heating rate on the tail of the step response, scaled to full power, C/s.
    offset_c : largest departure of the sensors from the energy-balance mean rise at full power, C
        (their lag or lead on the mean; the runaway band).
    min_net_rate_c_per_s : heating rate at the minimum "high" power fraction net of the largest loss, C/s.
    expected_rise_c : rise that rate gives over the window, C.
    """

    window_s: float
    rate_c_per_s: float
    offset_c: float
    min_net_rate_c_per_s: float
    expected_rise_c: float


def _steel_volume_m3(mold: Mold) -> float:
    st, cav = mold.steel, mold.cavity
    def span(v: tuple[float, float]) -> float:
        return (v[1] - v[0]) * MM

    return span(st.x_mm) * span(st.y_mm) * span(st.z_mm) - span(cav.x_mm) * span(cav.y_mm) * span(cav.z_mm)


def _loss_w(mold: Mold, temperature_c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Loss (W) of the mold at uniform temperature: insulation in series with convection per face group."""
    st, conv, ins = mold.steel, mold.convection, mold.insulation
    lx, ly, lz = ((v[1] - v[0]) * MM for v in (st.x_mm, st.y_mm, st.z_mm))
    dT = np.asarray(temperature_c, dtype=float) - mold.ambient_c
    groups = (("upper", lx * ly, ins["top_bottom"]), ("lower", lx * ly, ins["top_bottom"]),
              ("lateral", 2 * (lx + ly) * lz, ins["lateral"]))
    total = np.zeros_like(dT)
    for name, area, panel in groups:
        h = convection_h(getattr(conv, name), dT, conv.dT_range_k)
        total = total + area * dT / (panel.resistance_m2k_w + 1.0 / h)
    return np.maximum(total, 0.0)


def _heater_sensor_distance_mm(mold: Mold) -> NDArray[np.float64]:
    """Distance (mm) from each control sensor tip to its nearest cartridge bore (or belt face)."""
    cav, depth = mold.cavity, mold.thermocouples.depth_mm
    st = mold.steel
    out = []
    for i in mold.control_indices:
        tc = mold.thermocouples.channels[i]
        z = cav.z_mm[1] + depth if tc.face == "upper" else cav.z_mm[0] - depth
        best = math.inf
        for h in mold.heaters:
            if h.kind == "cartridge":
                assert h.x_mm is not None and h.z_mm is not None and h.y_mm is not None
                dy = max(h.y_mm[0] - tc.y_mm, 0.0, tc.y_mm - h.y_mm[1])
                d = math.sqrt((tc.x_mm - h.x_mm) ** 2 + dy ** 2 + (z - h.z_mm) ** 2)
            else:
                d = {"x-": tc.x_mm - st.x_mm[0], "x+": st.x_mm[1] - tc.x_mm,
                     "y-": tc.y_mm - st.y_mm[0], "y+": st.y_mm[1] - tc.y_mm}[h.face or "x-"]
            best = min(best, d)
        out.append(best)
    return np.asarray(out)


def mold_thermal_dynamics(mold: Mold) -> ThermalDynamics:
    """Lumped dynamics of a mold from its definition (no plant, no solver).

    Heat capacity: steel volume (blocks and spacer minus the cavity) times rho c.
    Loss: each face group's area times dT / (t_ins/k_ins + 1/h(dT)) with the
    mold's convection laws. Conduction lag: d^2 / (2 alpha) for the mean distance
    d from a control sensor to its nearest heater (alpha = k / (rho c)), the
    time lag of a point at depth d behind a face that heats as a ramp.
    """
    st = mold.steel
    rho_c = st.density_kg_m3 * st.specific_heat_j_kgk
    capacity = _steel_volume_m3(mold) * rho_c
    temps = np.concatenate([[mold.ambient_c], np.arange(math.ceil(mold.ambient_c / LOSS_TABLE_STEP_C + 1e-9)
                                                         * LOSS_TABLE_STEP_C,
                                                         LOSS_TABLE_MAX_C + LOSS_TABLE_STEP_C, LOSS_TABLE_STEP_C)])
    alpha = st.conductivity_w_mk / rho_c
    d = float(np.mean(_heater_sensor_distance_mm(mold))) * MM
    return ThermalDynamics(
        heat_capacity_j_k=float(capacity),
        rated_power_w=np.asarray(mold.rated_power_w, dtype=float),
        ambient_c=float(mold.ambient_c),
        loss_table_c=temps,
        loss_table_w=_loss_w(mold, temps),
        conduction_lag_s=d * d / (2.0 * alpha),
        sensor_lag_s=float(mold.thermocouples.lag_s),
    )


def _mean_rise_lumped(dyn: ThermalDynamics, power_fraction: float, n: int, dt_s: float) -> NDArray[np.float64]:
    """Energy-balance mean rise C dTm/dt = f P - L(Tm) at times dt, 2 dt, ..., n dt (K)."""
    p = power_fraction * dyn.installed_power_w
    tm = dyn.ambient_c
    out = np.empty(n)
    for k in range(n):
        tm += dt_s * (p - float(dyn.loss_w(tm))) / dyn.heat_capacity_j_k
        out[k] = tm - dyn.ambient_c
    return out


def step_response_lumped(dyn: ThermalDynamics, *, power_fraction: float = 1.0,
                         duration_s: float = STEP_DURATION_S, dt_s: float = STEP_DT_S) -> StepResponse:
    """Mean control-sensor rise after a step of all heaters to ``power_fraction``, lumped model.

    C dTm/dt = f P - L(Tm); the sensors follow Tm through the conduction lag and
    the sensor lag (two first-order lags, integrated exactly per step).
    """
    n = int(round(duration_s / dt_s))
    if n < 8:
        raise ValueError(f"step response too short: duration_s {duration_s} / dt_s {dt_s} < 8 samples")
    mean = _mean_rise_lumped(dyn, power_fraction, n, dt_s)
    a_c = math.exp(-dt_s / dyn.conduction_lag_s) if dyn.conduction_lag_s > 0 else 0.0
    a_s = math.exp(-dt_s / dyn.sensor_lag_s) if dyn.sensor_lag_s > 0 else 0.0
    tc = ts = 0.0
    rise = np.empty(n)
    for k in range(n):
        tc = a_c * tc + (1 - a_c) * mean[k]
        ts = a_s * ts + (1 - a_s) * tc
        rise[k] = ts
    return StepResponse(np.arange(1, n + 1, dtype=np.float64) * dt_s, rise, float(power_fraction), "lumped mold model")


def step_response_from_model(model: AugmentedModel, output_indices: list[int], *, power_fraction: float = 1.0,
                             n_steps: int = 8) -> StepResponse:
    """Mean rise of ``output_indices`` after all heaters step to ``power_fraction``, from a ROM.

    Simulates X_m(t+1) = A_m X_m(t) + B_m U, Y = C_m X_m (Eq. ROM_ss_eq_ext) from
    rest with zero perturbations; one sample per Ts_s.
    """
    if not output_indices or max(output_indices) >= model.n_outputs or min(output_indices) < 0:
        raise ValueError(f"output_indices {output_indices} outside 0..{model.n_outputs - 1}")
    u = np.full(model.n_inputs, float(power_fraction))
    x = np.zeros(model.n_states)
    bu = model.B_m @ u
    rise = np.empty(n_steps)
    for k in range(n_steps):
        x = model.A_m @ x + bu
        rise[k] = float(np.mean(model.C_m[output_indices] @ x))
    return StepResponse(np.arange(1, n_steps + 1, dtype=np.float64) * model.Ts_s, rise, float(power_fraction),
                        f"state-space model (Ts {model.Ts_s:g} s)")


def derive_runaway_window(step: StepResponse, dyn: ThermalDynamics, *, min_power_fraction: float,
                          max_temperature_c: float, detect_factor: float) -> RunawayWindow:
    """Derive the loop-break / runaway window from a step response.

    The supervisor predicts the control sensors' rise from the energy balance
    C dTm/dt = f P - L(Tm). The offset is the largest departure of the step
    response from that prediction (the sensors' lag behind, or lead on, the
    mean steel), scaled to full power: the error any energy-balance check must
    tolerate. The window is

        W = detect_factor * offset / r_net,  r_net = (f_min P - L(T_max)) / C,

    the time the weakest "high" power, net of the loss at the highest allowed
    temperature, needs to raise the mold by ``detect_factor`` offsets; it is never
    shorter than ``detect_factor`` times the heater-to-reading lag.

    Raises
    ------
    ValueError
        If ``min_power_fraction`` of the installed power cannot beat the loss at
        ``max_temperature_c`` (no rise can be expected there), or the response does not rise.
    """
    t, y, f = step.times_s, step.rise_k, step.power_fraction
    dt = float(np.min(np.diff(t)))
    n_fine = int(math.ceil(t[-1] / min(dt, STEP_DT_S)))
    fine_dt = t[-1] / n_fine
    mean = np.interp(t, np.arange(1, n_fine + 1) * fine_dt, _mean_rise_lumped(dyn, f, n_fine, fine_dt))
    k0 = int(len(t) * (1 - ASYMPTOTE_TAIL_FRACTION))
    slope = float(np.polyfit(t[k0:], y[k0:], 1)[0])
    if not slope > 0:
        raise ValueError(f"step response ({step.source}) does not rise: tail slope {slope:g} K/s")
    offset_full = float(np.max(np.abs(y - mean))) / f
    loss_max = float(dyn.loss_w(max_temperature_c))
    net = (min_power_fraction * dyn.installed_power_w - loss_max) / dyn.heat_capacity_j_k
    if not net > 0:
        raise ValueError(
            f"min_power_fraction {min_power_fraction} of {dyn.installed_power_w:.0f} W does not beat the "
            f"loss {loss_max:.0f} W at {max_temperature_c} C: no rise can be expected"
        )
    window = max(detect_factor * offset_full / net, detect_factor * dyn.lag_s)
    return RunawayWindow(window_s=float(window), rate_c_per_s=slope / f, offset_c=offset_full,
                         min_net_rate_c_per_s=float(net), expected_rise_c=float(net * window))
