"""The commissioning run on a simulated station: wiring faults stop at step (a); stop and resume."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

from rtmd.commissioning.runner import REST_PERIODS, CommissioningRunner, commission
from rtmd.plant.thermal import PlantSettings
from tests.commissioning.conftest import TruthWatch, make_station, run_settings, station_off


def _runner(station, clock, mold, prior, settings, safety, out, stop=None):
    return CommissioningRunner(station=station, mold=mold, prior=prior, safety=safety, settings=settings,
                               out_dir=out, clock=clock, stop=stop)


def test_open_heater_stops_at_the_check(tmp_path, mold, prior):
    station, model, clock = make_station(PlantSettings(resolution="coarse", failed_heaters=("U7",), seed=2))
    s, safety = run_settings(4.0)
    r = _runner(station, clock, mold, prior, s, safety, tmp_path)
    out = asyncio.run(r.run())
    assert out.status == "wiring fault"
    assert "heater U7: open" in out.reason and "U8" not in out.reason
    assert [h.heater for h in out.checks.heaters if h.fault] == ["U7"]
    assert "| U7 | 0.50 | 1.09 | 0.00 | 0.000 | - | open |" in out.checks.markdown()
    # stopped right after the current check: no pulse, no excitation
    assert out.plant_s <= (REST_PERIODS + r.n_current_periods) * s.Ts_s
    assert out.heaters_off["confirmed"] and station_off(model)


def test_swapped_thermocouples_stop_at_the_check(tmp_path, mold, prior):
    station, model, clock = make_station(PlantSettings(resolution="coarse", seed=3), swap=(1, 4))
    s, safety = run_settings(4.0)
    out = asyncio.run(_runner(station, clock, mold, prior, s, safety, tmp_path).run())
    assert out.status == "wiring fault"
    bad = {c.channel: (c.status, c.swapped_with) for c in out.checks.sensors if c.fault}
    assert bad == {"T2": ("swapped", "T5"), "T5": ("swapped", "T2")}
    assert not any(h.fault for h in out.checks.heaters)
    assert out.heaters_off["confirmed"] and station_off(model)
    assert (tmp_path / "progress.json").is_file()


def test_swapped_heater_outputs_stop_at_the_check(tmp_path, mold, prior):
    station, model, clock = make_station(PlantSettings(resolution="coarse", seed=8), swap_outputs=(3, 12))
    s, safety = run_settings(4.0)
    out = asyncio.run(_runner(station, clock, mold, prior, s, safety, tmp_path).run())
    assert out.status == "wiring fault"
    assert {h.heater: h.drives for h in out.checks.heaters if h.fault} == {"U4": "U13", "U13": "U4"}
    assert out.heaters_off["confirmed"] and station_off(model)


def test_stop_and_resume_completes_within_budget(tmp_path, mold, prior):
    # plant integrated every 50 s, inputs refreshed every 2 s, supervision every 20 s: this test is
    # about the run (stop, heaters off, resume), not the physics
    station, model, clock = make_station(PlantSettings(resolution="coarse", ambient_c=21.0, seed=4),
                                         cycles_per_step=25, refresh_s=2.0)
    watch = TruthWatch(model)
    budget_h = 2.8
    s, safety = run_settings(budget_h, max_c=150.0, supervision_s=20.0)
    stop = asyncio.Event()
    first = _runner(station, clock, mold, prior, s, safety, tmp_path, stop)
    t_stop = (first.n_check_periods + 6) * s.Ts_s
    model.tick_listeners.append(lambda m: stop.set() if m.time_s >= t_stop else None)
    out1 = asyncio.run(first.run())
    assert out1.status == "stopped", out1.reason
    assert out1.heaters_off["confirmed"] and station_off(model)
    model.tick_listeners.pop()
    model.advance(1800.0)  # half an hour off: the mold cools
    out2, result = asyncio.run(commission(station=station, mold=mold, prior=prior, safety=safety, settings=s,
                                          out_dir=tmp_path, clock=clock, resume=True))
    assert out2.status == "complete" and station_off(model)
    assert len(out2.segments) == 2 and out2.segments[0].at_rest and not out2.segments[1].at_rest
    assert out2.plant_s <= budget_h * 3600.0
    assert out2.hottest_c <= 150.0 and watch.hottest_true_c <= 150.0
    # the commissioned artifact loads as [model] rom_path does, with the ambient found at rest
    from rtmd.model.rom import load_rom

    rom = load_rom(result.paths["rom_json"], mold=mold, Ts_s=prior.Ts_s)
    from rtmd.daemon.config import parse_config
    from rtmd.daemon.service import build_components

    comp = build_components(parse_config({"model": {"rom_path": str(result.paths["rom_json"])}}))
    assert comp.rom.extra["ambient_c"] == rom.extra["ambient_c"]  # the daemon takes it, controller and all
    assert rom.extra["ambient_c"] == pytest.approx(21.0, abs=0.1)
    assert set(rom.extra["sensor_offsets_c"]) == set(mold.sensor_ids)
    assert (tmp_path / "report.md").read_text().count("| T14 |") >= 2
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_bad_budget_or_max_c_refused_before_touching_the_mold(tmp_path, mold, prior):
    station, model, clock = make_station(PlantSettings(resolution="coarse"))
    s, safety = run_settings(1.0)
    with pytest.raises(ValueError, match="--budget-h 1 / --max-c 185: the check takes 1.56 h"):
        _runner(station, clock, mold, prior, s, safety, tmp_path)
    s, safety = run_settings(6.0, max_c=230.0)
    with pytest.raises(ValueError, match="overtemp_limit_c = 220"):
        _runner(station, clock, mold, prior, s, safety, tmp_path)
    assert not station.connected and not model.enabled


@pytest.mark.slow
def test_twelve_hour_commissioning_of_a_perturbed_mold(tmp_path, mold, prior):
    """The brief's plant: k = 33, offsets on three control sensors, U3 10 % weak, ambient 18 C; 12 h budget."""
    offsets = (0.3, 0.0, -0.4, 0.0, 0.35) + (0.0,) * 9
    power = tuple(0.9 if h == "U3" else 1.0 for h in mold.heater_ids)
    station, model, clock = make_station(PlantSettings(resolution="test", steel_conductivity_w_mk=33.0,
                                                       ambient_c=18.0, sensor_offsets_c=offsets,
                                                       heater_power_scale=power, seed=5))
    watch = TruthWatch(model)
    s, safety = run_settings(12.0)
    out, result = asyncio.run(commission(station=station, mold=mold, prior=prior, safety=safety, settings=s,
                                         out_dir=tmp_path, clock=clock))
    assert out.status == "complete"
    assert out.plant_s <= 12 * 3600.0
    assert out.hottest_c <= 185.0 and watch.hottest_true_c <= 185.0
    assert out.heaters_off["confirmed"] and station_off(model)
    f = result.fit
    np.testing.assert_allclose(f.offsets_c, offsets, atol=0.1)
    assert abs(f.ambient_c - 18.0) < 0.5
    # the current check measures every heater's power (P = V I): the weak one within 1 %
    np.testing.assert_allclose(out.electrical_ratio, power, atol=0.01)
    # the fit's inputs are rated-power-equivalent duties: the ROM carries the measured ratios, and the
    # gain left is the heater's thermal coupling, about 1 on this plant (its heaters couple as modelled);
    # ratio x gain, the heat per duty the ROM predicts, is the weak heater's 0.9 within a few %
    ratios = np.asarray(result.rom.heater_power_ratios(list(mold.heater_ids)))
    np.testing.assert_allclose(ratios, np.where(np.abs(np.asarray(power) - 1) > 0.02, power, 1.0), atol=0.01)
    assert f.params.gains[2] == pytest.approx(1.0, abs=0.05)
    assert ratios[2] * f.params.gains[2] == pytest.approx(0.9, abs=0.03)
    v = result.validation
    assert v.models[0] == "shipped" and v.models[-1] == "commissioned"
    assert v.free_run_overall_k[-1] < v.free_run_overall_k[0]
    assert v.one_step_overall_k[-1] < v.one_step_overall_k[0]


