"""Read: the control cycle's one station read (retried once within the cycle if it fails)."""
from __future__ import annotations

from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from rtmd.drivers.station import InputSnapshot, StationError

__all__ = ["CYCLE_READ_ATTEMPTS", "Reading", "read_station"]

#: Read attempts within one control cycle before the cycle fails (a failed read is tried once more).
CYCLE_READ_ATTEMPTS = 2


@dataclass(frozen=True)
class Reading:
    """The cycle's one read of the station.

    Attributes
    ----------
    t_s : plant time of the read, s (the cycle's time).
    snapshot : every input the station gave (temperatures C, statuses, currents A, flags).
    """

    t_s: float
    snapshot: InputSnapshot


async def read_station(read: Callable[[], Awaitable[InputSnapshot]], t_s: float, *,
                       attempts: int = CYCLE_READ_ATTEMPTS,
                       on_error: Callable[[StationError], None] | None = None) -> Reading:
    """Read the station once; a read that fails is tried again, up to ``attempts`` in all.

    Parameters
    ----------
    read : the station's (guarded) ``read_inputs``.
    t_s : plant time of the cycle, s.
    attempts : read attempts before the error is raised (>= 1).
    on_error : called with each failed attempt's error (the bus-error counter).

    Raises
    ------
    StationError
        The last attempt's error.
    ValueError
        If ``attempts`` < 1.
    """
    if attempts < 1:
        raise ValueError(f"attempts must be at least 1, got {attempts}")
    for attempt in range(attempts):
        try:
            return Reading(t_s=t_s, snapshot=await read())
        except StationError as err:
            if on_error is not None:
                on_error(err)
            if attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")  # pragma: no cover - the loop returns or raises
