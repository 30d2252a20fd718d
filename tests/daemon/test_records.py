"""Run records: one transaction per cycle, read back exactly, indicators against hand numbers."""
from __future__ import annotations

import io
import math
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.records import (
    CycleRecord,
    RecordsReader,
    RecordsWriteError,
    RunRecorder,
)

SENSORS = ["T1", "T2", "T3"]
HEATERS = ["U1", "U2"]


def _cycle(k: int, readings: list[float], duties: list[float], ref: float = 100.0) -> CycleRecord:
    return CycleRecord(cycle=k, t_s=200.0 * k, mode="auto", segment_index=0, segment_name="ramp",
                       reference_c=ref, readings_c=readings, status=[0, 0, 1 if math.isnan(readings[2]) else 0],
                       estimates_c=[r + 0.5 for r in readings], duties=duties, solver_status="solved",
                       solve_time_s=0.002, cycle_time_s=0.01, alarms=["A1"] if k == 1 else [])


def test_summary_equals_the_harness_indicators_with_a_masked_sensor(tmp_path: Path) -> None:
    from rtmd.core.indicators import compute_indicators as harness_indicators
    rec = RunRecorder(tmp_path / "r.sqlite")
    rec.start_run(controller="symmetric", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[500.0, 750.0],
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
    assert lines[0].startswith("cycle,t_s,wall_utc,mode,segment,reference_c,T1,T2,T3,T1_status")
    assert lines[1].split(",")[6:9] == ["99.00", "101.00", ""]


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


#: What SQLite says when a page cannot be written for lack of space (SQLITE_FULL).
DISK_FULL = "database or disk is full"
#: Statements a full disk refuses (BEGIN itself writes nothing).
_WRITES = ("INSERT", "UPDATE", "DELETE", "COMMIT")


class FullDiskConnection:
    """A real sqlite3 connection whose writes fail as on a full disk.

    As SQLite does on SQLITE_FULL / SQLITE_IOERR, the open transaction is rolled back by the
    library before the error reaches the caller, so ``in_transaction`` is False afterwards.
    """

    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def _check(self, sql: str) -> None:
        if sql.lstrip().split()[0].upper() in _WRITES:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise sqlite3.OperationalError(DISK_FULL)

    def execute(self, sql: str, *args):
        self._check(sql)
        return self.db.execute(sql, *args)

    def executemany(self, sql: str, *args):
        self._check(sql)
        return self.db.executemany(sql, *args)

    @property
    def in_transaction(self) -> bool:
        return self.db.in_transaction

    def close(self) -> None:
        self.db.close()


def test_a_full_disk_raises_its_own_error_with_the_path_and_keeps_the_buffers(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    rec = RunRecorder(path)
    run = rec.start_run(controller="pid", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[1.0, 1.0], Ts_s=200.0)
    rec.record_cycle(_cycle(0, [1.0, 2.0, 3.0], [0.0, 0.0]))
    rec.add_sample(5.0, [1.0, 2.0, 3.0], 1.0)
    rec.add_event(6.0, "alarm", {"code": "x"})
    real = rec._db
    rec._db = FullDiskConnection(real)  # type: ignore[assignment]
    for write in (lambda: rec.record_cycle(_cycle(1, [1.0, 2.0, 3.0], [0.0, 0.0])), rec.flush,
                  lambda: rec.mark_stopped("test")):
        with pytest.raises(RecordsWriteError) as exc:
            write()
        msg = str(exc.value)
        # the real cause and the file, not SQLite's "cannot rollback - no transaction is active"
        assert DISK_FULL in msg and str(path) in msg and "rollback" not in msg, msg
        assert isinstance(exc.value.cause, sqlite3.OperationalError) and exc.value.path == path
        assert not real.in_transaction
    assert "cycle 1 of run" in str(RecordsWriteError(path, "cycle 1 of run 1", sqlite3.OperationalError(DISK_FULL)))
    # the disk has room again: nothing was lost from the buffers, the next cycle takes them along
    rec._db = real
    rec.record_cycle(_cycle(1, [1.0, 2.0, 3.0], [0.0, 0.0]))
    reader = RecordsReader(path)
    assert list(reader.cycles(run)["cycle"]) == [0, 1]
    assert len(reader.samples(run)[0]) == 1 and [e[1] for e in reader.events(run)] == ["alarm"]
    reader.close()
    rec.close()


def test_close_closes_the_database_even_when_its_flush_fails(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "r.sqlite")
    rec.start_run(controller="pid", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[1.0, 1.0], Ts_s=200.0)
    rec.add_event(1.0, "operator", {"cmd": "pause"})
    real = rec._db
    rec._db = FullDiskConnection(real)  # type: ignore[assignment]
    with pytest.raises(RecordsWriteError, match=DISK_FULL):
        rec.close()
    with pytest.raises(sqlite3.ProgrammingError, match="closed"):
        real.execute("SELECT 1")


#: Child process: records two cycles, then with RLIMIT_FSIZE = 0 (every file write past the current
#: size fails with EFBIG, root included) a third cycle and the close; prints what was raised.
_FSIZE_CHILD = textwrap.dedent("""
    import resource, sys
    from rtmd.daemon.records import CycleRecord, RecordsWriteError, RunRecorder
    rec = RunRecorder(sys.argv[1])
    rec.start_run(controller="pid", sensor_ids=["T1"], heater_ids=["U1"], rated_w=[1.0], Ts_s=200.0)
    def cycle(k):
        return CycleRecord(cycle=k, t_s=200.0 * k, mode="auto", segment_index=0, segment_name="hold",
                           reference_c=20.0, readings_c=[20.0], status=[0], estimates_c=None, duties=[0.5],
                           solver_status=None, solve_time_s=None, cycle_time_s=None)
    rec.record_cycle(cycle(0))
    rec.record_cycle(cycle(1))
    rec.add_event(300.0, "note", "x" * 200000)  # far more than the WAL has room for
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
    for name, write in (("cycle", lambda: rec.record_cycle(cycle(2))), ("close", rec.close)):
        try:
            write()
            print(name, "ok")
        except RecordsWriteError as err:
            print(name, "RecordsWriteError", err)
""")


def test_a_file_size_limit_of_zero_gives_the_real_sqlite_error_and_keeps_the_records(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    out = subprocess.run([sys.executable, "-c", _FSIZE_CHILD, str(path)], capture_output=True, text=True,
                         timeout=60, cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert [ln.split()[:2] for ln in lines] == [["cycle", "RecordsWriteError"], ["close", "RecordsWriteError"]], lines
    for ln in lines:
        assert str(path) in ln and "OperationalError" in ln and "rollback" not in ln, ln
        assert "disk I/O error" in ln or DISK_FULL in ln, ln
    reader = RecordsReader(path)
    assert list(reader.cycles(reader.run(-1).id)["cycle"]) == [0, 1]  # intact: nothing before the limit lost
    reader.close()


def _dump_value_by_value(values) -> str:
    """The records' JSON list as it was written value by value (the reference for the fast path)."""
    import json
    import math
    return json.dumps([None if isinstance(v, float) and not math.isfinite(v) else v
                       for v in (x.item() if hasattr(x, "item") else x for x in values)])


def test_the_json_lists_of_a_row_are_the_value_by_value_ones() -> None:
    from rtmd.daemon.records import _dump, _load

    rng = np.random.default_rng(15)
    a = rng.normal(120.0, 30.0, 200)
    cases = [a, a.astype(np.float32), a.tolist(), list(a), [1, 2, 3], [], np.arange(5),
             np.r_[a[:5], np.nan, -np.inf, np.inf], [0.5, float("nan"), np.float64(2.0)]]
    for values in cases:
        assert _dump(values) == _dump_value_by_value(values)
    assert _dump(None) is None
    np.testing.assert_array_equal(_load(_dump(np.r_[1.5, np.nan])), np.r_[1.5, np.nan])
