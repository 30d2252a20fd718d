"""The daemon's mode state machine (rtmd.daemon.modes): a complete table, reasons on every refusal."""
from __future__ import annotations

import pytest

from rtmd.daemon.control_socket import COMMANDS
from rtmd.daemon.metrics import CONTROL_STATES
from rtmd.daemon.modes import (
    COMMAND_TRIGGERS,
    EVENT_TRIGGERS,
    TRANSITIONS,
    Mode,
    Refusal,
    TransitionRefused,
    Trigger,
    next_mode,
)


def test_every_command_and_event_from_every_mode_transitions_or_is_refused() -> None:
    assert set(COMMAND_TRIGGERS) | set(EVENT_TRIGGERS) == set(Trigger)
    for mode in Mode:
        for trig in Trigger:
            entry = TRANSITIONS[mode, trig]
            if isinstance(entry, Refusal):
                with pytest.raises(TransitionRefused) as err:
                    next_mode(mode, trig, detail="DETAIL")
                assert err.value.mode is mode and err.value.trigger is trig
            else:
                assert entry, (mode, trig)
                assert all(isinstance(m, Mode) for m in entry)
                for target in entry:
                    assert next_mode(mode, trig, target) is target


def test_every_refusal_has_a_reason() -> None:
    reasons = 0
    for (mode, trig), entry in TRANSITIONS.items():
        if isinstance(entry, Refusal):
            text = entry.text(mode, trig, "DETAIL")
            assert len(text) >= len("no run active") and "{" not in text and "}" not in text, text
            if "{detail}" in entry.reason:
                assert "DETAIL" in text
            reasons += 1
    assert reasons > 0


def test_the_names_are_the_ones_status_metric_and_records_use() -> None:
    assert {m.value for m in Mode} == set(CONTROL_STATES)
    assert {t.value for t in COMMAND_TRIGGERS} == set(COMMANDS)
    assert Mode.TRIPPED == "fault" and f"{Mode.AUTO}" == "auto"


def test_a_trip_is_never_refused() -> None:
    for mode in Mode:
        target = next_mode(mode, Trigger.TRIP)
        assert target is (Mode.STOPPING if mode is Mode.STOPPING else Mode.TRIPPED)


def test_a_latched_fault_refuses_everything_that_drives_heaters_with_its_reason() -> None:
    for trig in (Trigger.START, Trigger.MANUAL, Trigger.AUTO, Trigger.PAUSE, Trigger.RESUME, Trigger.RELEASE):
        with pytest.raises(TransitionRefused, match=r"latched in a fault \(overtemp:T3: 251 C\); 'reset' first"):
            next_mode(Mode.TRIPPED, trig, detail="overtemp:T3: 251 C")
    assert next_mode(Mode.TRIPPED, Trigger.RESET) is Mode.IDLE
    assert next_mode(Mode.TRIPPED, Trigger.ABORT) is Mode.TRIPPED  # the run ends, the fault stays


def test_only_status_is_served_while_starting_waiting_or_stopping() -> None:
    for mode in (Mode.STARTING, Mode.WAITING_FOR_STATION, Mode.STOPPING):
        assert next_mode(mode, Trigger.STATUS) is mode
        for trig in COMMAND_TRIGGERS:
            if trig is not Trigger.STATUS:
                assert isinstance(TRANSITIONS[mode, trig], Refusal), (mode, trig)
    with pytest.raises(TransitionRefused,
                       match="manual refused: waiting for the station modbus 10.0.0.5:502 to answer; nothing is"):
        next_mode(Mode.WAITING_FOR_STATION, Trigger.MANUAL, detail="modbus 10.0.0.5:502 to answer")


def test_the_life_cycle_of_a_run() -> None:
    m = Mode.STARTING
    m = next_mode(m, Trigger.WAIT_FOR_STATION)
    m = next_mode(m, Trigger.STATION_ANSWERED)
    assert m is Mode.STARTING
    m = next_mode(m, Trigger.STARTED, Mode.IDLE)
    m = next_mode(m, Trigger.START)
    assert m is Mode.AUTO
    m = next_mode(m, Trigger.PAUSE)
    assert m is Mode.PAUSED
    m = next_mode(m, Trigger.MANUAL)
    m = next_mode(m, Trigger.AUTO, Mode.PAUSED)  # the recipe is still paused
    m = next_mode(m, Trigger.RESUME)
    assert m is Mode.AUTO
    assert next_mode(m, Trigger.RUN_FINISHED) is Mode.IDLE
    assert next_mode(m, Trigger.STOP) is Mode.STOPPING


def test_a_target_the_table_does_not_allow_is_a_caller_error() -> None:
    with pytest.raises(ValueError, match="cannot lead to manual"):
        next_mode(Mode.IDLE, Trigger.START, Mode.MANUAL)
    with pytest.raises(ValueError, match="name the target"):
        next_mode(Mode.MANUAL, Trigger.AUTO)
    with pytest.raises(TransitionRefused, match="not in manual mode"):
        next_mode(Mode.AUTO, Trigger.AUTO)
    with pytest.raises(TransitionRefused, match="a run is active"):
        next_mode(Mode.PAUSED, Trigger.START)
