"""Run records: every control cycle of a run appended to an SQLite database, and the run summary.

One database holds many runs. Tables:

- ``runs``: one row per run (recipe, controller, sensor and heater ids, rated powers, status, summary);
- ``cycles``: one row per control cycle: plant time, mode, segment, reference, readings and their
  status, estimates, duties, solver status and time, cycle time, alarms, degree of cure;
- ``samples``: the readings every ``sample_period_s`` (10 s) for the paper's indicators (with the
  wall-clock time they were taken; a database from before that column gets it, empty for old rows);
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
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO
from urllib.parse import quote

import numpy as np
from numpy.typing import NDArray

from rtmd.core.atomic import atomic_path
from rtmd.core.indicators import JOULES_PER_KWH, SUMMARY_KEYS, compute_indicators, usable_columns
from rtmd.daemon.permissions import owning_group

__all__ = [
    "CycleRecord",
    "RecordedField",
    "RecordedFieldMap",
    "RunInfo",
    "RunSummary",
    "RunRecorder",
    "RecordsReader",
    "RecordsWriteError",
    "RecordsReadError",
    "MissingExtraError",
    "RecordsTable",
    "EXPORT_TABLES",
    "iso_utc",
    "open_read_only",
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
    readings_c TEXT NOT NULL,
    wall REAL
);
CREATE INDEX IF NOT EXISTS samples_run_t ON samples (run_id, t_s);
CREATE TABLE IF NOT EXISTS field_maps (
    run_id INTEGER PRIMARY KEY REFERENCES runs(id),
    faces TEXT NOT NULL,
    points_mm TEXT NOT NULL,
    face TEXT NOT NULL,
    shape TEXT NOT NULL,
    area_m2 TEXT NOT NULL,
    thermocouples TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS cycle_fields (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    cycle INTEGER NOT NULL,
    t_s REAL NOT NULL,
    temperatures_c TEXT NOT NULL,
    std_c TEXT,
    PRIMARY KEY (run_id, cycle)
);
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
    """``values`` as a JSON list, numpy scalars as Python numbers and a non-finite float as null.

    A 1-D float array is read in one ``tolist`` and the usual all-finite list is encoded by the C
    encoder in one pass; only a list holding a NaN or an infinity is walked value by value.
    """
    if values is None:
        return None
    if isinstance(values, np.ndarray) and values.ndim == 1 and values.dtype.kind == "f":
        items: list[Any] = values.tolist()   # Python floats, as .item() gives them
    else:
        items = [x.item() if hasattr(x, "item") else x for x in values]
    try:
        return json.dumps(items, allow_nan=False)
    except ValueError:   # a NaN or an infinity: null
        return json.dumps([None if isinstance(v, float) and not math.isfinite(v) else v for v in items])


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
    status : (14,) channel status codes (rtmd.drivers.station.ChannelStatus).
    estimates_c : (14,) the observer's temperature estimates, C, or None.
    duties : (20,) duties written, 0..1.
    solver_status : the controller's status string, or None.
    solve_time_s : the controller's solve time, wall s.
    cycle_time_s : the whole cycle's wall time, s.
    alarms : active alarm codes.
    degree_of_cure : the plant's degree of cure if it reports one.
    wall : wall-clock time of the record (UNIX s).
    field_c, field_std_c : the estimated cavity surface at the run's field nodes
        (:meth:`RunRecorder.set_field_map`) and its standard deviation, C; None without a field map.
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
    field_c: Sequence[float] | None = None
    field_std_c: Sequence[float] | None = None


@dataclass(frozen=True)
class RecordedFieldMap:
    """The cavity surface nodes of a run's field records (issue 17), as the daemon's field map had them.

    Attributes
    ----------
    faces : the face names, indexed by ``face`` (``("upper", "lower")``).
    points_mm : (n, 3) node positions, mm.
    face : (n,) face index of each node.
    shape : nodes per face along x and y.
    area_m2 : (n,) node areas, m^2.
    thermocouples : (id, x mm, y mm, face name) of each thermocouple of the mold.
    """

    faces: tuple[str, ...]
    points_mm: NDArray[np.float64]
    face: NDArray[np.int64]
    shape: tuple[int, int]
    area_m2: NDArray[np.float64]
    thermocouples: tuple[tuple[str, float, float, str], ...]

    def __post_init__(self) -> None:
        n = self.points_mm.shape[0]
        if (self.points_mm.shape != (n, 3) or self.face.shape != (n,) or self.area_m2.shape != (n,)
                or len(self.shape) != 2 or n != len(self.faces) * self.shape[0] * self.shape[1]
                or (n and (self.face.min() < 0 or self.face.max() >= len(self.faces)))):
            raise ValueError(f"field map: {n} nodes, faces {self.faces}, face indices {self.face.shape}, "
                             f"areas {self.area_m2.shape} and {self.shape} per face disagree")


@dataclass(frozen=True)
class RecordedField:
    """The estimated cavity surface of one recorded cycle: its plant time (s), the node temperatures
    and their standard deviations (C, NaN where not recorded)."""

    cycle: int
    t_s: float
    temperatures_c: NDArray[np.float64]
    std_c: NDArray[np.float64]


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
        if "wall" not in _columns(self._db, "samples"):
            self._db.execute("ALTER TABLE samples ADD COLUMN wall REAL")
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
        assert cur.lastrowid is not None  # set by the INSERT
        self.run_id = int(cur.lastrowid)
        return self.run_id

    def resume_run(self, run_id: int) -> None:
        """Continue appending to an existing run (after a restart from a checkpoint)."""
        row = self._db.execute("SELECT id FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise ValueError(f"records {self.path}: no run {run_id} to resume")
        with self._writing(f"the resumed status of run {run_id}"):
            self._db.execute("UPDATE runs SET status = ?, ended_wall = NULL WHERE id = ?", (RUN_RUNNING, run_id))
        self.run_id = run_id

    def set_field_map(self, fmap: RecordedFieldMap) -> None:
        """The open run's field nodes (written once; a resumed run's are replaced by the daemon's now).

        Raises
        ------
        RecordsWriteError
            The row could not be written.
        """
        run = self._require_run()
        with self._writing(f"the field map of run {run}"):
            self._db.execute(
                "INSERT OR REPLACE INTO field_maps VALUES (?,?,?,?,?,?,?)",
                (run, json.dumps(list(fmap.faces)), json.dumps(np.asarray(fmap.points_mm, float).tolist()),
                 json.dumps([int(f) for f in fmap.face]), json.dumps([int(k) for k in fmap.shape]),
                 json.dumps(np.asarray(fmap.area_m2, float).tolist()),
                 json.dumps([[str(i), float(x), float(y), str(f)] for i, x, y, f in fmap.thermocouples])))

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

    def add_sample(self, t_s: float, readings_c: Sequence[float] | NDArray[np.float64],
                   reference_c: float | None) -> None:
        """Buffer an indicator sample (written with the next cycle)."""
        with self._lock:
            self._samples.append((self._require_run(), float(t_s),
                                  None if reference_c is None or not math.isfinite(reference_c)
                                  else float(reference_c), _dump(readings_c), time.time()))

    def add_event(self, t_s: float, kind: str, detail: Any = None) -> None:
        """Buffer an event (recipe event, operator command, alarm), written with the next cycle."""
        with self._lock:
            self._events.append((self._require_run(), float(t_s), time.time(), kind,
                                 None if detail is None else json.dumps(detail, default=str)))

    def _write_buffers(self) -> None:
        if self._samples:
            self._db.executemany("INSERT INTO samples (run_id, t_s, reference_c, readings_c, wall) VALUES (?,?,?,?,?)",
                                 self._samples)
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
                if rec.field_c is not None:
                    self._db.execute("INSERT INTO cycle_fields VALUES (?,?,?,?,?)",
                                     (run, rec.cycle, float(rec.t_s), _dump(rec.field_c), _dump(rec.field_std_c)))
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


class MissingExtraError(ValueError):
    """An optional dependency a feature needs is not installed (the message names the extra to install)."""


class RecordsReadError(OSError):
    """The records database cannot be read; the message names the file and what to do."""


#: Query that makes SQLite read the header, the schema and (in WAL mode) the WAL index.
_PROBE = "SELECT count(*) FROM sqlite_master"


def _uri(path: Path, **params: str) -> str:
    """An SQLite ``file:`` URI of ``path`` (percent-encoded) with query parameters."""
    return f"file:{quote(str(path.absolute()))}?" + "&".join(f"{k}={v}" for k, v in params.items())



def open_read_only(path: str | Path) -> tuple[sqlite3.Connection, str]:
    """Open a records database for reading without writing anything, daemon running or not.

    First ``mode=ro``: it shares the daemon's WAL (reads what the daemon has committed) and needs the
    ``-shm`` file, which SQLite creates when missing. An operator in the service's group cannot
    create it in the state folder (mode 0750) once the daemon has stopped and removed it; then, if
    no ``-wal`` file with content exists (a clean stop folds it back and removes it), every record
    is in the database file itself and it is opened ``immutable=1`` (no lock, no ``-shm``).

    Returns
    -------
    (connection, access) with access ``"read-only"`` or ``"immutable"``.

    Raises
    ------
    FileNotFoundError
        No such file.
    RecordsReadError
        Permission denied (naming the file and the group to join), not a database, or a ``-wal``
        file with records not yet in the database that cannot be read without a ``-shm`` file
        (naming both and what to do).
    """
    path = Path(path)
    try:
        with open(path, "rb"):
            pass
    except FileNotFoundError:
        raise FileNotFoundError(f"no records database {path}") from None
    except PermissionError:
        raise RecordsReadError(f"permission denied on {path}: add your user to the {owning_group(path)} group "
                               "(the records are readable by the service's group)") from None
    except IsADirectoryError:
        raise RecordsReadError(f"records {path} is a folder, not a database file") from None
    db = sqlite3.connect(_uri(path, mode="ro"), uri=True)
    try:
        db.execute(_PROBE).fetchone()
        return db, "read-only"
    except sqlite3.DatabaseError as err:
        db.close()
        if not isinstance(err, sqlite3.OperationalError):  # "file is not a database"
            raise RecordsReadError(f"records {path}: {err}") from None
        first = err
    wal, shm = Path(f"{path}-wal"), Path(f"{path}-shm")
    try:
        wal_bytes = wal.stat().st_size
    except FileNotFoundError:
        wal_bytes = 0
    except OSError as err:
        raise RecordsReadError(f"records {path}: cannot look at its write-ahead log {wal}: {err.strerror}") from None
    if wal_bytes > 0:
        raise RecordsReadError(
            f"records {path}: cannot be read without writing ({first}): its write-ahead log {wal} holds "
            f"{wal_bytes} bytes of records not yet in the database, and its shared-memory file {shm} "
            f"{'is not readable' if shm.exists() else 'is missing and cannot be created'} by you in "
            f"{path.parent}. Start the daemon again (it folds the log back into the database), or read "
            "the records as the service's user (sudo -u rtmd rtmd records ...)")
    db = sqlite3.connect(_uri(path, mode="ro", immutable="1"), uri=True)
    try:
        db.execute(_PROBE).fetchone()
    except sqlite3.DatabaseError as err:
        db.close()
        raise RecordsReadError(f"records {path}: {err}") from None
    return db, "immutable"


class RecordsReader:
    """Reads runs back: run list, cycles, samples, summary, CSV export.

    Parameters
    ----------
    path : the SQLite file.
    connection : reuse an open connection (the recorder's) instead of opening the file.
    """

    def __init__(self, path: str | Path, *, connection: sqlite3.Connection | None = None) -> None:
        self.path = Path(path)
        #: how the file was opened: ``"shared"`` (the recorder's connection), ``"read-only"`` (WAL
        #: shared with a writer) or ``"immutable"`` (no WAL to read, no ``-shm`` could be made)
        self.access = "shared"
        if connection is None:
            connection, self.access = open_read_only(self.path)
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
            "readings_c": _matrix([_load(r[7]) for r in rows]),
            "status": [json.loads(r[8]) for r in rows],
            "estimates_c": [_load(r[9]) for r in rows],
            "duties": _matrix([_load(r[10]) for r in rows]),
            "solver_status": [r[11] for r in rows],
            "solve_time_s": np.array([np.nan if r[12] is None else r[12] for r in rows], dtype=float),
            "cycle_time_s": np.array([np.nan if r[13] is None else r[13] for r in rows], dtype=float),
            "alarms": [json.loads(r[14]) for r in rows],
            "degree_of_cure": [r[15] for r in rows],
        }

    def field_map(self, run_id: int) -> RecordedFieldMap | None:
        """The run's field nodes, or None when the run recorded no field (no field map, older records).

        Raises
        ------
        RecordsReadError
            The row is there but is not a field map (names the run and what is wrong).
        """
        if "field_maps" not in _tables(self._db):
            return None
        row = self._db.execute("SELECT faces, points_mm, face, shape, area_m2, thermocouples FROM field_maps "
                               "WHERE run_id = ?", (run_id,)).fetchone()
        if row is None:
            return None
        try:
            faces, pts, face, shape, area, tcs = (json.loads(v) for v in row)
            return RecordedFieldMap(
                faces=tuple(str(f) for f in faces), points_mm=np.asarray(pts, dtype=float).reshape(-1, 3),
                face=np.asarray(face, dtype=np.int64), shape=(int(shape[0]), int(shape[1])),
                area_m2=np.asarray(area, dtype=float),
                thermocouples=tuple((str(i), float(x), float(y), str(f)) for i, x, y, f in tcs))
        except (ValueError, TypeError, IndexError) as err:
            raise RecordsReadError(f"records {self.path}: the field map of run {run_id} is unreadable: {err}") from None

    def field_at(self, run_id: int, t_s: float) -> RecordedField | None:
        """The run's recorded field at the last cycle at or before plant time ``t_s`` (the first cycle
        if ``t_s`` is before it); None when the run recorded no field."""
        if "cycle_fields" not in _tables(self._db):
            return None
        row = self._db.execute(
            "SELECT cycle, t_s, temperatures_c, std_c FROM cycle_fields WHERE run_id = ? AND t_s <= ? "
            "ORDER BY t_s DESC LIMIT 1", (run_id, float(t_s))).fetchone()
        if row is None:
            row = self._db.execute("SELECT cycle, t_s, temperatures_c, std_c FROM cycle_fields WHERE run_id = ? "
                                   "ORDER BY t_s LIMIT 1", (run_id,)).fetchone()
        if row is None:
            return None
        temps = _load(row[2])
        std = _load(row[3]) if row[3] is not None else np.full(temps.shape, np.nan)
        return RecordedField(cycle=int(row[0]), t_s=float(row[1]), temperatures_c=temps, std_c=std)

    def samples(self, run_id: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(times s (k,), readings C (k, 14), reference C (k,)) of a run's indicator samples."""
        rows = self._db.execute("SELECT t_s, reference_c, readings_c FROM samples WHERE run_id = ? ORDER BY t_s",
                                (run_id,)).fetchall()
        t = np.array([r[0] for r in rows], dtype=float)
        ref = np.array([np.nan if r[1] is None else r[1] for r in rows], dtype=float)
        y = _matrix([_load(r[2]) for r in rows])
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
        ind: dict[str, Any] = dict.fromkeys(SUMMARY_KEYS)
        n_samples = 0
        used = list(fitted)
        if window is not None:
            ts, ys, refs = self.samples(run_id)
            if len(ts):
                # masked readings (NaN) leave their sensor out, as the experiment's tables do
                found = compute_indicators(ts, ys[:, cols], refs, *window, drop_masked=True)
                ind = {k: getattr(found, k) for k in SUMMARY_KEYS}
                n_samples = found.n_samples
                used = [s for s, ok in zip(fitted, usable_columns(ts, ys[:, cols], *window), strict=True) if ok]
        return RunSummary(t_i_s=None if window is None else window[0], t_f_s=None if window is None else window[1],
                          fitted_sensors=used, energy_kwh=energy_j / JOULES_PER_KWH,
                          degree_of_cure=cure[-1] if cure else None, n_samples=n_samples,
                          n_cycles=len(cyc["t_s"]), **ind)

    def table(self, run_id: int, name: str = "cycles") -> RecordsTable:
        """One of a run's tables (``cycles``, ``samples`` or ``events``) as typed columns, with plant time
        (``t_s``, s) and wall-clock time (``wall_utc``, ISO 8601 UTC) on every row.

        Raises
        ------
        ValueError
            Unknown table name, or no such run.
        """
        if name not in EXPORT_TABLES:
            raise ValueError(f"unknown records table {name!r}; known: {', '.join(EXPORT_TABLES)}")
        info = self.run(run_id)
        if name == "events":
            rows = self._db.execute("SELECT t_s, wall, kind, detail FROM events WHERE run_id = ? ORDER BY rowid",
                                    (info.id,)).fetchall()
            return RecordsTable("events", {"t_s": ("float", 3, [r[0] for r in rows]),
                                           "wall_utc": ("wall", 0, [r[1] for r in rows]),
                                           "kind": ("str", 0, [r[2] for r in rows]),
                                           "detail": ("str", 0, [r[3] or "" for r in rows])})
        n_s = len(info.sensor_ids)
        if name == "samples":
            wall = "wall" if "wall" in _columns(self._db, "samples") else "NULL"
            rows = self._db.execute(f"SELECT t_s, {wall}, reference_c, readings_c FROM samples WHERE run_id = ? "
                                    "ORDER BY t_s", (info.id,)).fetchall()
            y = [_load(r[3]) for r in rows]
            cols: dict[str, tuple[str, int, list[Any]]] = {
                "t_s": ("float", 3, [r[0] for r in rows]), "wall_utc": ("wall", 0, [r[1] for r in rows]),
                "reference_c": ("float", 2, [r[2] for r in rows])}
            for j, sid in enumerate(info.sensor_ids):
                cols[sid] = ("float", 2, [_item(v, j) for v in y])
            return RecordsTable("samples", cols)
        cyc = self.cycles(info.id)
        k = len(cyc["t_s"])
        est = [e if e.size == n_s else np.full(n_s, np.nan) for e in cyc["estimates_c"]]
        cols = {"cycle": ("int", 0, cyc["cycle"].tolist()), "t_s": ("float", 3, cyc["t_s"].tolist()),
                "wall_utc": ("wall", 0, cyc["wall"].tolist()), "mode": ("str", 0, cyc["mode"]),
                "segment": ("str", 0, [v or "" for v in cyc["segment_name"]]),
                "reference_c": ("float", 2, cyc["reference_c"].tolist())}
        for j, sid in enumerate(info.sensor_ids):
            cols[sid] = ("float", 2, cyc["readings_c"][:, j].tolist() if k else [])
        for j, sid in enumerate(info.sensor_ids):
            cols[f"{sid}_status"] = ("int", 0, [int(st[j]) for st in cyc["status"]])
        for j, sid in enumerate(info.sensor_ids):
            cols[f"{sid}_est"] = ("float", 2, [float(e[j]) for e in est])
        for j, hid in enumerate(info.heater_ids):
            cols[hid] = ("float", 4, cyc["duties"][:, j].tolist() if k else [])
        cols.update({"solver_status": ("str", 0, [v or "" for v in cyc["solver_status"]]),
                     "solve_time_s": ("float", 6, cyc["solve_time_s"].tolist()),
                     "cycle_time_s": ("float", 6, cyc["cycle_time_s"].tolist()),
                     "alarms": ("str", 0, [";".join(a) for a in cyc["alarms"]]),
                     "degree_of_cure": ("float", 4, cyc["degree_of_cure"])})
        return RecordsTable("cycles", cols)

    def export_csv(self, run_id: int, out: TextIO, table: str = "cycles") -> int:
        """Write one of a run's tables (:meth:`table`) as CSV (one row per record); return the rows written.

        Empty fields are missing values (a masked reading, no reference while idle)."""
        return self.table(run_id, table).write_csv(out)

    def export_parquet(self, run_id: int, path: str | Path, table: str = "cycles") -> int:
        """Write one of a run's tables (:meth:`table`) as a Parquet file (needs pyarrow: ``rtmd[parquet]``).

        Raises
        ------
        MissingExtraError
            pyarrow is not installed (the message says how to install it).
        """
        return self.table(run_id, table).write_parquet(path)

    def report(self, run_id: int) -> dict[str, Any]:
        """What ``rtmd records summary`` shows, for a run in any state (running, stopped, finished,
        fault, aborted): status, why it ended, wall and plant times, cycles, samples, energy (kWh),
        cure, the alarms raised, and the paper's indicators when the run finished its recipe (they
        need the recipe's indicator window). Nothing in it is None: what does not apply is left out
        and ``indicators`` says why."""
        info = self.run(run_id)
        stored = info.summary
        s: dict[str, Any] = dict(stored) if stored is not None else self.summary(info.id).as_dict()
        span = self._db.execute("SELECT MIN(t_s), MAX(t_s), MAX(wall) FROM cycles WHERE run_id = ?",
                                (info.id,)).fetchone()
        n_samples = self._db.execute("SELECT COUNT(*) FROM samples WHERE run_id = ?", (info.id,)).fetchone()[0]
        alarms = sorted({d["code"] for _, kind, d in self.events(info.id)
                         if kind == "alarm" and isinstance(d, dict) and d.get("kind") == "raised" and "code" in d})
        out: dict[str, Any] = {"run": info.id, "recipe": info.recipe or "-", "controller": info.controller,
                               "status": info.status, "reason": _end_reason(info, span[2]),
                               "started_utc": iso_utc(info.started_wall)}
        if info.ended_wall is not None:
            out["ended_utc"] = iso_utc(info.ended_wall)
            out["duration_wall_s"] = round(info.ended_wall - info.started_wall, 3)
        if span[0] is not None:
            out["plant_time_s"] = [span[0], span[1]]
        out.update({"cycles": int(s.get("n_cycles") or 0), "samples": int(n_samples),
                    "energy_kwh": float(s.get("energy_kwh") or 0.0), "alarms_raised": alarms})
        if s.get("degree_of_cure") is not None:
            out["degree_of_cure"] = s["degree_of_cure"]
        ind = {k: s[k] for k in SUMMARY_KEYS if s.get(k) is not None}
        if ind:
            out["indicators"] = {"window_s": [s["t_i_s"], s["t_f_s"]], "sensors": s.get("fitted_sensors") or [],
                                 "n_samples": s.get("n_samples", 0), **ind}
        else:
            out["indicators"] = ("not computed: the paper's indicators need the recipe's indicator segment to "
                                 f"end, and this run is {info.status}"
                                 if info.status != "finished" else "not computed: no samples in the recipe's "
                                                                    "indicator window")
        return out

    def close(self) -> None:
        """Close the connection."""
        self._db.close()


