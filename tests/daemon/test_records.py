"""Run records: one transaction per cycle, read back exactly, indicators against hand numbers."""
from __future__ import annotations

import io
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.records import CycleRecord, RecordsReader, RunRecorder, compute_indicators, usable_columns

SENSORS = ["T1", "T2", "T3"]
HEATERS = ["U1", "U2"]


def _cycle(k: int, readings: list[float], duties: list[float], ref: float = 100.0) -> CycleRecord:
    return CycleRecord(cycle=k, t_s=200.0 * k, mode="auto", segment_index=0, segment_name="ramp",
                       reference_c=ref, readings_c=readings, status=[0, 0, 1 if math.isnan(readings[2]) else 0],
                       estimates_c=[r + 0.5 for r in readings], duties=duties, solver_status="solved",
                       solve_time_s=0.002, cycle_time_s=0.01, alarms=["A1"] if k == 1 else [])


def test_indicators_by_hand() -> None:
    # two samples, two sensors: at t=0 readings (99, 101) ref 100; at t=10 readings (100, 104) ref 101
    t = np.array([0.0, 10.0])
    y = np.array([[99.0, 101.0], [100.0, 104.0]])
    r = np.array([100.0, 101.0])
    ind = compute_indicators(t, y, r, 0.0, 10.0)
    assert ind["rmse_avg_stat_c"] == pytest.approx(2.0)            # mean 102: deviations -2, +2
    assert ind["rmse_ref_stat_c"] == pytest.approx(math.sqrt((1 + 9) / 2))
    assert ind["rmse_avg_global_c"] == pytest.approx(math.sqrt((1 + 1 + 4 + 4) / 4))
    assert ind["rmse_ref_global_c"] == pytest.approx(math.sqrt((1 + 1 + 1 + 9) / 4))
    assert ind["max_abs_deviation_c"] == 3.0
    with pytest.raises(ValueError, match="no samples"):
        compute_indicators(t, y, r, 20.0, 30.0)


def test_masked_sensor_left_out_of_the_indicators() -> None:
    # three sensors; the third masked (NaN) at t=10: the indicators are those of the first two
    # (the hand numbers of test_indicators_by_hand), not NaN
    t = np.array([0.0, 10.0])
    y = np.array([[99.0, 101.0, 150.0], [100.0, 104.0, np.nan]])
    r = np.array([100.0, 101.0])
    ind = compute_indicators(t, y, r, 0.0, 10.0)
    assert ind["rmse_avg_stat_c"] == pytest.approx(2.0)
    assert ind["rmse_ref_global_c"] == pytest.approx(math.sqrt((1 + 1 + 1 + 9) / 4))
    assert ind["max_abs_deviation_c"] == 3.0 and ind["n_samples"] == 2
    # masked only outside the window: the column counts (window [0, 0]: one sample, 99/101/150)
    assert usable_columns(t, y, 0.0, 0.0).tolist() == [True, True, True]
    assert compute_indicators(t, y, r, 0.0, 0.0)["max_abs_deviation_c"] == 50.0
    with pytest.raises(ValueError, match="every sensor has a masked"):
        compute_indicators(t, np.full((2, 2), np.nan), r, 0.0, 10.0)


def test_summary_equals_the_harness_indicators_with_a_masked_sensor(tmp_path: Path) -> None:
    from rtmd.experiment.indicators import compute_indicators as harness_indicators
    rec = RunRecorder(tmp_path / "r.sqlite")
    run = rec.start_run(controller="symmetric", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[500.0, 750.0],
                        Ts_s=200.0, recipe="S1", fitted_sensors=SENSORS)
    rows = [[99.0, 101.0, 97.0], [100.0, 104.0, np.nan], [101.0, 102.0, 98.0]]
    for k, row in enumerate(rows):
        rec.add_sample(10.0 * k, row, 100.0 + k)
        rec.record_cycle(_cycle(k, row, [0.5, 0.5]))
    summary = rec.finish_run("finished", window=(0.0, 20.0))
    rec.close()
    assert summary.fitted_sensors == ["T1", "T2"] and summary.n_samples == 3
    theirs = harness_indicators([0.0, 10.0, 20.0], np.asarray(rows)[:, :2], [100.0, 101.0, 102.0],
                                0.0, 20.0).as_dict()
    for k in ("rmse_avg_stat_c", "rmse_ref_stat_c", "rmse_avg_global_c", "rmse_ref_global_c",
              "max_abs_deviation_c"):
        assert getattr(summary, k) == pytest.approx(theirs[k], abs=1e-12), k


