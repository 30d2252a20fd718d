"""The alarm model: codes, severities, latching, raise and clear events, operator reset.

Every alarm has a code (:class:`AlarmCode`), a severity (warning, alarm, trip),
a source naming the channel or heater (``"T2"``, ``"U7"``, or ``None`` for the
whole station), a message, a raise time and a clear time (plant seconds).
Trips always latch: they stay active after their cause has gone until an
operator reset, and the reset is refused while the cause is still present.
Some alarms latch too (a failed sensor or heater is not trusted again without
an operator), the rest clear by themselves when their condition goes away.

:class:`AlarmBook` is the pure bookkeeping: the supervisor tells it each tick
which conditions are present; it raises, keeps and clears alarms and returns
the events of that tick.
"""
from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

__all__ = ["Severity", "AlarmCode", "AlarmSpec", "ALARM_SPECS", "Alarm", "AlarmEvent", "AlarmBook"]


class Severity(enum.IntEnum):
    """How serious an alarm is: a trip switches every heater off."""

    WARNING = 1
    ALARM = 2
    TRIP = 3

    def __str__(self) -> str:
        return self.name.lower()


class AlarmCode(str, enum.Enum):
    """Every alarm the safety layer can raise (the value is what logs and metrics show)."""

    OVERTEMP = "overtemp"
    OVERTEMP_ESTIMATE = "overtemp_estimate"
    SENSOR_OPEN = "sensor_open"
    SENSOR_SHORT = "sensor_short"
    SENSOR_OUT_OF_RANGE = "sensor_out_of_range"
    SENSOR_STALE = "sensor_stale"
    SENSOR_STUCK = "sensor_stuck"
    SENSOR_JUMP = "sensor_jump"
    SENSORS_INSUFFICIENT = "sensors_insufficient"
    HEATER_OPEN = "heater_open"
    HEATER_STUCK_ON = "heater_stuck_on"
    LOOP_BREAK = "loop_break"
    RUNAWAY = "runaway"
    DEVIATION_WARNING = "deviation_warning"
    DEVIATION_ALARM = "deviation_alarm"
    SPREAD_WARNING = "spread_warning"
    SPREAD_ALARM = "spread_alarm"
    ESTOP = "estop"
    CONTACTOR_MISMATCH = "contactor_mismatch"
    WATCHDOG_TRIPPED = "watchdog_tripped"
    BUS_LOSS = "bus_loss"
    STATION_STALE = "station_stale"
    WATCHDOG_REARM_FAILED = "watchdog_rearm_failed"
    WATCHDOG_NOT_ARMED = "watchdog_not_armed"
    MODEL_MISMATCH = "model_mismatch"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class AlarmSpec:
    """Severity and latching of one code."""

    severity: Severity
    latching: bool


#: Severity and latching of every code. Trips always latch.
ALARM_SPECS: dict[AlarmCode, AlarmSpec] = {
    AlarmCode.OVERTEMP: AlarmSpec(Severity.TRIP, True),
    AlarmCode.OVERTEMP_ESTIMATE: AlarmSpec(Severity.TRIP, True),
    AlarmCode.SENSOR_OPEN: AlarmSpec(Severity.ALARM, True),
    AlarmCode.SENSOR_SHORT: AlarmSpec(Severity.ALARM, True),
    AlarmCode.SENSOR_OUT_OF_RANGE: AlarmSpec(Severity.ALARM, True),
    AlarmCode.SENSOR_STALE: AlarmSpec(Severity.ALARM, True),
    AlarmCode.SENSOR_STUCK: AlarmSpec(Severity.ALARM, True),
    AlarmCode.SENSOR_JUMP: AlarmSpec(Severity.ALARM, False),
    AlarmCode.SENSORS_INSUFFICIENT: AlarmSpec(Severity.TRIP, True),
    AlarmCode.HEATER_OPEN: AlarmSpec(Severity.ALARM, True),
    AlarmCode.HEATER_STUCK_ON: AlarmSpec(Severity.TRIP, True),
    AlarmCode.LOOP_BREAK: AlarmSpec(Severity.TRIP, True),
    AlarmCode.RUNAWAY: AlarmSpec(Severity.TRIP, True),
    AlarmCode.DEVIATION_WARNING: AlarmSpec(Severity.WARNING, False),
    AlarmCode.DEVIATION_ALARM: AlarmSpec(Severity.ALARM, False),
    AlarmCode.SPREAD_WARNING: AlarmSpec(Severity.WARNING, False),
    AlarmCode.SPREAD_ALARM: AlarmSpec(Severity.ALARM, False),
    AlarmCode.ESTOP: AlarmSpec(Severity.TRIP, True),
    AlarmCode.CONTACTOR_MISMATCH: AlarmSpec(Severity.TRIP, True),
    AlarmCode.WATCHDOG_TRIPPED: AlarmSpec(Severity.TRIP, True),
    AlarmCode.BUS_LOSS: AlarmSpec(Severity.TRIP, True),
    AlarmCode.STATION_STALE: AlarmSpec(Severity.TRIP, True),
    AlarmCode.WATCHDOG_REARM_FAILED: AlarmSpec(Severity.ALARM, False),
    AlarmCode.WATCHDOG_NOT_ARMED: AlarmSpec(Severity.TRIP, True),
    # the observer's innovations say the ROM no longer explains the mold (rtmd.estimation.health):
    # advice to re-commission, never a trip; clears when the innovations are consistent again
    AlarmCode.MODEL_MISMATCH: AlarmSpec(Severity.WARNING, False),
}
assert set(ALARM_SPECS) == set(AlarmCode), "every AlarmCode needs an AlarmSpec"
assert all(s.latching for s in ALARM_SPECS.values() if s.severity is Severity.TRIP), "trips must latch"