#: The tables a run can be exported as.
EXPORT_TABLES = ("cycles", "samples", "events")
#: What the reason of a run without one says, by status.
_STATUS_REASON = {RUN_RUNNING: "still running", "stopped": "daemon stopped", "finished": "recipe finished",
                  "aborted": "aborted by the operator", "fault": "fault"}


def iso_utc(wall: float) -> str:
    """UNIX time (s) as ISO 8601 UTC with milliseconds: ``2026-12-17T05:40:14.123Z``."""
    return datetime.fromtimestamp(wall, tz=UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _end_reason(info: RunInfo, last_wall: float | None) -> str:
    """Why the run ended (or that it has not), never empty."""
    reason = info.reason or _STATUS_REASON.get(info.status, info.status)
    if info.status == RUN_RUNNING:
        last = "no cycle recorded yet" if last_wall is None else f"last cycle recorded {iso_utc(last_wall)}"
        return f"{reason} ({last}; a daemon killed mid-run leaves its run in this state until it resumes it)"
    return reason


def _matrix(rows: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """(k, n) array of k recorded rows; (0, 0) when there is none (a run closed before its first cycle)."""
    return np.array(rows, dtype=float) if rows else np.empty((0, 0))


def _item(row: NDArray[np.float64], j: int) -> float:
    return float(row[j]) if j < row.size else math.nan


class RecordsTable:
    """A run's table as named, typed columns: ``{name: (kind, csv_digits, values)}``.

    kind is ``int``, ``float`` (NaN or None: missing), ``str`` or ``wall`` (UNIX s, written as ISO
    8601 UTC in CSV and as a UTC timestamp in Parquet).
    """

    def __init__(self, name: str, columns: dict[str, tuple[str, int, list[Any]]]) -> None:
        self.name = name
        self.columns = columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))[2]) if self.columns else 0

    def write_csv(self, out: TextIO) -> int:
        """Write the header and the rows; return the number of rows."""
        w = csv.writer(out)
        w.writerow(list(self.columns))
        cells = [[_cell(kind, digits, v) for v in values] for kind, digits, values in self.columns.values()]
        for row in zip(*cells, strict=True):
            w.writerow(row)
        return len(self)

    def write_parquet(self, path: str | Path) -> int:
        """Write the table as Parquet (atomically: a temporary file renamed); return the number of rows."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ModuleNotFoundError:
            raise MissingExtraError("Parquet export needs pyarrow, which is not installed: "
                                    "pip install 'rtmd[parquet]' (or use --format csv)") from None
        arrays = {}
        for name, (kind, _, values) in self.columns.items():
            if kind == "wall":
                arrays[name] = pa.array([None if v is None else int(round(v * 1000)) for v in values],
                                        type=pa.timestamp("ms", tz="UTC"))
            elif kind == "float":
                arrays[name] = pa.array([None if v is None or not math.isfinite(v) else float(v) for v in values],
                                        type=pa.float64())
            elif kind == "int":
                arrays[name] = pa.array(values, type=pa.int64())
            else:
                arrays[name] = pa.array(values, type=pa.string())
        with atomic_path(path) as tmp:
            pq.write_table(pa.table(arrays), tmp)
        return len(self)


def _cell(kind: str, digits: int, v: Any) -> Any:
    if kind == "float":
        return "" if v is None else _fmt(float(v), digits)
    if kind == "wall":
        return "" if v is None else iso_utc(float(v))
    return v


def _tables(db: sqlite3.Connection) -> set[str]:
    """The tables of the database (a read-only file written by an older daemon lacks the newer ones)."""
    return {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


def _columns(db: sqlite3.Connection, table: str) -> set[str]:
    """Column names of ``table``."""
    return {r[1] for r in db.execute(f"PRAGMA table_info({table})")}


def _fmt(v: float | None, digits: int = 2) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"
