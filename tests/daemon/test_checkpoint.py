"""Checkpoints: atomic round trip with arrays and NaN, and the resume decision."""
from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.checkpoint import (
    Checkpoint,
    CheckpointError,
    CheckpointWriteError,
    check_checkpoint_writable,
    read_checkpoint,
    resume_decision,
    set_aside_checkpoint,
    write_checkpoint,
)


def _cp(**kw) -> Checkpoint:
    base = dict(run_id=3, cycle=7, t_s=1400.0, mode="auto", duties=[0.1] * 20, controller="symmetric",
                mold_fingerprint="abc", wall=1000.0,
                observer_state={"x": np.array([[1.0, np.nan], [2.0, 3.0]]), "n": 2},
                controller_state={"plan": [0.5, float("inf")]})
    base.update(kw)
    return Checkpoint(**base)


def test_round_trip_keeps_arrays_and_non_finite(tmp_path: Path) -> None:
    p = tmp_path / "cp.json"
    write_checkpoint(p, _cp())
    back = read_checkpoint(p)
    assert back is not None and back.cycle == 7 and back.duties == [0.1] * 20
    x = back.observer_state["x"]
    assert isinstance(x, np.ndarray) and x.shape == (2, 2) and np.isnan(x[0, 1]) and x[1, 1] == 3.0
    assert back.controller_state["plan"][1] == float("inf")
    assert os.listdir(tmp_path) == ["cp.json"]  # no temporary file left behind


def test_missing_and_corrupt(tmp_path: Path) -> None:
    assert read_checkpoint(tmp_path / "none.json") is None
    (tmp_path / "bad.json").write_text('{"version": 1, "cyc')
    with pytest.raises(CheckpointError, match="unreadable"):
        read_checkpoint(tmp_path / "bad.json")
    (tmp_path / "old.json").write_text('{"version": 0}')
    with pytest.raises(CheckpointError, match="layout version"):
        read_checkpoint(tmp_path / "old.json")


@pytest.mark.parametrize(
    ("cp_kw", "now", "resume", "why"),
    [
        ({}, 1100.0, True, "resuming run 3 at cycle 8"),
        ({}, 1000.0 + 601.0, False, "601 s old"),
        ({"faulted": True, "fault_reason": "over-temperature"}, 1100.0, False, "over-temperature"),
        ({"mode": "idle", "run_id": None}, 1100.0, False, "no active run"),
        ({"mold_fingerprint": "zzz"}, 1100.0, False, "another mold"),
        ({"controller": "pid"}, 1100.0, False, "controller 'pid'"),
    ],
)
def test_resume_decision(cp_kw: dict, now: float, resume: bool, why: str) -> None:
    d = resume_decision(_cp(**cp_kw), now_wall=now, resume_within_wall_s=600.0, mold_fingerprint="abc",
                        controller="symmetric")
    assert d.resume is resume and why in d.reason


def test_no_checkpoint_starts_idle() -> None:
    d = resume_decision(None, now_wall=0.0, resume_within_wall_s=600.0, mold_fingerprint=None, controller="pid")
    assert not d.resume and "no checkpoint" in d.reason


