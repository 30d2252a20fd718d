"""The ramp power budget against the spec's figures and the lumped energy balance (W, C/min, C)."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.plant.budget import ramp_power_budget_of
from rtmd.plant.thermal import PlantSettings, ThermalPlant
from rtmd.safety.runaway import mold_thermal_dynamics


@pytest.mark.parametrize("end_c", [120.0, 180.0])  # the ends of the paper's ramps
def test_a_2_c_per_min_ramp_needs_the_heat_capacity_times_the_rate_plus_the_loss(mold, end_c: float) -> None:
    plant = ThermalPlant(mold, PlantSettings(resolution="test", cavity="empty"))
    before = plant.T.copy()
    b = ramp_power_budget_of(plant, 2.0, end_c)
    assert np.array_equal(plant.T, before)  # the plant's state is untouched
    # spec: 2 C/min needs about 8.2 kW plus the loss (about 0.6 kW at 100 C, 1.7 kW at 180 C)
    dyn = mold_thermal_dynamics(mold)
    assert b.needed_w == pytest.approx(dyn.heat_capacity_j_k * 2.0 / 60.0 + float(dyn.loss_w(end_c)), rel=0.02)
    assert b.available_w == pytest.approx(10600.0) and b.feasible
    assert 0.85 <= b.fraction <= 0.95  # the spec: the paper's ramps use 85 to 95 % of the installed power


def test_a_failed_heater_and_a_fast_ramp_are_infeasible_and_a_fast_cooling_needs_negative_power(mold) -> None:
    plant = ThermalPlant(mold, PlantSettings(resolution="test", failed_heaters=("U3",)))
    assert ramp_power_budget_of(plant, 2.0, 180.0).available_w == pytest.approx(10600.0 - 500.0)
    assert not ramp_power_budget_of(plant, 3.0, 180.0).feasible
    cool = ramp_power_budget_of(plant, -2.0, 100.0)
    assert cool.needed_w < 0 and not cool.feasible
    with pytest.raises(ValueError, match="finite"):
        ramp_power_budget_of(plant, float("inf"), 100.0)
