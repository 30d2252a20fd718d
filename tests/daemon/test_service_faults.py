"""The control loop's faults: any cycle exception or trip ends with heaters off and a latched alarm."""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.service import ControlLoop, ExplicitClockDriver
from rtmd.drivers.sim import SimStation, build_station_model
from tests.daemon.conftest import TEST_PLANT_CYCLES, make_config, make_loop, running_loop
from tests.daemon.test_service import SHORT


def test_exception_in_a_cycle_switches_heaters_off_and_supervision_goes_on(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = await running_loop(cfg, components)
        assert model.enabled and model.duty_counts.max() > 0

        def boom(_inputs):
            raise RuntimeError("injected solver crash")

        loop.controller.step = boom
        await drv.run_until(drv.t_s + 200.0)
        st = loop.status(drv.t_s)
        assert st["mode"] == "fault" and "control_cycle_failed" in st["alarms"]
        assert "injected solver crash" in st["alarms"]["control_cycle_failed"]
        assert not model.enabled and np.all(model.duty_counts == 0)
        # the daemon keeps supervising: the watchdog is kept alive, readings still refresh
        before = loop.last_snapshot.heartbeat
        await drv.run_until(drv.t_s + 300.0)
        assert loop.last_snapshot.heartbeat != before and not model.watchdog_tripped
        assert not model.enabled
        with pytest.raises(RuntimeError, match="reset"):
            await loop.command("start", {"recipe": "S1"}, drv.t_s)
        res = await loop.command("reset", {}, drv.t_s)
        assert res["mode"] == "idle" and "control_cycle_failed" in res["cleared"]
        await loop.shutdown("test")

    asyncio.run(main())


#: Over-temperature limit of these tests, C (the settings' lowest allowed), and the injected drift, C/s.
TEST_OVERTEMP_C = 50.0
DRIFT_C_PER_S = 0.2
#: Plant time after the fault is removed before the reset is asked (the observer settles), s.
RECOVERY_S = 1000.0


def test_over_temperature_trips_heaters_off_and_reset_waits_for_the_cause(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, safety={"overtemp_limit_c": TEST_OVERTEMP_C, "overtemp_reset_margin_c": 0.0})

    async def main():
        loop, drv, model = await running_loop(cfg, components)
        assert model.enabled and loop.mode == "auto"
        model.set_sensor_fault(3, "drift", drift_c_per_s=DRIFT_C_PER_S)  # T3 creeps up to the limit
        t_fault = drv.t_s
        tripped_at = []

        def watch(t):
            if loop.mode == "fault" and not tripped_at:
                tripped_at.append((t, float(loop.last_snapshot.temperatures_c[2]), model.enabled,
                                   model.duty_counts.copy()))

        await drv.run_until(t_fault + 300.0, on_tick=watch)
        st = loop.status(drv.t_s)
        st["exposition"] = loop.metrics.exposition().decode()
        # refused while T3 still reads above the limit, with the reason
        with pytest.raises(RuntimeError, match=r"reset refused: overtemp \(T3\): cause still present"):
            await loop.command("reset", {}, drv.t_s)
        model.set_sensor_fault(3, None)
        # the observer drank the drift too: its virtual-node estimates need a few cycles to come back
        await drv.run_until(drv.t_s + RECOVERY_S)
        res = await loop.command("reset", {}, drv.t_s)
        await loop.shutdown("test")
        return st, tripped_at, res, t_fault

    st, tripped_at, res, t_fault = asyncio.run(main())
    assert tripped_at, "the over-temperature never tripped"
    t_trip, t3, enabled, duties = tripped_at[0]
    # tripped on the first supervision tick that saw T3 at the limit, heaters off on that tick
    assert t3 >= TEST_OVERTEMP_C and t3 < TEST_OVERTEMP_C + DRIFT_C_PER_S * cfg.service.supervision_period_s + 0.2
    assert not enabled and np.all(duties == 0)
    assert st["mode"] == "fault" and "overtemp:T3" in st["alarms"]
    assert f"limit {TEST_OVERTEMP_C:g} C" in st["alarms"]["overtemp:T3"]
    assert 'rtmd_trip_active{code="overtemp"} 1.0' in st["exposition"]
    assert 'rtmd_trip_active{code="estop"} 0.0' in st["exposition"]
    assert 'rtmd_alarm_active{code="overtemp",severity="trip"} 1.0' in st["exposition"]
    assert "rtmd_alarms_active 0.0" not in st["exposition"]
    assert res["mode"] == "idle" and "overtemp:T3" in res["cleared"]


def test_restart_after_a_fault_starts_idle_says_why_and_keeps_the_trip_latched(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, safety={"overtemp_limit_c": TEST_OVERTEMP_C})

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 200.0)
        model.set_sensor_fault(3, "drift", drift_c_per_s=DRIFT_C_PER_S)
        await drv.run_until(drv.t_s + 300.0)
        assert loop.mode == "fault"
        model.set_sensor_fault(3, None)
        await loop.shutdown("x")
        loop2, drv2, _ = make_loop(cfg, components, model=model)
        await drv2.start()
        st = loop2.status(drv2.t_s)
        await drv2.run_until(drv2.t_s + 20.0)
        st2 = loop2.status(drv2.t_s)
        await drv2.run_until(drv2.t_s + RECOVERY_S)
        res = await loop2.command("reset", {}, drv2.t_s)
        await loop2.shutdown("x")
        return st, st2, res

    st, st2, res = asyncio.run(main())
    assert "ended in a fault" in st["resume_reason"] and st["run_id"] is None
    assert all(d == 0 for d in st["duties"].values())
    # the latched trip came through the restart: latched again from the first evaluation on
    assert st["mode"] == st2["mode"] == "fault" and "overtemp:T3" in st2["alarms"]
    assert res["mode"] == "idle" and "overtemp:T3" in res["cleared"]


