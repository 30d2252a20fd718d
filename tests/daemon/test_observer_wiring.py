"""The daemon's observer wiring (issue 16): every fitted channel measured, the ambient, the offsets."""
from __future__ import annotations

import asyncio
import dataclasses
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.config import DaemonConfig
from rtmd.daemon.service import build_components
from rtmd.model.rom import reference_rom
from rtmd.recipe import Recipe
from tests.daemon.conftest import SHORT_TOML, make_config, make_loop

ALL14 = [f"T{i}" for i in range(1, 15)]
CTRL6 = ALL14[:6]
#: The short recipe with all fourteen thermocouples fitted (an empty-mold run).
SHORT14 = Recipe.from_toml(SHORT_TOML.replace('["T1", "T2", "T3", "T4", "T5", "T6"]', str(ALL14).replace("'", '"')),
                           source="short14")
SHORT6 = Recipe.from_toml(SHORT_TOML, source="short")
#: Nominal ambient of the simulated station's plant, C (the mold definition's).
PLANT_AMBIENT_C = 23.0


def _run(cfg: DaemonConfig, components, recipe: Recipe, scenario: str = "S1", cycles: int = 3):
    async def main():
        loop, drv, _ = make_loop(cfg, components, scenario)
        await drv.start()
        st0 = loop.status(drv.t_s)
        loop.start_recipe(recipe, drv.t_s)
        await drv.run_until(drv.t_s + cycles * loop.Ts_s)
        st = loop.status(drv.t_s)
        text = loop.metrics.exposition().decode()
        meta = loop.recorder.run_id
        await loop.shutdown("test")
        return st0, st, text, meta
    return asyncio.run(main())


def test_every_fitted_channel_reaches_the_observer(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)
    st0, st, text, _ = _run(cfg, components, SHORT14)
    assert st["observer_channels"] == ALL14
    # a cold start at rest: the ambient is the plant's, from the readings, within their noise
    assert st0["ambient_source"] == "rest_estimate" and st0["ambient_note"] == ""
    assert abs(st["ambient_c"] - PLANT_AMBIENT_C) < 0.2
    assert sorted(st["sensor_bias_c"]) == sorted(ALL14)
    assert all(abs(b) < 0.5 for b in st["sensor_bias_c"].values())  # the station has no offsets
    assert "rtmd_ambient_celsius" in text and 'rtmd_sensor_bias_celsius{sensor="T9"}' in text
    assert "rtmd_observer_nis " in text and st["model_health"]["nis_dof"] == 14
    # recorded with the run
    con = sqlite3.connect(cfg.records.path)
    try:
        meta = json.loads(con.execute("SELECT meta FROM runs ORDER BY id DESC LIMIT 1").fetchone()[0])
    finally:
        con.close()
    assert meta["ambient_source"] == "rest_estimate" and abs(meta["ambient_c"] - PLANT_AMBIENT_C) < 0.2
    assert sorted(meta["sensor_bias_c"]) == sorted(ALL14)


def test_a_recipe_that_fits_six_narrows_the_measurements(tmp_path: Path, components) -> None:
    _, st, _, _ = _run(make_config(tmp_path), components, SHORT6)
    assert st["observer_channels"] == CTRL6
    assert st["model_health"]["nis_dof"] == 6


def test_unfitted_channels_from_the_config_are_not_measured(tmp_path: Path) -> None:
    cfg = make_config(tmp_path, safety={"unfitted_channels": ALL14[6:]})
    comps = build_components(cfg)
    assert comps.build_observer().measured.tolist() == list(range(6))
    _, st, _, _ = _run(cfg, comps, SHORT6, scenario="S2")  # T7..T14 read "not fitted" on this station
    assert st["observer_channels"] == CTRL6 and sorted(st["sensor_bias_c"]) == CTRL6


def test_configured_and_operator_ambient(tmp_path: Path) -> None:
    cfg = make_config(tmp_path, model={"ambient_c": 22.6})
    comps = build_components(cfg)

    async def main():
        loop, drv, _ = make_loop(cfg, comps)
        await drv.start()
        first = loop.status(drv.t_s)
        out = await loop.command("ambient", {"ambient_c": 21.5}, drv.t_s)
        after = loop.status(drv.t_s)
        with pytest.raises(ValueError, match="ambient needs ambient_c"):
            await loop.command("ambient", {"ambient_c": "warm"}, drv.t_s)
        await loop.shutdown("test")
        return first, out, after

    first, out, after = asyncio.run(main())
    assert first["ambient_c"] == 22.6 and first["ambient_source"] == "config"
    assert out == {"ambient_c": 21.5, "previous_ambient_c": 22.6}
    assert after["ambient_source"] == "operator" and after["ambient_c"] == 21.5
    # the estimated temperatures did not jump with the operating point
    np.testing.assert_allclose(list(after["estimates_c"].values()), list(first["estimates_c"].values()), atol=1e-9)


def test_commissioned_offsets_are_the_observer_prior(tmp_path: Path) -> None:
    rom = reference_rom()
    offsets = {"T2": 0.3, "T5": -0.25}
    dataclasses.replace(rom, extra={**rom.extra, "sensor_offsets_c": offsets}).save(tmp_path / "rom")
    cfg = make_config(tmp_path, model={"rom_path": str(tmp_path / "rom")})
    obs = build_components(cfg).build_observer()
    expect = np.zeros(14)
    expect[1], expect[4] = 0.3, -0.25
    np.testing.assert_array_equal(obs.construction_kwargs()["bias_prior_c"], expect)
    dataclasses.replace(rom, extra={**rom.extra, "sensor_offsets_c": {"T99": 0.1}}).save(tmp_path / "bad")
    with pytest.raises(ValueError, match="model.rom_path: .*unknown channel"):
        build_components(make_config(tmp_path, model={"rom_path": str(tmp_path / "bad")}))


