"""Actuate: the one validation of the duties, at the driver boundary, and their write to the station.

:class:`Actuator` owns the station's outputs as the daemon believes them: the duties written last
(0..1), the master enable, whether the last heaters-off went through, and the record of the duties
applied over time (for the observer's inputs). Every write takes its I/O lock, so a trip's
heaters-off is never interleaved with a cycle's write; duties are written first, the enable last.
"""
from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.daemon.applied_duties import AppliedDuties
from rtmd.drivers.station import Station, StationError, validate_duties

__all__ = ["Actuation", "Actuator", "Guard"]

#: How the daemon awaits one station call (bounded in wall time): ``guard(call, *args)``.
Guard = Callable[..., Awaitable[Any]]


@dataclass(frozen=True)
class Actuation:
    """What the actuate stage did.

    Attributes
    ----------
    t_s : plant time of the write, s.
    duties : (n_heaters,) duties in force afterwards, 0..1.
    enabled : the master enable in force afterwards.
    written : False when nothing reached the station (the daemon had stopped: its heaters-off stands).
    duties_before, enabled_before : the duties (0..1) and the enable in force just before the write,
        taken under the I/O lock (the safety layer allows for them while the currents lag the write);
        None when not known (a hand-built record).
    """

    t_s: float
    duties: NDArray[np.float64]
    enabled: bool
    written: bool
    duties_before: NDArray[np.float64] | None = None
    enabled_before: bool | None = None


async def _direct(call: Callable[..., Awaitable[Any]], *args: Any) -> Any:
    return await call(*args)


class Actuator:
    """The station's outputs: validated once, written under one lock, enable last.

    Parameters
    ----------
    station : the I/O station.
    n_heaters : heater outputs (the mold's heaters).
    guard : how each station call is awaited (the daemon bounds each in wall time).
    """

    def __init__(self, station: Station, n_heaters: int, guard: Guard = _direct) -> None:
        self.station = station
        self.n_heaters = n_heaters
        self.guard = guard
        #: orders duty writes against trips (a trip always wins)
        self.lock = asyncio.Lock()
        #: duties written last, 0..1
        self.duties: NDArray[np.float64] = np.zeros(n_heaters)
        #: master enable written last (believed off from a heaters-off on, even if its write failed)
        self.enabled = False
        #: the last heaters-off write went through (zeros with the enable off)
        self.off_confirmed = False
        #: duties really applied since the observer's last period (None before startup)
        self.applied: AppliedDuties | None = None

    def zeros(self) -> NDArray[np.float64]:
        """All heaters off."""
        return np.zeros(self.n_heaters)

    def note(self, t_s: float, u: NDArray[np.float64]) -> None:
        """From plant time ``t_s`` on, ``u`` is applied (the observer's inputs, the duties in force)."""
        if self.applied is not None:
            self.applied.set(t_s, u)
        self.duties = u

    async def write(self, t_s: float, u: NDArray[np.float64], *, stopped: Callable[[], bool],
                    held_off: Callable[[], bool], enable_reads: bool | None) -> Actuation:
        """Validate ``u`` and write it, then the enable (on while any duty is above 0).

        Parameters
        ----------
        t_s : plant time of the write, s (when the duties really change).
        u : (n_heaters,) duties 0..1.
        stopped : checked under the lock: True when the daemon stopped meanwhile (nothing is written).
        held_off : checked under the lock: True when a trip came in meanwhile (zeros are written).
        enable_reads : the enable coil as last read (None: unknown); the enable is written when it
            or the one written last differs from the one wanted.

        Raises
        ------
        StationValueError
            If ``u`` is not n_heaters finite duties in 0..1 (nothing is written).
        StationError
            If the station refused or did not answer a write.
        """
        u = validate_duties(u)
        async with self.lock:
            before, enabled_before = self.duties.copy(), self.enabled
            if stopped():
                return Actuation(t_s=t_s, duties=self.duties, enabled=self.enabled, written=False,
                                 duties_before=before, enabled_before=enabled_before)
            if held_off():
                u = self.zeros()
            self.off_confirmed = False
            await self.guard(self.station.write_duties, u)
            self.note(t_s, u)
            want = bool(np.any(u > 0))
            if enable_reads is None or enable_reads != want or self.enabled != want:
                await self.guard(self.station.set_enable, want)
            self.enabled = want
            # zeros with the enable off went through: confirmed off
            self.off_confirmed = not want
        return Actuation(t_s=t_s, duties=u, enabled=want, written=True, duties_before=before,
                         enabled_before=enabled_before)

    async def off_io(self) -> None:
        """Zero duties, then the enable off (no lock: the caller holds it, or nothing else runs yet)."""
        await self.guard(self.station.write_duties, self.zeros())
        self.enabled = False  # believed off from here on, even if the enable write below fails
        await self.guard(self.station.set_enable, False)

    async def off(self, t_s: float) -> Actuation:
        """Every heater off from ``t_s``: zero duties and the enable dropped, under the lock.

        Raises
        ------
        StationError
            If a write failed (``off_confirmed`` stays False).
        """
        async with self.lock:
            before, enabled_before = self.duties.copy(), self.enabled
            self.note(t_s, self.zeros())
            self.off_confirmed = False
            await self.off_io()
            self.off_confirmed = True
        return Actuation(t_s=t_s, duties=self.duties, enabled=False, written=True, duties_before=before,
                         enabled_before=enabled_before)

    async def rewrite_off(self, t_s: float, on_error: Callable[[str, StationError], None]) -> None:
        """Duties 0, then enable 0, each attempted even if the other fails; failures go to ``on_error``."""
        async with self.lock:
            self.note(t_s, self.zeros())
            self.enabled = False
            for what, call, arg in (("duties", self.station.write_duties, self.zeros()),
                                    ("enable", self.station.set_enable, False)):
                try:
                    await self.guard(call, arg)
                except StationError as err:
                    on_error(what, err)
