"""Security properties of the daemon's local interfaces (docs/security.md).

* The operator socket is the access control: mode 0660 from the moment it exists (even under
  umask 0, even if the chmod after bind were lost), modes that open it to every user refused,
  a world-writable folder refused, and a user outside its owner and group cannot connect.
* The metrics exporter and the simulated station's Modbus server listen on loopback by default.
* ``rtmd run`` refuses to run as root unless told to (``--allow-root`` or ``service.allow_root``).
* No secrets in the repository: the config has no credential keys, no private keys are tracked.
"""
from __future__ import annotations

import asyncio
import errno
import os
import re
import socket
import stat
import subprocess
import sys
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from rtmd.commands.run import check_not_root
from rtmd.daemon import control_socket
from rtmd.daemon.config import ConfigError, DaemonConfig, parse_config
from rtmd.daemon.control_socket import ControlServer, check_socket_mode
from rtmd.daemon.metrics import DaemonMetrics

REPO = Path(__file__).resolve().parents[2]
#: An unprivileged uid/gid that owns nothing here ("nobody" on Debian-like systems).
NOBODY = 65534
#: Wall seconds a subprocess of these tests may take.
SUBPROCESS_TIMEOUT_S = 60


async def _echo(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
    return {"cmd": cmd}


def _start_and_stat(path: Path, mode: int = 0o660) -> int:
    async def main() -> int:
        server = ControlServer(path, _echo, mode=mode)
        await server.start()
        try:
            return stat.S_IMODE(os.stat(path).st_mode)
        finally:
            await server.stop()
    return asyncio.run(main())


def test_socket_is_private_from_its_creation_even_under_umask_0(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    old = os.umask(0)
    try:
        # without the chmod after bind the file still has the mode: it was never wider
        monkeypatch.setattr(control_socket.os, "chmod", lambda *a, **k: None)
        assert _start_and_stat(tmp_path / "rtmd.sock") == 0o660
        assert _start_and_stat(tmp_path / "rtmd.sock", 0o600) == 0o600
    finally:
        os.umask(old)


@pytest.mark.parametrize("mode", [0o666, 0o662, 0o664, 0o661, 0o777])
def test_modes_open_to_every_user_are_refused(mode: int, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="every local user"):
        check_socket_mode(mode)
    with pytest.raises(ValueError, match="every local user"):
        ControlServer(tmp_path / "s.sock", _echo, mode=mode)
    with pytest.raises(ConfigError, match=rf"operator\.socket_mode: 0?{mode:o} lets every local user"):
        parse_config({"operator": {"socket_mode": f"0{mode:o}"}})


def test_default_socket_mode_is_0660() -> None:
    assert DaemonConfig().operator.mode == 0o660 == control_socket.DEFAULT_SOCKET_MODE


@pytest.mark.parametrize("folder_mode", [0o777, 0o1777, 0o757])
def test_a_world_writable_socket_folder_is_refused(tmp_path: Path, folder_mode: int) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    folder.chmod(folder_mode)
    with pytest.raises(PermissionError, match="writable by every user"):
        _start_and_stat(folder / "rtmd.sock")
    assert not (folder / "rtmd.sock").exists()


def test_a_created_socket_folder_is_not_open_to_others(tmp_path: Path) -> None:
    _start_and_stat(tmp_path / "a" / "b" / "rtmd.sock")
    assert stat.S_IMODE((tmp_path / "a" / "b").stat().st_mode) & 0o007 == 0


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to connect as another user")
def test_a_user_outside_owner_and_group_cannot_connect(tmp_path: Path) -> None:
    """A child process as nobody:nogroup is refused by the kernel (EACCES); the owner connects."""
    tmp_path.chmod(0o755)  # nobody may reach the folder: only the socket's own mode stops it
    path = tmp_path / "rtmd.sock"

    def connect_as(uid: int | None) -> int:
        pid = os.fork()
        if pid == 0:  # child: drop to uid, try to connect, report errno as exit status
            code = 0
            try:
                if uid is not None:
                    os.setgroups([])
                    os.setgid(uid)
                    os.setuid(uid)
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.connect(str(path))
                s.close()
            except OSError as err:
                code = err.errno or 1
            os._exit(code)
        return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])

    async def main() -> tuple[int, int]:
        server = ControlServer(path, _echo)
        await server.start()
        try:
            loop = asyncio.get_running_loop()
            return (await loop.run_in_executor(None, connect_as, NOBODY),
                    await loop.run_in_executor(None, connect_as, None))
        finally:
            await server.stop()

    other, owner = asyncio.run(main())
    assert other == errno.EACCES
    assert owner == 0


