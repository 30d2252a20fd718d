"""``rtmd ctl`` against a daemon's real operator socket (issue 18, item 2): a readable line for every
command, ``--json`` for scripts, a daemon that is not running told apart from a permission problem,
and the caller's uid (SO_PEERCRED) in the log and the run record of every command.
"""
from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import re
import shutil
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from structlog.testing import capture_logs

from rtmd.cli import main
from rtmd.daemon.control_socket import ControlServer
from rtmd.daemon.records import RecordsReader
from tests.accounts import needs_root_accounts, operator_accounts, run_as
from tests.daemon.conftest import make_config, make_loop


def ctl(*argv: str) -> tuple[int, str, str]:
    """``rtmd ctl ARGV`` in-process: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["ctl", *argv])
    return code, out.getvalue(), err.getvalue()


class ServerThread:
    """A ControlServer on its own event loop in a thread (the daemon's side)."""

    def __init__(self, path: Path, handler: Callable[[str, dict[str, Any]], Any]) -> None:
        self.loop = asyncio.new_event_loop()
        self.server = ControlServer(path, handler)
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.call(self.server.start())

    def call(self, coro: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout=30)

    def close(self) -> None:
        self.call(self.server.stop())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=30)
        self.loop.close()


def test_every_command_prints_a_readable_line_and_json_on_request(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)
    loop, drv, _ = make_loop(cfg, components)
    sock = tmp_path / "op.sock"
    srv = ServerThread(sock, lambda cmd, args: loop.command(cmd, args, drv.t_s))
    try:
        srv.call(drv.start())
        said: dict[str, tuple[int, str, str]] = {}
        with capture_logs() as logs:
            for argv in (["status"], ["start", "S1"], ["pause"], ["resume"], ["manual", "0.3"], ["auto"],
                         ["release"], ["abort"], ["reset"]):
                said[argv[0]] = ctl("--socket", str(sock), *argv)
            js = ctl("--socket", str(sock), "--json", "status")
            js_refused = ctl("--socket", str(sock), "--json", "auto")
        srv.call(loop.shutdown("test"))
    finally:
        srv.close()
    run = RecordsReader(cfg.records.path).run(-1)
    assert said["status"][0] == 0 and said["status"][1].startswith("mode idle  alive")
    code, out, _ = said["start"]
    assert code == 0 and re.fullmatch(rf"started run {run.id}: recipe S1 from \d+\.\d C\n", out), out
    assert said["pause"][1] == "paused: the recipe's reference and timers are frozen (rtmd ctl resume continues)\n"
    assert said["resume"][1] == "resumed: the recipe goes on from where it was paused\n"
    assert said["manual"][1].startswith("manual: every heater at 0.30")
    assert said["auto"][1].startswith("mode auto: the controller is in charge")
    # release without a hold: refused, exit 1, the daemon's reason on stderr, nothing on stdout
    code, out, err = said["release"]
    assert code == 1 and out == "" and err.startswith("rtmd ctl release: refused: ")
    assert said["abort"][1] == f"aborted run {run.id}: heaters off, run closed as aborted\n"
    assert said["reset"][1] == "reset: no latched alarm to clear; mode idle\n"
    for _, out, _ in said.values():
        assert "{" not in out and "null" not in out        # no raw JSON
    code, out, _ = js
    assert code == 0 and json.loads(out)["mode"] == "idle"
    code, out, _ = js_refused
    assert code == 1 and json.loads(out) == {"ok": False, "error": "not in manual mode (mode idle)"}
    # every command logged with the caller's uid (this process: SO_PEERCRED of the client)
    requests = [e for e in logs if e["event"] == "operator_request"]
    # 11 commands, and ctl manual's status first (the heaters of the daemon's mold)
    assert [e["cmd"] for e in requests].count("status") == 3
    assert len(requests) == 12 and all(e["caller_uid"] == os.getuid() and e["caller_pid"] == os.getpid()
                                       for e in requests)
    done = [e for e in logs if e["event"] == "operator_command"]
    assert [e["cmd"] for e in done] == ["start", "pause", "resume", "manual", "auto", "abort", "reset"]
    assert all(e["caller_uid"] == os.getuid() for e in done)
    refused = [e for e in logs if e["event"] == "operator_command_refused"]
    assert [e["cmd"] for e in refused] == ["release", "auto"] and all(e["caller_uid"] == os.getuid() for e in refused)
    # ...and in the run's record
    ops = [d for _, kind, d in RecordsReader(cfg.records.path).events(run.id) if kind == "operator"]
    # (abort closes the run before its event: the run's end is its "run_end" event)
    assert [d["cmd"] for d in ops] == ["start", "pause", "resume", "manual", "auto"]
    assert all(d["caller_uid"] == os.getuid() for d in ops)


