"""Decentralized PID baseline: pairing, limits, anti-windup, tracking on the synthetic ROM."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.control.base import ControlInputError, ControlInputs, ControllerSettings, build_controller
from rtmd.control.pid import PIDController, pair_heaters_to_sensors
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
    for _ in range(250):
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
