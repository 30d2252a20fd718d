"""rtmd.core.atomic: a whole file or the old one, never half; one naming scheme; permissions as asked."""
from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from rtmd.core.atomic import (
    TMP_TAG,
    atomic_open,
    atomic_path,
    temporary_path,
    write_bytes_atomic,
    write_text_atomic,
)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_a_write_creates_the_folders_and_leaves_only_the_file(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "report.md"
    assert write_text_atomic(target, "one\n") == target
    write_text_atomic(target, "two\n")
    assert target.read_text() == "two\n"
    assert sorted(p.name for p in target.parent.iterdir()) == ["report.md"]
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~_umask()  # as open(path, "w") would


def test_permissions_are_those_asked_less_the_umask(tmp_path: Path) -> None:
    key = write_bytes_atomic(tmp_path / "key.pem", b"secret", permissions=0o600)
    assert key.read_bytes() == b"secret" and stat.S_IMODE(key.stat().st_mode) == 0o600 & ~_umask()


def test_the_temporary_name_is_hidden_beside_the_target_and_keeps_its_suffix(tmp_path: Path) -> None:
    tmp = temporary_path(tmp_path / "fig.png")
    assert tmp.parent == tmp_path and tmp.name.startswith(".fig.png.") and tmp.name.endswith(TMP_TAG + ".png")
    assert tmp != temporary_path(tmp_path / "fig.png")  # two writers never share one


def test_a_writer_that_picks_the_format_by_extension_writes_the_target(tmp_path: Path) -> None:
    target = tmp_path / "arrays.npz"
    with atomic_path(target) as tmp:
        np.savez(tmp, x=np.arange(3))  # savez appends .npz unless the name ends with it
    with np.load(target) as z:
        assert z["x"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz"]


def test_an_error_in_the_block_keeps_the_old_file_and_removes_the_temporary(tmp_path: Path) -> None:
    target = tmp_path / "data.csv"
    write_text_atomic(target, "old\n")
    with pytest.raises(RuntimeError, match="half way"), atomic_open(target, "w") as fh:
        fh.write("new, half")
        raise RuntimeError("half way")
    assert target.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]


def test_a_failed_fsync_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "cp.json"
    write_text_atomic(target, "{}")

    def full(_fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as exc:
        write_text_atomic(target, '{"new": 1}')
    assert exc.value.errno == errno.ENOSPC
    monkeypatch.undo()
    assert target.read_text() == "{}" and sorted(p.name for p in tmp_path.iterdir()) == ["cp.json"]


def test_only_whole_file_modes_are_accepted(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="mode 'a'"), atomic_open(tmp_path / "x", "a"):
        pass
