"""Periodic jobs on the event loop's monotonic clock: the control cycle and the supervision tick.

Why not APScheduler's interval trigger: APScheduler 3 computes every run time from
``datetime.now()`` (the wall clock) and stores it as a wall-clock date; a step of the system
clock back by an hour then holds every job for an hour (the station watchdog drops the heaters),
a step forward makes every job late at once. asyncio's ``loop.time()`` is ``time.monotonic()``,
which no clock step moves, so the plant-rate jobs run from it; APScheduler keeps the wall-clock
jobs, for which a step only shifts a daily housekeeping (``docs/operation.md``, "Schedule").

A :class:`PeriodicJob` has APScheduler's job semantics, made explicit (:func:`due` is the pure
rule, tested alone):

- deadlines ``first_at + k * period`` on ``loop.time()``: no drift, whatever each run takes;
- ``max_instances = 1``: a run is awaited before the next deadline is looked at, so two runs
  never overlap;
- ``coalesce``: when several deadlines have passed by the time the job can run (a long run, a
  blocked event loop, a stopped process), they collapse into the latest one, so a late job
  never runs twice in a row to catch up;
- misfire: the latest passed deadline runs if it is at most ``misfire_grace_s`` late, otherwise
  it is skipped as well and the job waits for the next one. Every deadline that did not run is
  counted (:attr:`JobStats.missed`) and reported to ``on_missed``.

Times are event-loop (monotonic wall) seconds.
"""
from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import structlog

__all__ = ["PeriodicJob", "JobStats", "Due", "due"]

#: Tolerance on a deadline comparison, s (float rounding of ``first_at + k * period``).
DEADLINE_EPS_S = 1e-9

log = structlog.get_logger("rtmd.daemon.schedule")


@dataclass(frozen=True)
class Due:
    """What a periodic job does when it wakes at some time.

    Attributes
    ----------
    run : index k of the deadline to run now, or None (nothing due, or the latest one too late).
    next_k : index of the first deadline to wait for afterwards.
    missed : deadlines passed that will never run (coalesced into ``run``, or past the grace).
    late_s : how late the deadline that runs is, s (0 when nothing runs).
    """

    run: int | None
    next_k: int
    missed: int
    late_s: float = 0.0


def due(now: float, *, first_at: float, period_s: float, next_k: int, misfire_grace_s: float) -> Due:
    """The coalesce and misfire rule of a periodic job woken at ``now`` (all times s).

    Parameters
    ----------
    now : the clock now.
    first_at : deadline 0.
    period_s : period between deadlines (> 0).
    next_k : index of the earliest deadline not yet run or skipped.
    misfire_grace_s : the latest passed deadline runs if it is at most this late (>= 0).
    """
    if not (period_s > 0 and math.isfinite(period_s)):
        raise ValueError(f"period_s must be a positive finite number, got {period_s}")
    if not misfire_grace_s >= 0:
        raise ValueError(f"misfire_grace_s must be >= 0, got {misfire_grace_s}")
    if now + DEADLINE_EPS_S < first_at + next_k * period_s:
        return Due(None, next_k, 0)
    latest = max(next_k, math.floor((now - first_at + DEADLINE_EPS_S) / period_s))
    missed = latest - next_k
    late = max(0.0, now - (first_at + latest * period_s))
    if late <= misfire_grace_s:
        return Due(latest, latest + 1, missed, late)
    return Due(None, latest + 1, missed + 1)


@dataclass
class JobStats:
    """Counters of a periodic job: runs, deadlines missed, the latest start (s late), run failures."""

    runs: int = 0
    missed: int = 0
    late_max_s: float = 0.0
    failures: int = 0


