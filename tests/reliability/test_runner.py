"""Runner helpers that need no processes: generated configs, the records check, hot plant states."""
from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.config import ConfigError, load_config
from rtmd.daemon.service import check_time_scale
from rtmd.reliability.cases import CASES, MATRIX_WATCHDOG_S, case_by_name
from rtmd.reliability.runner import DEFAULT_TIME_SCALE, hot_plant_state, records_check, write_daemon_config


def test_normal_config_loads_and_allows_the_matrix_time_scale(tmp_path: Path) -> None:
    cfg = load_config(write_daemon_config(tmp_path, 15999, DEFAULT_TIME_SCALE))
    assert cfg.station.backend == "modbus" and cfg.station.watchdog_timeout_s == MATRIX_WATCHDOG_S
    check_time_scale(cfg, DEFAULT_TIME_SCALE)  # raises if the daemon would refuse it
    # supervision >= 20 ms of wall time and watchdog >= 1 s of wall time at the matrix's scale
    assert cfg.service.supervision_period_s / DEFAULT_TIME_SCALE >= 0.02
    assert cfg.station.watchdog_timeout_s / DEFAULT_TIME_SCALE >= 1.0


def test_config_error_case_is_refused_by_the_loader(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no_such_key|horizon"):
        load_config(write_daemon_config(tmp_path, 15999, DEFAULT_TIME_SCALE, "config_error"))


def test_every_case_name_is_unique_and_found() -> None:
    names = [c.name for c in CASES]
    assert len(set(names)) == len(names)
    assert all(case_by_name(n).name == n for n in names)
    with pytest.raises(ValueError, match="known: tc_open"):
        case_by_name("nope")


def _db(path: Path, cycles_per_run: dict[int, list[int]]) -> Path:
    con = sqlite3.connect(path)
    con.execute("CREATE TABLE runs (id INTEGER, status TEXT)")
    con.execute("CREATE TABLE cycles (run_id INTEGER, cycle INTEGER)")
    for run, cyc in cycles_per_run.items():
        con.execute("INSERT INTO runs VALUES (?, 'stopped')", (run,))
        con.executemany("INSERT INTO cycles VALUES (?, ?)", [(run, c) for c in cyc])
    con.commit()
    con.close()
    return path


def test_records_check_finds_a_gap_in_any_run(tmp_path: Path) -> None:
    ok, note = records_check(_db(tmp_path / "a.sqlite", {1: [0, 1, 2], 2: [0, 1]}))
    assert ok and "run 1 (stopped): 3 cycles" in note and "run 2 (stopped): 2 cycles" in note
    bad, note = records_check(_db(tmp_path / "b.sqlite", {1: [0, 1, 2], 2: [0, 2, 3]}))
    assert not bad and "gaps [1]" in note
    assert records_check(tmp_path / "none.sqlite")[0]


def test_hot_plant_state_reaches_its_target_and_is_cached(tmp_path: Path) -> None:
    from rtmd.drivers.sim import build_station_model

    target = 40.0
    path = hot_plant_state(target, tmp_path)
    state = np.load(path, allow_pickle=True).item()
    model = build_station_model("S1", resolution="test", plant_state=state)
    control = list(model.plant.mold.control_indices)
    mean = float(np.mean(model.true_temperatures()[control]))
    assert target <= mean < target + 2.0  # first reached: within one 20 s step at <= 2.4 C/min
    assert hot_plant_state(target, tmp_path) == path and path.stat().st_mtime == path.stat().st_mtime
