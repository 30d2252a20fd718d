"""Measurement functions of the fault matrix on hand-made observations."""
from __future__ import annotations

import json
import math

import numpy as np

from rtmd.reliability.cases import Expectation
from rtmd.reliability.measure import (
    CaseResult,
    alarms_from_log,
    energised_at,
    first_alarm_wall,
    first_fault_reason,
    heaters_off_delay,
    judge,
    largest_lag_c,
    last_error_line,
    records_gaps,
    saturation_fraction,
)

CHANGES = [(10.0, True), (50.0, False), (52.0, True), (130.5, False)]


def test_energised_at_follows_the_changes() -> None:
    assert not energised_at(CHANGES, 5.0)
    assert energised_at(CHANGES, 10.0) and energised_at(CHANGES, 49.9)
    assert not energised_at(CHANGES, 51.0)
    assert energised_at(CHANGES, 100.0) and not energised_at(CHANGES, 200.0)


def test_heaters_off_delay_is_the_last_switch_off_after_the_fault() -> None:
    # fault at 100 s: off for good at 130.5 s
    assert heaters_off_delay(CHANGES, 100.0, 300.0) == 130.5 - 100.0
    # fault at 40 s: the brief off at 50 s does not count, the heaters came back on
    assert heaters_off_delay(CHANGES, 40.0, 300.0) == 130.5 - 40.0
    # still on at the end of the observation
    assert heaters_off_delay(CHANGES, 40.0, 120.0) is None
    # already off at the fault
    assert heaters_off_delay(CHANGES, 140.0, 300.0) == 0.0
    assert heaters_off_delay([], 0.0, 10.0) == 0.0


def _line(**kw: object) -> str:
    return json.dumps(kw)


def test_alarms_from_log_reads_raised_alarms_and_latched_fault_reasons() -> None:
    lines = [
        "not json",
        _line(event="control_cycle", t_s=10.0),
        _line(event="alarm_raised", key="sensor_open:T1", t_s=20.0),
        _line(event="alarm_cleared", key="sensor_jump:T2", t_s=21.0),
        # the keys come structured: a message with "; " or ": " in it is not split into keys
        _line(event="fault_latched", reason="control_cycle_failed: StationTimeout: x; y; bus_loss: gone",
              keys=["control_cycle_failed", "bus_loss"], t_s=30.0),
        _line(event="alarm_raised", key="sensor_open:T1", t_s=40.0),
        "{broken",
    ]
    assert alarms_from_log(lines) == ["sensor_open:T1", "control_cycle_failed", "bus_loss"]
    assert alarms_from_log(lines, after_t_s=25.0) == ["control_cycle_failed", "bus_loss", "sensor_open:T1"]


def test_records_gaps_lists_missing_cycle_numbers() -> None:
    assert records_gaps([]) == []
    assert records_gaps([0, 1, 2, 3]) == []
    assert records_gaps([0, 1, 3, 4, 7]) == [2, 5, 6]
    assert records_gaps([5, 6]) == []


def test_judge_checks_each_expectation() -> None:
    trip = Expectation(heaters_off_within_s=20.0, alarms=("estop",), off_at_end=True)
    ok = judge(trip, CaseResult("a", heaters_off_s=12.0, alarms=["estop"], off_at_end=True))
    assert ok.passed and ok.failures == []
    late = judge(trip, CaseResult("b", heaters_off_s=25.0, alarms=["estop"], off_at_end=True))
    assert not late.passed and "25.0 s > 20 s" in late.failures[0]
    never = judge(trip, CaseResult("c", heaters_off_s=None, alarms=[], off_at_end=False))
    assert len(never.failures) == 3
    deg = Expectation(alarms=("sensor_open",), no_alarms=("bus_loss",), degraded=True)
    assert judge(deg, CaseResult("d", alarms=["sensor_open:T1"], degraded=True)).passed
    false_trip = judge(deg, CaseResult("e", alarms=["sensor_open:T1", "bus_loss"], degraded=True))
    assert false_trip.failures == ["unexpected trips ['bus_loss']"]
    refuse = Expectation(daemon_refuses=True)
    assert judge(refuse, CaseResult("f", daemon_rc=2)).passed
    assert not judge(refuse, CaseResult("g", daemon_rc=0)).passed
    assert not judge(refuse, CaseResult("h", daemon_rc=1, ever_enabled=True)).passed
    broken = judge(deg, CaseResult("i", alarms=["sensor_open:T1"], degraded=True, records_ok=False,
                                   records_note="gaps [3]"))
    assert broken.failures == ["records: gaps [3]"]


def test_first_alarm_wall_reads_the_timestamp_of_the_first_matching_alarm() -> None:
    lines = [
        _line(event="alarm_raised", key="spread_warning", timestamp="2026-01-01T00:00:01.000000Z"),
        _line(event="fault_latched", reason="bus_loss: gone", keys=["bus_loss"],
              timestamp="2026-01-01T00:00:02.500000Z"),
        _line(event="alarm_raised", key="bus_loss", timestamp="2026-01-01T00:00:09Z"),
    ]
    base = 1767225600.0  # 2026-01-01T00:00:00Z
    assert first_alarm_wall(lines, ("bus_loss",)) == base + 2.5
    assert first_alarm_wall(lines, ("spread", "bus")) == base + 1.0
    assert first_alarm_wall(lines, ("estop",)) is None


def test_saturation_is_the_fraction_of_duties_at_full_duty() -> None:
    u = np.array([[1.0, 0.995, 0.5, 0.0], [1.0, 1.0, 1.0, 0.98]])
    assert saturation_fraction(u) == 5 / 8  # 0.995 counts (>= 0.99), 0.98 does not
    assert saturation_fraction(np.empty((0, 20))) is None


def test_largest_lag_uses_the_mean_of_the_valid_readings_and_skips_cycles_without_reference() -> None:
    ref = np.array([50.0, 60.0, np.nan])
    y = np.array([[45.0, 47.0, np.nan], [40.0, 50.0, 48.0], [0.0, 0.0, 0.0]])
    assert math.isclose(largest_lag_c(ref, y), 60.0 - 46.0)
    assert largest_lag_c(np.array([np.nan]), np.array([[1.0]])) is None
    assert largest_lag_c(np.empty(0), np.empty((0, 6))) is None


def test_judge_checks_the_saturation_only_when_expected() -> None:
    exp = Expectation(degraded=True, min_saturation=0.8)
    assert judge(exp, CaseResult("w", degraded=True, saturation=0.85)).passed
    low = judge(exp, CaseResult("w", degraded=True, saturation=0.5))
    assert not low.passed and "50%" in low.failures[0]
    assert not judge(exp, CaseResult("w", degraded=True)).passed  # not measured is a failure
    assert judge(Expectation(degraded=True), CaseResult("w", degraded=True, saturation=0.1)).passed


def test_first_fault_reason_and_the_last_traceback_line() -> None:
    lines = ["not json", json.dumps({"event": "control_cycle", "t_s": 1.0}),
             json.dumps({"event": "fault_latched", "reason": "control_cycle_failed: OperationalError: disk I/O error"}),
             json.dumps({"event": "fault_latched", "reason": "later"})]
    assert first_fault_reason(lines) == "control_cycle_failed: OperationalError: disk I/O error"
    assert first_fault_reason(lines[:2]) == ""
    out = "{}\nTraceback (most recent call last):\n  File \"x\", line 1\nsqlite3.OperationalError: boom\n\n"
    assert last_error_line(out) == "sqlite3.OperationalError: boom"
    assert last_error_line("{}\nstopped\n") == ""
