"""The Grafana dashboard and provisioning: valid, laid out, PromQL that parses, metrics the daemon exports."""
from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.deploy.conftest import ROOT, require_tool, scrape_names

GRAFANA = ROOT / "deploy" / "grafana"
DASHBOARD = GRAFANA / "rtmd-dashboard.json"
#: Grafana's dashboard grid is 24 columns wide.
GRID_COLUMNS = 24
#: Values given to Grafana's template variables when a query is checked outside Grafana.
TEMPLATE_VALUES = {"$__rate_interval": "1m", "$__range": "1h", "$__interval": "15s", "$instance": ".*"}
#: The views the issue asks for, each a panel title fragment.
REQUIRED_VIEWS = ("temperatures vs reference", "spread", "virtual nodes", "heater duties", "power",
                  "solve", "trips and alarms", "saturation", "missed deadlines", "outputs off", "watchdog", "waiting")
#: Metrics the dashboard must show (issue 18: saturation, deadlines, the station's safety read-backs).
REQUIRED_METRICS = ("rtmd_heaters_saturated_ratio", "rtmd_schedule_missed_deadlines_total",
                    "rtmd_outputs_off_confirmed", "rtmd_watchdog_rearm_failures_total", "rtmd_waiting_for_station",
                    "rtmd_trip_active", "rtmd_alarm_active")
