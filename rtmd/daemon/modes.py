"""The daemon's modes as an explicit state machine: an enum and one transition table.

Every operator command and every event of the daemon (station answered, trip, recipe finished,
stop) is a :class:`Trigger`. :func:`next_mode` looks the pair (mode, trigger) up in
:data:`TRANSITIONS`: the entry is either the set of modes the trigger may lead to, or a
:class:`Refusal` with the reason the operator is told. A trip is never refused (it leads to
``TRIPPED`` from every mode but ``STOPPING``, where the heaters are off already).

The string values are the names ``rtmd ctl status``, the ``rtmd_control_state`` metric, the
records' ``mode`` column and the checkpoint use. The latched-trip mode is ``"fault"`` there (the
name those have always used), :attr:`Mode.TRIPPED` here. ``PAUSED`` is ``AUTO`` with the recipe's
reference and timers frozen (the controller keeps holding the frozen reference).

The table only knows modes. Conditions on the run itself (a run active, a recipe waiting for the
operator) are checked by the command that fires the trigger.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum

__all__ = [
    "COMMAND_TRIGGERS",
    "FaultReason",
    "CONTROL_MODES",
    "EVENT_TRIGGERS",
    "RUN_MODES",
    "SERVED_MODES",
    "TRANSITIONS",
    "Mode",
    "Refusal",
    "TransitionRefused",
    "Trigger",
    "lookup",
    "next_mode",
]


class Mode(StrEnum):
    """The daemon's modes (values: the names of status, metric, records and checkpoint)."""

    STARTING = "starting"
    WAITING_FOR_STATION = "waiting_for_station"
    IDLE = "idle"
    AUTO = "auto"
    MANUAL = "manual"
    PAUSED = "paused"
    TRIPPED = "fault"
    STOPPING = "stopping"


class Trigger(StrEnum):
    """Operator commands (values: the command names of the operator socket) and the daemon's events."""

    # operator commands
    STATUS = "status"
    START = "start"
    MANUAL = "manual"
    AUTO = "auto"
    PAUSE = "pause"
    RESUME = "resume"
    RELEASE = "release"
    ABORT = "abort"
    RESET = "reset"
    ACK = "ack"
    SHELVE = "shelve"
    AMBIENT = "ambient"
    # events
    WAIT_FOR_STATION = "wait_for_station"
    STATION_ANSWERED = "station_answered"
    STARTED = "started"
    TRIP = "trip"
    RUN_FINISHED = "run_finished"
    STOP = "stop"


#: The operator commands (each is a command of :mod:`rtmd.daemon.control_socket`).
COMMAND_TRIGGERS = (Trigger.STATUS, Trigger.START, Trigger.MANUAL, Trigger.AUTO, Trigger.PAUSE, Trigger.RESUME,
                    Trigger.RELEASE, Trigger.ABORT, Trigger.RESET, Trigger.ACK, Trigger.SHELVE, Trigger.AMBIENT)
#: The daemon's own events.
EVENT_TRIGGERS = (Trigger.WAIT_FOR_STATION, Trigger.STATION_ANSWERED, Trigger.STARTED, Trigger.TRIP,
                  Trigger.RUN_FINISHED, Trigger.STOP)
#: Modes with a run's duties on the station (the checkpoint of one of these is resumed).
RUN_MODES = frozenset({Mode.AUTO, Mode.MANUAL, Mode.PAUSED})
#: Modes in which the recipe's reference drives the controller (the safety layer judges the deviation).
CONTROL_MODES = frozenset({Mode.AUTO, Mode.PAUSED})
#: Modes in which operator commands other than ``status`` are served.
SERVED_MODES = frozenset({Mode.IDLE, Mode.AUTO, Mode.MANUAL, Mode.PAUSED, Mode.TRIPPED})


@dataclass(frozen=True)
class Refusal:
    """A (mode, trigger) pair that is not allowed, and why (a :meth:`str.format` template).

    The template may name ``{mode}``, ``{trigger}`` and ``{detail}`` (the caller's context: the
    fault's reason, the station's address and last error).
    """

    reason: str

    def text(self, mode: Mode, trigger: Trigger, detail: str = "") -> str:
        """The reason with the mode, the trigger and the caller's detail filled in."""
        return self.reason.format(mode=mode.value, trigger=trigger.value, detail=detail)


