"""Metrics: the names of the brief, Prometheus conventions, private registry, loopback exporter."""
from __future__ import annotations

import re
import urllib.request

import numpy as np
from prometheus_client import REGISTRY
from prometheus_client.parser import text_string_to_metric_families

from rtmd.daemon.metrics import DaemonMetrics

SENSORS = [f"T{i}" for i in range(1, 15)]
ROLES = ["control"] * 6 + ["auxiliary"] * 8
HEATERS = [f"U{i}" for i in range(1, 21)]
REQUIRED = {
    "rtmd_temperature_celsius", "rtmd_reference_celsius", "rtmd_virtual_node_celsius", "rtmd_heater_duty_ratio",
    "rtmd_heater_power_watts", "rtmd_solve_duration_seconds", "rtmd_cycle_duration_seconds", "rtmd_cycles_total",
    "rtmd_solver_fallbacks_total", "rtmd_bus_errors_total", "rtmd_interlock_active", "rtmd_alarms_active",
    "rtmd_sensor_masked", "rtmd_last_successful_cycle_timestamp_seconds", "rtmd_build_info",
}
# promtool's lint: base units, no _ms/_percent, counters end in _total
BAD_SUFFIX = re.compile(r"_(ms|milliseconds|percent|celcius|kwh|minutes|hours)(_|$)")


def _metrics() -> DaemonMetrics:
    return DaemonMetrics(sensor_ids=SENSORS, sensor_roles=ROLES, heater_ids=HEATERS, virtual_ids=SENSORS[6:])


def _samples(m: DaemonMetrics) -> dict[str, list]:
    out: dict[str, list] = {}
    for fam in text_string_to_metric_families(m.exposition().decode()):
        for s in fam.samples:
            out.setdefault(s.name, []).append(s)
    return out


def test_required_names_and_conventions() -> None:
    m = _metrics()
    m.cycles.inc()
    m.bus_errors.labels(kind="timeout").inc()
    m.solve.observe(0.003)
    m.interlock.labels(code="over_temperature").set(0)
    fams = list(text_string_to_metric_families(m.exposition().decode()))
    names = set(_samples(m)) | {f.name for f in fams}
    missing = {n for n in REQUIRED if n not in names}
    assert not missing, missing
    for fam in text_string_to_metric_families(m.exposition().decode()):
        assert not BAD_SUFFIX.search(fam.name), fam.name
        if fam.type == "counter":
            assert all(s.name.endswith(("_total", "_created")) for s in fam.samples), fam.name


def test_values_and_labels() -> None:
    m = _metrics()
    readings = np.arange(14, dtype=float) + 20.0
    readings[3] = np.nan
    masked = np.zeros(14, bool)
    masked[3] = True
    m.set_readings(readings, masked)
    m.set_duties(np.full(20, 0.5), np.full(20, 500.0))
    s = _samples(m)
    t1 = next(x for x in s["rtmd_temperature_celsius"] if x.labels == {"channel": "T1", "role": "control"})
    assert t1.value == 20.0
    t8 = next(x for x in s["rtmd_temperature_celsius"] if x.labels["channel"] == "T8")
    assert t8.labels["role"] == "auxiliary"
    assert next(x for x in s["rtmd_sensor_masked"] if x.labels["channel"] == "T4").value == 1
    assert s["rtmd_heater_power_watts"][0].value == 5000.0


def test_private_registry_and_loopback_exporter() -> None:
    m = _metrics()
    assert "rtmd_cycles_total" not in {s.name for f in REGISTRY.collect() for s in f.samples}
    port = m.serve("127.0.0.1", 0)
    try:
        body = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
        assert "rtmd_build_info" in body
    finally:
        m.stop()
