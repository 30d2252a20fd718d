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
    with pytest.raises(ConfigError, match=r"operator\.socket_mode: 0?%o lets every local user" % mode):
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
        assert m._server.server_address[0] == "127.0.0.1"  # noqa: SLF001 (the bound socket)
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
    finally:
        m.stop()


def test_the_simulated_station_listens_on_loopback_by_default() -> None:
    import inspect

    from drivers.modbus_server import StationModbusServer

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
