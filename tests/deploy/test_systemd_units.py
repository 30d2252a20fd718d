"""The systemd units: ``systemd-analyze verify`` and ``security --offline=yes``, and their contract with the daemon."""
from __future__ import annotations

import configparser
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

from rtmd.drivers.can import DEFAULT_BITRATE
from tests.deploy.conftest import ROOT, require_tool

SYSTEMD = ROOT / "systemd"
UNITS = ("rtmd.service", "rtmd@.service")
#: The exposure the issue asks for at most.
MAX_EXPOSURE = 1.5
#: Where the host keeps its vendor units (sysinit.target & co. that verify resolves).
HOST_UNITS = Path("/usr/lib/systemd/system")
EXAMPLE = ROOT / "rtmd" / "data" / "config" / "example.toml"


def unit_lines(name: str) -> list[tuple[str, str]]:
    """(key, value) of every setting of a unit, in order, repeated keys kept."""
    out = []
    for line in (SYSTEMD / name).read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", "[")) and "=" in line:
            k, _, v = line.partition("=")
            out.append((k, v))
    return out


def setting(name: str, key: str) -> list[str]:
    """Every value of ``key`` in unit ``name``."""
    return [v for k, v in unit_lines(name) if k == key]


def seconds(value: str) -> float:
    """A systemd time span with a single unit (``10s``, ``2min``) in s."""
    m = re.fullmatch(r"(\d+(?:\.\d+)?)(ms|s|min)?", value)
    assert m, f"unsupported time span {value!r}"
    return float(m.group(1)) * {"ms": 1e-3, "s": 1.0, "min": 60.0, None: 1.0}[m.group(2)]


def verify_root(tmp_path: Path, with_exec: bool) -> Path:
    """A root holding the host's vendor units, our units and (optionally) the ExecStart binary."""
    root = tmp_path / "root"
    shutil.copytree(HOST_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    for u in UNITS:
        dest = root / "etc/systemd/system" / u
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(SYSTEMD / u, dest)
    if with_exec:
        exe = root / setting("rtmd.service", "ExecStart")[0].split()[0].lstrip("/")
        exe.parent.mkdir(parents=True, exist_ok=True)
        exe.write_text("#!/bin/sh\nexit 0\n")
        exe.chmod(0o755)
    return root


@pytest.fixture(scope="module")
def analyze() -> str:
    if not HOST_UNITS.is_dir() and not Path("/lib/systemd/system").is_dir():
        pytest.skip("no vendor units on this host")
    return require_tool("systemd-analyze")


def test_verify_passes_on_both_units(analyze: str, tmp_path: Path) -> None:
    root = verify_root(tmp_path, with_exec=True)
    r = subprocess.run([analyze, "verify", f"--root={root}", "rtmd.service", "rtmd@mold1.service"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


def test_verify_catches_a_missing_executable(analyze: str, tmp_path: Path) -> None:
    # the check above is real: without the venv's rtmd, verify refuses the unit
    root = verify_root(tmp_path, with_exec=False)
    r = subprocess.run([analyze, "verify", f"--root={root}", "rtmd.service"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode != 0 and "/opt/rtmd/venv/bin/rtmd" in r.stderr


def exposure(analyze: str, unit_path: Path) -> float:
    r = subprocess.run([analyze, "security", "--offline=yes", "--no-pager", str(unit_path)],
                       capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    return float(m.group(1))


def test_security_exposure_at_most_1_5(analyze: str, tmp_path: Path) -> None:
    assert exposure(analyze, SYSTEMD / "rtmd.service") <= MAX_EXPOSURE
    inst = tmp_path / "rtmd@mold1.service"
    shutil.copy(SYSTEMD / "rtmd@.service", inst)
    assert exposure(analyze, inst) <= MAX_EXPOSURE


def test_security_scores_a_weakened_unit_worse(analyze: str, tmp_path: Path) -> None:
    # the figure responds to the hardening: without the capability and namespace lines it rises
    weak = tmp_path / "weak.service"
    text = (SYSTEMD / "rtmd.service").read_text()
    text = re.sub(r"^(CapabilityBoundingSet|PrivateUsers|RestrictNamespaces|SystemCallFilter)=.*$", "", text,
                  flags=re.M)
    weak.write_text(text)
    assert exposure(analyze, weak) > exposure(analyze, SYSTEMD / "rtmd.service") + 1.0


SANDBOX_KEYS_DIFFERING = {"Description", "ExecStart", "StateDirectory", "RuntimeDirectory", "WorkingDirectory",
                          "Environment"}


def test_template_has_the_same_hardening() -> None:
    main = [(k, v) for k, v in unit_lines("rtmd.service") if k not in SANDBOX_KEYS_DIFFERING]
    tmpl = [(k, v) for k, v in unit_lines("rtmd@.service") if k not in SANDBOX_KEYS_DIFFERING]
    assert main == tmpl


def test_the_service_contract_with_the_daemon() -> None:
    u = "rtmd.service"
    assert setting(u, "Type") == ["notify"] and setting(u, "NotifyAccess") == ["main"]
    assert setting(u, "Restart") == ["on-failure"] and setting(u, "StartLimitBurst")
    assert setting(u, "User") == ["rtmd"] and setting(u, "CapabilityBoundingSet") == [""]
    assert setting(u, "NoNewPrivileges") == ["yes"] and setting(u, "ProtectSystem") == ["strict"]
    assert set(setting(u, "RestrictAddressFamilies")[0].split()) == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_CAN"}
    assert setting(u, "IPAddressDeny") == ["any"] and setting(u, "IPAddressAllow") == ["localhost"]
    # the daemon kicks WATCHDOG=1 from its supervision tick, at most every half WatchdogSec: the
    # watchdog must outlast several supervision periods of the shipped config at real time
    cfg = tomllib.loads(EXAMPLE.read_text())
    sup_s = cfg["service"]["supervision_period_s"]
    wd = seconds(setting(u, "WatchdogSec")[0])
    assert wd >= 4 * sup_s
    # the station's own watchdog drops the heaters if the daemon hangs; systemd's restarts it after
    assert wd >= cfg["station"]["watchdog_timeout_s"]
    assert seconds(setting(u, "TimeoutStopSec")[0]) >= 2 * wd


def test_unit_paths_are_the_directories_systemd_creates() -> None:
    for unit, inst in (("rtmd.service", ""), ("rtmd@.service", "%i")):
        env = dict(e.split("=", 1) for v in setting(unit, "Environment") for e in v.split())
        state = "/var/lib/" + setting(unit, "StateDirectory")[0]
        run = "/run/" + setting(unit, "RuntimeDirectory")[0]
        assert env["RTMD_SERVICE__STATE_DIRECTORY"] == state == setting(unit, "WorkingDirectory")[0]
        assert Path(env["RTMD_OPERATOR__SOCKET_PATH"]).parent == Path(run)
        config = setting(unit, "ExecStart")[0].split("--config ")[1].split()[0]
        assert config == f"/etc/{setting(unit, 'ConfigurationDirectory')[0]}/{inst or 'rtmd'}.toml"


def networkd(name: str) -> configparser.ConfigParser:
    p = configparser.ConfigParser(strict=False)
    p.optionxform = str  # type: ignore[assignment,method-assign]
    p.read(SYSTEMD / name)
    return p


def test_can0_runs_at_the_station_bitrate() -> None:
    can0 = networkd("80-rtmd-can0.network")
    assert can0["Match"]["Name"] == "can0"
    rate = can0["CAN"]["BitRate"]
    assert int(rate.removesuffix("K")) * (1000 if rate.endswith("K") else 1) == DEFAULT_BITRATE


def test_vcan0_is_a_virtual_can_netdev_brought_up() -> None:
    assert dict(networkd("80-rtmd-vcan0.netdev")["NetDev"]) == {"Name": "vcan0", "Kind": "vcan"}
    assert networkd("80-rtmd-vcan0.network")["Match"]["Name"] == "vcan0"
    bench = tomllib.loads((ROOT / "deploy/bench/vcan.toml").read_text())
    assert bench["station"]["backend"] == "can" and bench["station"]["options"]["channel"] == "vcan0"


def test_stdout_goes_to_the_journal_with_the_priority_prefix_read() -> None:
    """The daemon's ``<N>`` line prefix (rtmd/daemon/structured_log.py) is journald's only when stdout is the
    journal stream (StandardOutput= default) and SyslogLevelPrefix= is on (its default)."""
    for u in UNITS:
        assert setting(u, "StandardOutput") in ([], ["journal"]), u
        assert setting(u, "SyslogLevelPrefix") in ([], ["yes"], ["true"]), u
