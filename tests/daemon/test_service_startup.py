"""Start-up failures and bad checkpoints (issue 14, item 7).

A checkpoint that is valid JSON of the wrong shape is reported (log, ``resume_reason``), set aside
as ``<name>.rejected-<UTC time>`` and the loop starts idle; the next start is not blocked by it.
Every start-up failure of ``rtmd run`` is one line on stderr naming the file or address and the
cause, with its exit status (``rtmd.daemon.exit_codes``).
"""
from __future__ import annotations

import asyncio
import json
import socket
from pathlib import Path

import numpy as np
import pytest

from rtmd.cli import main as cli_main
from rtmd.daemon.checkpoint import read_checkpoint
from rtmd.daemon.exit_codes import EXIT_CONFIG_ERROR, EXIT_LISTEN_FAILED, EXIT_RECORDS_UNWRITABLE
from rtmd.daemon.service import Daemon
from tests.daemon.conftest import make_config, make_loop, timed_daemon_bench

#: Valid checkpoint fields but for the one a case breaks.
_FIELDS = {"version": 1, "run_id": 1, "cycle": 0, "t_s": 100.0, "mode": "auto", "duties": [0.0] * 20}
#: Checkpoint contents of the wrong shape (issue 14: ``[]``, ``"hello"``, a string ``t_s``, missing keys).
BAD_CHECKPOINTS = {
    "array": ("[]", "not a JSON object"),
    "string": ('"hello"', "not a JSON object"),
    "string_t_s": (json.dumps({**_FIELDS, "t_s": "x"}), "t_s must be a finite number"),
    "missing_keys": ('{"version": 1, "mode": "auto"}', "missing key 'run_id'"),
}
#: Plant seconds per wall second of the in-process daemon runs.
TIME_SCALE = 100.0
#: Station watchdog of the in-process daemon runs, plant s (1 s of wall time).
WATCHDOG_S = 100.0
#: Wall time allowed for an in-process daemon to reach a state, s (a bound, not a measurement).
WAIT_WALL_S = 30.0


def _rejected(path: Path) -> list[Path]:
    return sorted(path.parent.glob(path.name + ".rejected-*"))


@pytest.mark.parametrize("case", sorted(BAD_CHECKPOINTS))
def test_a_checkpoint_of_the_wrong_shape_is_set_aside_and_the_loop_starts_idle(
        tmp_path: Path, components, case: str) -> None:
    content, why = BAD_CHECKPOINTS[case]
    cfg = make_config(tmp_path)
    cfg.checkpoint.path.write_text(content)

    async def start_twice() -> tuple[dict, str]:
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        await drv.run_until(drv.t_s + 200.0)
        st = loop.status(drv.t_s)
        await loop.shutdown("test")
        # the next start is not blocked: it finds the idle loop's own checkpoint
        loop2, drv2, _ = make_loop(cfg, components, model=model)
        await drv2.start()
        reason2 = loop2.resume_reason
        await loop2.shutdown("test")
        return st, reason2

    st, reason2 = asyncio.run(start_twice())
    assert st["mode"] == "idle" and st["alive"] and not st["alarms"]
    reason = st["resume_reason"]
    assert reason.startswith(f"checkpoint rejected: checkpoint {cfg.checkpoint.path}: ") and why in reason
    (moved,) = _rejected(cfg.checkpoint.path)
    assert f"set aside as {moved}" in reason and moved.read_text() == content
    assert "rejected" not in reason2 and "no active run" in reason2
    assert read_checkpoint(cfg.checkpoint.path).mode == "idle"


