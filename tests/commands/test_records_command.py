"""``rtmd records`` (issue 18, item 3): summary of a run in any state with why it ended (never ``null``),
export of cycles, samples and events with plant time and ISO 8601 UTC wall-clock time, Parquet when
pyarrow is installed (a clear error when not), and the plot's grouped, labelled heater panels.
"""
from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from rtmd.cli import main
from rtmd.daemon.records import CycleRecord, RecordsReader, RunRecorder, iso_utc
from rtmd.mold import reference_mold

MOLD = reference_mold()
SENSORS = MOLD.sensor_ids
HEATERS = MOLD.heater_ids
#: Wall-clock time of the first recorded cycle (2026-01-02T03:04:05Z), UNIX s.
WALL0 = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC).timestamp()


def records(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["records", *argv])
    return code, out.getvalue(), err.getvalue()


def records_help(action: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        main(["records", action, "--help"])
    return out.getvalue()


@pytest.fixture
def saved_figures(monkeypatch: pytest.MonkeyPatch) -> list:
    """Every matplotlib figure saved during the test, in order (they are still written)."""
    import matplotlib.figure

    saved: list = []
    orig = matplotlib.figure.Figure.savefig

    def spy(self, *a, **kw):
        saved.append(self)
        return orig(self, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    return saved


def _cycle(k: int, *, mode: str = "auto") -> CycleRecord:
    return CycleRecord(cycle=k, t_s=200.0 * k, mode=mode, segment_index=0, segment_name="ramp",
                       reference_c=23.0 + k, readings_c=[23.0 + k + 0.1 * j for j in range(14)], status=[0] * 14,
                       estimates_c=None, duties=[0.5] * 16 + [0.25] * 4, solver_status="solved",
                       solve_time_s=0.002, cycle_time_s=0.01, alarms=["overtemp"] if mode == "fault" else [],
                       wall=WALL0 + 200.0 * k)


@pytest.fixture
def db(tmp_path: Path) -> Path:
    """Five runs: finished, stopped, fault, aborted, and one still running (or killed)."""
    path = tmp_path / "r.sqlite"
    rec = RunRecorder(path)
    for status in ("finished", "stopped", "fault", "aborted", "running"):
        rec.start_run(controller="symmetric", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=MOLD.rated_power_w,
                      Ts_s=200.0, recipe="S1", fitted_sensors=SENSORS[:6])
        for k in range(3):
            rec.add_sample(10.0 * k, [23.0 + k] * 14, 23.0 + k)
            rec.record_cycle(_cycle(k, mode="fault" if status == "fault" and k == 2 else "auto"))
        rec.add_event(600.0, "operator", {"cmd": "pause", "caller_uid": 1001})
        if status == "fault":
            rec.add_event(400.0, "alarm", {"kind": "raised", "code": "overtemp", "message": "T3 above 130 C"})
        if status == "finished":
            rec.finish_run("finished", reason="recipe finished", window=(0.0, 20.0))
        elif status == "stopped":
            rec.mark_stopped("SIGTERM")
            rec.run_id = None
        elif status == "fault":
            rec.finish_run("fault", reason="fault reset by the operator")
        elif status == "aborted":
            rec.finish_run("aborted", reason="operator abort")
        else:
            rec.flush()
    rec.close()
    return path


def test_summary_of_a_run_in_every_state_says_why_it_ended_and_never_null(db: Path) -> None:
    texts = {}
    for run in range(1, 6):
        code, out, err = records("--db", str(db), "summary", str(run))
        assert code == 0 and err == ""
        texts[run] = out
        assert "null" not in out and "None" not in out
        code, js, _ = records("--db", str(db), "summary", str(run), "--json")
        assert code == 0 and "null" not in js
        r = json.loads(js)
        assert r["cycles"] == 3 and r["samples"] == 3 and r["plant_time_s"] == [0.0, 400.0]
        # energy: 3 cycles of 200 s, 16 cartridges 500 W at 0.5 and 4 belts at 0.25 of their rating
        belt_w = sum(MOLD.rated_power_w[16:])
        assert r["energy_kwh"] == pytest.approx(3 * 200.0 * (16 * 500.0 * 0.5 + belt_w * 0.25) / 3.6e6)
    assert texts[1].startswith("run 1: recipe S1 with symmetric: finished (recipe finished)")
    assert "RMSE ref,global" in texts[1] and "indicators over T1, T2, T3, T4, T5, T6 in [0, 20] s" in texts[1]
    assert texts[2].startswith("run 2: recipe S1 with symmetric: stopped (SIGTERM)")
    assert "indicators: not computed: the paper's indicators need the recipe's indicator segment to end, " \
           "and this run is stopped" in texts[2]
    assert texts[3].startswith("run 3: recipe S1 with symmetric: fault (fault reset by the operator)")
    assert "alarms raised: overtemp" in texts[3]
    assert texts[4].startswith("run 4: recipe S1 with symmetric: aborted (operator abort)")
    assert texts[5].startswith("run 5: recipe S1 with symmetric: running (still running (last cycle recorded "
                               f"{iso_utc(WALL0 + 400.0)}")
    assert "3 cycles, 3 samples, plant time 0 .. 400 s" in texts[5]


def test_export_cycles_samples_and_events_with_plant_and_utc_wall_time(db: Path, tmp_path: Path) -> None:
    code, out, _ = records("--db", str(db), "export", "1")          # CSV to stdout is the default
    rows = list(csv.DictReader(io.StringIO(out)))
    assert code == 0 and len(rows) == 3
    assert [r["t_s"] for r in rows] == ["0.000", "200.000", "400.000"]
    assert [r["wall_utc"] for r in rows] == ["2026-01-02T03:04:05.000Z", "2026-01-02T03:07:25.000Z",
                                             "2026-01-02T03:10:45.000Z"]
    assert rows[1]["T3"] == "24.20" and rows[2]["U17"] == "0.2500" and rows[0]["reference_c"] == "23.00"
    out_file = tmp_path / "s.csv"
    code, msg, _ = records("--db", str(db), "export", "1", "--table", "samples", "--out", str(out_file))
    assert code == 0 and msg == f"wrote 3 samples rows of run 1 to {out_file}\n"
    samples = list(csv.DictReader(out_file.open()))
    assert [s["t_s"] for s in samples] == ["0.000", "10.000", "20.000"] and samples[2]["T14"] == "25.00"
    # samples carry the wall time they were taken (now, in this test), ISO 8601 UTC
    wall = datetime.strptime(samples[0]["wall_utc"], "%Y-%m-%dT%H:%M:%S.%f%z")
    assert wall.tzinfo == UTC and abs(wall.timestamp() - datetime.now(UTC).timestamp()) < 3600
    code, out, _ = records("--db", str(db), "export", "3", "--table", "events")
    events = list(csv.DictReader(io.StringIO(out)))
    assert [e["kind"] for e in events] == ["operator", "alarm"]
    assert json.loads(events[0]["detail"]) == {"cmd": "pause", "caller_uid": 1001}
    assert events[1]["t_s"] == "400.000" and events[1]["wall_utc"].endswith("Z")


def test_an_old_database_without_the_samples_wall_column_still_exports(tmp_path: Path) -> None:
    import sqlite3

    path = tmp_path / "old.sqlite"
    rec = RunRecorder(path)
    rec.start_run(controller="pid", sensor_ids=["T1"], heater_ids=["U1"], rated_w=[500.0], Ts_s=200.0)
    rec.add_sample(0.0, [23.0], 23.0)
    rec.flush()
    rec.close()
    db = sqlite3.connect(path)
    db.execute("ALTER TABLE samples DROP COLUMN wall")
    db.commit()
    db.close()
    code, out, _ = records("--db", str(path), "export", "-1", "--table", "samples")
    assert code == 0 and out.splitlines() == ["t_s,wall_utc,reference_c,T1", "0.000,,23.00,23.00"]
    rec = RunRecorder(path)   # the recorder adds the column back; old rows stay without a wall time
    rec.close()
    assert RecordsReader(path).table(1, "samples").columns["wall_utc"][2] == [None]


def test_parquet_export_or_a_clear_error_without_pyarrow(db: Path, tmp_path: Path) -> None:
    out = tmp_path / "c.parquet"
    try:
        import pyarrow.parquet as pq
    except ModuleNotFoundError:
        code, _, err = records("--db", str(db), "export", "1", "--format", "parquet", "--out", str(out))
        assert code == 2 and "Parquet export needs pyarrow, which is not installed: pip install 'rtmd[parquet]'" in err
        assert not out.exists()
        return
    code, msg, _ = records("--db", str(db), "export", "1", "--format", "parquet", "--out", str(out))
    assert code == 0 and msg == f"wrote 3 cycles rows of run 1 to {out}\n"
    t = pq.read_table(out)
    assert t.num_rows == 3 and str(t.schema.field("wall_utc").type) == "timestamp[ms, tz=UTC]"
    assert t.column("wall_utc")[1].as_py() == datetime(2026, 1, 2, 3, 7, 25, tzinfo=UTC)
    assert t.column("t_s").to_pylist() == [0.0, 200.0, 400.0]
    assert t.column("T3").to_pylist()[1] == pytest.approx(24.2)
    assert t.column("T1_est").null_count == 3   # no estimates recorded: missing, not NaN


def test_csv_is_the_default_the_old_flag_still_works_and_a_bad_format_is_refused(db: Path) -> None:
    default = records("--db", str(db), "export", "1")
    assert default[0] == 0 and records("--db", str(db), "export", "1", "--csv") == default
    assert "--csv" not in records_help("export")
    with pytest.raises(SystemExit):
        with contextlib.redirect_stderr(io.StringIO()):
            main(["records", "--db", str(db), "export", "1", "--format", "xlsx"])


def test_plot_has_one_labelled_panel_per_heater_group(db: Path, tmp_path: Path, saved_figures: list) -> None:
    from rtmd.plots import heater_groups

    groups = heater_groups(MOLD, HEATERS)
    assert groups == {"upper cartridges": list(range(8)), "lower cartridges": list(range(8, 16)),
                      "belts": [16, 17, 18, 19]}
    assert heater_groups(MOLD, ["U1", "X9"]) == {"upper cartridges": [0], "other heaters": [1]}
    import matplotlib.colors

    saved = saved_figures
    png = tmp_path / "run.png"
    code, msg, _ = records("--db", str(db), "plot", "1", "--out", str(png))
    assert code == 0 and msg == f"wrote {png}\n" and png.stat().st_size > 0
    axes = saved[0].axes
    assert [a.get_ylabel() for a in axes] == ["temperature (C)", "upper cartridges\npower (W)",
                                              "lower cartridges\npower (W)", "belts\npower (W)"]
    labels = [[t.get_text() for t in a.get_legend().get_texts()] for a in axes]
    assert labels[0] == [*SENSORS, "reference"]
    assert labels[1] == [*HEATERS[:8], "sum"] and labels[2] == [*HEATERS[8:16], "sum"]
    assert labels[3] == [*HEATERS[16:], "sum"]
    for a in axes:   # within a panel no two lines look alike (colour and dash)
        looks = [(tuple(np.atleast_1d(matplotlib.colors.to_rgba(line.get_color()))), line.get_linestyle())
                 for line in a.get_lines()]
        assert len(set(looks)) == len(looks)


def _field_db(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """A run whose records carry a 2-face, 3 x 2 node surface with a known cold and hot spot."""
    from rtmd.daemon.records import RecordedFieldMap

    xs, ys = np.array([-100.0, 0.0, 100.0]), np.array([-50.0, 50.0])
    pts = np.array([[x, y, z] for z in (1.5, -1.5) for x in xs for y in ys])
    fmap = RecordedFieldMap(faces=("upper", "lower"), points_mm=pts, face=np.repeat([0, 1], 6),
                            shape=(3, 2), area_m2=np.full(12, 0.01),
                            thermocouples=(("T1", 0.0, 0.0, "upper"), ("T2", 50.0, 0.0, "lower")))
    path = tmp_path / "f.sqlite"
    rec = RunRecorder(path)
    rec.start_run(controller="symmetric", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=MOLD.rated_power_w,
                  Ts_s=200.0, recipe="S1")
    rec.set_field_map(fmap)
    field = 180.0 + 0.1 * np.arange(12)
    field[3], field[8] = 178.5, 181.7
    for k in range(3):
        rec.record_cycle(dataclasses.replace(_cycle(k), field_c=(field + k).tolist(), field_std_c=[0.2] * 12))
    rec.close()
    return path, field


def test_plot_field_draws_both_faces_marks_the_thermocouples_and_labels_the_spots(
        tmp_path: Path, saved_figures: list) -> None:
    db, field = _field_db(tmp_path)
    saved = saved_figures
    png = tmp_path / "field.png"
    code, msg, _ = records("--db", str(db), "plot", "1", "--field", "450", "--out", str(png))
    assert code == 0 and png.stat().st_size > 0
    assert "cycle 2 at t = 400 s" in msg  # the last cycle at or before 450 s
    fig = saved[0]
    faces = [a for a in fig.axes if a.get_title()]
    assert [a.get_title() for a in faces] == ["estimate, upper face", "estimate, lower face"]
    texts = {a.get_title(): [t.get_text() for t in a.texts] for a in faces}
    # cycle 2 is the field + 2 C: the cold spot on the upper face, the hot one on the lower face
    assert f"cold {field[3] + 2:.2f} C" in texts["estimate, upper face"] and "T1" in texts["estimate, upper face"]
    assert f"hot {field[8] + 2:.2f} C" in texts["estimate, lower face"] and "T2" in texts["estimate, lower face"]
    assert "T2" not in texts["estimate, upper face"]
    assert "spread" in fig._suptitle.get_text() and "node std up to 0.20 C" in fig._suptitle.get_text()


def test_plot_field_says_why_when_the_run_has_no_surface_and_refuses_a_bad_time(db: Path, tmp_path: Path) -> None:
    code, _, err = records("--db", str(db), "plot", "1", "--field", "100", "--out", str(tmp_path / "x.png"))
    assert code != 0 and "run 1 recorded no cavity surface" in err
    assert not (tmp_path / "x.png").exists()
    with pytest.raises(SystemExit):
        records("--db", str(db), "plot", "1", "--field", "nan")


def test_a_field_map_of_the_wrong_shape_is_refused_naming_the_run(tmp_path: Path) -> None:
    import sqlite3

    from rtmd.daemon.records import RecordsReadError

    db, _ = _field_db(tmp_path)
    with sqlite3.connect(db) as con:
        con.execute("UPDATE field_maps SET shape = '[4, 2]'")  # 16 nodes said, 12 stored
    rd = RecordsReader(db)
    with pytest.raises(RecordsReadError, match=r"the field map of run 1 is unreadable: .*\(4, 2\) per face"):
        rd.field_map(1)
    rd.close()
    code, _, err = records("--db", str(db), "plot", "1", "--field", "0", "--out", str(tmp_path / "y.png"))
    assert code != 0 and "field map of run 1" in err and not (tmp_path / "y.png").exists()
