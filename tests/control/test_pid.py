"""Decentralized PID baseline: pairing, limits, anti-windup, feedforward, bumpless transfer, checkpoints."""
from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.typing import NDArray

from rtmd.control.base import ControlInputError, ControlInputs, ControllerSettings, build_controller
from rtmd.control.pid import PIDController, pair_heaters_to_sensors
from rtmd.experiment.synthetic import NetworkParameters, synthetic_rom
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold

AMBIENT_C = 23.0


def _inp(y, ref, u, umax, valid=None) -> ControlInputs:
    return ControlInputs(None, np.asarray(y, float), np.ones(14, bool) if valid is None else valid,
                         np.atleast_1d(np.asarray(ref, float)), np.asarray(u, float), np.asarray(umax, float))


def test_pairing_follows_the_geometry(mold: Mold) -> None:
    ids = [mold.sensor_ids[i] for i in pair_heaters_to_sensors(mold)]
    # upper cartridges -> nearest upper control sensor in x (T1 -120, T3 -40, T2 40, T4 130)
    assert ids[:8] == ["T1", "T1", "T1", "T3", "T2", "T4", "T4", "T4"]
    # lower cartridges -> T5 (x -80) or T6 (x 90)
    assert ids[8:16] == ["T5"] * 4 + ["T6"] * 4
    # belts: y- -> lowest y (T3), y+ -> highest y (T2), x- -> lowest x (T1), x+ -> highest x (T4)
    assert ids[16:] == ["T3", "T2", "T1", "T4"]


def test_tracks_a_setpoint_without_offset(mold: Mold, rom: AugmentedModel) -> None:
    ctrl = build_controller("pid", mold, rom, ControllerSettings())
    x, u = np.zeros(rom.n_states), np.zeros(20)
    for _ in range(400):  # 80000 s: several times the slowest closed-loop mode of the interacting loops
        u = ctrl.step(_inp(rom.C_m @ x + AMBIENT_C, 90.0, u, np.ones(20))).duties
        assert np.all((u >= 0) & (u <= 1))
        x = rom.A_m @ x + rom.B_m @ u
    y = rom.C_m @ x + AMBIENT_C
    assert np.max(np.abs(y[mold.control_indices] - 90.0)) < 0.05


def test_limits_and_anti_windup(mold: Mold, rom: AugmentedModel) -> None:
    ctrl = build_controller("pid", mold, rom, ControllerSettings(power_limit_w=4000.0))
    assert isinstance(ctrl, PIDController)
    umax = np.full(20, 0.6)
    umax[3] = 0.0
    x, u = np.zeros(rom.n_states), np.zeros(20)
    for _ in range(40):  # unreachable setpoint: saturated for a long time
        u = ctrl.step(_inp(rom.C_m @ x + AMBIENT_C, 400.0, u, umax)).duties
        assert np.all(u <= umax) and u[3] == 0 and float(u @ np.asarray(mold.rated_power_w)) <= 4000.0
        x = rom.A_m @ x + rom.B_m @ u
    integral = np.asarray(ctrl.get_state()["integral"])
    assert np.all(integral < 1.5)  # back-calculation keeps the integrator near the limits
    # setpoint below the current temperature: every loop leaves saturation at once
    y = rom.C_m @ x + AMBIENT_C
    u = ctrl.step(_inp(y, float(y.min()) - 5.0, u, umax)).duties
    assert np.all(u < 0.6)


def test_invalid_sensor_holds_and_bad_reference_rejected(mold: Mold, rom: AugmentedModel) -> None:
    ctrl = build_controller("pid", mold, rom, ControllerSettings())
    y = np.full(14, 50.0)
    valid = np.ones(14, bool)
    valid[0] = False
    y[0] = np.nan
    u_prev = np.full(20, 0.3)
    res = ctrl.step(_inp(y, 60.0, u_prev, np.ones(20), valid))
    held = pair_heaters_to_sensors(mold) == 0
    np.testing.assert_array_equal(res.duties[held], 0.3)
    with pytest.raises(ControlInputError, match="reference_c contains NaN"):
        ctrl.step(_inp(y, np.nan, u_prev, np.ones(20), valid))
    with pytest.raises(ValueError, match="needs a model to tune from"):
        build_controller("pid", mold, None, ControllerSettings(sample_time_s=200.0))


# ---- issue 16 item 5: feedforward, anti-windup, bumpless transfer, checkpoint formats ----

def _well_mixed(mold: Mold) -> tuple[AugmentedModel, float, float]:
    """A ROM plant that is one lumped node (the network's nodes tied by a huge conductance).

    Returns (model, heat capacity J/K, loss W/K): its common mode is exactly first order,
    tau = C / loss, each heater's steady gain rated_w / loss K per duty.
    """
    params = NetworkParameters(coupling_w_k=1e7, coupling_length_mm=1e9)
    return synthetic_rom(mold, params), params.heat_capacity_j_k, params.loss_w_k