AlarmKey = tuple[AlarmCode, "str | None"]


@dataclass(frozen=True)
class Alarm:
    """One alarm occurrence.

    Attributes
    ----------
    code : what happened.
    severity : warning, alarm or trip.
    source : the channel ("T2") or heater ("U7") concerned, None for the station as a whole.
    message : human-readable, names the channel or heater and the measured value.
    raised_at_s : plant time it was raised, s.
    cleared_at_s : plant time it cleared (None while active), s.
    cause_present : whether its condition held at the last evaluation.
    """

    code: AlarmCode
    severity: Severity
    source: str | None
    message: str
    raised_at_s: float
    cleared_at_s: float | None = None
    cause_present: bool = True

    @property
    def key(self) -> AlarmKey:
        """(code, source): at most one active alarm per key."""
        return (self.code, self.source)

    @property
    def latching(self) -> bool:
        """Whether it stays active until an operator reset."""
        return ALARM_SPECS[self.code].latching

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (run record, logs, checkpoints)."""
        return {"code": self.code.value, "severity": self.severity.name.lower(), "source": self.source,
                "message": self.message, "raised_at_s": self.raised_at_s,
                "cleared_at_s": self.cleared_at_s, "cause_present": self.cause_present}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Alarm:
        """Inverse of :meth:`to_dict`."""
        return cls(code=AlarmCode(d["code"]), severity=Severity[d["severity"].upper()], source=d["source"],
                   message=d["message"], raised_at_s=float(d["raised_at_s"]),
                   cleared_at_s=None if d["cleared_at_s"] is None else float(d["cleared_at_s"]),
                   cause_present=bool(d["cause_present"]))


@dataclass(frozen=True)
class AlarmEvent:
    """An alarm was raised or cleared at ``t_s`` (plant seconds)."""

    kind: str  # "raised" or "cleared"
    alarm: Alarm
    t_s: float

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (run record, logs)."""
        return {"kind": self.kind, "t_s": self.t_s, **self.alarm.to_dict()}


class AlarmBook:
    """Active alarms and their latching; pure bookkeeping driven by :meth:`update`."""

    def __init__(self) -> None:
        self._active: dict[AlarmKey, Alarm] = {}

    # ------------------------------------------------------------------ queries
    @property
    def active(self) -> list[Alarm]:
        """Active alarms, most severe first, then by raise time."""
        return sorted(self._active.values(), key=lambda a: (-a.severity, a.raised_at_s, a.code.value, a.source or ""))

    def is_active(self, code: AlarmCode, source: str | None = None) -> bool:
        """Whether an alarm with this code (and source, if given) is active."""
        if source is not None:
            return (code, source) in self._active
        return any(k[0] is code for k in self._active)

    def sources(self, code: AlarmCode) -> set[str]:
        """Sources of the active alarms with this code."""
        return {k[1] for k in self._active if k[0] is code and k[1] is not None}

    def tripped(self) -> bool:
        """Whether any trip is active (latched or present)."""
        return any(a.severity is Severity.TRIP for a in self._active.values())

    # ------------------------------------------------------------------ update
    def update(self, t_s: float, present: dict[AlarmKey, str],
               evaluated: Iterable[AlarmCode]) -> list[AlarmEvent]:
        """Apply one tick's conditions and return the raised/cleared events.

        Parameters
        ----------
        t_s : plant time, s.
        present : (code, source) -> message for every condition that holds now.
        evaluated : codes whose conditions were evaluated this tick; an active alarm
            of such a code that is not in ``present`` has its cause gone (and clears
            unless it latches). Codes not evaluated (no data this tick) keep their state.
        """
        events: list[AlarmEvent] = []
        evaluated = set(evaluated)
        for key, message in present.items():
            code, source = key
            if code not in evaluated:
                raise ValueError(f"condition {code} reported present but not marked evaluated")
            old = self._active.get(key)
            if old is None:
                alarm = Alarm(code, ALARM_SPECS[code].severity, source, message, float(t_s))
                self._active[key] = alarm
                events.append(AlarmEvent("raised", alarm, float(t_s)))
            elif not old.cause_present:
                self._active[key] = replace(old, cause_present=True, message=message)
        for key, alarm in list(self._active.items()):
            if key in present or key[0] not in evaluated:
                continue
            if alarm.latching:
                if alarm.cause_present:
                    self._active[key] = replace(alarm, cause_present=False)
            else:
                del self._active[key]
                events.append(AlarmEvent("cleared", replace(alarm, cleared_at_s=float(t_s),
                                                            cause_present=False), float(t_s)))
        return events

    def reset_blockers(self) -> list[Alarm]:
        """Active trips whose cause is still present (each refuses a reset)."""
        return [a for a in self.active if a.severity is Severity.TRIP and a.cause_present]

    def clear_latched(self, t_s: float) -> list[AlarmEvent]:
        """Clear every latched alarm whose cause is gone (the operator reset); return the events."""
        events = []
        for key, alarm in list(self._active.items()):
            if not alarm.cause_present:
                del self._active[key]
                events.append(AlarmEvent("cleared", replace(alarm, cleared_at_s=float(t_s)), float(t_s)))
        return events

    # ------------------------------------------------------------------ state
    def get_state(self) -> list[dict[str, Any]]:
        """Active alarms as plain data (checkpoints)."""
        return [a.to_dict() for a in self.active]

    def set_state(self, state: list[dict[str, Any]]) -> None:
        """Restore from :meth:`get_state`."""
        alarms = [Alarm.from_dict(d) for d in state]
        self._active = {a.key: a for a in alarms}