#: PromQL aggregation operators (each must keep the instance label: several molds on one dashboard).
AGGREGATIONS = ("sum", "max", "min", "avg", "count", "stddev", "quantile", "topk", "bottomk")
#: PromQL duration units in seconds.
DURATION_S = {"ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, "w": 604800.0, "y": 31536000.0}
#: PromQL names that are functions or keywords, not metrics.
PROMQL_WORDS = {"by", "without", "on", "ignoring", "group_left", "group_right", "sum", "max", "min", "avg", "rate",
                "increase", "histogram_quantile", "time", "or", "and", "unless", "vector", "abs", "le", "offset",
                "count", "last_over_time"}


@pytest.fixture(scope="module")
def dashboard() -> dict[str, Any]:
    return json.loads(DASHBOARD.read_text())


def targets(dashboard: dict[str, Any]) -> list[tuple[str, str]]:
    """(panel title, expr) of every query."""
    return [(p["title"], t["expr"]) for p in dashboard["panels"] for t in p["targets"]]


def concrete(expr: str) -> str:
    """The query with Grafana's template variables replaced by values Prometheus accepts."""
    for k in sorted(TEMPLATE_VALUES, key=len, reverse=True):
        expr = expr.replace(k, TEMPLATE_VALUES[k])
    return expr


def metric_names(expr: str) -> set[str]:
    """Identifiers in a query outside label matchers and strings that are not PromQL words."""
    bare = re.sub(r"\{[^}]*\}", "", re.sub(r'"[^"]*"', "", expr))
    bare = re.sub(r"\[[^\]]*\]", "", bare)
    bare = re.sub(r"\b(by|without|on|ignoring)\s*\([^)]*\)", "", bare)
    return {w for w in re.findall(r"\b[a-zA-Z_:][a-zA-Z0-9_:]*\b", bare) if w not in PROMQL_WORDS}


def test_dashboard_structure(dashboard: dict[str, Any]) -> None:
    assert dashboard["uid"] and dashboard["title"] and isinstance(dashboard["schemaVersion"], int)
    ids = [p["id"] for p in dashboard["panels"]]
    assert len(ids) == len(set(ids))
    cells: set[tuple[int, int]] = set()
    for p in dashboard["panels"]:
        g = p["gridPos"]
        assert g["x"] >= 0 and g["w"] > 0 and g["x"] + g["w"] <= GRID_COLUMNS, p["title"]
        mine = {(x, y) for x in range(g["x"], g["x"] + g["w"]) for y in range(g["y"], g["y"] + g["h"])}
        assert not (mine & cells), f"panel {p['title']!r} overlaps another"
        cells |= mine
        assert p["datasource"] == {"type": "prometheus", "uid": "${datasource}"}
        refs = [t["refId"] for t in p["targets"]]
        assert refs and len(refs) == len(set(refs)) and all(t["expr"].strip() for t in p["targets"])
    variables = {v["name"] for v in dashboard["templating"]["list"]}
    used = set(re.findall(r"\$(\w+)", json.dumps(dashboard["panels"]))) - {"__rate_interval", "__range"}
    assert used <= variables, used - variables


def test_dashboard_shows_every_view_of_the_issue(dashboard: dict[str, Any]) -> None:
    titles = " | ".join(p["title"].lower() for p in dashboard["panels"])
    for view in REQUIRED_VIEWS:
        assert view in titles, view
    duties = next(p for p in dashboard["panels"] if "duties" in p["title"].lower())
    assert duties["type"] in ("status-history", "heatmap") or \
        duties["fieldConfig"]["defaults"].get("custom", {}).get("stacking", {}).get("mode") == "normal"


def test_every_query_parses_as_promql(dashboard: dict[str, Any], tmp_path: Path) -> None:
    # promtool parses each query as a recording rule (JSON is YAML); a syntax error names the rule
    promtool = require_tool("promtool")
    rules = {"groups": [{"name": "dashboard", "rules": [
        {"record": f"dashboard:query_{i}", "expr": concrete(e)} for i, (_, e) in enumerate(targets(dashboard))]}]}
    path = tmp_path / "dashboard-queries.json"
    path.write_text(json.dumps(rules))
    r = subprocess.run([promtool, "check", "rules", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_every_query_names_a_metric_the_daemon_exports(dashboard: dict[str, Any], bench_scrape: str) -> None:
    exported = scrape_names(bench_scrape) | {"up"}  # up: Prometheus' own per-target series
    for title, expr in targets(dashboard):
        names = metric_names(expr)
        assert names, f"{title}: no metric in {expr!r}"
        assert names <= exported, f"{title}: {sorted(names - exported)} not in the daemon's scrape"


def test_metric_name_extraction_finds_what_it_should() -> None:
    e = ('histogram_quantile(0.95, sum by (le) (rate(rtmd_solve_duration_seconds_bucket{instance=~"$instance"}'
         '[$__rate_interval]))) - on(instance) group_left rtmd_reference_celsius')
    assert metric_names(e) == {"rtmd_solve_duration_seconds_bucket", "rtmd_reference_celsius"}


def provisioning(name: str) -> str:
    return (GRAFANA / "provisioning" / name).read_text()


def test_provisioning_points_at_the_installed_dashboard_and_datasource(dashboard: dict[str, Any]) -> None:
    path = re.search(r"^\s*path:\s*(\S+)", provisioning("dashboards/rtmd.yaml"), flags=re.M).group(1)
    install = (ROOT / "deploy" / "install.sh").read_text()
    assert path == "/opt/rtmd/share/grafana" and '"$OPT/share/$f"' in install
    assert "grafana/rtmd-dashboard.json" in install
    uid = re.search(r"^\s*uid:\s*(\S+)", provisioning("datasources/rtmd.yaml"), flags=re.M).group(1)
    ds_var = next(v for v in dashboard["templating"]["list"] if v["name"] == "datasource")
    assert ds_var["current"]["value"] == uid
    url = re.search(r"^\s*url:\s*(\S+)", provisioning("datasources/rtmd.yaml"), flags=re.M).group(1)
    assert url.startswith("http://127.0.0.1:")


def duration_s(text: str) -> float:
    """A PromQL duration such as ``10m`` or ``1h30m`` in seconds."""
    parts = re.findall(r"(\d+)(ms|s|m|h|d|w|y)", text)
    assert parts and "".join(n + u for n, u in parts) == text, f"not a duration: {text!r}"
    return sum(int(n) * DURATION_S[u] for n, u in parts)


def test_every_range_spans_at_least_two_control_periods(dashboard: dict[str, Any]) -> None:
    """One solve per Ts: a rate/increase over less than 2 Ts is NaN most of the time (issue 18)."""
    from rtmd.daemon.config import load_config

    ts_s = load_config(ROOT / "rtmd" / "data" / "config" / "example.toml").model.Ts_s
    assert ts_s == 200.0
    ranges = [(title, r) for title, e in targets(dashboard) for r in re.findall(r"\[([^\]]+)\]", e)]
    assert ranges
    for title, r in ranges:
        assert r != "$__rate_interval" and r != "$__interval", f"{title}: [{r}] follows the scrape, not Ts"
        if r != "$__range":  # the dashboard's own range: hours
            assert duration_s(r) >= 2 * ts_s, f"{title}: [{r}] is shorter than 2 Ts = {2 * ts_s:g} s"
    assert duration_s("1h30m") == 5400.0 and duration_s("400s") == 400.0


def test_every_aggregation_keeps_the_instance(dashboard: dict[str, Any]) -> None:
    aggregation = re.compile(r"\b(" + "|".join(AGGREGATIONS) + r")\s*(?:by\s*\(([^)]*)\))?\s*\(")
    found = 0
    for title, expr in targets(dashboard):
        for m in aggregation.finditer(re.sub(r'"[^"]*"', '""', expr)):
            found += 1
            by = [lab.strip() for lab in (m.group(2) or "").split(",")]
            assert "instance" in by, f"{title}: {m.group(0)!r} mixes the molds (no by (instance))"
    assert found
    # the check itself: an unlabelled sum is caught
    assert not aggregation.search("sum(rate(x[10m]))").group(2)


def test_the_required_metrics_are_on_the_dashboard(dashboard: dict[str, Any]) -> None:
    used = set().union(*(metric_names(e) for _, e in targets(dashboard)))
    for name in REQUIRED_METRICS:
        assert name in used or any(u.startswith(name + "_") for u in used), name
