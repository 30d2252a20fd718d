"""Records readable by an operator in the service's group, daemon running or not (issue 18, item 3).

The reader runs as a real non-root member of the group (a temporary user and group made with
``useradd``/``groupadd``; the reader subprocess drops to them with ``setgid``/``setuid``), on a state
folder laid out as systemd's ``StateDirectory=`` with ``UMask=0027``: folder 0750 and files 0640,
owned by the service's user and the group. The operator can read but not create files there, so
SQLite cannot make the WAL's ``-shm`` once the daemon has removed it.
"""
from __future__ import annotations

import grp
import json
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from rtmd.daemon.records import CycleRecord, RecordsReader, RecordsReadError, RunRecorder
from tests.accounts import needs_root_accounts, operator_accounts, run_as

ROOT = Path(__file__).resolve().parents[2]
SENSORS = ["T1", "T2"]
HEATERS = ["U1", "U2"]
#: Permission bits systemd leaves with StateDirectoryMode=0750 and UMask=0027.
STATE_DIR_MODE, FILE_MODE = 0o750, 0o640

needs_root = needs_root_accounts


@pytest.fixture
def operator() -> Iterator[tuple[int, int, int]]:
    """(uid of a member of the service's group, gid of that group, uid of an outsider): temporary accounts."""
    with operator_accounts() as acc:
        yield acc.member_uid, acc.gid, acc.outsider_uid


@pytest.fixture
def state_dir(operator: tuple[int, int, int]) -> Iterator[Path]:
    """A state folder root:GROUP 0750 in a folder every user may enter (pytest's tmp_path is root-only)."""
    top = Path(tempfile.mkdtemp(prefix="rtmd-access-", dir="/tmp"))
    top.chmod(0o755)
    state = top / "state"
    state.mkdir(mode=STATE_DIR_MODE)
    os.chown(state, 0, operator[1])
    state.chmod(STATE_DIR_MODE)
    yield state
    shutil.rmtree(top)


def _new_db(state: Path, gid: int) -> tuple[RunRecorder, Path]:
    """The daemon's side: the file made first 0640 root:GROUP (SQLite gives -wal/-shm the same owner)."""
    path = state / "rtmd-records.sqlite"
    path.touch(mode=FILE_MODE)
    os.chown(path, 0, gid)
    old = os.umask(0o027)
    try:
        rec = RunRecorder(path)
    finally:
        os.umask(old)
    rec.start_run(controller="symmetric", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[500.0, 500.0],
                  Ts_s=200.0, recipe="S1")
    for k in range(3):
        rec.record_cycle(CycleRecord(cycle=k, t_s=200.0 * k, mode="auto", segment_index=0, segment_name="ramp",
                                     reference_c=30.0 + k, readings_c=[29.0 + k, 29.5 + k], status=[0, 0],
                                     estimates_c=None, duties=[0.5, 0.25], solver_status="solved",
                                     solve_time_s=0.001, cycle_time_s=0.01))
    return rec, path


