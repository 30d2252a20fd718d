"""The runaway window and the lumped dynamics against independent numbers of the reference mold."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.safety.runaway import (
    StepResponse,
    derive_runaway_window,
    mold_thermal_dynamics,
    step_response_from_model,
    step_response_lumped,
)


def test_lumped_dynamics_match_the_reference_mold_sheet(mold):
    dyn = mold_thermal_dynamics(mold)
    # 600 x 500 x 203 mm of steel minus the 400 x 300 x 3 mm cavity, rho c = 7850 * 520
    assert dyn.heat_capacity_j_k == pytest.approx((0.6 * 0.5 * 0.203 - 0.4 * 0.3 * 0.003) * 7850 * 520, rel=1e-9)
    assert dyn.installed_power_w == pytest.approx(10600.0)
    # spec: losses about 0.6 kW at 100 C and 1.7 kW at 180 C; full power about 2.4 and 2.2 C/min
    assert float(dyn.loss_w(100.0)) == pytest.approx(600.0, rel=0.15)
    assert float(dyn.loss_w(180.0)) == pytest.approx(1700.0, rel=0.1)
    assert dyn.full_power_rate_c_per_s(100.0) * 60 == pytest.approx(2.4, abs=0.05)
    assert dyn.full_power_rate_c_per_s(180.0) * 60 == pytest.approx(2.2, abs=0.06)
    assert float(dyn.loss_w(mold.ambient_c)) == 0.0


def test_window_is_long_enough_for_the_expected_rise(mold):
    dyn = mold_thermal_dynamics(mold)
    w = derive_runaway_window(step_response_lumped(dyn), dyn, min_power_fraction=0.5,
                              max_temperature_c=220.0, detect_factor=4.0)
    # the rise at half power net of the loss at 220 C over the window is 4 offsets
    net = (0.5 * 10600.0 - float(dyn.loss_w(220.0))) / dyn.heat_capacity_j_k
    assert w.min_net_rate_c_per_s == pytest.approx(net)
    assert w.expected_rise_c == pytest.approx(4.0 * w.offset_c, rel=1e-6)
    # the offset of a ramp through two first-order lags is rate * total lag
    assert w.offset_c == pytest.approx(w.rate_c_per_s * dyn.lag_s, rel=0.1)
    # minutes, not the 20-60 s of a printer hotend
    assert 300.0 < w.window_s < 1800.0


def test_window_from_the_plant_step_response_agrees_with_the_lumped_one(mold):
    from rtmd.plant.thermal import PlantSettings, ThermalPlant
    plant = ThermalPlant(mold, PlantSettings(resolution="coarse"))
    plant.sensors.noise_sigma_c = 0.0
    ts, ys = [], []
    for _ in range(240):
        plant.step(np.ones(20), 5.0)
        ts.append(plant.time_s)
        ys.append(plant.readings()[mold.control_indices].mean() - mold.ambient_c)
    dyn = mold_thermal_dynamics(mold)
    kw = dict(min_power_fraction=0.5, max_temperature_c=220.0, detect_factor=4.0)
    w_plant = derive_runaway_window(StepResponse(np.array(ts), np.array(ys), 1.0, "plant"), dyn, **kw)
    w_lumped = derive_runaway_window(step_response_lumped(dyn), dyn, **kw)
    assert w_plant.rate_c_per_s == pytest.approx(w_lumped.rate_c_per_s, rel=0.1)
    assert 0.5 < w_plant.window_s / w_lumped.window_s < 2.0


def test_window_from_the_reference_rom():
    rom_mod = pytest.importorskip("rtmd.model.rom")
    from rtmd.mold import reference_mold
    mold = reference_mold()
    model = rom_mod.reference_rom().augmented()
    step = step_response_from_model(model, mold.control_indices, n_steps=12)
    dyn = mold_thermal_dynamics(mold)
    w = derive_runaway_window(step, dyn, min_power_fraction=0.5, max_temperature_c=220.0, detect_factor=4.0)
    assert w.rate_c_per_s == pytest.approx(dyn.installed_power_w / dyn.heat_capacity_j_k, rel=0.3)
    assert 0.0 < w.window_s < 7200.0


def test_power_that_cannot_beat_the_loss_is_refused(mold):
    dyn = mold_thermal_dynamics(mold)
    with pytest.raises(ValueError, match="does not beat the loss"):
        derive_runaway_window(step_response_lumped(dyn), dyn, min_power_fraction=0.1,
                              max_temperature_c=400.0, detect_factor=4.0)