class TransitionRefused(RuntimeError):
    """A trigger the current mode does not allow; the message is the reason the operator is told.

    Attributes
    ----------
    mode, trigger : the refused pair.
    """

    def __init__(self, mode: Mode, trigger: Trigger, reason: str) -> None:
        super().__init__(reason)
        self.mode, self.trigger = mode, trigger


_FAULT = Refusal("the loop is latched in a fault ({detail}); 'reset' first")
_NO_RUN = Refusal("no run active")
_RUN_ACTIVE = Refusal("a run is active ({detail}); abort it first")
_NOT_MANUAL = Refusal("not in manual mode (mode {mode})")
_STARTING = Refusal("{trigger} refused: the daemon is starting (station contact, checkpoint); try again "
                    "once 'status' says idle")
_WAITING = Refusal("{trigger} refused: waiting for the station {detail}; nothing is written to it until it does")
_STOPPING = Refusal("{trigger} refused: the daemon is stopping (heaters off)")
_NOT_AN_EVENT_NOW = Refusal("{trigger} cannot happen in mode {mode}")

_RUNNING = (Mode.AUTO, Mode.MANUAL, Mode.PAUSED)


def _table() -> dict[tuple[Mode, Trigger], frozenset[Mode] | Refusal]:
    t: dict[tuple[Mode, Trigger], frozenset[Mode] | Refusal] = {}
    unserved = {Mode.STARTING: _STARTING, Mode.WAITING_FOR_STATION: _WAITING, Mode.STOPPING: _STOPPING}
    for mode, refusal in unserved.items():
        for trig in COMMAND_TRIGGERS:
            t[mode, trig] = frozenset({mode}) if trig is Trigger.STATUS else refusal
    for mode in SERVED_MODES:
        for trig in (Trigger.STATUS, Trigger.ACK, Trigger.SHELVE, Trigger.AMBIENT):
            t[mode, trig] = frozenset({mode})
    # start: a new run in auto (manual without a run may start one; a run already active may not)
    t[Mode.IDLE, Trigger.START] = frozenset({Mode.AUTO})
    t[Mode.MANUAL, Trigger.START] = frozenset({Mode.AUTO})
    t[Mode.AUTO, Trigger.START] = t[Mode.PAUSED, Trigger.START] = _RUN_ACTIVE
    # manual: operator duties held, from any mode but a fault
    for mode in (Mode.IDLE, *_RUNNING):
        t[mode, Trigger.MANUAL] = frozenset({Mode.MANUAL})
    # auto: back from manual to the run (paused if its recipe is), or to idle without a run
    t[Mode.MANUAL, Trigger.AUTO] = frozenset({Mode.AUTO, Mode.PAUSED, Mode.IDLE})
    for mode in (Mode.IDLE, Mode.AUTO, Mode.PAUSED):
        t[mode, Trigger.AUTO] = _NOT_MANUAL
    # the recipe's own commands: on a run only (in manual they act on the recipe's timers)
    t[Mode.AUTO, Trigger.PAUSE] = t[Mode.PAUSED, Trigger.PAUSE] = frozenset({Mode.PAUSED})
    t[Mode.AUTO, Trigger.RESUME] = t[Mode.PAUSED, Trigger.RESUME] = frozenset({Mode.AUTO})
    t[Mode.MANUAL, Trigger.PAUSE] = t[Mode.MANUAL, Trigger.RESUME] = frozenset({Mode.MANUAL})
    for mode in _RUNNING:
        t[mode, Trigger.RELEASE] = frozenset({mode})
    for trig in (Trigger.PAUSE, Trigger.RESUME, Trigger.RELEASE):
        t[Mode.IDLE, trig] = _NO_RUN
    # abort ends the run, heaters off; a latched fault stays latched
    for mode in (Mode.IDLE, *_RUNNING):
        t[mode, Trigger.ABORT] = frozenset({Mode.IDLE})
    t[Mode.TRIPPED, Trigger.ABORT] = frozenset({Mode.TRIPPED})
    # reset clears what has gone; from a fault to idle
    t[Mode.TRIPPED, Trigger.RESET] = frozenset({Mode.IDLE})
    for mode in (Mode.IDLE, *_RUNNING):
        t[mode, Trigger.RESET] = frozenset({mode})
    for trig in (Trigger.START, Trigger.MANUAL, Trigger.AUTO, Trigger.PAUSE, Trigger.RESUME, Trigger.RELEASE):
        t[Mode.TRIPPED, trig] = _FAULT
    # events
    for mode in Mode:
        for trig in EVENT_TRIGGERS:
            t[mode, trig] = _NOT_AN_EVENT_NOW
    t[Mode.STARTING, Trigger.WAIT_FOR_STATION] = frozenset({Mode.WAITING_FOR_STATION})
    t[Mode.WAITING_FOR_STATION, Trigger.WAIT_FOR_STATION] = frozenset({Mode.WAITING_FOR_STATION})
    t[Mode.WAITING_FOR_STATION, Trigger.STATION_ANSWERED] = frozenset({Mode.STARTING})
    t[Mode.STARTING, Trigger.STARTED] = frozenset({Mode.IDLE, *_RUNNING})
    for mode in Mode:  # a trip is never refused; stopping has the heaters off already
        t[mode, Trigger.TRIP] = frozenset({Mode.TRIPPED}) if mode is not Mode.STOPPING else frozenset({mode})
        t[mode, Trigger.STOP] = frozenset({Mode.STOPPING})
    for mode in (Mode.IDLE, *_RUNNING):
        t[mode, Trigger.RUN_FINISHED] = frozenset({Mode.IDLE})
    t[Mode.TRIPPED, Trigger.RUN_FINISHED] = frozenset({Mode.TRIPPED})
    return t


