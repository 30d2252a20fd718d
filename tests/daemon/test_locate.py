"""How ``rtmd ctl`` and ``rtmd records`` find the daemon (issue 18, item 2): rtmd.daemon.locate."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from rtmd.daemon.locate import NoDaemonConfig, find_daemon, unit_environment

ROOT = Path(__file__).resolve().parents[2]
#: A config whose own paths are not the unit's (the unit's Environment= lines win, as under systemd).
OWN_PATHS = """
[service]
state_directory = "/srv/elsewhere"
[operator]
socket_path = "own.sock"
[records]
path = "own.sqlite"
[metrics]
enabled = false
"""


def _unit_env(unit: str, instance: str) -> dict[str, str]:
    text = (ROOT / "systemd" / unit).read_text()
    env = {}
    for m in re.finditer(r"^Environment=(RTMD_\w+)=(\S+)$", text, re.M):
        env[m.group(1)] = m.group(2).replace("%i", instance)
    return env


def test_the_unit_overrides_are_those_of_the_unit_files() -> None:
    assert unit_environment("rtmd") == _unit_env("rtmd.service", "")
    assert unit_environment("mold1") == _unit_env("rtmd@.service", "mold1")
    assert unit_environment("mold1")["RTMD_OPERATOR__SOCKET_PATH"] == "/run/rtmd/mold1/rtmd.sock"


def test_installed_single_mold_config_gives_the_units_paths(tmp_path: Path) -> None:
    (tmp_path / "rtmd.toml").write_text(OWN_PATHS)
    found = find_daemon(env={}, config_dir=tmp_path)
    assert found.socket == Path("/run/rtmd/rtmd.sock")
    assert found.records == Path("/var/lib/rtmd/own.sqlite")   # the file's name, in the unit's state folder
    assert found.config == tmp_path / "rtmd.toml" and "installed config" in found.source


def test_mold_name_gives_the_template_instances_paths(tmp_path: Path) -> None:
    (tmp_path / "mold1.toml").write_text(OWN_PATHS)
    found = find_daemon(mold="mold1", env={}, config_dir=tmp_path)
    assert found.socket == Path("/run/rtmd/mold1/rtmd.sock")
    assert found.records == Path("/var/lib/rtmd/mold1/own.sqlite")
    with pytest.raises(NoDaemonConfig, match=r"--mold mold2: no config .*mold2.toml.*--instance mold2"):
        find_daemon(mold="mold2", env={}, config_dir=tmp_path)
    with pytest.raises(ValueError, match="instance name"):
        find_daemon(mold="../etc/passwd", env={}, config_dir=tmp_path)


def test_rtmd_config_and_config_outside_the_installed_folder_are_read_as_they_are(tmp_path: Path) -> None:
    etc = tmp_path / "etc"
    etc.mkdir()
    (etc / "rtmd.toml").write_text(OWN_PATHS)     # an installed config exists, but RTMD_CONFIG wins
    bench = tmp_path / "bench.toml"
    bench.write_text(OWN_PATHS)
    found = find_daemon(env={"RTMD_CONFIG": str(bench)}, config_dir=etc)
    assert found.socket == Path("/srv/elsewhere/own.sock") and found.records == Path("/srv/elsewhere/own.sqlite")
    assert found.source == f"RTMD_CONFIG={bench}"
    # --config wins over RTMD_CONFIG; the operator's RTMD_* overrides apply as for the daemon
    found = find_daemon(config=bench, env={"RTMD_CONFIG": "/nonexistent.toml",
                                           "RTMD_OPERATOR__SOCKET_PATH": "/tmp/x.sock"}, config_dir=etc)
    assert found.socket == Path("/tmp/x.sock")


def test_explicit_paths_win_and_nothing_given_says_what_to_pass(tmp_path: Path) -> None:
    (tmp_path / "rtmd.toml").write_text("not toml at all [[[")   # not even read
    found = find_daemon(socket=Path("/tmp/s.sock"), env={"RTMD_CONFIG": "/nonexistent.toml"}, config_dir=tmp_path)
    assert found.socket == Path("/tmp/s.sock") and found.records is None and found.source == "--socket"
    (tmp_path / "mold1.toml").write_text(OWN_PATHS)   # with --mold, the other path comes from its config
    found = find_daemon(socket=Path("/tmp/s.sock"), mold="mold1", env={}, config_dir=tmp_path)
    assert found.socket == Path("/tmp/s.sock") and found.records == Path("/var/lib/rtmd/mold1/own.sqlite")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert find_daemon(db=Path("r.sqlite"), env={}, config_dir=empty).records == Path("r.sqlite")
    with pytest.raises(NoDaemonConfig, match="pass --config FILE, --mold NAME .* RTMD_CONFIG.*rtmd.toml"):
        find_daemon(env={}, config_dir=empty)
    with pytest.raises(ValueError, match="not both"):
        find_daemon(config=tmp_path / "rtmd.toml", mold="m", env={}, config_dir=tmp_path)


def test_an_unreadable_or_invalid_config_is_named(tmp_path: Path) -> None:
    from rtmd.daemon.config import ConfigError

    (tmp_path / "rtmd.toml").write_text("[operator]\nsocket_mode = '0666'\n")
    with pytest.raises(ConfigError, match="operator.socket_mode"):
        find_daemon(env={}, config_dir=tmp_path)
    with pytest.raises(ConfigError, match="cannot read configuration .*missing.toml"):
        find_daemon(config=tmp_path / "missing.toml", env={}, config_dir=tmp_path)
