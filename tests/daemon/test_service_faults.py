"""The control loop's faults: any cycle exception or trip ends with heaters off and a latched alarm."""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from tests.daemon.conftest import make_config, make_loop
from tests.daemon.test_service import SHORT


def test_exception_in_a_cycle_switches_heaters_off_and_supervision_goes_on(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 400.0)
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


def test_over_temperature_trips_heaters_off(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, safety={"over_temperature_c": 30.0})

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 1200.0)
        st = loop.status(drv.t_s)
        await loop.shutdown("test")
        return st, model

    st, model = asyncio.run(main())
    assert st["mode"] == "fault" and "overtemp" in st["alarms"] and "above the limit 30.0 C" in st["alarms"]["overtemp"]
    assert not model.enabled and np.all(model.duty_counts == 0)


def test_restart_after_a_fault_starts_idle_and_says_why(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, safety={"over_temperature_c": 26.0})

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 600.0)
        assert loop.mode == "fault"
        await loop.shutdown("x")
        loop2, drv2, _ = make_loop(cfg, components, model=model)
        await drv2.start()
        st = loop2.status(drv2.t_s)
        await loop2.shutdown("x")
        return st

    st = asyncio.run(main())
    assert st["mode"] == "idle" and "ended in a fault" in st["resume_reason"]
    assert all(d == 0 for d in st["duties"].values())