def test_a_daemon_that_is_not_running_is_named_with_its_socket(tmp_path: Path) -> None:
    missing = tmp_path / "rtmd.sock"
    assert ctl("--socket", str(missing), "status") == (
        3, "", f"rtmd ctl status: cannot reach the daemon at {missing} (not running?)\n")
    # a stale socket file of a killed daemon: ECONNREFUSED, the same message
    stale = tmp_path / "stale.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(stale))
    s.close()
    assert ctl("--socket", str(stale), "pause") == (
        3, "", f"rtmd ctl pause: cannot reach the daemon at {stale} (not running?)\n")


def test_ctl_finds_the_socket_of_the_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = tmp_path / "bench.toml"
    cfg.write_text(f'[service]\nstate_directory = "{tmp_path}"\n[operator]\nsocket_path = "b.sock"\n'
                   "[metrics]\nenabled = false\n")
    srv = ServerThread(tmp_path / "b.sock", _paused_handler)
    try:
        with capture_logs():   # the server's log lines, not the client's output
            by_config = ctl("--config", str(cfg), "pause")
            monkeypatch.setenv("RTMD_CONFIG", str(cfg))
            by_env = ctl("pause")
    finally:
        srv.close()
    paused = "paused: the recipe's reference and timers are frozen (rtmd ctl resume continues)\n"
    assert by_config == (0, paused, "") and by_env == (0, paused, "")


async def _paused_handler(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
    if cmd != "pause":
        raise ValueError(f"only pause here, not {cmd}")
    return {"paused": True}


@pytest.fixture
def shared_dir() -> Iterator[Path]:
    """A folder every account may enter (pytest's tmp_path is root's only)."""
    d = Path(tempfile.mkdtemp(prefix="rtmd-ctl-", dir="/tmp"))
    d.chmod(0o755)
    yield d
    shutil.rmtree(d)


@needs_root_accounts
def test_a_group_member_commands_with_its_uid_logged_and_an_outsider_is_told_to_join(shared_dir: Path) -> None:
    with operator_accounts() as acc:
        sock = shared_dir / "rtmd.sock"
        srv = ServerThread(sock, _paused_handler)
        try:
            os.chown(sock, 0, acc.gid)                 # the service's user and group, mode 0660
            with capture_logs() as logs:
                member = run_as(acc.member_uid, acc.gid, ["ctl", "--socket", str(sock), "pause"])
            outsider = run_as(acc.outsider_uid, acc.outsider_gid, ["ctl", "--socket", str(sock), "pause"])
        finally:
            srv.close()
    assert member.returncode == 0, member.stderr
    assert member.stdout == "paused: the recipe's reference and timers are frozen (rtmd ctl resume continues)\n"
    req = [e for e in logs if e["event"] == "operator_request"]
    assert len(req) == 1 and req[0]["caller_uid"] == acc.member_uid and req[0]["caller_gid"] == acc.gid
    assert outsider.returncode == 3 and "Traceback" not in outsider.stderr
    assert outsider.stderr.startswith(f"rtmd ctl pause: permission denied on {sock}: add your user to the "
                                      f"{acc.group} group")