def test_the_daemon_starts_over_a_checkpoint_with_a_string_time(tmp_path: Path, components) -> None:
    """Daemon.run reads the checkpoint's time before the loop starts (it used to raise there)."""
    cfg, model, station = timed_daemon_bench(tmp_path, watchdog_s=WATCHDOG_S, time_scale=TIME_SCALE)
    content = BAD_CHECKPOINTS["string_t_s"][0]
    cfg.checkpoint.path.write_text(content)

    async def main() -> tuple[int, dict]:
        daemon = Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components)
        task = asyncio.create_task(daemon.run())
        deadline = asyncio.get_running_loop().time() + WAIT_WALL_S
        while not (daemon.loop.ready and daemon.loop.cycle_no >= 1):
            assert not task.done(), task.result()
            assert asyncio.get_running_loop().time() < deadline, "no control cycle in time"
            await asyncio.sleep(0.05)
        st = daemon.loop.status(daemon.plant_time())
        daemon.request_stop("test over")
        return await asyncio.wait_for(task, WAIT_WALL_S), st

    rc, st = asyncio.run(main())
    assert rc == 0
    assert st["mode"] == "auto" and st["recipe"] == "short" and not st["alarms"]  # autostart, not resumed
    assert "checkpoint rejected" in st["resume_reason"] and "t_s must be a finite number" in st["resume_reason"]
    (moved,) = _rejected(cfg.checkpoint.path)
    assert moved.read_text() == content
    assert not model.enabled and np.all(model.duty_counts == 0)  # stopped: heaters off


# ---------------------------------------------------------------- rtmd run: one line, an exit status
def _config(tmp_path: Path, **extra: str) -> Path:
    """A sim-station daemon config in ``tmp_path``; ``extra`` maps section -> TOML lines (metrics: replaced)."""
    sections = {"service": f'state_directory = "{tmp_path}"', "metrics": "enabled = false"}
    for k, v in extra.items():
        sections[k] = v if k == "metrics" else sections.get(k, "") + "\n" + v
    path = tmp_path / "rtmd.toml"
    path.write_text("\n".join(f"[{k}]\n{v}" for k, v in sections.items()) + "\n")
    return path


def _run(cfg: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    rc = cli_main(["run", "--config", str(cfg), "--allow-root"])  # the tests run as root in CI
    err = capsys.readouterr().err
    return rc, err.splitlines()


def test_rtmd_run_with_a_records_path_that_cannot_be_written_exits_3_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "plain-file"
    blocker.write_text("")
    rc, err = _run(_config(tmp_path, records=f'path = "{blocker / "records.sqlite"}"'), capsys)
    assert rc == EXIT_RECORDS_UNWRITABLE
    assert len(err) == 1 and err[0].startswith(f"rtmd run: records {blocker / 'records.sqlite'}: cannot open for "
                                               "writing: "), err


def test_rtmd_run_with_a_checkpoint_folder_that_cannot_be_written_exits_3_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "plain-file"
    blocker.write_text("")
    rc, err = _run(_config(tmp_path, checkpoint=f'path = "{blocker / "cp.json"}"'), capsys)
    assert rc == EXIT_RECORDS_UNWRITABLE
    assert len(err) == 1 and err[0].startswith(f"rtmd run: checkpoint {blocker / 'cp.json'}: cannot write: "), err


def test_rtmd_run_with_an_operator_socket_path_that_is_no_socket_exits_5_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    taken = tmp_path / "rtmd.sock"
    taken.write_text("a file, not a socket")
    rc, err = _run(_config(tmp_path, operator=f'socket_path = "{taken}"'), capsys)
    assert rc == EXIT_LISTEN_FAILED
    assert err == [f"rtmd run: operator socket path {taken} exists and is not a socket"]


def test_rtmd_run_with_a_metrics_port_in_use_exits_5_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rc, err = _run(_config(tmp_path, metrics=f"enabled = true\naddress = \"127.0.0.1\"\nport = {port}"), capsys)
    assert rc == EXIT_LISTEN_FAILED
    assert len(err) == 1 and err[0].startswith(f"rtmd run: metrics 127.0.0.1:{port}: cannot listen: "), err


def test_rtmd_run_with_a_config_error_exits_2_naming_the_key(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run(_config(tmp_path, operator="max_connections = 0"), capsys)
    assert rc == EXIT_CONFIG_ERROR
    assert any("operator.max_connections" in line for line in err), err


def test_rtmd_run_help_lists_every_exit_status(capsys: pytest.CaptureFixture[str]) -> None:
    from rtmd.daemon.exit_codes import EXIT_CODES
    with pytest.raises(SystemExit):
        cli_main(["run", "--help"])
    out = capsys.readouterr().out
    for code in EXIT_CODES:
        assert f"\n  {code}  " in out
