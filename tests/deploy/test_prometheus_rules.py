"""Prometheus assets: promtool checks the configs and rules and runs the rules' unit tests; rules name real metrics;
amtool checks the Alertmanager config and routes each severity the rules use to its receiver."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.deploy.conftest import ROOT, require_tool, scrape_names

PROM = ROOT / "deploy" / "prometheus"
RULES = PROM / "rtmd-alerts.yml"
RULE_TESTS = PROM / "rtmd-alerts.test.yml"
ALERTMANAGER = PROM / "alertmanager.yml"
#: Alerts that mean "heaters off, or not confirmed off, or no one in control": the only critical ones.
CRITICAL_ALERTS = {"RtmdDown", "RtmdNoSuccessfulCycle", "RtmdTripLatched", "RtmdOutputsNotConfirmedOff"}
#: The alerts the issue asks for (name -> what it watches).
REQUIRED_ALERTS = {
    "RtmdDown": "daemon down",
    "RtmdNoSuccessfulCycle": "no successful cycle for 2 Ts",
    "RtmdTripLatched": "a trip latched: heaters off",
    "RtmdOutputsNotConfirmedOff": "a trip whose heaters-off the station does not read back",
    "RtmdAlarmActive": "an alarm or warning of the safety layer (control goes on)",
    "RtmdWaitingForStation": "the station does not answer at start",
    "RtmdWatchdogRearmFailures": "station watchdog re-arms not read back",
    "RtmdMissedDeadlines": "missed deadlines of the periodic jobs",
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


def rule_severities() -> dict[str, str]:
    """alertname -> the severity label the rule sets (read from the YAML text)."""
    out: dict[str, str] = {}
    name = None
    for line in RULES.read_text().splitlines():
        m = re.match(r"\s*- alert:\s*(\w+)", line)
        if m:
            name = m.group(1)
        m = re.match(r"\s*severity:\s*(\w+)\s*$", line)
        if m and name is not None:
            out[name] = m.group(1)
            name = None
    return out


def test_only_heaters_off_or_nobody_in_control_is_critical() -> None:
    sev = rule_severities()
    assert set(sev) == set(REQUIRED_ALERTS)
    assert {a for a, s in sev.items() if s == "critical"} == CRITICAL_ALERTS
    assert {s for a, s in sev.items() if a not in CRITICAL_ALERTS} == {"warning"}


@pytest.fixture(scope="module")
def amtool() -> str:
    return require_tool("amtool")


def test_alertmanager_config_checks(amtool: str) -> None:
    r = run(amtool, "check-config", str(ALERTMANAGER))
    assert r.returncode == 0 and "SUCCESS" in r.stdout, r.stdout + r.stderr


def test_alertmanager_config_with_a_broken_route_is_refused(amtool: str, tmp_path: Path) -> None:
    # the check is sharp: a route to a receiver that is not defined fails it
    bad = tmp_path / "alertmanager.yml"
    bad.write_text(ALERTMANAGER.read_text().replace("receiver: rtmd-critical", "receiver: rtmd-pager"))
    r = run(amtool, "check-config", str(bad))
    assert r.returncode != 0 and "rtmd-pager" in r.stdout + r.stderr


def route(amtool: str, *labels: str) -> str:
    r = run(amtool, "config", "routes", "test", f"--config.file={ALERTMANAGER}", *labels)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout.strip()


@pytest.mark.parametrize("alert", sorted(REQUIRED_ALERTS))
def test_each_alert_routes_by_its_severity(amtool: str, alert: str) -> None:
    severity = rule_severities()[alert]
    assert route(amtool, f"alertname={alert}", f"severity={severity}", "instance=mold-pc:9810") == f"rtmd-{severity}"


def test_a_warning_of_the_safety_layer_does_not_page_as_critical(amtool: str) -> None:
    # RtmdAlarmActive keeps the alarm's own severity in alarm_severity; routing looks at severity only
    assert route(amtool, "alertname=RtmdAlarmActive", "severity=warning", "alarm_severity=alarm",
                 "code=sensor_open") == "rtmd-warning"
    assert route(amtool, "alertname=Unknown") == "rtmd-warning"  # no severity: the default route


def test_alertmanager_receivers_are_loopback_examples() -> None:
    text = ALERTMANAGER.read_text()
    urls = re.findall(r"url:\s*(\S+)", text)
    assert urls and all(u.startswith("http://127.0.0.1:") for u in urls), urls
    assert "EXAMPLE" in text  # documented as an example to replace, not a real address


def test_prometheus_sends_alerts_to_the_local_alertmanager() -> None:
    text = (PROM / "prometheus.yml").read_text()
    assert re.search(r"alertmanagers:\s*\n\s*- static_configs:\s*\n\s*- targets: \[\"127\.0\.0\.1:9093\"\]", text)