#: (mode, trigger) -> the modes the trigger may lead to, or why it is refused; every pair is present.
TRANSITIONS: Mapping[tuple[Mode, Trigger], frozenset[Mode] | Refusal] = _table()


def lookup(mode: Mode, trigger: Trigger) -> frozenset[Mode] | Refusal:
    """The table's entry for ``(mode, trigger)``."""
    return TRANSITIONS[Mode(mode), Trigger(trigger)]


def next_mode(mode: Mode, trigger: Trigger, to: Mode | None = None, *, detail: str = "") -> Mode:
    """The mode after ``trigger`` in ``mode``: ``to`` (which must be allowed), or the only one allowed.

    Parameters
    ----------
    mode, trigger : the current mode and what happened.
    to : the mode asked for when the trigger may lead to several (``auto`` from manual: auto,
        paused or idle); None: the trigger's only target.
    detail : context for a refusal's text (the fault's reason, the station).

    Raises
    ------
    TransitionRefused
        With the table's reason when ``trigger`` is not allowed in ``mode``.
    ValueError
        When ``to`` is not a target of the pair, or None while the pair has several (a bug of the caller).
    """
    mode, trigger = Mode(mode), Trigger(trigger)
    entry = TRANSITIONS[mode, trigger]
    if isinstance(entry, Refusal):
        raise TransitionRefused(mode, trigger, entry.text(mode, trigger, detail))
    if to is None:
        if len(entry) != 1:
            raise ValueError(f"{trigger.value} in mode {mode.value} may lead to "
                             f"{', '.join(sorted(m.value for m in entry))}: name the target")
        (only,) = entry
        return only
    if to not in entry:
        raise ValueError(f"{trigger.value} in mode {mode.value} cannot lead to {Mode(to).value} "
                         f"(allowed: {', '.join(sorted(m.value for m in entry))})")
    return Mode(to)


@dataclass(frozen=True)
class FaultReason:
    """Why the loop latched in ``TRIPPED``: the alarms that tripped it, in order.

    Attributes
    ----------
    causes : (alarm key, message) pairs; the key is ``code`` or ``code:source`` (``overtemp:T3``).

    ``str()`` is the one line status, the checkpoint and the ``fault_latched`` log line show
    (``key: message; key: message``); :attr:`keys` are the alarm keys without parsing it back apart.
    """

    causes: tuple[tuple[str, str], ...]

    @classmethod
    def of(cls, reasons: Mapping[str, str]) -> FaultReason:
        """From alarm key -> message."""
        return cls(tuple((str(k), str(v)) for k, v in reasons.items()))

    @property
    def keys(self) -> tuple[str, ...]:
        """The alarm keys, in order."""
        return tuple(k for k, _ in self.causes)

    def __str__(self) -> str:
        return "; ".join(f"{k}: {v}" for k, v in self.causes)