class PeriodicJob:
    """An async callable run at ``first_at + k * period_s`` of the running event loop's clock.

    Parameters
    ----------
    name : the job's name (logs, metrics).
    fn : awaited once per deadline that runs; an exception is logged and counted, the job goes on.
    period_s : period, event-loop s (> 0).
    misfire_grace_s : how late a deadline may still run, s (see :func:`due`).
    on_missed : called with (name, number) whenever deadlines are missed.
    """

    def __init__(self, name: str, fn: Callable[[], Awaitable[Any]], *, period_s: float, misfire_grace_s: float,
                 on_missed: Callable[[str, int], None] | None = None) -> None:
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"{name}: period_s must be a positive finite number, got {period_s}")
        if not misfire_grace_s >= 0:
            raise ValueError(f"{name}: misfire_grace_s must be >= 0, got {misfire_grace_s}")
        self.name = name
        self.fn = fn
        self.period_s = float(period_s)
        self.misfire_grace_s = float(misfire_grace_s)
        self.on_missed = on_missed
        self.stats = JobStats()
        self.first_at: float | None = None
        self._k = 0
        self._task: asyncio.Task[None] | None = None
        self._in_run = False
        self._stopping = False

    @property
    def running(self) -> bool:
        """Whether the job's task is alive."""
        return self._task is not None and not self._task.done()

    def start(self, first_at: float | None = None) -> None:
        """Start in the running event loop; deadline 0 at ``first_at`` (default: now)."""
        if self.running:
            raise RuntimeError(f"{self.name}: already started")
        aio = asyncio.get_running_loop()
        self.first_at = aio.time() if first_at is None else float(first_at)
        self._k = 0
        self._stopping = False
        self._task = aio.create_task(self._run(aio), name=f"rtmd-job-{self.name}")

    def halt(self) -> None:
        """Start no more runs (a run in progress goes on; :meth:`stop` waits for it)."""
        self._stopping = True
        if self._task is not None and not self._in_run:
            self._task.cancel()  # asleep: nothing in flight to interrupt

    async def stop(self, *, finish_wall_s: float = 0.0) -> bool:
        """Start no more runs; let a run in progress finish for up to ``finish_wall_s``, then cancel it.

        A run is not cancelled at once because a station request cancelled in flight may leave its
        late answer on the link for the next request (the heaters-off write).

        Returns
        -------
        bool
            True if no run had to be cancelled.
        """
        task, self._task = self._task, None
        if task is None:
            return True
        self._stopping = True
        finished = True
        if self._in_run and finish_wall_s > 0:
            done, _ = await asyncio.wait({task}, timeout=finish_wall_s)
            finished = bool(done)
        elif self._in_run:
            finished = False
        if not task.done():
            task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass
        if not finished:
            log.warning("job_cancelled_in_run", job=self.name)
        return finished

    async def _sleep_until(self, aio: asyncio.AbstractEventLoop, deadline: float) -> None:
        fut: asyncio.Future[None] = aio.create_future()
        def wake() -> None:
            if not fut.done():
                fut.set_result(None)

        handle = aio.call_at(deadline, wake)
        try:
            await fut
        finally:
            handle.cancel()

    async def _run(self, aio: asyncio.AbstractEventLoop) -> None:
        assert self.first_at is not None
        while True:
            await self._sleep_until(aio, self.first_at + self._k * self.period_s)
            if self._stopping:
                return
            d = due(aio.time(), first_at=self.first_at, period_s=self.period_s, next_k=self._k,
                    misfire_grace_s=self.misfire_grace_s)
            self._k = d.next_k
            if d.missed:
                self.stats.missed += d.missed
                log.warning("job_deadlines_missed", job=self.name, missed=d.missed, total=self.stats.missed)
                if self.on_missed is not None:
                    self.on_missed(self.name, d.missed)
            if d.run is None:
                continue
            self.stats.runs += 1
            self.stats.late_max_s = max(self.stats.late_max_s, d.late_s)
            self._in_run = True
            try:
                await self.fn()
            except asyncio.CancelledError:
                raise
            except Exception as err:
                self.stats.failures += 1
                log.error("job_failed", job=self.name, error=f"{type(err).__name__}: {err}")
            finally:
                self._in_run = False
            if self._stopping:
                return
