"""Metrics: the names of the brief, Prometheus conventions, private registry, loopback exporter."""
from __future__ import annotations

import re
import urllib.request

import numpy as np
from prometheus_client import REGISTRY
from prometheus_client.parser import text_string_to_metric_families

from rtmd.daemon.metrics import DaemonMetrics
from rtmd.safety.alarms import ALARM_SPECS, AlarmCode, Severity

SENSORS = [f"T{i}" for i in range(1, 15)]
ROLES = ["control"] * 6 + ["auxiliary"] * 8
HEATERS = [f"U{i}" for i in range(1, 21)]
REQUIRED = {
    "rtmd_temperature_celsius", "rtmd_reference_celsius", "rtmd_virtual_node_celsius", "rtmd_heater_duty_ratio",
    "rtmd_heater_power_watts", "rtmd_solve_duration_seconds", "rtmd_cycle_duration_seconds", "rtmd_cycles_total",
    "rtmd_solver_fallbacks_total", "rtmd_bus_errors_total", "rtmd_trip_active", "rtmd_alarm_active",
    "rtmd_alarms_active", "rtmd_sensor_masked", "rtmd_last_successful_cycle_timestamp_seconds", "rtmd_build_info",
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


def test_labelled_series_exist_at_zero_before_the_first_event_and_periods_are_exported(tmp_path, components) -> None:
    """Every interlock code and bus-error kind is scraped at 0 from the start, with Ts and the time scale."""
    import rtmd.drivers.station as station_mod
    from rtmd.daemon.service import BUS_ERROR_KINDS, DAEMON_ALARM_CODES, INTERLOCK_CODES, ControlLoop
    from rtmd.drivers.sim import SimStation, build_station_model
    from tests.daemon.conftest import TEST_SUPERVISION_S, make_config

    # derived independently: every StationError class the station module defines, every safety code
    kinds = {c.__name__ for c in vars(station_mod).values()
             if isinstance(c, type) and issubclass(c, station_mod.StationError)}
    assert set(BUS_ERROR_KINDS) == kinds
    assert {c.value for c in AlarmCode} <= set(INTERLOCK_CODES)
    cfg = make_config(tmp_path)
    loop = ControlLoop(cfg, SimStation(build_station_model("S1", resolution="test")), components)
    s = _samples(loop.metrics)
    bus = {x.labels["kind"]: x.value for x in s["rtmd_bus_errors_total"]}
    assert bus == dict.fromkeys(kinds, 0.0)
    alarms = {(x.labels["code"], x.labels["severity"]): x.value for x in s["rtmd_alarm_active"]}
    # severities derived from the safety layer's own table; the daemon's codes all latch heaters off
    expected = {(c.value, ALARM_SPECS[c].severity.name.lower()) for c in AlarmCode} | \
        {(c, "trip") for c in DAEMON_ALARM_CODES}
    assert set(alarms) == expected and set(alarms.values()) == {0.0}
    trips = {x.labels["code"]: x.value for x in s["rtmd_trip_active"]}
    assert trips == {c: 0.0 for c, sev in expected if sev == "trip"}
    assert set(INTERLOCK_CODES) == {c for c, _ in expected}
    missed = {x.labels["job"]: x.value for x in s["rtmd_schedule_missed_deadlines_total"]}
    assert missed == {"control_cycle": 0.0, "supervision": 0.0}
    assert s["rtmd_control_period_seconds"][0].value == 200.0 == cfg.model.Ts_s
    assert s["rtmd_supervision_period_seconds"][0].value == TEST_SUPERVISION_S
    assert s["rtmd_time_scale"][0].value == 1.0
    loop.metrics.set_time_scale(100.0)
    assert _samples(loop.metrics)["rtmd_time_scale"][0].value == 100.0
    loop.recorder.close()


def test_a_trip_and_a_warning_are_told_apart() -> None:
    """A warning and an alarm set only ``rtmd_alarm_active``; a trip sets ``rtmd_trip_active`` too."""
    sev = {c.value: ALARM_SPECS[c].severity.name.lower() for c in AlarmCode}
    m = DaemonMetrics(sensor_ids=SENSORS, sensor_roles=ROLES, heater_ids=HEATERS, alarm_severities=sev)
    assert ALARM_SPECS[AlarmCode.DEVIATION_WARNING].severity is Severity.WARNING
    assert ALARM_SPECS[AlarmCode.SENSOR_OPEN].severity is Severity.ALARM
    assert ALARM_SPECS[AlarmCode.OVERTEMP].severity is Severity.TRIP
    get = m.registry.get_sample_value
    m.set_alarms({"deviation_warning", "sensor_open"})
    assert get("rtmd_alarm_active", {"code": "deviation_warning", "severity": "warning"}) == 1.0
    assert get("rtmd_alarm_active", {"code": "sensor_open", "severity": "alarm"}) == 1.0
    assert get("rtmd_trip_active", {"code": "deviation_warning"}) is None  # not a trip code at all
    assert all(x.value == 0.0 for x in _samples(m)["rtmd_trip_active"])
    m.set_alarms({"overtemp"})
    assert get("rtmd_trip_active", {"code": "overtemp"}) == 1.0
    assert get("rtmd_alarm_active", {"code": "overtemp", "severity": "trip"}) == 1.0
    assert get("rtmd_alarm_active", {"code": "sensor_open", "severity": "alarm"}) == 0.0
    # an unknown code inside the fault path does not raise: it is exported on the loud side
    m.set_alarms({"new_code"})
    assert get("rtmd_trip_active", {"code": "new_code"}) == 1.0


def test_a_severity_outside_the_safety_layers_is_refused() -> None:
    import pytest
    with pytest.raises(ValueError, match="severities must be one of"):
        DaemonMetrics(sensor_ids=SENSORS, sensor_roles=ROLES, heater_ids=HEATERS, alarm_severities={"x": "fatal"})