def test_the_cavity_surface_estimate_reaches_status_and_metrics(tmp_path: Path, components) -> None:
    """Issue 17: with the shipped ROM (it has a field map) every cycle's observer estimate gives the
    cavity surface: spread, range and the coldest node in the gauges, one line in ``status``."""
    from rtmd.estimation.field import METRIC_COLD_X_MM, METRIC_RANGE, METRIC_SPREAD

    assert components.field_map is not None
    cfg = make_config(tmp_path)
    st0, st, text, _ = _run(cfg, components, SHORT6)
    # the mold starts at rest at ambient: a flat surface
    assert st0["cavity_surface"]["rtmd_cavity_surface_range_celsius"] < 0.1
    surf = st["cavity_surface"]
    assert 0.0 <= surf[METRIC_SPREAD] <= surf[METRIC_RANGE]  # an RMS never exceeds the range
    assert abs(surf[METRIC_COLD_X_MM]) <= 200.0  # on the 400 x 300 mm cavity
    assert surf["line"].startswith("cavity surface (estimated): mean ")
    gauges = {line.split()[0]: float(line.split()[1]) for line in text.splitlines()
              if line.startswith("rtmd_cavity_surface_")}
    assert gauges[METRIC_SPREAD] == pytest.approx(surf[METRIC_SPREAD])


def test_a_rom_without_a_field_map_leaves_the_surface_unknown(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)
    _, st, text, _ = _run(cfg, dataclasses.replace(components, field_map=None), SHORT6, cycles=1)
    assert st["cavity_surface"] is None
    assert "rtmd_cavity_surface_spread_celsius NaN" in text


def test_each_cycle_records_the_cavity_surface_and_the_run_its_nodes(tmp_path: Path, components) -> None:
    """Issue 17 (``records plot --field``): the run's records keep the field map's nodes and the
    mold's thermocouples once, and every cycle's surface estimate: the one the gauges showed."""
    from rtmd.daemon.records import RecordsReader
    from rtmd.estimation.field import METRIC_SPREAD
    from rtmd.mold import reference_mold

    cfg = make_config(tmp_path)
    _, st, _, run_id = _run(cfg, components, SHORT6, cycles=3)
    rd = RecordsReader(cfg.records.path)
    fmap, fm = rd.field_map(run_id), components.field_map
    assert fmap is not None and fmap.faces == ("upper", "lower") and fmap.shape == tuple(fm.shape)
    np.testing.assert_array_equal(fmap.points_mm, fm.points_mm)
    np.testing.assert_array_equal(fmap.area_m2, fm.area_m2)
    mold = reference_mold()
    assert [t[0] for t in fmap.thermocouples] == [t.id for t in mold.thermocouples.channels]
    cycles = rd.cycles(run_id)
    last_t = float(cycles["t_s"][-1])
    rec = rd.field_at(run_id, last_t + 1.0)
    assert rec is not None and rec.t_s == last_t and rec.temperatures_c.shape == (fm.n_nodes,)
    # the recorded surface is the one the gauge reported at that cycle (area-weighted RMS, computed here)
    w = fmap.area_m2
    mean = np.sum(w * rec.temperatures_c) / np.sum(w)
    spread = np.sqrt(np.sum(w * (rec.temperatures_c - mean) ** 2) / np.sum(w))
    assert spread == pytest.approx(st["cavity_surface"][METRIC_SPREAD], abs=1e-3)  # recorded to 1 mK
    assert np.all(rec.std_c > 0)
    # a time between cycles gives the cycle before it; one before the first gives the first
    assert rd.field_at(run_id, float(cycles["t_s"][1]) + 1.0).t_s == float(cycles["t_s"][1])
    assert rd.field_at(run_id, -1e9).t_s == float(cycles["t_s"][0])
    rd.close()


def test_without_a_field_map_nothing_of_the_surface_is_recorded(tmp_path: Path, components) -> None:
    from rtmd.daemon.records import RecordsReader

    cfg = make_config(tmp_path)
    _, _, _, run_id = _run(cfg, dataclasses.replace(components, field_map=None), SHORT6, cycles=1)
    rd = RecordsReader(cfg.records.path)
    assert rd.field_map(run_id) is None and rd.field_at(run_id, 1e9) is None
    rd.close()


def test_a_field_map_that_cannot_be_recorded_does_not_stop_the_run(tmp_path: Path, components) -> None:
    """The surface map row is auxiliary: a storage error on it is logged, the run starts and its
    cycles are recorded (a storage that keeps failing is the cycle write's records alarm)."""
    from structlog.testing import capture_logs

    from rtmd.daemon.records import RecordsReader, RecordsWriteError

    cfg = make_config(tmp_path)

    async def main():
        loop, drv, _ = make_loop(cfg, components, "S1")
        await drv.start()

        def refuse(_fmap):
            raise RecordsWriteError(cfg.records.path, "the field map of run 1",
                                    sqlite3.OperationalError("disk I/O error"))

        loop.recorder.set_field_map = refuse
        with capture_logs() as logs:
            loop.start_recipe(SHORT6, drv.t_s)
        await drv.run_until(drv.t_s + 2 * loop.Ts_s)
        run_id = loop.recorder.run_id
        await loop.shutdown("test")
        return run_id, logs

    run_id, logs = asyncio.run(main())
    assert any(e["event"] == "field_map_not_recorded" and "disk I/O error" in e["error"] for e in logs)
    rd = RecordsReader(cfg.records.path)
    assert len(rd.cycles(run_id)["t_s"]) >= 2 and rd.field_map(run_id) is None
    rd.close()
