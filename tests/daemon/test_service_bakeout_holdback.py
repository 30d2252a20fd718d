"""Production recipe settings of ``[service]``: holdback band and bake-out after a long idle."""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.config import ConfigError, parse_config
from tests.daemon.conftest import make_config, make_loop
from tests.daemon.test_service import SHORT

BAKE = {"bakeout_after_idle_h": 1.0, "bakeout_duty": 0.1, "bakeout_duration_s": 600.0}


def test_bakeout_before_the_first_recipe_then_none_after_a_recent_run(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, service=BAKE)

    async def main() -> dict:
        out: dict = {}
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        t0 = drv.t_s
        loop.start_recipe(SHORT, t0)        # records without any ended run: a long idle
        out["kinds"] = [s.kind for s in loop.recipe.segments]
        await drv.run_until(t0 + 400.0)
        out["status"] = loop.status(drv.t_s)
        out["u_bake"] = loop.u_prev.copy()
        out["alarms_bake"] = dict(loop.alarm_messages())
        await drv.run_until(t0 + 800.0)   # the 600 s bake-out over; the 12 C ramp (360 s) runs
        out["seg_after"] = loop.runner.state.segment_kind
        out["u_after"] = loop.u_prev.copy()
        await loop.command("abort", {}, drv.t_s)
        out["idle"] = loop.idle_s()
        loop.start_recipe(SHORT, drv.t_s)    # the run just ended: no bake-out
        out["kinds2"] = [s.kind for s in loop.recipe.segments]
        await loop.shutdown("test")
        return out

    out = asyncio.run(main())
    assert out["kinds"] == ["bakeout", "ramp", "hold", "end"]
    assert out["status"]["segment"] == "bake-out" and out["status"]["bakeout_duty"] == 0.1
    np.testing.assert_allclose(out["u_bake"], 0.1)     # the controller bypassed: every heater at the duty
    assert not out["alarms_bake"]                       # no deviation judged against the bake-out reference
    assert out["seg_after"] == "ramp" and not np.allclose(out["u_after"], 0.1)
    assert out["idle"] is not None and out["idle"] < 3600.0
    assert out["kinds2"] == ["ramp", "hold", "end"]


def test_configured_holdback_band_reaches_the_started_recipe(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, service={"holdback_band_c": 2.0})

    async def main():
        loop, drv, _ = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        band = loop.recipe.holdback_band(0)
        await drv.run_until(drv.t_s + 400.0)
        definition = loop._checkpoint(drv.t_s).recipe_definition
        await loop.shutdown("test")
        return band, definition

    band, definition = asyncio.run(main())
    assert band == 2.0
    # the checkpoint carries the recipe as played (with the band): a restart resumes the same ramp
    assert definition["holdback_band_c"] == 2.0 and definition["segments"][0].get("holdback_band_c") is None


@pytest.mark.parametrize("key, value", [("holdback_band_c", 0), ("bakeout_duty", 0.8),
                                        ("bakeout_duration_s", -1), ("bakeout_after_idle_h", "week")])
def test_config_errors_name_the_field(tmp_path: Path, key: str, value) -> None:
    with pytest.raises(ConfigError, match=rf"service\.{key}"):
        parse_config({"service": {key: value}}, base=tmp_path)