def test_a_failed_write_names_the_file_and_leaves_the_old_checkpoint(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "cp.json"
    write_checkpoint(path, _cp(cycle=1))

    def full(_fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(CheckpointWriteError) as exc:
        write_checkpoint(path, _cp(cycle=2))
    assert str(path) in str(exc.value) and os.strerror(errno.ENOSPC) in str(exc.value)
    assert exc.value.errno == errno.ENOSPC and exc.value.path == path
    monkeypatch.undo()
    assert read_checkpoint(path).cycle == 1  # the old one, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cp.json"]  # no temporary file left
    # a folder that cannot be created (its parent is a file: root is refused too)
    (tmp_path / "file").write_text("x")
    with pytest.raises(CheckpointWriteError, match="file/sub/cp.json"):
        write_checkpoint(tmp_path / "file" / "sub" / "cp.json", _cp())


def _valid_fields() -> dict:
    return {"version": 1, "run_id": 3, "cycle": 7, "t_s": 1400.0, "mode": "auto", "duties": [0.1] * 20}


@pytest.mark.parametrize(("content", "why"), [
    ("[]", "not a JSON object (a JSON array)"),
    ('"hello"', "not a JSON object (a JSON string)"),
    ("42", "not a JSON object (a JSON number)"),
    ('{"version": 1}', "missing key 'run_id'; missing key 'cycle'; missing key 't_s'; missing key 'mode'; "
                       "missing key 'duties'"),
    (json.dumps({**_valid_fields(), "t_s": "x"}), "t_s must be a finite number (plant s), got 'x'"),
    (json.dumps({**_valid_fields(), "cycle": 1.5}), "cycle must be an integer, got 1.5"),
    (json.dumps({**_valid_fields(), "mode": "boil"}),
     "mode must be one of idle, auto, manual, paused, fault, got 'boil'"),
    (json.dumps({**_valid_fields(), "duties": [0.1, "a"]}), "duties must be a list of finite duties"),
    (json.dumps({**_valid_fields(), "extra": []}), "extra must be an object, got []"),
    (json.dumps({**_valid_fields(), "faulted": "no"}), "faulted must be true or false, got 'no'"),
    (json.dumps({**_valid_fields(), "colour": "red"}), "unknown key 'colour'"),
    (json.dumps({**_valid_fields(), "observer_state": {"x": {"__ndarray__": [1, 2], "dtype": "float64",
                                                             "shape": [3]}}}), "a numpy array in it is malformed"),
])
def test_a_checkpoint_of_the_wrong_shape_is_refused_naming_the_file_and_the_key(
        tmp_path: Path, content: str, why: str) -> None:
    p = tmp_path / "cp.json"
    p.write_text(content)
    with pytest.raises(CheckpointError) as err:
        read_checkpoint(p)
    assert str(err.value).startswith(f"checkpoint {p}: ")
    assert why in str(err.value)


def test_every_field_the_daemon_writes_passes_the_shape_check(tmp_path: Path) -> None:
    p = tmp_path / "cp.json"
    write_checkpoint(p, _cp(faulted=True, fault_reason="x", recipe="S1", recipe_state={"a": 1},
                            recipe_definition={"name": "S1"}, manual_duties=[0.2] * 20, extra={"k": None}))
    back = read_checkpoint(p)
    assert back is not None and back.manual_duties == [0.2] * 20 and back.extra == {"k": None}


def test_set_aside_renames_with_the_utc_time_and_never_overwrites(tmp_path: Path) -> None:
    p = tmp_path / "cp.json"
    p.write_text("[]")
    first = set_aside_checkpoint(p, now_wall=0.0)
    assert first == tmp_path / "cp.json.rejected-19700101T000000Z" and first.read_text() == "[]"
    assert not p.exists()
    p.write_text('"hello"')
    second = set_aside_checkpoint(p, now_wall=0.0)
    assert second == tmp_path / "cp.json.rejected-19700101T000000Z-1" and second.read_text() == '"hello"'
    assert first.read_text() == "[]"


def test_an_unwritable_checkpoint_folder_is_reported_at_start_naming_the_file(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    check_checkpoint_writable(tmp_path / "state" / "cp.json")  # a missing folder is created
    assert (tmp_path / "state").is_dir() and not list((tmp_path / "state").iterdir())  # no probe left
    with pytest.raises(CheckpointWriteError, match=f"checkpoint {blocker / 'cp.json'}: cannot write: "):
        check_checkpoint_writable(blocker / "cp.json")


def test_long_float_arrays_and_lists_are_packed_exactly_and_plain_lists_still_read(tmp_path: Path) -> None:
    from rtmd.daemon.checkpoint import PACK_MIN_FLOATS, checkpoint_json

    rng = np.random.default_rng(3)
    cov = rng.standard_normal((12, 12))
    cov[2, 5] = np.nan
    state = {"P": cov.tolist(), "x": rng.standard_normal(PACK_MIN_FLOATS).tolist(), "n": 12, "short": [0.1, 0.2],
             "ints": list(range(PACK_MIN_FLOATS)), "mixed": [1.5] * (PACK_MIN_FLOATS - 1) + [2],
             "arr": np.array([[np.inf, -0.0], [1e-300, 3.0]] * 40)}
    cp = _cp(observer_state=state)
    text = checkpoint_json(cp)
    assert '"__f64__"' in text and len(text) < 5000  # 144 + 64 + 160 floats packed, not spelled out
    p = tmp_path / "cp.json"
    write_checkpoint(p, cp)
    back = read_checkpoint(p).observer_state
    assert isinstance(back["P"], list) and np.array_equal(np.array(back["P"]), cov, equal_nan=True)
    assert back["x"] == state["x"] and back["short"] == [0.1, 0.2] and back["n"] == 12
    assert back["ints"] == state["ints"] and all(type(v) is int for v in back["ints"])
    assert back["mixed"] == state["mixed"] and type(back["mixed"][-1]) is int  # not packed: an int in it
    assert isinstance(back["arr"], np.ndarray) and np.array_equal(back["arr"], state["arr"])
    assert np.signbit(back["arr"][0, 1])  # -0.0 kept, every bit
    # a file written before the packing (arrays as plain lists) reads the same
    old = json.loads(text)
    old["observer_state"]["P"] = {"__ndarray__": [[None]], "dtype": "float64", "shape": [1, 1]}
    old["observer_state"]["x"] = state["x"]
    p.write_text(json.dumps(old))
    assert read_checkpoint(p).observer_state["x"] == state["x"]


def test_a_symmetric_covariance_is_stored_as_its_upper_triangle_and_read_back_bit_for_bit(tmp_path: Path) -> None:
    from rtmd.daemon.checkpoint import checkpoint_json

    rng = np.random.default_rng(11)
    n = 40
    L = rng.standard_normal((n, n))
    cov = 0.5 * ((L @ L.T) + (L @ L.T).T)   # exactly symmetric, as the observer leaves its covariance
    cov[3, 3] = -0.0
    almost = cov.copy()
    almost[0, 1] = np.nextafter(almost[0, 1], np.inf)   # one bit off: not symmetric, stored whole
    cp = _cp(observer_state={"P": cov, "Q": almost, "n": n})
    doc = json.loads(checkpoint_json(cp))["observer_state"]
    assert doc["P"]["symmetric"] is True and "symmetric" not in doc["Q"]
    n_upper, n_full = n * (n + 1) // 2, n * n
    assert len(doc["P"]["__f64__"]) == pytest.approx(len(doc["Q"]["__f64__"]) * n_upper / n_full, rel=0.01)
    p = tmp_path / "cp.json"
    write_checkpoint(p, cp)
    back = read_checkpoint(p).observer_state
    assert back["P"].tobytes() == cov.tobytes() and back["Q"].tobytes() == almost.tobytes()
    # a symmetric entry whose values do not fill a triangle is a malformed file, named as such
    doc_all = json.loads(checkpoint_json(cp))
    doc_all["observer_state"]["P"]["shape"] = [n + 1, n + 1]
    p.write_text(json.dumps(doc_all))
    with pytest.raises(CheckpointError, match="malformed"):
        read_checkpoint(p)
