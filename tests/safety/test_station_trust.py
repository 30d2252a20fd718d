"""Issue 14 items 4 and 5 at the safety core: a read refused as stale is ``station_stale`` at once, and a
station watchdog timeout (HR 30) that does not read back after its re-arms raises an alarm, then trips.

Each test starts from the warm, alarm-free S1 run of the conftest and feeds the supervisor what the
daemon would hand it.
"""
from __future__ import annotations

import dataclasses

from rtmd.safety.alarms import AlarmCode, Severity

from .bench import run_hooked

#: The timeout the driver armed in these tests, station s.
ARMED_S = 10.0


def _with_watchdog(read_back_s: float):
    def edit(inp):
        snap = dataclasses.replace(inp.snapshot, watchdog_timeout_s=read_back_s, watchdog_expected_s=ARMED_S)
        return dataclasses.replace(inp, snapshot=snap)
    return edit


def test_read_refused_as_stale_trips_station_stale_on_that_tick_not_bus_loss(warm):
    bench, sv = warm.restore()
    run_hooked(bench, sv, 1)
    inp = dataclasses.replace(bench.tick(), snapshot=None, station_stale="heartbeat stuck at 12 for 3.0 station s")
    v = sv.evaluate(inp)
    assert v.heaters_off and v.has(AlarmCode.STATION_STALE)
    assert not v.has(AlarmCode.BUS_LOSS)
    assert "heartbeat stuck at 12" in next(a.message for a in v.alarms if a.code is AlarmCode.STATION_STALE)


def test_failed_read_without_stale_reason_is_still_a_bus_loss(warm):
    bench, sv = warm.restore()
    run_hooked(bench, sv, 1)
    v = sv.evaluate(dataclasses.replace(bench.tick(), snapshot=None))
    assert v.has(AlarmCode.BUS_LOSS) and not v.has(AlarmCode.STATION_STALE)


def test_watchdog_timeout_that_reads_back_is_quiet(warm):
    bench, sv = warm.restore()
    vs = run_hooked(bench, sv, 10, on_input=_with_watchdog(ARMED_S))
    assert not any(v.alarms for v in vs)


def test_one_read_with_the_station_default_is_a_restart_not_a_failed_rearm(warm):
    """A power-cycled station reads back its default once; the driver re-arms and the next read agrees."""
    bench, sv = warm.restore()
    v1 = run_hooked(bench, sv, 1, on_input=_with_watchdog(0.0))[0]
    later = run_hooked(bench, sv, 5, on_input=_with_watchdog(ARMED_S))
    assert not v1.has(AlarmCode.WATCHDOG_REARM_FAILED) and not any(v.alarms for v in later)
    assert sv.watchdog_mismatch_reads == 0


def test_rearms_that_never_stick_raise_an_alarm_then_trip_after_the_limit(warm):
    bench, sv = warm.restore()
    n = sv.settings.watchdog_rearm_max_failures
    vs = run_hooked(bench, sv, n + 2, on_input=_with_watchdog(0.0))
    # read 1: detected (re-armed); read 2: the first re-arm did not stick
    assert not vs[0].alarms
    assert vs[1].has(AlarmCode.WATCHDOG_REARM_FAILED) and not vs[1].heaters_off
    alarm = next(a for a in vs[1].alarms if a.code is AlarmCode.WATCHDOG_REARM_FAILED)
    assert alarm.severity is Severity.ALARM and "reads back 0 s" in alarm.message
    assert not any(v.heaters_off for v in vs[:n])
    assert vs[n].heaters_off and vs[n].has(AlarmCode.WATCHDOG_NOT_ARMED)  # read n+1: n failed re-arms


def test_watchdog_that_sticks_again_clears_the_alarm_before_the_limit(warm):
    bench, sv = warm.restore()
    run_hooked(bench, sv, 2, on_input=_with_watchdog(0.0))
    v = run_hooked(bench, sv, 1, on_input=_with_watchdog(ARMED_S))[0]
    assert not v.has(AlarmCode.WATCHDOG_REARM_FAILED) and not v.heaters_off
    assert any(e.kind == "cleared" and e.alarm.code is AlarmCode.WATCHDOG_REARM_FAILED for e in v.events)
