"""The T1..T6 floor on S2's final ramp (issue 16): feasibility, the optima against uniform duties."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.experiment.floor import (
    CONTROL_SENSORS,
    S2_RAMP_CAVITY,
    S2RampFloor,
    minimax_duties,
    s2_ramp_floor_at,
    s2_ramp_floor_markdown,
    uniform_duties,
)
from rtmd.plant.thermal import PlantSettings, ThermalPlant

#: The end of S2's final ramp, C, and its rate, C/min.
RAMP_END_C = 185.0
RATE_C_PER_MIN = 2.0
#: A rate the installed power cannot sustain at 185 C (full power gives about 2.1 C/min), C/min.
TOO_FAST_C_PER_MIN = 4.0


@pytest.fixture(scope="module")
def plant() -> ThermalPlant:
    return ThermalPlant(settings=PlantSettings(resolution="test", convection="variable", cavity=S2_RAMP_CAVITY))


@pytest.fixture(scope="module")
def floor(plant: ThermalPlant) -> S2RampFloor:
    return s2_ramp_floor_at(plant, RAMP_END_C, ramp_c_per_min=RATE_C_PER_MIN)


def test_the_ramp_is_feasible_and_its_power_balances(floor: S2RampFloor) -> None:
    assert CONTROL_SENSORS == ("T1", "T2", "T3", "T4", "T5", "T6")
    assert floor.feasible and floor.power_fraction < 1.0
    assert floor.needed_w == pytest.approx(floor.capacity_j_k * RATE_C_PER_MIN / 60.0 + floor.loss_w)
    assert floor.full_power_rate_c_per_min > RATE_C_PER_MIN
    for o in (floor.control, floor.minimax, floor.surface, floor.uniform):
        assert o is not None
        assert all(0.0 <= d <= 1.0 for d in o.duties)
        # energy balance of a uniform ramp: the power is the capacity's share plus a loss near the
        # uniform mold's (the optimum's field is not uniform, so a few % apart)
        assert o.power_w <= floor.installed_w
        assert o.power_w == pytest.approx(floor.needed_w, rel=0.02)


def test_the_optima_beat_uniform_duties_with_the_mean_pinned(floor: S2RampFloor) -> None:
    c, m, u = floor.control, floor.minimax, floor.uniform
    assert c is not None and m is not None and u is not None
    # the mean of T1..T6 is at the ramp's temperature on the true (nonlinear) steady state
    assert c.control_mean_c == pytest.approx(RAMP_END_C, abs=1e-3)
    assert u.control_mean_c == pytest.approx(RAMP_END_C, abs=1e-3)
    # the least squares is no worse than uniform duties on its own objective, the minimax on its own
    assert c.control_rms_c <= u.control_rms_c
    assert m.control_max_ref_dev_c <= min(c.control_max_ref_dev_c, u.control_max_ref_dev_c) + 1e-6
    # the summary figures are consistent with each other
    for o in (c, m, u):
        assert o.control_max_dev_c <= o.control_range_c + 1e-12
        assert o.control_range_c <= 2.0 * o.control_max_dev_c + 1e-12
        assert o.control_rms_c <= o.control_max_dev_c + 1e-12
    md = s2_ramp_floor_markdown([floor], "rtmd experiment floor --s2-ramp-only")
    assert "T1..T6 minimax" in md and "| 185 |" in md


def test_a_ramp_beyond_the_installed_power_is_infeasible(plant: ThermalPlant) -> None:
    f = s2_ramp_floor_at(plant, RAMP_END_C, ramp_c_per_min=TOO_FAST_C_PER_MIN)
    assert not f.feasible and f.power_fraction > 1.0
    assert f.full_power_rate_c_per_min < TOO_FAST_C_PER_MIN
    assert f.control is None and f.minimax is None and f.surface is None and f.uniform is None


def test_uniform_and_minimax_duties_on_a_small_problem() -> None:
    rng = np.random.default_rng(5)
    G = rng.uniform(5.0, 40.0, (4, 6))
    y0 = rng.uniform(20.0, 30.0, 4)
    w = np.ones(4)
    u = uniform_duties(G, y0, w, 60.0)
    assert np.ptp(u) == 0.0 and np.mean(y0 + G @ u) == pytest.approx(60.0)
    with pytest.raises(RuntimeError):
        uniform_duties(G, y0, w, 1000.0)
    m = minimax_duties(G, y0, 60.0)
    assert np.all((m >= 0.0) & (m <= 1.0))
    # six duties for four outputs: the worst deviation reaches (about) zero, below uniform duties'
    assert np.max(np.abs(y0 + G @ m - 60.0)) <= np.max(np.abs(y0 + G @ u - 60.0)) + 1e-9