def _read_as(uid: int, gid: int, path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    """``rtmd records --db PATH ...`` as uid/gid (tests.accounts.run_as)."""
    return run_as(uid, gid, ["records", "--db", str(path), *extra])


@needs_root
def test_a_group_member_reads_the_records_while_the_daemon_runs(operator: tuple[int, int, int],
                                                                state_dir: Path) -> None:
    member, gid, _ = operator
    rec, path = _new_db(state_dir, gid)
    try:
        assert Path(f"{path}-shm").exists()   # the daemon's connection is open: WAL shared
        out = _read_as(member, gid, path, "summary", "-1", "--json")
        assert out.returncode == 0, out.stderr
        s = json.loads(out.stdout)
        assert s["status"] == "running" and s["cycles"] == 3
    finally:
        rec.close()


@needs_root
def test_a_group_member_reads_the_records_after_a_clean_stop(operator: tuple[int, int, int],
                                                             state_dir: Path) -> None:
    member, gid, _ = operator
    rec, path = _new_db(state_dir, gid)
    rec.mark_stopped("SIGTERM")
    rec.close()
    assert not Path(f"{path}-wal").exists() and not Path(f"{path}-shm").exists()   # folded back and removed
    out = _read_as(member, gid, path, "summary", "-1", "--json")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["status"] == "stopped" and s["reason"] == "SIGTERM" and s["cycles"] == 3
    assert "Traceback" not in out.stderr
    # the operator wrote nothing: no -shm was left behind
    assert not Path(f"{path}-shm").exists() and not Path(f"{path}-wal").exists()


@needs_root
def test_a_killed_daemons_log_without_shm_is_a_clear_error_naming_the_files(operator: tuple[int, int, int],
                                                                            state_dir: Path) -> None:
    member, gid, _ = operator
    rec, path = _new_db(state_dir, gid)
    # a daemon killed mid-run leaves its -wal with content; here the -shm is gone too (tmpfs wiped, or
    # removed by hand): the log cannot be read without making a -shm, which the operator cannot
    wal = Path(f"{path}-wal")
    snapshot = state_dir / "copy"
    snapshot.mkdir()
    shutil.copy2(path, snapshot / path.name)
    shutil.copy2(wal, snapshot / wal.name)
    rec.close()
    for f in (snapshot / path.name, snapshot / wal.name):
        os.chown(f, 0, gid)
        f.chmod(FILE_MODE)
    os.chown(snapshot, 0, gid)
    snapshot.chmod(STATE_DIR_MODE)
    assert (snapshot / wal.name).stat().st_size > 0
    out = _read_as(member, gid, snapshot / path.name, "list")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    err = out.stderr
    assert str(snapshot / wal.name) in err and str(snapshot / f"{path.name}-shm") in err
    assert "Start the daemon again" in err and "sudo -u rtmd" in err


@needs_root
def test_an_outsider_is_told_which_group_to_join(operator: tuple[int, int, int], state_dir: Path) -> None:
    _, gid, outsider = operator
    rec, path = _new_db(state_dir, gid)
    rec.close()
    out = _read_as(outsider, pwd.getpwuid(outsider).pw_gid, path, "list")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"permission denied on {path}: add your user to the {grp.getgrgid(gid).gr_name} group" in out.stderr


def test_a_reader_shares_the_wal_of_a_running_writer_and_names_a_bad_file(tmp_path: Path) -> None:
    # what any reader sees (root or not): the WAL of an open writer is shared ("read-only", not the
    # immutable fallback, which would miss the records still in the WAL); missing and junk files named
    rec = RunRecorder(tmp_path / "r.sqlite")
    rec.start_run(controller="pid", sensor_ids=SENSORS, heater_ids=HEATERS, rated_w=[1.0, 1.0], Ts_s=200.0)
    rec.record_cycle(CycleRecord(cycle=0, t_s=0.0, mode="auto", segment_index=0, segment_name="ramp",
                                 reference_c=30.0, readings_c=[29.0, 29.5], status=[0, 0], estimates_c=None,
                                 duties=[0.5, 0.25], solver_status="solved", solve_time_s=0.001, cycle_time_s=0.01))
    assert Path(f"{tmp_path / 'r.sqlite'}-wal").stat().st_size > 0
    r = RecordsReader(tmp_path / "r.sqlite")
    assert r.access == "read-only" and r.run(-1).status == "running" and len(r.cycles(r.run(-1).id)["t_s"]) == 1
    r.close()
    rec.close()
    with pytest.raises(FileNotFoundError, match="no records database"):
        RecordsReader(tmp_path / "missing.sqlite")
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all" * 100)
    with pytest.raises(RecordsReadError, match="junk.sqlite"):
        RecordsReader(tmp_path / "junk.sqlite")


@needs_root
def test_a_group_member_reads_what_a_killed_daemon_left_in_its_wal(operator: tuple[int, int, int],
                                                                   state_dir: Path) -> None:
    member, gid, _ = operator
    path = state_dir / "rtmd-records.sqlite"
    path.touch(mode=FILE_MODE)
    os.chown(path, 0, gid)
    # the daemon's side in its own process, killed (os._exit) with its connection open: -wal and
    # -shm stay behind, 0640 and the group's like the database
    writer = textwrap.dedent(f"""
        import os
        os.umask(0o027)
        from rtmd.daemon.records import CycleRecord, RunRecorder
        rec = RunRecorder({str(path)!r})
        rec.start_run(controller="pid", sensor_ids=["T1"], heater_ids=["U1"], rated_w=[500.0], Ts_s=200.0)
        for k in range(4):
            rec.record_cycle(CycleRecord(cycle=k, t_s=200.0 * k, mode="auto", segment_index=0, segment_name="ramp",
                                         reference_c=30.0, readings_c=[29.0], status=[0], estimates_c=None,
                                         duties=[0.5], solver_status="solved", solve_time_s=0.001,
                                         cycle_time_s=0.01))
        os._exit(0)
    """)
    subprocess.run([sys.executable, "-c", writer], check=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
                   timeout=60)
    wal, shm = Path(f"{path}-wal"), Path(f"{path}-shm")
    assert wal.stat().st_size > 0 and shm.exists()
    assert wal.stat().st_gid == gid and shm.stat().st_gid == gid
    out = _read_as(member, gid, path, "summary", "-1", "--json")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    assert s["status"] == "running" and s["cycles"] == 4 and "killed" in s["reason"]
