"""The daemon learns each heater's real power from its current and plans for it (issue 16)."""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from rtmd.drivers.sim import build_station_model
from rtmd.plant.thermal import PlantSettings
from rtmd.recipe import Recipe
from tests.daemon.conftest import TEST_PLANT_CYCLES, TEST_RATE_LIMIT, make_config, make_loop

#: A ramp the controller still follows after the manual phase (its duties are inside their bounds).
RAMP = Recipe.from_toml("""
name = "ramp"
[[segments]]
kind = "ramp"
name = "ramp"
target_c = 120.0
rate_c_per_min = 1.0
[[segments]]
kind = "hold"
name = "hold"
duration_s = 3600.0
[[segments]]
kind = "end"
action = "heaters_off"
""", source="test")

#: The weak heater of these tests and its real power over its rating.
WEAK, WEAK_RATIO = 1, 0.9
#: Duty held in manual mode while the currents are sampled (above the estimator's MIN_DUTY, and low
#: enough that the mold lags the ramp when auto takes over: the controller then drives every heater).
MANUAL_DUTY = 0.3
#: Plant seconds held in manual mode: far more supervision ticks than the estimator's MIN_SAMPLES.
MANUAL_S = 600.0


def _model():
    scale = [1.0] * 20
    scale[WEAK] = WEAK_RATIO
    return build_station_model("S1", settings=PlantSettings(resolution="test", heater_power_scale=tuple(scale)),
                               plant_cycles_per_step=TEST_PLANT_CYCLES)


async def _manual_phase(cfg, components):
    """A loop over the weak-heater station, its ramp started, held in manual at MANUAL_DUTY for MANUAL_S."""
    loop, drv, model = make_loop(cfg, components, model=_model())
    await drv.start()
    loop.start_recipe(RAMP, drv.t_s)
    await loop.command("manual", {"duties": [MANUAL_DUTY] * 20}, drv.t_s)
    await drv.run_until(drv.t_s + MANUAL_S)
    return loop, drv, model


def _run(cfg, components):
    async def main():
        loop, drv, model = await _manual_phase(cfg, components)
        st = loop.status(drv.t_s)
        text = loop.metrics.exposition().decode()
        cp = loop._checkpoint(drv.t_s)
        seen: list = []
        step = loop.controller.step

        def spy(inputs):
            res = step(inputs)
            seen.append((inputs.u_prev.copy(), inputs.umax.copy(), np.asarray(res.duties, float).copy()))
            return res

        loop.controller.step = spy
        before = loop.u_prev.copy()
        await loop.command("auto", {}, drv.t_s)
        await drv.run_until(drv.t_s + loop.Ts_s)
        written = loop.u_prev.copy()
        await loop.shutdown("test")
        return loop, st, text, cp, (before, seen, written)
    return asyncio.run(main())


def test_a_weak_heater_is_measured_shown_checkpointed_and_given_more_duty(tmp_path: Path, components) -> None:
    loop, st, text, cp, auto = _run(make_config(tmp_path), components)
    ratios = st["heater_power_ratio"]
    assert ratios["U2"] == pytest.approx(WEAK_RATIO, abs=0.01)
    assert all(v == 1.0 for k, v in ratios.items() if k != "U2")  # the rest at their rating
    assert 'rtmd_heater_power_ratio{heater="U2"} 0.9' in text
    assert cp.extra["heater_power"]["count"][WEAK] > 0
    # in auto the controller plans rated-power-equivalent duties v = rho d within rho umax, and the
    # duty written is v / rho (then rate-limited against the duties in force)
    before, seen, written = auto
    u_prev, umax, v = seen[0]
    rho = np.ones(20)
    rho[WEAK] = ratios["U2"]
    np.testing.assert_allclose(u_prev, rho * before)
    np.testing.assert_allclose(umax, rho)
    assert 0.0 < v[WEAK] <= rho[WEAK]  # a duty the heater is driven at: the division shows
    want = np.clip(v / rho, before - TEST_RATE_LIMIT, before + TEST_RATE_LIMIT)
    np.testing.assert_allclose(written, np.clip(want, 0.0, 1.0), atol=1e-12)


def test_off_by_config_nothing_is_estimated(tmp_path: Path, components) -> None:
    loop, st, text, cp, _ = _run(make_config(tmp_path, model={"heater_power_from_currents": False}), components)
    assert st["heater_power_ratio"] is None and loop.heater_power is None
    assert cp.extra["heater_power"] is None