@pytest.mark.slow
def test_stop_during_the_check_restarts_it_with_the_first_rest_levels(tmp_path, mold, prior):
    station, model, clock = make_station(PlantSettings(resolution="coarse", ambient_c=20.0, seed=6,
                                                       sensor_offsets_c=(0.4,) + (0.0,) * 13),
                                         cycles_per_step=25, refresh_s=2.0)
    s, safety = run_settings(2.8, max_c=150.0, supervision_s=20.0)
    stop = asyncio.Event()
    first = _runner(station, clock, mold, prior, s, safety, tmp_path, stop)
    t_stop = (REST_PERIODS + first.n_current_periods + 4) * s.Ts_s  # during the pulses
    model.tick_listeners.append(lambda m: stop.set() if m.time_s >= t_stop else None)
    out1 = asyncio.run(first.run())
    assert out1.status == "stopped" and out1.checks is None and station_off(model)
    model.tick_listeners.pop()
    model.advance(600.0)
    out2 = asyncio.run(_runner(station, clock, mold, prior, s, safety, tmp_path).run(resume=True))
    assert out2.status == "complete", out2.reason
    np.testing.assert_array_equal(out2.levels_c, out1.levels_c)  # the first attempt's rest
    assert len(out2.segments) == 1 and not out2.segments[0].at_rest
    assert out2.segments[0].phase[:REST_PERIODS] == ("rest",) * REST_PERIODS
    assert out2.levels_c[0] - np.median(out2.levels_c) == pytest.approx(0.4, abs=0.05)
