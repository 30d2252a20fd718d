"""The alarm book: raise, clear, latch, reset, checkpoint."""
from __future__ import annotations

from rtmd.safety.alarms import ALARM_SPECS, AlarmBook, AlarmCode, Severity


def test_non_latching_alarm_clears_with_its_cause():
    book = AlarmBook()
    ev = book.update(1.0, {(AlarmCode.SPREAD_WARNING, None): "spread"}, [AlarmCode.SPREAD_WARNING])
    assert [e.kind for e in ev] == ["raised"] and ev[0].alarm.raised_at_s == 1.0
    ev = book.update(2.0, {}, [AlarmCode.SPREAD_WARNING])
    assert [e.kind for e in ev] == ["cleared"] and ev[0].alarm.cleared_at_s == 2.0 and not book.active


def test_trip_latches_and_reset_waits_for_the_cause():
    book = AlarmBook()
    key = (AlarmCode.ESTOP, None)
    book.update(1.0, {key: "pressed"}, [AlarmCode.ESTOP])
    assert book.tripped() and [a.code for a in book.reset_blockers()] == [AlarmCode.ESTOP]
    book.update(2.0, {}, [AlarmCode.ESTOP])
    assert book.tripped() and not book.reset_blockers()
    ev = book.clear_latched(3.0)
    assert [e.kind for e in ev] == ["cleared"] and not book.tripped()


def test_codes_not_evaluated_keep_their_state_and_state_round_trips():
    book = AlarmBook()
    book.update(1.0, {(AlarmCode.SENSOR_OPEN, "T2"): "open"}, [AlarmCode.SENSOR_OPEN])
    book.update(2.0, {}, [])  # no data this tick
    assert book.active[0].cause_present
    other = AlarmBook()
    other.set_state(book.get_state())
    assert other.active == book.active


def test_every_trip_latches():
    assert all(s.latching for s in ALARM_SPECS.values() if s.severity is Severity.TRIP)
