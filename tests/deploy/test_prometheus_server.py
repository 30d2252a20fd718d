"""Slow: a real Prometheus on loopback scrapes ``rtmd run`` on the bench config; queries through its HTTP API."""
from __future__ import annotations

import json
import socket
import subprocess
import time
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.deploy.conftest import ROOT, RunningDaemon, require_tool, start_daemon
from tests.deploy.test_dashboard import DASHBOARD, concrete, targets

pytestmark = pytest.mark.slow

#: Scrape and rule evaluation interval of the test Prometheus, s.
SCRAPE_S = 1
#: Wall seconds Prometheus may take to become ready and to have scraped.
PROM_TIMEOUT_S = 60.0
RULES = ROOT / "deploy" / "prometheus" / "rtmd-alerts.yml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Prometheus:
    """A prometheus process on 127.0.0.1 with its own TSDB in a temporary folder."""

    def __init__(self, binary: str, workdir: Path, target_port: int) -> None:
        self.port = free_port()
        cfg = workdir / "prometheus.yml"
        # the bench's scrape config (deploy/bench/prometheus.yml) with this daemon's port and absolute rules
        text = (ROOT / "deploy/bench/prometheus.yml").read_text()
        text = text.replace("127.0.0.1:9810", f"127.0.0.1:{target_port}")
        text = text.replace("../prometheus/rtmd-alerts.yml", str(RULES))
        cfg.write_text(text)
        self.log = (workdir / "prometheus.log").open("w")
        self.proc = subprocess.Popen(
            [binary, f"--config.file={cfg}", f"--storage.tsdb.path={workdir / 'tsdb'}",
             f"--web.listen-address=127.0.0.1:{self.port}", "--log.level=warn"],
            stdout=self.log, stderr=subprocess.STDOUT)

    def get(self, path: str, **params: str) -> Any:
        url = f"http://127.0.0.1:{self.port}{path}"
        if params:
            url += "?" + urllib.parse.urlencode(params)
        with urllib.request.urlopen(url, timeout=10) as r:
            return json.loads(r.read().decode()) if path.startswith("/api/") else r.read().decode()

    def query(self, expr: str) -> list[dict[str, Any]]:
        """An instant query; the result vector (fails on an API error)."""
        body = self.get("/api/v1/query", query=expr)
        assert body["status"] == "success", body
        return body["data"]["result"]

    def wait_for(self, expr: str, timeout_s: float = PROM_TIMEOUT_S) -> list[dict[str, Any]]:
        """Poll an instant query until it returns a non-empty vector."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                res = self.query(expr)
            except OSError:
                res = []
            if res:
                return res
            assert self.proc.poll() is None, "prometheus exited"
            time.sleep(0.5)
        raise AssertionError(f"no result for {expr!r} within {timeout_s} s")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[RunningDaemon, Prometheus]]:
    binary = require_tool("prometheus")
    daemon = start_daemon(tmp_path_factory.mktemp("daemon"))
    prom = None
    try:
        prom = Prometheus(binary, tmp_path_factory.mktemp("prometheus"), daemon.port)
        deadline = time.monotonic() + PROM_TIMEOUT_S
        while True:
            try:
                prom.get("/-/ready")
                break
            except OSError:
                assert time.monotonic() < deadline and prom.proc.poll() is None, "prometheus did not become ready"
                time.sleep(0.3)
        yield daemon, prom
    finally:
        if prom is not None:
            prom.stop()
        daemon.stop()


def test_prometheus_scrapes_the_daemon(stack: tuple[RunningDaemon, Prometheus]) -> None:
    _, prom = stack
    up = prom.wait_for('up{job="rtmd"} == 1')
    assert up[0]["metric"]["mold"] == "bench"


def test_a_temperature_through_the_http_api(stack: tuple[RunningDaemon, Prometheus]) -> None:
    daemon, prom = stack
    res = prom.wait_for('rtmd_temperature_celsius{channel="T1", role="control"}')
    via_prom = float(res[0]["value"][1])
    direct = next(float(line.split()[1]) for line in daemon.scrape().splitlines()
                  if line.startswith('rtmd_temperature_celsius{channel="T1"'))
    # the same reading, at most a scrape interval apart (the mold moves far less than 1 C in that time)
    assert 0.0 < via_prom < 100.0 and abs(via_prom - direct) < 1.0


def test_the_cycle_counter_through_the_http_api(stack: tuple[RunningDaemon, Prometheus]) -> None:
    daemon, prom = stack
    first = float(prom.wait_for("rtmd_cycles_total >= 1")[0]["value"][1])
    # the next control cycle comes Ts / S = 10 s of wall time later; Prometheus sees the counter move
    later = float(prom.wait_for(f"rtmd_cycles_total > {first:g}", timeout_s=40.0)[0]["value"][1])
    assert later >= first + 1
    assert daemon.sample("rtmd_cycles_total") >= later


def test_every_dashboard_query_returns_data_per_instance_on_the_live_data(
        stack: tuple[RunningDaemon, Prometheus]) -> None:
    """Every query returns a series per daemon with a finite value, Ts-long windows included (issue 18)."""
    daemon, prom = stack
    first = float(prom.wait_for("rtmd_cycles_total >= 1")[0]["value"][1])
    # a solve inside the dashboard's shortest window, between two samples of it
    prom.wait_for(f"rtmd_cycles_total > {first:g}", timeout_s=40.0)
    prom.wait_for("increase(rtmd_solve_duration_seconds_count[10m]) > 0", timeout_s=40.0)
    dashboard = json.loads(DASHBOARD.read_text())
    bad = []
    for title, expr in targets(dashboard):
        res = prom.query(concrete(expr))
        if not res:
            bad.append((title, expr, "empty"))
            continue
        for r in res:
            value = float(r["value"][1])
            if r["metric"].get("instance") != f"127.0.0.1:{daemon.port}":
                bad.append((title, expr, f"no instance label: {r['metric']}"))
            elif value != value:  # NaN: a window without a sample to rate
                bad.append((title, expr, f"NaN for {r['metric']}"))
    assert not bad, bad


def test_the_daemons_safety_series_reach_prometheus_at_zero(stack: tuple[RunningDaemon, Prometheus]) -> None:
    _, prom = stack
    trips = prom.wait_for("rtmd_trip_active")
    assert trips and {float(r["value"][1]) for r in trips} == {0.0}
    assert {r["metric"]["code"] for r in trips} >= {"overtemp", "estop", "outputs_not_off"}
    warn = prom.wait_for('rtmd_alarm_active{code="deviation_warning"}')
    assert warn[0]["metric"]["severity"] == "warning"
    # the daemon's job label does not overwrite the target's: Prometheus keeps it as exported_job
    missed = prom.wait_for('rtmd_schedule_missed_deadlines_total{job="rtmd"}')
    assert {r["metric"]["exported_job"] for r in missed} == {"control_cycle", "supervision"}


def test_alert_rules_load_and_evaluate(stack: tuple[RunningDaemon, Prometheus]) -> None:
    _, prom = stack
    deadline = time.monotonic() + PROM_TIMEOUT_S
    while True:
        groups = prom.get("/api/v1/rules")["data"]["groups"]
        rules = [r for g in groups for r in g["rules"]]
        if rules and all(r.get("health") == "ok" for r in rules):
            break
        assert time.monotonic() < deadline, rules
        time.sleep(0.5)
    assert {r["name"] for r in rules} >= {"RtmdDown", "RtmdNoSuccessfulCycle", "RtmdBusErrorsRising",
                                          "RtmdTripLatched", "RtmdAlarmActive", "RtmdOutputsNotConfirmedOff"}
    firing = {a["labels"]["alertname"] for a in prom.get("/api/v1/alerts")["data"]["alerts"]
              if a["state"] == "firing"}
    # a healthy run: nothing critical fires
    assert not firing & {"RtmdDown", "RtmdNoSuccessfulCycle", "RtmdTripLatched", "RtmdOutputsNotConfirmedOff"}