def test_cycles_round_trip_and_summary(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "r.sqlite")
    run = rec.start_run(controller="symmetric", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[500.0, 750.0],
                        Ts_s=200.0, recipe="S1", fitted_sensors=["T1", "T2"])
    assert rec.next_cycle_number() == 0
    rec.add_sample(0.0, [99.0, 101.0, np.nan], 100.0)
    rec.add_event(0.0, "segment_start", {"index": 0})
    rec.record_cycle(_cycle(0, [99.0, 101.0, np.nan], [0.5, 1.0]))
    rec.add_sample(10.0, [100.0, 104.0, np.nan], 101.0)
    rec.record_cycle(_cycle(1, [100.0, 104.0, np.nan], [0.0, 0.2]))
    assert rec.next_cycle_number() == 2
    summary = rec.finish_run("finished", window=(0.0, 10.0))
    rec.close()
    assert summary.rmse_avg_stat_c == pytest.approx(2.0)
    assert summary.n_cycles == 2 and summary.n_samples == 2 and summary.fitted_sensors == ["T1", "T2"]
    # energy: cycle 0 lasts 200 s at 0.5*500 + 750 = 1000 W; cycle 1 (last) Ts = 200 s at 150 W
    assert summary.energy_kwh == pytest.approx((1000.0 * 200 + 150.0 * 200) / 3.6e6)
    reader = RecordsReader(tmp_path / "r.sqlite")
    info = reader.run(run)
    assert info.status == "finished" and info.summary["rmse_avg_stat_c"] == pytest.approx(2.0)
    cyc = reader.cycles(run)
    np.testing.assert_array_equal(cyc["t_s"], [0.0, 200.0])
    assert np.isnan(cyc["readings_c"][0, 2]) and cyc["readings_c"][1, 1] == 104.0
    assert cyc["status"][0] == [0, 0, 1] and cyc["alarms"][1] == ["A1"]
    np.testing.assert_array_equal(cyc["duties"][1], [0.0, 0.2])
    assert reader.events(run) == [(0.0, "segment_start", {"index": 0})]
    buf = io.StringIO()
    assert reader.export_csv(-1, buf) == 2
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("cycle,t_s,mode,segment,reference_c,T1,T2,T3,T1_status")
    assert lines[1].split(",")[5:8] == ["99.00", "101.00", ""]


def test_database_is_wal_and_a_failed_cycle_writes_nothing(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "r.sqlite")
    rec.start_run(controller="pid", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[1.0, 1.0], Ts_s=200.0)
    rec.record_cycle(_cycle(0, [1.0, 2.0, 3.0], [0.0, 0.0]))
    rec.add_sample(5.0, [1.0, 2.0, 3.0], 1.0)
    with pytest.raises(sqlite3.IntegrityError):
        rec.record_cycle(_cycle(0, [1.0, 2.0, 3.0], [0.0, 0.0]))  # duplicate cycle number
    db = sqlite3.connect(tmp_path / "r.sqlite")
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("SELECT COUNT(*) FROM cycles").fetchone()[0] == 1
    assert db.execute("SELECT COUNT(*) FROM samples").fetchone()[0] == 0  # rolled back with the cycle
    rec.close()


def test_resume_continues_the_same_run(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    a = RunRecorder(path)
    run = a.start_run(controller="pid", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[1.0, 1.0], Ts_s=200.0)
    a.record_cycle(_cycle(0, [1.0, 2.0, 3.0], [0.0, 0.0]))
    a.close()
    b = RunRecorder(path)
    b.resume_run(run)
    assert b.next_cycle_number() == 1
    with pytest.raises(ValueError, match="no run 99"):
        b.resume_run(99)
    b.close()


def test_housekeeping_folds_the_wal_back_and_keeps_every_cycle(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    rec = RunRecorder(path)
    run = rec.start_run(controller="standard", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[500.0, 750.0],
                        Ts_s=200.0)
    for k in range(20):
        rec.record_cycle(_cycle(k, [100.0 + k, 101.0, 102.0], [0.5, 0.5]))
    wal = Path(f"{path}-wal")
    assert wal.stat().st_size > 0
    res = rec.housekeeping()
    assert res == {"wal_busy": 0, "wal_bytes_before": res["wal_bytes_before"], "wal_bytes_after": 0}
    assert res["wal_bytes_before"] > 0 and wal.stat().st_size == 0  # TRUNCATE
    rec.record_cycle(_cycle(20, [120.0, 101.0, 102.0], [0.5, 0.5]))  # the recorder goes on
    rec.close()
    cyc = RecordsReader(path).cycles(run)
    np.testing.assert_array_equal(cyc["cycle"], np.arange(21))
    np.testing.assert_array_equal(cyc["readings_c"][:, 0], 100.0 + np.arange(21))