def test_metrics_listen_on_loopback_by_default() -> None:
    cfg = DaemonConfig()
    assert cfg.metrics.address == "127.0.0.1"
    example = parse_config(__import__("tomllib").loads(
        resources.files("rtmd.data").joinpath("config/example.toml").read_text()))
    assert example.metrics.address == "127.0.0.1"
    m = DaemonMetrics(sensor_ids=["T1"], sensor_roles=["control"], heater_ids=["U1"])
    port = m.serve(cfg.metrics.address, 0)
    try:
        assert m._server.server_address[0] == "127.0.0.1"
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
    finally:
        m.stop()


def test_the_simulated_station_listens_on_loopback_by_default() -> None:
    import inspect

    from rtmd.drivers.modbus_server import StationModbusServer

    assert inspect.signature(StationModbusServer).parameters["host"].default == "127.0.0.1"


def test_root_is_refused_unless_allowed() -> None:
    with pytest.raises(PermissionError, match="refusing to run the daemon as root.*--allow-root"):
        check_not_root(0, allowed=False)
    check_not_root(0, allowed=True)
    check_not_root(1000, allowed=False)
    assert DaemonConfig().service.allow_root is False
    assert parse_config({"service": {"allow_root": True}}).service.allow_root is True


@pytest.mark.skipif(os.geteuid() != 0, reason="the refusal only happens as root")
def test_rtmd_run_as_root_exits_with_the_reason_before_touching_anything(tmp_path: Path) -> None:
    config = REPO / "rtmd" / "data" / "config" / "example.toml"
    env = {**os.environ, "RTMD_SERVICE__STATE_DIRECTORY": str(tmp_path)}
    env.pop("RTMD_SERVICE__ALLOW_ROOT", None)
    proc = subprocess.run([sys.executable, "-m", "rtmd.cli", "run", "--config", str(config)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S)
    assert proc.returncode == 2, proc.stderr
    assert "refusing to run the daemon as root" in proc.stderr
    assert list(tmp_path.iterdir()) == []   # no socket, no records, no checkpoint


#: Credential-looking keys a config schema must not have.
SECRET_KEYS = re.compile(r"pass(word)?|secret|token|api_?key|credential", re.I)
#: Things that must never be committed.
SECRET_TEXT = re.compile(r"-----BEGIN [A-Z ]*PRIVATE KEY-----|AKIA[0-9A-Z]{16}|ghp_[A-Za-z0-9]{36}")


def test_no_secrets() -> None:
    def keys(model: Any, prefix: str = "") -> list[str]:
        out = []
        for name, field in model.model_fields.items():
            out.append(prefix + name)
            ann = field.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                out += keys(ann, f"{prefix}{name}.")
        return out

    assert not [k for k in keys(DaemonConfig) if SECRET_KEYS.search(k)]
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    found = []
    for f in files:
        p = REPO / f
        if p.is_file() and p.stat().st_size < 2_000_000:
            if SECRET_TEXT.search(p.read_bytes().decode("latin-1")):
                found.append(f)
    assert not found, found


# ---------------------------------------------------------------- bounded operator connections
#: Operator connection cap of the flood test (the default of ``operator.max_connections``).
FLOOD_CAP = 16
#: Connections opened beyond the cap.
FLOOD_EXTRA = 10
#: Idle timeout of the flood test, wall s (longer than Ts in wall time: the flood spans a control cycle).
FLOOD_IDLE_WALL_S = 3.0
#: Plant seconds per wall second of the flood test (Ts = 200 s is 2 s of wall time).
FLOOD_TIME_SCALE = 100.0
#: Wall time a client or the test waits for a state, s (a bound, not a measurement).
FLOOD_WAIT_WALL_S = 30.0


def _read_until_closed(s: socket.socket) -> bytes:
    buf = b""
    while chunk := s.recv(65536):
        buf += chunk
    return buf


def test_a_flood_of_idle_operator_connections_is_bounded_and_the_control_loop_runs_on(tmp_path: Path) -> None:
    """cap + 10 idle connections: the 10 extra are refused at once with one line, the idle ones closed
    after the idle timeout, a fresh command then works, and the control cycles and checkpoint writes
    went on all along (issue 14, item 8: 140 idle connections used to exhaust the descriptors and
    fail the next checkpoint write, tripping a running cure)."""
    from rtmd.daemon.checkpoint import read_checkpoint
    from rtmd.daemon.control_socket import send_command
    from rtmd.daemon.service import Daemon, build_components
    from tests.daemon.conftest import timed_daemon_bench

    cfg, model, station = timed_daemon_bench(
        tmp_path, watchdog_s=100.0, time_scale=FLOOD_TIME_SCALE,
        operator={"max_connections": FLOOD_CAP, "idle_timeout_wall_s": FLOOD_IDLE_WALL_S})
    components = build_components(DaemonConfig())
    path = cfg.operator.socket_path

    def connect() -> socket.socket:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(FLOOD_WAIT_WALL_S)
        s.connect(str(path))
        return s

    async def main() -> dict[str, Any]:
        daemon = Daemon(cfg, time_scale=FLOOD_TIME_SCALE, station=station, components=components)
        task = asyncio.create_task(daemon.run())
        aio = asyncio.get_running_loop()
        deadline = aio.time() + FLOOD_WAIT_WALL_S
        while not (daemon.server is not None and daemon.loop.mode == "auto" and cfg.checkpoint.path.exists()):
            assert not task.done() and aio.time() < deadline, "the daemon did not start its recipe"
            await asyncio.sleep(0.02)
        cycles0, cp0 = daemon.loop.cycle_no, read_checkpoint(cfg.checkpoint.path)
        idle = [await aio.run_in_executor(None, connect) for _ in range(FLOOD_CAP)]
        while daemon.server.connections < FLOOD_CAP:
            assert aio.time() < deadline, "the idle connections were not all accepted"
            await asyncio.sleep(0.01)

        def extra() -> list[bytes]:
            out = []
            for _ in range(FLOOD_EXTRA):
                with connect() as s:
                    out.append(_read_until_closed(s))
            return out

        refused = await aio.run_in_executor(None, extra)
        closed = await aio.run_in_executor(None, lambda: [_read_until_closed(s) for s in idle])
        for s in idle:
            s.close()
        fresh = await aio.run_in_executor(None, lambda: send_command(path, "status"))
        cycles1, cp1 = daemon.loop.cycle_no, read_checkpoint(cfg.checkpoint.path)
        open_after = daemon.server.connections
        daemon.request_stop("test over")
        rc = await asyncio.wait_for(task, FLOOD_WAIT_WALL_S)
        return dict(refused=refused, closed=closed, fresh=fresh, cycles=(cycles0, cycles1), cps=(cp0, cp1),
                    open_after=open_after, rc=rc)

    r = asyncio.run(main())
    assert len(r["refused"]) == FLOOD_EXTRA
    for answer in r["refused"]:  # one line each, then closed by the daemon
        assert answer.count(b"\n") == 1 and b'"ok": false' in answer
        assert f"operator.max_connections = {FLOOD_CAP}".encode() in answer
    for answer in r["closed"]:
        assert answer.count(b"\n") == 1 and b"operator.idle_timeout_wall_s" in answer
    assert r["fresh"]["mode"] == "auto" and not r["fresh"]["alarms"], r["fresh"]
    # the loop was never starved: cycles and checkpoints went on through the flood (> 1 Ts of wall time)
    assert r["cycles"][1] > r["cycles"][0] and r["cps"][1].cycle > r["cps"][0].cycle
    assert r["open_after"] <= 1 and r["rc"] == 0