def test_a_restarted_daemon_resumes_with_the_ratios_it_had_learnt(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = await _manual_phase(cfg, components)
        await loop.command("auto", {}, drv.t_s)
        await drv.run_until(drv.t_s + loop.Ts_s)
        learnt = loop.heater_power.ratios.copy()
        await loop.shutdown("restart")
        loop2, drv2, _ = make_loop(cfg, components, model=model)
        await drv2.start()
        resumed = loop2.heater_power.ratios.copy()
        mode = loop2.mode
        await loop2.shutdown("test")
        return learnt, resumed, mode

    learnt, resumed, mode = asyncio.run(main())
    assert mode == "auto" and learnt[WEAK] == pytest.approx(WEAK_RATIO, abs=0.01)
    np.testing.assert_array_equal(resumed, learnt)


def test_the_pid_works_in_plain_duties_while_the_ratios_are_learnt(tmp_path: Path) -> None:
    """The PID has no model: it gets the duties in force and its bounds as they are. Handing it
    rated-power-equivalent duties made its bumpless transfer restart its integrator whenever a
    ratio moved (the duty in force, times the new ratio, was no longer its own output)."""
    from rtmd.daemon.service import build_components

    cfg = make_config(tmp_path, controller={"variant": "pid"})
    components = build_components(cfg)

    async def main():
        loop, drv, _ = await _manual_phase(cfg, components)
        seen: list = []
        step = loop.controller.step

        def spy(inputs):
            seen.append((inputs.u_prev.copy(), inputs.umax.copy()))
            return step(inputs)

        loop.controller.step = spy
        before = loop.u_prev.copy()
        await loop.command("auto", {}, drv.t_s)
        await drv.run_until(drv.t_s + loop.Ts_s)
        ratio = float(loop.heater_power.ratios[WEAK])
        await loop.shutdown("test")
        return before, seen, ratio

    before, seen, ratio = asyncio.run(main())
    assert ratio == pytest.approx(WEAK_RATIO, abs=0.01)  # learnt all the same (the observer uses it)
    np.testing.assert_array_equal(seen[0][0], before)
    np.testing.assert_array_equal(seen[0][1], np.ones(20))


def _commissioned_rom(tmp_path: Path, ratios: dict) -> Path:
    """The shipped ROM saved as a commissioned one that measured ``ratios`` ({heater: rho})."""
    import dataclasses

    from rtmd.model.rom import HEATER_POWER_RATIO_KEY, reference_rom

    rom = reference_rom()
    rom = dataclasses.replace(rom, extra={**rom.extra, HEATER_POWER_RATIO_KEY: ratios})
    path = tmp_path / "commissioned_rom"
    rom.save(path)
    return path


def test_a_commissioned_roms_measured_ratios_start_the_estimate_learning_off_or_on(tmp_path: Path) -> None:
    """A commissioned ROM's inputs are rated-power-equivalent duties (its fit divided the measured
    ratios out of its gains): the daemon must apply those ratios from its first cycle, with the
    learning off too, or the weak heater would be counted as full power."""
    from rtmd.daemon.service import build_components

    rom_path = _commissioned_rom(tmp_path, {"U2": WEAK_RATIO, "U7": 1.0})
    for learning in (False, True):
        cfg = make_config(tmp_path / str(learning), model={"heater_power_from_currents": learning,
                                                           "rom_path": str(rom_path)})
        comps = build_components(cfg)

        async def main(cfg=cfg, comps=comps):
            loop, drv, _ = make_loop(cfg, comps, model=_model())
            await drv.start()
            st = loop.status(drv.t_s)
            await loop.shutdown("test")
            return loop, st

        loop, st = asyncio.run(main())
        assert loop.heater_power is not None and loop.heater_power.learning is learning
        assert st["heater_power_ratio"]["U2"] == WEAK_RATIO
        assert all(v == 1.0 for k, v in st["heater_power_ratio"].items() if k != "U2")


def test_a_rom_with_a_ratio_no_heater_can_have_is_refused_naming_the_file_key(tmp_path: Path) -> None:
    from rtmd.daemon.service import build_components

    for bad, match in (({"U2": 0.4}, "outside"), ({"U99": 0.9}, "unknown heater"), ({"U2": "x"}, "positive finite")):
        rom_path = _commissioned_rom(tmp_path, bad)
        with pytest.raises(ValueError, match=f"model.rom_path: .*{match}"):
            build_components(make_config(tmp_path, model={"rom_path": str(rom_path)}))