def _ramp_errors(ctrl: PIDController, model: AugmentedModel, mold: Mold, rate_k_s: float,
                 n_steps: int) -> NDArray[np.float64]:
    """Closed loop on ``model`` from rest on r = ambient + rate t: (n_steps, 6) errors r(t) - y(t)."""
    Ts = model.Ts_s
    x, u = np.zeros(model.n_states), np.zeros(20)
    out = []
    for k in range(n_steps):
        y = model.C_m @ x + AMBIENT_C
        out.append(AMBIENT_C + rate_k_s * k * Ts - y[list(mold.control_indices)])
        ref = AMBIENT_C + rate_k_s * Ts * np.array([k + 1, k + 2])
        u = ctrl.step(_inp(y, ref, u, np.ones(20))).duties
        x = model.A_m @ x + model.B_m @ u
    return np.asarray(out)


def test_ramp_feedforward_removes_the_ramp_error(mold: Mold) -> None:
    """A PI loop without feedforward follows a ramp a with the steady error a / Kv, Kv = sum_j g_j Kc_j / tau_Ij.

    On a one-node plant (g_j = rated_j / loss) that is the whole story; the feedforward
    (r - T_amb + (T_ar - Ts) dr/dt) / K with K, T_ar fitted from the plant's step cancels it:
    the ramp is followed within 1 % of a / Kv over the whole ramp, start transient included.
    """
    model, _cap, loss = _well_mixed(mold)
    rate = 1.0 / 60.0 / 10.0  # 0.1 C/min keeps the duties inside 0..1 for the whole run
    n = 600
    settings = ControllerSettings()
    no_ff = build_controller("pid", mold, model, settings.model_copy(update={"pid_feedforward": False}))
    with_ff = build_controller("pid", mold, model, settings)
    assert isinstance(no_ff, PIDController) and isinstance(with_ff, PIDController)
    kv = float(np.sum(np.asarray(mold.rated_power_w) / loss * no_ff.kc / no_ff.tau_i))
    e_no_ff = _ramp_errors(no_ff, model, mold, rate, n)
    np.testing.assert_allclose(e_no_ff[-1], rate / kv, rtol=0.03)
    e_ff = _ramp_errors(with_ff, model, mold, rate, n)
    assert np.max(np.abs(e_ff)) < 0.01 * rate / kv


def test_feedforward_parameters_are_the_plants(mold: Mold) -> None:
    """On the one-node plant the fit gives K = sum rated / loss per unit common duty and T_ar = tau + Ts/2."""
    model, cap, loss = _well_mixed(mold)
    ctrl = build_controller("pid", mold, model, ControllerSettings())
    assert isinstance(ctrl, PIDController)
    rated = np.asarray(mold.rated_power_w)
    for g in ctrl.gains:
        assert g.ff_gain_k == pytest.approx(rated.sum() / loss, rel=1e-3)
        assert g.ff_lag_s == pytest.approx(cap / loss + model.Ts_s / 2, rel=1e-3)


def test_anti_windup_bounds_the_integrator(mold: Mold, rom: AugmentedModel) -> None:
    """Back-calculation with T_t = tau_I: in saturation I <- I + Ts/tau_I (u_lim - u_ff - I), whatever the error.

    So the integrator never passes X = u_lim - u_ff (the limited duty less the feedforward) and
    settles there geometrically, factor (1 - Ts/tau_I) a step; without anti-windup it would grow
    by Kc Ts/tau_I e every step, over 100 (duty) here in 300 steps.
    """
    ctrl = build_controller("pid", mold, rom, ControllerSettings())
    assert isinstance(ctrl, PIDController)
    umax = np.full(20, 0.6)
    x, u = np.zeros(rom.n_states), np.zeros(20)
    target = 2000.0  # unreachable: 60 % of every heater holds about 800 K of rise on this ROM
    bound = umax - ctrl.feedforward(target, 0.0, AMBIENT_C)
    grown = np.zeros(20)
    for _ in range(300):
        y = rom.C_m @ x + AMBIENT_C
        u = ctrl.step(_inp(y, target, u, umax)).duties
        integral = np.asarray(ctrl.get_state()["integral"])
        assert np.all(integral <= bound + 1e-9)
        grown += ctrl.kc * rom.Ts_s / ctrl.tau_i * (target - y[ctrl.pairing])
        x = rom.A_m @ x + rom.B_m @ u
    np.testing.assert_allclose(u, 0.6)
    np.testing.assert_allclose(integral, bound, atol=1e-4)  # settled on X
    assert np.all(grown > 100.0)  # what the error alone would have piled up
    # the setpoint drops below the temperature: every loop leaves saturation at once
    y = rom.C_m @ x + AMBIENT_C
    u = ctrl.step(_inp(y, float(y.min()) - 5.0, u, umax)).duties
    assert np.all(u < 0.6)


