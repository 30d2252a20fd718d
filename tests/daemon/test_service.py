"""The control loop against the simulated station (explicit clock): recipe, records, summary, assembly."""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import build_components, check_time_scale
from tests.daemon.conftest import SHORT, make_config, make_loop


def test_short_recipe_is_followed_recorded_and_summarised(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        t0 = drv.t_s
        loop.start_recipe(SHORT, t0)
        await drv.run_until(t0 + 1600.0)
        st = loop.status(drv.t_s)
        await loop.shutdown("test")
        return st, model

    st, model = asyncio.run(main())
    assert st["mode"] == "idle" and st["run_id"] is None  # finished: heaters off, run closed
    assert not model.enabled and np.all(model.duty_counts == 0)
    reader = RecordsReader(cfg.records.path)
    info = reader.run(-1)
    assert info.status == "finished" and info.recipe == "short"
    cyc = reader.cycles(info.id)
    # a cycle every Ts from the start to the end of the recipe (t = 0 .. 1400 s), none missing
    np.testing.assert_allclose(np.diff(cyc["t_s"]), 200.0)
    assert cyc["cycle"].tolist() == list(range(len(cyc["t_s"])))
    assert cyc["t_s"][-1] >= 1360.0
    # tracking: the hold is reached and kept within 1.5 C at the control sensors
    hold = (cyc["t_s"] >= 800.0) & (cyc["t_s"] <= 1360.0)
    assert np.max(np.abs(cyc["readings_c"][hold][:, :6] - 35.0)) < 1.5
    # the stored summary equals an independent computation from the recorded samples
    t, y, ref = reader.samples(info.id)
    sel = (t >= 360.0) & (t <= 1360.0)
    yw, rw = y[sel][:, :6], ref[sel]
    assert np.allclose(rw, 35.0)
    last = y[sel][-1, :6]
    s = info.summary
    assert s["t_i_s"] == pytest.approx(360.0) and s["t_f_s"] == pytest.approx(1360.0)
    assert s["rmse_ref_global_c"] == pytest.approx(np.sqrt(np.mean((yw - 35.0) ** 2)), abs=0.1)
    assert s["rmse_avg_global_c"] == pytest.approx(np.sqrt(np.mean((yw - yw.mean(1, keepdims=True)) ** 2)), abs=0.1)
    assert s["rmse_avg_stat_c"] == pytest.approx(np.std(last), abs=0.1)
    assert s["rmse_ref_stat_c"] == pytest.approx(np.sqrt(np.mean((last - 35.0) ** 2)), abs=0.1)
    # the experiment harness's computation of the same samples agrees too
    from rtmd.core.indicators import compute_indicators as harness_indicators
    theirs = harness_indicators(t, y[:, :6], ref, 360.0, 1360.0).as_dict()
    for k in ("rmse_ref_global_c", "rmse_avg_global_c", "rmse_ref_stat_c", "rmse_avg_stat_c"):
        assert s[k] == pytest.approx(theirs[k], abs=0.1), k
    assert s["energy_kwh"] > 0


def test_rom_of_another_mold_is_refused(tmp_path: Path) -> None:
    import tomllib
    from importlib import resources

    from rtmd.mold import reference_mold
    text = resources.files("rtmd.data").joinpath("reference_mold.toml").read_text()
    other = tmp_path / "other.toml"
    other.write_text(text.replace('ambient_c = 23.0', 'ambient_c = 25.0', 1))
    assert tomllib.loads(other.read_text())["ambient_c"] == 25.0
    cfg = make_config(tmp_path, mold={"path": str(other)})
    with pytest.raises(ValueError, match=r"model.rom_path: .*another mold"):
        build_components(cfg)
    assert reference_mold().ambient_c == 23.0


def test_time_scale_refusal_names_the_largest_usable_scale(tmp_path: Path) -> None:
    cfg = make_config(tmp_path, service={"supervision_period_s": 1.0})
    with pytest.raises(ValueError, match=r"largest usable time scale .* is 50"):
        check_time_scale(cfg, 60.0)
    with pytest.raises(ValueError, match=r"at most 30"):
        check_time_scale(cfg, 40.0)  # watchdog 30 s / 1 s wall
    check_time_scale(cfg, 30.0)