def test_exception_in_the_safety_evaluation_is_a_trip_and_supervision_goes_on(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = await running_loop(cfg, components)
        assert model.enabled
        evaluate = loop.supervisor.evaluate

        def broken(_inp):
            raise RuntimeError("injected supervisor bug")

        loop.supervisor.evaluate = broken
        await drv.run_until(drv.t_s + 2 * cfg.service.supervision_period_s)
        st = loop.status(drv.t_s)
        off = (model.enabled, int(model.duty_counts.max()))
        loop.supervisor.evaluate = evaluate
        await drv.run_until(drv.t_s + 300.0)
        alive = not model.watchdog_tripped
        res = await loop.command("reset", {}, drv.t_s)
        await loop.shutdown("test")
        return st, off, alive, res

    st, off, alive, res = asyncio.run(main())
    assert st["mode"] == "fault" and "injected supervisor bug" in st["alarms"]["supervision_failed"]
    assert off == (False, 0) and alive
    assert res["mode"] == "idle" and "supervision_failed" in res["cleared"]


def test_a_trip_reaches_the_station_when_plant_time_moves_on_during_it(tmp_path: Path, components) -> None:
    """With a plant clock that advances between calls (the real daemon's scaled wall clock), the
    trip's heaters-off is written at once: it must not re-evaluate the latched verdict (which
    recursed instead of switching off, leaving the heaters to the station watchdog)."""
    cfg = make_config(tmp_path, safety={"overtemp_limit_c": TEST_OVERTEMP_C})

    async def main():
        model = build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES)
        calls = [0]

        def moving_clock() -> float:
            calls[0] += 1
            return model.time_s + 1e-3 * calls[0]  # strictly later at every call

        loop = ControlLoop(cfg, SimStation(model, watchdog_timeout_s=cfg.station.watchdog_timeout_s),
                           components, plant_clock=moving_clock)
        drv = ExplicitClockDriver(loop, model)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 400.0)
        assert model.enabled and loop.mode == "auto"
        model.set_sensor_fault(3, "drift", drift_c_per_s=DRIFT_C_PER_S)
        off_at = []

        def watch(t):
            if loop.mode == "fault" and not off_at:
                off_at.append((t, model.enabled, int(np.max(model.duty_counts))))

        await drv.run_until(drv.t_s + 300.0, on_tick=watch)
        assert off_at, "the over-temperature never tripped"
        _, enabled, max_count = off_at[0]
        assert not enabled and max_count == 0  # off on the tick of the trip, by the daemon itself
        assert not model.watchdog_tripped
        await loop.shutdown("test")

    asyncio.run(main())


def test_a_cycle_that_fails_after_its_update_still_watches_it(tmp_path: Path, components) -> None:
    # model health and the cavity surface run once the duties are written, or when the cycle fails
    # after the observer's update: the failed cycle's innovation is in the health window, and its
    # surface is the one of that update's own posterior
    from rtmd.estimation.field import estimate_field

    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = await running_loop(cfg, components)
        assert loop.field_map is not None and loop.last_field is not None
        health_before, field_before = loop.health.last, loop.last_field
        posterior = {}
        update = loop.observer.update

        def update_and_keep(*a, **kw):
            est = update(*a, **kw)
            posterior.update(estimate=est, covariance=loop.observer.covariance)
            return est

        def boom(_inputs):
            raise RuntimeError("injected solver crash")

        loop.observer.update = update_and_keep
        loop.controller.step = boom
        await drv.run_until(drv.t_s + 200.0)
        assert loop.status(drv.t_s)["mode"] == "fault"
        assert loop.health.last is not health_before and loop.last_field is not field_before
        want = estimate_field(loop.field_map, posterior["estimate"], posterior["covariance"])
        np.testing.assert_array_equal(loop.last_field.temperatures_c, want.temperatures_c)
        assert want.std_c is not None   # from the covariance
        np.testing.assert_array_equal(loop.last_field.std_c, want.std_c)
        await loop.shutdown("test")

    asyncio.run(main())
