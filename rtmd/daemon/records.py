"""Run records: every control cycle of a run appended to an SQLite database, and the run summary.

One database holds many runs. Tables:

- ``runs``: one row per run (recipe, controller, sensor and heater ids, rated powers, status, summary);
- ``cycles``: one row per control cycle: plant time, mode, segment, reference, readings and their
  status, estimates, duties, solver status and time, cycle time, alarms, degree of cure;
- ``samples``: the readings every ``sample_period_s`` (10 s) for the paper's indicators;
- ``events``: recipe events, operator commands, alarms.

The database runs in WAL mode with ``synchronous=FULL``; each cycle's row, the
samples and the events gathered since the previous cycle are written in one
transaction, so a killed daemon loses at most the cycle in flight.

Arrays are stored as JSON lists (NaN as null). Temperatures C, duties 0..1, times s.
"""
from __future__ import annotations

import csv
import json
import math
import sqlite3
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence, TextIO

import numpy as np
from numpy.typing import NDArray

from rtmd.experiment import indicators as _experiment
from rtmd.experiment.indicators import JOULES_PER_KWH, window_mask

__all__ = [
    "CycleRecord",
    "RunInfo",
    "RunSummary",
    "RunRecorder",
    "RecordsReader",
    "RecordsWriteError",
    "compute_indicators",
    "usable_columns",
    "JOULES_PER_KWH",
]