def test_manual_to_auto_is_bumpless(mold: Mold, rom: AugmentedModel) -> None:
    """After a manual period the first automatic duty in a hold is the duty in force, exactly."""
    ctrl = build_controller("pid", mold, rom, ControllerSettings())
    x, u = np.zeros(rom.n_states), np.zeros(20)
    for _ in range(50):
        u = ctrl.step(_inp(rom.C_m @ x + AMBIENT_C, 80.0, u, np.ones(20))).duties
        x = rom.A_m @ x + rom.B_m @ u
    manual = np.linspace(0.05, 0.6, 20)  # the operator's duties, applied for 10 periods without the PID
    for _ in range(10):
        x = rom.A_m @ x + rom.B_m @ manual
    first = ctrl.step(_inp(rom.C_m @ x + AMBIENT_C, 80.0, manual, np.ones(20))).duties
    np.testing.assert_allclose(first, manual, rtol=0, atol=1e-12)
    second = ctrl.step(_inp(rom.C_m @ (rom.A_m @ x + rom.B_m @ first) + AMBIENT_C, 80.0, first, np.ones(20))).duties
    assert not np.allclose(second, manual)  # and then it controls again


def test_start_from_a_running_state(mold: Mold, rom: AugmentedModel) -> None:
    """A fresh controller (build, reset, resume) starts from the duty in force: exactly it in a hold,
    it plus what the ramp needs over the period, u_ff(r(t + Ts), dr/dt) - u_ff(r(t), 0), on a ramp."""
    ctrl = build_controller("pid", mold, rom, ControllerSettings())
    assert isinstance(ctrl, PIDController)
    y = np.full(14, 120.0)
    running = np.full(20, 0.12)
    np.testing.assert_allclose(ctrl.step(_inp(y, [120.0, 120.0], running, np.ones(20))).duties, running, atol=1e-12)
    ctrl.reset()
    rate = 2.0 / 60.0
    Ts = rom.Ts_s
    ramp = [120.0 + rate * Ts, 120.0 + 2 * rate * Ts]
    need = ctrl.feedforward(ramp[0], rate, AMBIENT_C) - ctrl.feedforward(120.0, 0.0, AMBIENT_C)
    out = ctrl.step(_inp(y, ramp, running, np.ones(20))).duties
    np.testing.assert_allclose(out, np.clip(running + need, 0, 1), atol=1e-12)


def test_checkpoint_state_round_trip_and_old_format(mold: Mold, rom: AugmentedModel) -> None:
    """get_state/set_state continue exactly; a state without a version (before the feedforward) loads with its
    integrator dropped (the next step is bumpless from the duty in force); an unknown version is refused."""
    a = build_controller("pid", mold, rom, ControllerSettings())
    x, u = np.zeros(rom.n_states), np.zeros(20)
    for _ in range(30):
        u = a.step(_inp(rom.C_m @ x + AMBIENT_C, 70.0, u, np.ones(20))).duties
        x = rom.A_m @ x + rom.B_m @ u
    state = json.loads(json.dumps(a.get_state()))
    b = build_controller("pid", mold, rom, ControllerSettings())
    b.set_state(state)
    inp = _inp(rom.C_m @ x + AMBIENT_C, 70.0, u, np.ones(20))
    np.testing.assert_array_equal(a.step(inp).duties, b.step(inp).duties)
    old = {"integral": [0.9] * 20, "y_prev": [60.0] * 20, "d": [0.0] * 20}  # the version-1 layout
    c = build_controller("pid", mold, rom, ControllerSettings())
    c.set_state(old)
    np.testing.assert_allclose(c.step(_inp(np.full(14, 70.0), 70.0, u, np.ones(20))).duties, u, atol=1e-12)
    with pytest.raises(ValueError, match="version 7 is not supported"):
        c.set_state(dict(state, version=7))
    with pytest.raises(ValueError, match="integral has 3 entries"):
        c.set_state(dict(state, integral=[0.0] * 3))


def test_gains_from_data_drive_the_controller(mold: Mold, rom: AugmentedModel) -> None:
    """``pid_gains`` as tune_zones_from_data returns them (5 numbers each) give the model-tuned controller."""
    tuned = build_controller("pid", mold, rom, ControllerSettings())
    assert isinstance(tuned, PIDController)
    explicit = build_controller("pid", mold, rom, ControllerSettings(
        pid_gains=tuple(g.as_tuple() for g in tuned.gains)))
    inp = _inp(np.full(14, 40.0), [41.0, 42.0], np.full(20, 0.2), np.ones(20))
    np.testing.assert_allclose(explicit.step(inp).duties, tuned.step(inp).duties, atol=1e-12)
    with pytest.raises(ValueError, match="pid_gains\\[0\\] has 4 numbers"):
        ControllerSettings(pid_gains=((0.1, 100.0, 0.0, 5.0),) * 20)
