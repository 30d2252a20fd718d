"""Step (a) verdicts: heater currents and thermocouple signatures against the ROM's prediction."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.commissioning.checks import (
    CURRENT_CHECK_DUTY,
    CheckReport,
    check_heater_currents,
    check_sensors,
    predicted_pulse_rises,
)
from rtmd.model.rom import reference_rom
from rtmd.mold import reference_mold


def test_heater_currents_open_off_rating_and_ok():
    mold = reference_mold()
    rated = np.asarray(mold.rated_power_w)
    expected = CURRENT_CHECK_DUTY * rated / 230.0  # I = duty P / V
    measured = expected.copy()
    measured[6] = 0.0          # U7 open
    measured[2] *= 0.9         # U3 10 % weak: still its rating's heater
    measured[18] *= 0.6        # U19 a 330 W heater in a 550 W place
    hc = check_heater_currents(mold.heater_ids, rated, CURRENT_CHECK_DUTY, measured, supply_v=230.0)
    status = {h.heater: h.status for h in hc}
    assert status["U7"] == "open" and status["U3"] == "ok" and status["U19"] == "off rating"
    assert hc[2].ratio == pytest.approx(0.9)
    rep = CheckReport(tuple(hc), ())
    assert rep.faults() == ["heater U7: open (current 0.00 A, expected 1.09 A)"]


@pytest.fixture(scope="module")
def pulse_test():
    """The ROM's readings of the pulse test: rest, each heater alone one period at full duty, tail."""
    rom = reference_rom()
    n_u, n_y = rom.arx.n_u, rom.arx.n_y
    u = np.zeros((2 + n_u + 3, n_u))
    for j in range(n_u):
        u[2 + j, j] = 1.0
    total, _ = predicted_pulse_rises(rom.arx, u)
    rng = np.random.default_rng(4)
    levels = 20.0 + rng.normal(0, 0.2, n_y)
    y = total + levels + rng.normal(0, 0.1, total.shape)
    t = np.arange(u.shape[0] + 1) * rom.Ts_s
    starts = t[2:2 + n_u]
    return rom, u, y, levels, t, starts


def _check(rom, u, y, levels, t, starts, status=None):
    mold = reference_mold()
    return check_sensors(rom.arx, channel_ids=mold.sensor_ids, heater_ids=mold.heater_ids,
                         rest_status=status or ["ok"] * len(mold.sensor_ids), levels_c=levels, readings_c=y,
                         duties=u, pulse_start_s=starts, fine_t_s=t, fine_readings_c=y)


def test_healthy_channels_answer_with_gain_one(pulse_test):
    sc = _check(*pulse_test)
    assert all(s.status == "ok" for s in sc)
    np.testing.assert_allclose([s.gain for s in sc], 1.0, atol=0.03)
    # T1 sits between U2 and U3 (x = -120 mm; U2 at -187.5, U3 at -112.5): U3 dominates it
    assert sc[0].dominant_heater == "U3"


def test_swapped_pair_is_named(pulse_test):
    rom, u, y, levels, t, starts = pulse_test
    y2 = y.copy()
    y2[:, [1, 4]] = y[:, [4, 1]]  # T2 and T5 wired to each other's inputs
    lv = levels.copy()
    lv[[1, 4]] = levels[[4, 1]]
    sc = _check(rom, u, y2, lv, t, starts)
    bad = {s.channel: s.swapped_with for s in sc if s.fault}
    assert bad == {"T2": "T5", "T5": "T2"}
    assert "thermocouple T2: swapped with T5" in CheckReport((), tuple(sc)).faults()


def test_dead_channel_and_open_channel(pulse_test):
    rom, u, y, levels, t, starts = pulse_test
    y2 = y.copy()
    y2[:, 8] = levels[8] + np.random.default_rng(1).normal(0, 0.1, y.shape[0])  # T9 reads, never rises
    status = ["ok"] * 14
    status[12] = "open"
    sc = _check(rom, u, y2, levels, t, starts, status=status)
    by = {s.channel: s.status for s in sc}
    assert by["T9"] == "no response" and by["T13"] == "open"
    assert sum(s.fault for s in sc) == 2


def test_swapped_heater_outputs_are_named(pulse_test):
    from rtmd.commissioning.checks import HeaterCheck, check_heater_outputs

    rom, u, y, levels, t, starts = pulse_test
    mold = reference_mold()
    heaters = [HeaterCheck(h, 0.5, 1.0, 1.0, 1.0, "ok") for h in mold.heater_ids]
    # outputs U2 and U12 wired to each other's heater: pulse U2 heats U12 and the other way round
    u_phys = u.copy()
    u_phys[:, [1, 11]] = u[:, [11, 1]]
    total, _ = predicted_pulse_rises(rom.arx, u_phys)
    y_swapped = total + levels + np.random.default_rng(5).normal(0, 0.1, total.shape)
    out = check_heater_outputs(rom.arx, heaters=heaters, answering=np.ones(14, bool), levels_c=levels,
                               readings_c=y_swapped, duties=u)
    assert {h.heater: h.drives for h in out if h.fault} == {"U2": "U12", "U12": "U2"}
    assert "heater output U2: swapped, heats U12" in CheckReport(tuple(out), ()).faults()
    # and the healthy wiring is confirmed output by output
    ok = check_heater_outputs(rom.arx, heaters=heaters, answering=np.ones(14, bool), levels_c=levels,
                              readings_c=y, duties=u)
    assert all(h.drives == h.heater and not h.fault for h in ok)
