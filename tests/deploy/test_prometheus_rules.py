"""Prometheus assets: promtool checks the configs and rules and runs the rules' unit tests; rules name real metrics."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.deploy.conftest import ROOT, require_tool, scrape_names

PROM = ROOT / "deploy" / "prometheus"
RULES = PROM / "rtmd-alerts.yml"
RULE_TESTS = PROM / "rtmd-alerts.test.yml"
#: The alerts the issue asks for (name -> what it watches).
REQUIRED_ALERTS = {
    "RtmdDown": "daemon down",
    "RtmdNoSuccessfulCycle": "no successful cycle for 2 Ts",
    "RtmdInterlockActive": "any interlock active",
    "RtmdReferenceDeviation": "deviation from reference above band",
    "RtmdSensorMasked": "sensor masked",
    "RtmdSolverFallbacks": "solver fallbacks",
    "RtmdBusErrorsRising": "bus errors rising",
}


@pytest.fixture(scope="module")
def promtool() -> str:
    return require_tool("promtool")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=120)


def test_check_rules(promtool: str) -> None:
    r = run(promtool, "check", "rules", str(RULES))
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"SUCCESS: {len(REQUIRED_ALERTS)} rules found" in r.stdout


@pytest.mark.parametrize("config", ["deploy/prometheus/prometheus.yml", "deploy/bench/prometheus.yml"])
def test_check_config(promtool: str, config: str) -> None:
    r = run(promtool, "check", "config", str(ROOT / config))
    assert r.returncode == 0, r.stdout + r.stderr


def test_rule_unit_tests_pass(promtool: str) -> None:
    r = run(promtool, "test", "rules", str(RULE_TESTS))
    assert r.returncode == 0 and "SUCCESS" in r.stdout, r.stdout + r.stderr


def test_rule_unit_tests_catch_a_wrong_threshold(promtool: str, tmp_path: Path) -> None:
    # the unit tests are sharp: a band of 5 C instead of 3 C makes the deviation test fail
    (tmp_path / RULES.name).write_text(RULES.read_text().replace(") > 3\n", ") > 5\n"))
    (tmp_path / RULE_TESTS.name).write_text(RULE_TESTS.read_text())
    r = run(promtool, "test", "rules", str(tmp_path / RULE_TESTS.name))
    assert r.returncode != 0 and "RtmdReferenceDeviation" in r.stdout + r.stderr


def alert_cases() -> dict[str, list[bool]]:
    """alertname -> for each eval in the unit tests, whether it expects the alert to fire."""
    cases: dict[str, list[bool]] = {}
    name = None
    for line in RULE_TESTS.read_text().splitlines():
        m = re.match(r"\s*alertname:\s*(\w+)", line)
        if m:
            name = m.group(1)
            continue
        m = re.match(r"\s*exp_alerts:\s*(\[\])?\s*$", line)
        if m and name is not None:
            cases.setdefault(name, []).append(m.group(1) is None)
            name = None
    return cases


def test_every_alert_is_tested_firing_and_not_firing() -> None:
    rules = set(re.findall(r"^\s*- alert:\s*(\w+)", RULES.read_text(), flags=re.M))
    assert rules == set(REQUIRED_ALERTS)
    cases = alert_cases()
    for alert in REQUIRED_ALERTS:
        assert True in cases.get(alert, []), f"{alert}: no test where it fires"
        assert False in cases.get(alert, []), f"{alert}: no test where it stays silent"


def test_rules_name_metrics_the_daemon_exports(bench_scrape: str) -> None:
    exported = scrape_names(bench_scrape)
    used = set(re.findall(r"\brtmd_[a-z_]+\b", "\n".join(
        line for line in RULES.read_text().splitlines() if not line.lstrip().startswith("#"))))
    used -= {"rtmd_control_state"} if "rtmd_control_state" in exported else set()
    assert used and used <= exported, sorted(used - exported)
