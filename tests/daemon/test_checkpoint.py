"""Checkpoints: atomic round trip with arrays and NaN, and the resume decision."""
from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.checkpoint import (
    Checkpoint,
    CheckpointError,
    CheckpointWriteError,
    read_checkpoint,
    resume_decision,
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
    assert [f for f in os.listdir(tmp_path)] == ["cp.json"]  # no temporary file left behind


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
