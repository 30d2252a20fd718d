"""deploy/install.sh and uninstall.sh: dry run, refusals, and (slow) a real install into a temporary root."""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from rtmd.daemon.config import load_config
from tests.deploy.conftest import ROOT, require_tool

INSTALL = ROOT / "deploy" / "install.sh"
UNINSTALL = ROOT / "deploy" / "uninstall.sh"
#: What the source tree must hold for an install (copied so parallel edits cannot race the digest).
SOURCE_PARTS = ("pyproject.toml", "README.md", "rtmd", "drivers", "systemd", "deploy", "docs")
#: pip arguments of the test install: the package alone (its dependencies are the project's own).
TEST_PIP_ARGS = "--no-deps"


def sh(*args: str | Path, check: bool = True) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(["bash", *map(str, args)], capture_output=True, text=True, timeout=600)
    if check:
        assert r.returncode == 0, r.stdout + r.stderr
    return r


def tree(root: Path) -> dict[str, str]:
    """relative path -> content digest (or link target) of every file under ``root``."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = "-> " + os.readlink(p)
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() + f" {p.stat().st_mode & 0o7777:o}"
    return out


def test_dry_run_changes_nothing_and_names_every_step(tmp_path: Path) -> None:
    r = sh(INSTALL, "--prefix", tmp_path, "--dry-run", "--instance", "mold1", "--fieldbus-subnet", "192.168.10.0/24",
           "--serial-device", "/dev/ttyUSB0", "--can")
    assert list(tmp_path.iterdir()) == []
    out = r.stdout
    for want in (f"systemd-sysusers --root={tmp_path}", f"-m venv {tmp_path}/opt/rtmd/venv",
                 f"pip install --quiet --disable-pip-version-check --no-compile -c {ROOT}/deploy/constraints.txt",
                 f"{ROOT}/deploy/venv-finish.sh {tmp_path}/opt/rtmd/venv",
                 f"{tmp_path}/etc/rtmd/mold1.toml", f"{tmp_path}/etc/systemd/system/rtmd@.service",
                 "rtmd@mold1.service.d/fieldbus.conf", "rtmd@mold1.service.d/serial.conf",
                 "80-rtmd-can0.network", f"systemctl --root={tmp_path} enable rtmd@mold1.service",
                 "dry run: nothing was changed"):
        assert want in out, want


@pytest.mark.parametrize("args, message", [
    (["--instance", "../etc"], "--instance"),
    (["--metrics-port", "70000"], "--metrics-port"),
    (["--serial-device", "ttyUSB0"], "--serial-device"),
    (["--fieldbus-subnet", "192.168.10.7/24"], "--fieldbus-subnet"),
    (["--prefix", "relative/dir"], "--prefix"),
    (["--frobnicate"], "unknown option"),
])
def test_bad_options_are_refused_before_any_change(tmp_path: Path, args: list[str], message: str) -> None:
    r = sh(INSTALL, *(["--prefix", str(tmp_path)] if "--prefix" not in args else []), *args, check=False)
    assert r.returncode != 0 and message in r.stderr, r.stdout + r.stderr
    assert list(tmp_path.iterdir()) == []


def test_uninstall_dry_run_changes_nothing(tmp_path: Path) -> None:
    (tmp_path / "opt/rtmd").mkdir(parents=True)
    r = sh(UNINSTALL, "--prefix", tmp_path, "--dry-run", "--purge")
    assert "would run: rm -rf -- " + str(tmp_path / "opt/rtmd") in r.stdout
    assert (tmp_path / "opt/rtmd").is_dir()


# ---------------------------------------------------------------- a real install (slow: pip)
@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path, str, str]]:
    """(prefix, source, first output, second output) of two installs of a copy of the repository."""
    require_tool("systemd-sysusers")
    require_tool("systemctl")
    src = tmp_path_factory.mktemp("src")
    for part in SOURCE_PARTS:
        p = ROOT / part
        if p.is_dir():
            shutil.copytree(p, src / part, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        elif p.exists():
            shutil.copy(p, src / part)
    prefix = tmp_path_factory.mktemp("root")
    args = ("--prefix", prefix, "--src", src, "--pip-args", TEST_PIP_ARGS, "--fieldbus-subnet", "192.168.10.0/24",
            "--can", "--vcan")
    first = sh(INSTALL, *args).stdout
    second = sh(INSTALL, *args).stdout
    yield prefix, src, first, second


@pytest.mark.slow
def test_install_creates_user_venv_config_units(installed: tuple[Path, Path, str, str]) -> None:
    prefix, _, first, _ = installed
    passwd = (prefix / "etc/passwd").read_text()
    assert re.search(r"^rtmd:x:\d+:\d+:[^:]*:/var/lib/rtmd:/usr/sbin/nologin$", passwd, flags=re.M)
    assert (prefix / "etc/group").read_text().startswith("rtmd:")
    rtmd = prefix / "opt/rtmd/venv/bin/rtmd"
    assert os.access(rtmd, os.X_OK)
    assert rtmd.read_text().splitlines()[0] == f"#!{prefix}/opt/rtmd/venv/bin/python"
    assert (prefix / "etc/systemd/system/multi-user.target.wants/rtmd.service").is_symlink()
    assert (prefix / "etc/systemd/system/rtmd.service.d/fieldbus.conf").read_text().splitlines()[-1] == \
        "IPAddressAllow=192.168.10.0/24"
    for f in ("80-rtmd-can0.network", "80-rtmd-vcan0.netdev", "80-rtmd-vcan0.network"):
        assert (prefix / "etc/systemd/network" / f).is_file()
    assert (prefix / "opt/rtmd/share/grafana/rtmd-dashboard.json").is_file()
    assert (prefix / "opt/rtmd/share/prometheus/rtmd-alerts.yml").is_file()
    assert (prefix / "opt/rtmd/share/prometheus/alertmanager.yml").is_file()
    assert "wrote" in first


@pytest.mark.slow
def test_installed_config_is_valid_and_matches_the_unit(installed: tuple[Path, Path, str, str]) -> None:
    prefix, _, _, _ = installed
    path = prefix / "etc/rtmd/rtmd.toml"
    assert path.stat().st_mode & 0o777 == 0o640
    cfg = load_config(path, env={})
    unit = (prefix / "etc/systemd/system/rtmd.service").read_text()
    assert f"Environment=RTMD_SERVICE__STATE_DIRECTORY={cfg.service.state_directory}" in unit
    assert f"Environment=RTMD_OPERATOR__SOCKET_PATH={cfg.operator.socket_path}" in unit
    assert "--config /etc/rtmd/rtmd.toml" in unit and cfg.metrics.address == "127.0.0.1"


@pytest.mark.slow
def test_units_verify_against_the_installed_root(installed: tuple[Path, Path, str, str], tmp_path: Path) -> None:
    # systemd-analyze resolves ExecStart inside the root: the venv's rtmd must be where the unit says
    analyze = require_tool("systemd-analyze")
    prefix, _, _, _ = installed
    vendor = prefix / "usr/lib/systemd/system"
    if not vendor.exists():
        shutil.copytree("/usr/lib/systemd/system", vendor, symlinks=True)
    r = subprocess.run([analyze, "verify", f"--root={prefix}", "rtmd.service", "rtmd@mold1.service"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


@pytest.mark.slow
def test_second_install_changes_nothing(installed: tuple[Path, Path, str, str]) -> None:
    prefix, src, _, second = installed
    assert "nothing to do: rtmd is installed as asked" in second and "wrote" not in second
    before = tree(prefix)
    sh(INSTALL, "--prefix", prefix, "--src", src, "--pip-args", TEST_PIP_ARGS, "--fieldbus-subnet",
       "192.168.10.0/24", "--can", "--vcan")
    after = tree(prefix)
    assert {k: v for k, v in after.items() if "__pycache__" not in k} == \
        {k: v for k, v in before.items() if "__pycache__" not in k}


@pytest.mark.slow
def test_uninstall_keeps_config_and_records_unless_purged(installed: tuple[Path, Path, str, str],
                                                          tmp_path: Path) -> None:
    prefix, _, _, _ = installed
    copy = tmp_path / "root"
    shutil.copytree(prefix, copy, symlinks=True)
    (copy / "var/lib/rtmd").mkdir(parents=True)
    (copy / "var/lib/rtmd/rtmd-records.sqlite").write_bytes(b"records")
    sh(UNINSTALL, "--prefix", copy)
    assert not (copy / "opt/rtmd").exists() and not (copy / "etc/systemd/system/rtmd.service").exists()
    assert not (copy / "etc/systemd/system/multi-user.target.wants/rtmd.service").exists()
    assert not (copy / "etc/systemd/network/80-rtmd-can0.network").exists()
    assert (copy / "etc/rtmd/rtmd.toml").is_file() and (copy / "var/lib/rtmd/rtmd-records.sqlite").is_file()
    sh(UNINSTALL, "--prefix", copy, "--purge")
    assert not (copy / "etc/rtmd").exists() and not (copy / "var/lib/rtmd").exists()
    assert not re.search(r"^rtmd:", (copy / "etc/passwd").read_text(), flags=re.M)


def test_dry_run_with_opcua_installs_the_extra_and_makes_the_certificate(tmp_path: Path) -> None:
    out = sh(INSTALL, "--prefix", tmp_path, "--dry-run", "--opcua").stdout
    assert list(tmp_path.iterdir()) == []
    assert re.search(r"pip install .*\S+\[opcua\]$", out, re.M), out
    assert f"would run: {tmp_path}/opt/rtmd/venv/bin/rtmd opcua make-cert {tmp_path}/etc/rtmd/opcua" in out
    assert "make-cert" not in sh(INSTALL, "--prefix", tmp_path, "--dry-run").stdout  # off unless asked


def test_venv_finish_compiles_the_venvs_rtmd_not_a_checkout_in_the_current_folder(tmp_path: Path) -> None:
    # install.sh is run from a clone: the clone's rtmd/ (whose drivers are not under rtmd/) sits in the
    # current folder, which `python -c` puts first on sys.path; venv-finish.sh must import the venv's.
    # The venv here stands in for the daemon's: its python is this one (which has rtmd installed), its
    # site-packages an empty folder, and its pip a log, so the script changes nothing outside tmp_path.
    site, log = tmp_path / "site", tmp_path / "pip.log"
    site.mkdir()
    (tmp_path / "venv/bin").mkdir(parents=True)
    py = tmp_path / "venv/bin/python"
    py.write_text("#!/usr/bin/env bash\n"
                  f'if [[ "$1" == "-m" && "$2" == "pip" ]]; then echo "$*" >> {log}; exit 0; fi\n'
                  f'if [[ "$*" == *sysconfig* ]]; then echo {site}; exit 0; fi\n'
                  f'exec {sys.executable} "$@"\n')
    py.chmod(0o755)
    checkout = tmp_path / "checkout"
    (checkout / "rtmd").mkdir(parents=True)
    (checkout / "rtmd/__init__.py").write_text("raise ImportError('the checkout in the current folder was imported')\n")
    r = subprocess.run(["bash", str(ROOT / "deploy/venv-finish.sh"), str(tmp_path / "venv")], cwd=checkout,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert log.read_text().split() == ["-m", "pip", "uninstall", "--quiet", "--yes", "pip"]