#: Run status values.
RUN_RUNNING = "running"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    started_wall REAL NOT NULL,
    ended_wall REAL,
    recipe TEXT,
    controller TEXT NOT NULL,
    mold_fingerprint TEXT,
    sensor_ids TEXT NOT NULL,
    heater_ids TEXT NOT NULL,
    rated_w TEXT NOT NULL,
    fitted_sensors TEXT,
    Ts_s REAL NOT NULL,
    status TEXT NOT NULL,
    reason TEXT,
    summary TEXT,
    meta TEXT
);
CREATE TABLE IF NOT EXISTS cycles (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    cycle INTEGER NOT NULL,
    t_s REAL NOT NULL,
    wall REAL NOT NULL,
    mode TEXT NOT NULL,
    segment_index INTEGER,
    segment_name TEXT,
    reference_c REAL,
    readings_c TEXT NOT NULL,
    status TEXT NOT NULL,
    estimates_c TEXT,
    duties TEXT NOT NULL,
    solver_status TEXT,
    solve_time_s REAL,
    cycle_time_s REAL,
    alarms TEXT NOT NULL,
    degree_of_cure REAL,
    PRIMARY KEY (run_id, cycle)
);
CREATE TABLE IF NOT EXISTS samples (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    t_s REAL NOT NULL,
    reference_c REAL,
    readings_c TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS samples_run_t ON samples (run_id, t_s);
CREATE TABLE IF NOT EXISTS events (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    t_s REAL NOT NULL,
    wall REAL NOT NULL,
    kind TEXT NOT NULL,
    detail TEXT
);
"""


#: SQLite errors that are the caller's mistake (a duplicate cycle number, a bad statement), not the
#: storage's: raised as they are, not as a :class:`RecordsWriteError`.
_PROGRAMMING_ERRORS = (sqlite3.IntegrityError, sqlite3.ProgrammingError, sqlite3.InterfaceError)


class RecordsWriteError(OSError):
    """A write to the records database failed (disk full, I/O error, read-only file, ...).

    Attributes
    ----------
    path : the database file.
    what : what was being written (``"cycle 12 of run 3"``, ``"buffered samples and events"``, ...).
    cause : the SQLite (or OS) error as raised, so the real reason ("database or disk is full",
        "disk I/O error") is never replaced by a follow-up error.
    """

    def __init__(self, path: Path, what: str, cause: BaseException) -> None:
        self.path, self.what, self.cause = path, what, cause
        super().__init__(f"records {path}: cannot write {what}: {type(cause).__name__}: {cause}")


def _dump(values: Iterable[Any] | None) -> str | None:
    if values is None:
        return None
    return json.dumps([None if isinstance(v, float) and not math.isfinite(v) else v
                       for v in (x.item() if hasattr(x, "item") else x for x in values)])


def _load(text: str | None) -> NDArray[np.float64]:
    if text is None:
        return np.empty(0)
    return np.array([np.nan if v is None else v for v in json.loads(text)], dtype=float)


@dataclass(frozen=True)
class CycleRecord:
    """One control cycle as recorded.

    Attributes
    ----------
    cycle : cycle number in the run (0, 1, ...).
    t_s : plant time of the cycle's read, s.
    mode : ``auto``, ``manual``, ``idle``, ``fault``, ...
    segment_index, segment_name, reference_c : the recipe's position and reference (C); None when idle.
    readings_c : (14,) readings, C (NaN where the channel is not OK).
    status : (14,) channel status codes (drivers.station.ChannelStatus).
    estimates_c : (14,) the observer's temperature estimates, C, or None.
    duties : (20,) duties written, 0..1.
    solver_status : the controller's status string, or None.
    solve_time_s : the controller's solve time, wall s.
    cycle_time_s : the whole cycle's wall time, s.
    alarms : active alarm codes.
    degree_of_cure : the plant's degree of cure if it reports one.
    wall : wall-clock time of the record (UNIX s).
    """

    cycle: int
    t_s: float
    mode: str
    segment_index: int | None
    segment_name: str | None
    reference_c: float | None
    readings_c: Sequence[float]
    status: Sequence[int]
    estimates_c: Sequence[float] | None
    duties: Sequence[float]
    solver_status: str | None
    solve_time_s: float | None
    cycle_time_s: float | None
    alarms: Sequence[str] = ()
    degree_of_cure: float | None = None
    wall: float = field(default_factory=time.time)


@dataclass(frozen=True)
class RunInfo:
    """A run's row: identity, ids, rated powers and status."""

    id: int
    started_wall: float
    ended_wall: float | None
    recipe: str | None
    controller: str
    sensor_ids: list[str]
    heater_ids: list[str]
    rated_w: list[float]
    fitted_sensors: list[str] | None
    Ts_s: float
    status: str
    reason: str | None
    summary: dict[str, Any] | None


@dataclass(frozen=True)
class RunSummary:
    """The paper's four indicators (Eqs. RMSE_eq1..4) over the fitted sensors, and more.

    Attributes
    ----------
    t_i_s, t_f_s : the indicator window, plant s.
    fitted_sensors : the sensors the indicators use (the fitted ones without a masked reading in the window).
    rmse_avg_stat_c, rmse_ref_stat_c, rmse_avg_global_c, rmse_ref_global_c : C.
    max_abs_deviation_c : largest |reading - reference| over the window and sensors, C.
    energy_kwh : electrical energy of the run (duty x rated power x cycle length), kWh.
    degree_of_cure : the last degree of cure the plant reported, or None.
    n_samples : samples in the window.
    n_cycles : cycles recorded in the run.
    """

    t_i_s: float | None
    t_f_s: float | None
    fitted_sensors: list[str]
    rmse_avg_stat_c: float | None
    rmse_ref_stat_c: float | None
    rmse_avg_global_c: float | None
    rmse_ref_global_c: float | None
    max_abs_deviation_c: float | None
    energy_kwh: float
    degree_of_cure: float | None
    n_samples: int
    n_cycles: int

    def as_dict(self) -> dict[str, Any]:
        """The summary as a JSON-ready dict."""
        return dict(self.__dict__)


def usable_columns(times_s: NDArray[np.float64], readings_c: NDArray[np.float64],
                   t_i_s: float, t_f_s: float) -> NDArray[np.bool_]:
    """(n,) True for the sensor columns with a finite reading at every sample of the window.

    A reading the daemon masked (failed sensor, station fault status) is stored as NaN; such a
    column is left out of the indicators rather than averaged as NaN. Window as
    :func:`rtmd.experiment.indicators.window_mask` (t_i <= t <= t_f, s).
    """
    t = np.asarray(times_s, dtype=float)
    y = np.asarray(readings_c, dtype=float)
    if y.ndim != 2 or y.shape[0] != t.size:
        raise ValueError(f"readings_c must have shape ({t.size}, n_sensors), got {y.shape}")
    return np.all(np.isfinite(y[window_mask(t, t_i_s, t_f_s)]), axis=0)


def compute_indicators(times_s: NDArray[np.float64], readings_c: NDArray[np.float64],
                       reference_c: NDArray[np.float64], t_i_s: float, t_f_s: float) -> dict[str, float]:
    """The paper's indicators (Eqs. RMSE_eq1..4) from recorded samples, masked sensors left out.

    Drops the columns with a NaN reading in the window (:func:`usable_columns`), then delegates
    to :func:`rtmd.experiment.indicators.compute_indicators`, the harness's computation, so the
    daemon's run summary and the experiment's tables are the same numbers.

    Parameters
    ----------
    times_s : (k,) sample times, s.
    readings_c : (k, n) readings of the n fitted sensors, C (NaN where masked).
    reference_c : (k,) reference at the sample times, C.
    t_i_s, t_f_s : window; the global indicators use every sample with t_i <= t <= t_f, the
        stationary ones the last sample at or before t_f.

    Returns
    -------
    dict with ``rmse_avg_stat_c``, ``rmse_ref_stat_c``, ``rmse_avg_global_c``, ``rmse_ref_global_c``,
    ``max_abs_deviation_c`` (C) and ``n_samples``.

    Raises
    ------
    ValueError
        No sample in the window, every sensor masked in it, or bad shapes.
    """
    y = np.asarray(readings_c, dtype=float)
    keep = usable_columns(times_s, y, t_i_s, t_f_s)
    if not keep.any():
        raise ValueError(f"every sensor has a masked (NaN) reading in the indicator window [{t_i_s}, {t_f_s}] s")
    ind = _experiment.compute_indicators(times_s, y[:, keep], reference_c, t_i_s, t_f_s).as_dict()
    return {k: ind[k] for k in (*_experiment.INDICATOR_KEYS, "max_abs_deviation_c", "n_samples")}


class RunRecorder:
    """Appends runs, cycles, samples and events to the records database.

    Samples and events are buffered and written with the next cycle (one transaction per cycle),
    or by :meth:`flush`. Thread-safe: the daemon buffers samples in its event loop while a worker
    thread commits a cycle.

    Parameters
    ----------
    path : the SQLite file (created with its folder if missing).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)
        self._samples: list[tuple] = []
        self._events: list[tuple] = []
        self._lock = threading.RLock()
        self.run_id: int | None = None

    @contextmanager
    def _writing(self, what: str, *, transaction: bool = False) -> Iterator[None]:
        """Run the writes of the block (in one transaction if ``transaction``); an SQLite error of the
        storage (full disk, I/O error, read-only or corrupt file, locked) becomes a
        :class:`RecordsWriteError` naming ``what`` and the file, with the original error.

        On an error the transaction is rolled back only if SQLite still has one open: after a write
        error (full disk, I/O error) SQLite has usually rolled it back itself, and a second ROLLBACK
        would raise "cannot rollback - no transaction is active" over the real cause.
        """
        with self._lock:
            try:
                if transaction:
                    self._db.execute("BEGIN")
                yield
                if transaction:
                    self._db.execute("COMMIT")
            except BaseException as err:
                if self._db.in_transaction:
                    try:
                        self._db.execute("ROLLBACK")
                    except sqlite3.Error:
                        pass  # the original error below says what went wrong
                if isinstance(err, sqlite3.Error) and not isinstance(err, _PROGRAMMING_ERRORS):
                    raise RecordsWriteError(self.path, what, err) from err
                raise

    def start_run(self, *, controller: str, sensor_ids: Sequence[str], heater_ids: Sequence[str],
                  rated_w: Sequence[float], Ts_s: float, recipe: str | None = None,
                  fitted_sensors: Sequence[str] | None = None, mold_fingerprint: str | None = None,
                  meta: dict[str, Any] | None = None) -> int:
        """Open a new run and return its id.

        Raises
        ------
        RecordsWriteError
            The run's row could not be written.
        """
        with self._writing("a new run"):
            cur = self._db.execute(
                "INSERT INTO runs (started_wall, recipe, controller, mold_fingerprint, sensor_ids, heater_ids, "
                "rated_w, fitted_sensors, Ts_s, status, meta) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (time.time(), recipe, controller, mold_fingerprint, json.dumps(list(sensor_ids)),
                 json.dumps(list(heater_ids)), json.dumps([float(w) for w in rated_w]),
                 None if fitted_sensors is None else json.dumps(list(fitted_sensors)), float(Ts_s),
                 RUN_RUNNING, json.dumps(meta or {})))
        self.run_id = int(cur.lastrowid)  # type: ignore[arg-type]
        return self.run_id

    def resume_run(self, run_id: int) -> None:
        """Continue appending to an existing run (after a restart from a checkpoint)."""
        row = self._db.execute("SELECT id FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise ValueError(f"records {self.path}: no run {run_id} to resume")
        with self._writing(f"the resumed status of run {run_id}"):
            self._db.execute("UPDATE runs SET status = ?, ended_wall = NULL WHERE id = ?", (RUN_RUNNING, run_id))
        self.run_id = run_id

    def last_run_end_wall(self) -> float | None:
        """Wall time (Unix s) the latest run of these records ended, or None if none ended (or none ran).

        A run still open (killed daemon) counts from its last cycle's wall time.
        """
        row = self._db.execute("SELECT MAX(COALESCE(r.ended_wall, (SELECT MAX(c.wall) FROM cycles c "
                               "WHERE c.run_id = r.id))) FROM runs r").fetchone()
        return None if row is None or row[0] is None else float(row[0])

    def _require_run(self) -> int:
        if self.run_id is None:
            raise RuntimeError("no run open: call start_run or resume_run first")
        return self.run_id

    def next_cycle_number(self) -> int:
        """The number the next cycle of the open run gets (one past the last recorded)."""
        row = self._db.execute("SELECT MAX(cycle) FROM cycles WHERE run_id = ?", (self._require_run(),)).fetchone()
        return 0 if row[0] is None else int(row[0]) + 1

    def add_sample(self, t_s: float, readings_c: Sequence[float], reference_c: float | None) -> None:
        """Buffer an indicator sample (written with the next cycle)."""
        with self._lock:
            self._samples.append((self._require_run(), float(t_s),
                                  None if reference_c is None or not math.isfinite(reference_c)
                                  else float(reference_c), _dump(readings_c)))

    def add_event(self, t_s: float, kind: str, detail: Any = None) -> None:
        """Buffer an event (recipe event, operator command, alarm), written with the next cycle."""
        with self._lock:
            self._events.append((self._require_run(), float(t_s), time.time(), kind,
                                 None if detail is None else json.dumps(detail, default=str)))

    def _write_buffers(self) -> None:
        if self._samples:
            self._db.executemany("INSERT INTO samples VALUES (?,?,?,?)", self._samples)
        if self._events:
            self._db.executemany("INSERT INTO events VALUES (?,?,?,?,?)", self._events)

    def record_cycle(self, rec: CycleRecord) -> None:
        """Append one cycle with the buffered samples and events, in one transaction.

        Raises
        ------
        RecordsWriteError
            The transaction failed (nothing of it is written; the buffered samples and events are
            kept and go with the next cycle that can be written).
        """
        run = self._require_run()
        row = (run, rec.cycle, float(rec.t_s), float(rec.wall), rec.mode, rec.segment_index, rec.segment_name,
               None if rec.reference_c is None else float(rec.reference_c), _dump(rec.readings_c),
               json.dumps([int(s) for s in rec.status]), _dump(rec.estimates_c), _dump(rec.duties),
               rec.solver_status, rec.solve_time_s, rec.cycle_time_s, json.dumps(list(rec.alarms)),
               rec.degree_of_cure)
        with self._lock:
            with self._writing(f"cycle {rec.cycle} of run {run}", transaction=True):
                self._write_buffers()
                self._db.execute("INSERT INTO cycles VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", row)
            self._samples.clear()
            self._events.clear()

    def flush(self) -> None:
        """Write the buffered samples and events now (one transaction).

        Raises
        ------
        RecordsWriteError
            The transaction failed (the buffers are kept).
        """
        with self._lock:
            if not (self._samples or self._events):
                return
            with self._writing(f"{len(self._samples)} buffered samples and {len(self._events)} events",
                               transaction=True):
                self._write_buffers()
            self._samples.clear()
            self._events.clear()

    def finish_run(self, status: str, *, reason: str | None = None,
                   window: tuple[float, float] | None = None) -> RunSummary:
        """Close the open run with ``status`` (``finished``, ``aborted``, ``stopped``, ``fault``), store its summary."""
        run = self._require_run()
        self.flush()
        summary = RecordsReader(self.path, connection=self._db).summary(run, window=window)
        with self._writing(f"the end ({status}) of run {run}"):
            self._db.execute("UPDATE runs SET status = ?, reason = ?, ended_wall = ?, summary = ? WHERE id = ?",
                             (status, reason, time.time(), json.dumps(summary.as_dict()), run))
        self.run_id = None
        return summary

    def mark_stopped(self, reason: str) -> None:
        """Flush and mark the open run ``stopped`` (daemon shut down; a restart may resume it)."""
        with self._lock:
            run = self._require_run()
            self.flush()
            with self._writing(f"the stopped status of run {run}"):
                self._db.execute("UPDATE runs SET status = ?, reason = ?, ended_wall = ? WHERE id = ?",
                                 ("stopped", reason, time.time(), run))

    def housekeeping(self) -> dict[str, int]:
        """Fold the WAL back into the database and truncate it, then refresh the planner's statistics.

        Returns
        -------
        dict
            ``wal_busy`` (1 if a reader kept the checkpoint from completing), ``wal_bytes_before`` and
            ``wal_bytes_after`` (size of the ``-wal`` file, bytes).
        """
        wal = Path(f"{self.path}-wal")

        def size() -> int:
            try:
                return wal.stat().st_size
            except FileNotFoundError:
                return 0

        with self._lock:
            before = size()
            busy = self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()[0]
            self._db.execute("PRAGMA optimize")
            return {"wal_busy": int(busy), "wal_bytes_before": before, "wal_bytes_after": size()}

    def close(self) -> None:
        """Flush and close the database; the connection is closed even when the flush fails.

        Raises
        ------
        RecordsWriteError
            The buffered samples and events could not be written (raised after closing).
        """
        with self._lock:
            try:
                if self.run_id is not None:
                    self.flush()
            finally:
                self._db.close()


class RecordsReader:
    """Reads runs back: run list, cycles, samples, summary, CSV export.

    Parameters
    ----------
    path : the SQLite file.
    connection : reuse an open connection (the recorder's) instead of opening the file.
    """

    def __init__(self, path: str | Path, *, connection: sqlite3.Connection | None = None) -> None:
        self.path = Path(path)
        if connection is None:
            if not self.path.is_file():
                raise FileNotFoundError(f"no records database {self.path}")
            connection = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
        self._db = connection

    def runs(self) -> list[RunInfo]:
        """Every run, oldest first."""
        rows = self._db.execute(
            "SELECT id, started_wall, ended_wall, recipe, controller, sensor_ids, heater_ids, rated_w, "
            "fitted_sensors, Ts_s, status, reason, summary FROM runs ORDER BY id").fetchall()
        return [RunInfo(id=r[0], started_wall=r[1], ended_wall=r[2], recipe=r[3], controller=r[4],
                        sensor_ids=json.loads(r[5]), heater_ids=json.loads(r[6]), rated_w=json.loads(r[7]),
                        fitted_sensors=None if r[8] is None else json.loads(r[8]), Ts_s=r[9], status=r[10],
                        reason=r[11], summary=None if r[12] is None else json.loads(r[12])) for r in rows]

    def run(self, run_id: int) -> RunInfo:
        """One run's row; ``-1`` is the latest run."""
        runs = self.runs()
        if not runs:
            raise ValueError(f"records {self.path}: no runs")
        if run_id == -1:
            return runs[-1]
        for r in runs:
            if r.id == run_id:
                return r
        raise ValueError(f"records {self.path}: no run {run_id} (runs: {[r.id for r in runs]})")

    def cycles(self, run_id: int) -> dict[str, Any]:
        """The cycles of a run as arrays: ``t_s``, ``cycle``, ``reference_c``, ``readings_c`` (k, 14), ...."""
        rows = self._db.execute(
            "SELECT cycle, t_s, wall, mode, segment_index, segment_name, reference_c, readings_c, status, "
            "estimates_c, duties, solver_status, solve_time_s, cycle_time_s, alarms, degree_of_cure "
            "FROM cycles WHERE run_id = ? ORDER BY cycle", (run_id,)).fetchall()
        return {
            "cycle": np.array([r[0] for r in rows], dtype=int),
            "t_s": np.array([r[1] for r in rows], dtype=float),
            "wall": np.array([r[2] for r in rows], dtype=float),
            "mode": [r[3] for r in rows],
            "segment_index": [r[4] for r in rows],
            "segment_name": [r[5] for r in rows],
            "reference_c": np.array([np.nan if r[6] is None else r[6] for r in rows], dtype=float),
            "readings_c": np.array([_load(r[7]) for r in rows]).reshape(len(rows), -1),
            "status": [json.loads(r[8]) for r in rows],
            "estimates_c": [_load(r[9]) for r in rows],
            "duties": np.array([_load(r[10]) for r in rows]).reshape(len(rows), -1),
            "solver_status": [r[11] for r in rows],
            "solve_time_s": np.array([np.nan if r[12] is None else r[12] for r in rows], dtype=float),
            "cycle_time_s": np.array([np.nan if r[13] is None else r[13] for r in rows], dtype=float),
            "alarms": [json.loads(r[14]) for r in rows],
            "degree_of_cure": [r[15] for r in rows],
        }

    def samples(self, run_id: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(times s (k,), readings C (k, 14), reference C (k,)) of a run's indicator samples."""
        rows = self._db.execute("SELECT t_s, reference_c, readings_c FROM samples WHERE run_id = ? ORDER BY t_s",
                                (run_id,)).fetchall()
        t = np.array([r[0] for r in rows], dtype=float)
        ref = np.array([np.nan if r[1] is None else r[1] for r in rows], dtype=float)
        y = np.array([_load(r[2]) for r in rows]).reshape(len(rows), -1)
        return t, y, ref

    def events(self, run_id: int) -> list[tuple[float, str, Any]]:
        """(t_s, kind, detail) of a run's events in order."""
        rows = self._db.execute("SELECT t_s, kind, detail FROM events WHERE run_id = ? ORDER BY rowid",
                                (run_id,)).fetchall()
        return [(r[0], r[1], None if r[2] is None else json.loads(r[2])) for r in rows]

    def summary(self, run_id: int, *, window: tuple[float, float] | None = None) -> RunSummary:
        """The run summary: indicators over the fitted sensors in ``window`` (t_i, t_f), energy, cure."""
        info = self.run(run_id)
        cyc = self.cycles(run_id)
        fitted = info.fitted_sensors or info.sensor_ids
        cols = [info.sensor_ids.index(s) for s in fitted]
        energy_j = 0.0
        if len(cyc["t_s"]):
            t = cyc["t_s"]
            span = np.append(np.diff(t), info.Ts_s)
            energy_j = float(np.sum(cyc["duties"] @ np.asarray(info.rated_w) * span))
        cure = [c for c in cyc["degree_of_cure"] if c is not None]
        ind: dict[str, Any] = dict.fromkeys(
            ["rmse_avg_stat_c", "rmse_ref_stat_c", "rmse_avg_global_c", "rmse_ref_global_c",
             "max_abs_deviation_c"])
        n_samples = 0
        used = list(fitted)
        if window is not None:
            ts, ys, refs = self.samples(run_id)
            if len(ts):
                ind = compute_indicators(ts, ys[:, cols], refs, *window)
                n_samples = ind.pop("n_samples")
                used = [s for s, ok in zip(fitted, usable_columns(ts, ys[:, cols], *window)) if ok]
        return RunSummary(t_i_s=None if window is None else window[0], t_f_s=None if window is None else window[1],
                          fitted_sensors=used, energy_kwh=energy_j / JOULES_PER_KWH,
                          degree_of_cure=cure[-1] if cure else None, n_samples=n_samples,
                          n_cycles=len(cyc["t_s"]), **ind)

    def export_csv(self, run_id: int, out: TextIO) -> int:
        """Write a run's cycles as CSV (one row per cycle); return the number of rows."""
        info = self.run(run_id)
        cyc = self.cycles(info.id)
        w = csv.writer(out)
        w.writerow(["cycle", "t_s", "mode", "segment", "reference_c", *info.sensor_ids,
                    *[f"{s}_status" for s in info.sensor_ids], *[f"{s}_est" for s in info.sensor_ids],
                    *info.heater_ids, "solver_status", "solve_time_s", "cycle_time_s", "alarms", "degree_of_cure"])
        n_s = len(info.sensor_ids)
        for k in range(len(cyc["t_s"])):
            est = cyc["estimates_c"][k]
            est = est if est.size == n_s else np.full(n_s, np.nan)
            w.writerow([cyc["cycle"][k], f"{cyc['t_s'][k]:.3f}", cyc["mode"][k], cyc["segment_name"][k] or "",
                        _fmt(cyc["reference_c"][k]), *[_fmt(v) for v in cyc["readings_c"][k]],
                        *cyc["status"][k], *[_fmt(v) for v in est], *[f"{d:.4f}" for d in cyc["duties"][k]],
                        cyc["solver_status"][k] or "", _fmt(cyc["solve_time_s"][k], 6),
                        _fmt(cyc["cycle_time_s"][k], 6), ";".join(cyc["alarms"][k]),
                        "" if cyc["degree_of_cure"][k] is None else f"{cyc['degree_of_cure'][k]:.4f}"])
        return len(cyc["t_s"])

    def close(self) -> None:
        """Close the connection."""
        self._db.close()


def _fmt(v: float, digits: int = 2) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"
