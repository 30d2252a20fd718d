"""Periodic jobs on the event loop's monotonic clock: deadlines, coalescing, misfires, no overlap."""
from __future__ import annotations

import asyncio
import math

import pytest

from rtmd.daemon.schedule import PeriodicJob, due

#: Period of the real-loop tests, s (short: the tests run in about a second of wall time; a 0.4
#: period grace is 40 ms, what a loaded 2-core host keeps).
PERIOD_S = 0.1


def test_nothing_is_due_before_the_deadline() -> None:
    d = due(0.99, first_at=0.0, period_s=1.0, next_k=1, misfire_grace_s=0.5)
    assert d.run is None and d.next_k == 1 and d.missed == 0


def test_on_time_deadline_runs_and_the_next_is_the_following_one() -> None:
    d = due(3.1, first_at=0.0, period_s=1.0, next_k=3, misfire_grace_s=0.5)
    assert (d.run, d.next_k, d.missed) == (3, 4, 0)
    assert d.late_s == pytest.approx(0.1)


def test_several_passed_deadlines_coalesce_into_the_latest() -> None:
    # woke at 7.2 while deadline 3 was awaited: 3..6 never run, 7 runs 0.2 s late
    d = due(7.2, first_at=0.0, period_s=1.0, next_k=3, misfire_grace_s=0.5)
    assert (d.run, d.next_k, d.missed) == (7, 8, 4)
    assert d.late_s == pytest.approx(0.2)


def test_latest_deadline_past_the_grace_is_skipped_too() -> None:
    d = due(7.8, first_at=0.0, period_s=1.0, next_k=3, misfire_grace_s=0.5)
    assert (d.run, d.next_k, d.missed) == (None, 8, 5)


def test_infinite_grace_always_runs_the_latest() -> None:
    d = due(7.999, first_at=0.0, period_s=1.0, next_k=0, misfire_grace_s=math.inf)
    assert (d.run, d.next_k, d.missed) == (7, 8, 7)


def test_deadlines_are_start_plus_k_periods_without_rounding_drift() -> None:
    # 10^6 periods of 0.1 s: the deadline is first_at + k * period, not a sum of 10^6 increments
    k = 10 ** 6
    d = due(1234.5 + k * 0.1, first_at=1234.5, period_s=0.1, next_k=k, misfire_grace_s=0.0)
    assert d.run == k and d.missed == 0


@pytest.mark.parametrize("kw, match", [({"period_s": 0.0}, "period_s"), ({"misfire_grace_s": -1.0}, "misfire")])
def test_bad_settings_are_named(kw: dict, match: str) -> None:
    args = {"first_at": 0.0, "period_s": 1.0, "next_k": 0, "misfire_grace_s": 0.5} | kw
    with pytest.raises(ValueError, match=match):
        due(1.0, **args)
    with pytest.raises(ValueError, match=match):
        PeriodicJob("j", lambda: asyncio.sleep(0), period_s=args["period_s"], misfire_grace_s=args["misfire_grace_s"])


def test_job_keeps_the_grid_never_overlaps_and_coalesces_a_long_run() -> None:
    """A run that takes 3.5 periods: no second run starts meanwhile, the missed deadlines collapse
    into one, and later runs still start on the grid first_at + k * period."""
    starts: list[float] = []
    active = [0]
    peak = [0]
    missed: list[int] = []

    async def main() -> PeriodicJob:
        aio = asyncio.get_running_loop()

        async def work() -> None:
            starts.append(aio.time())
            active[0] += 1
            peak[0] = max(peak[0], active[0])
            await asyncio.sleep(3.5 * PERIOD_S if len(starts) == 3 else 0.0)
            active[0] -= 1

        job = PeriodicJob("test", work, period_s=PERIOD_S, misfire_grace_s=0.4 * PERIOD_S,
                          on_missed=lambda _name, n: missed.append(n))
        job.start(aio.time() + PERIOD_S)
        await asyncio.sleep(10.5 * PERIOD_S)
        await job.stop(finish_wall_s=1.0)
        return job

    job = asyncio.run(main())
    assert peak[0] == 1  # max_instances = 1
    first = job.first_at
    ks = [(t - first) / PERIOD_S for t in starts]
    # every start within a fraction of a period after its grid point (a loaded host may lag)
    assert all(0.0 <= k - round(k) < 0.5 for k in ks), ks
    ks = [round(k) for k in ks]
    assert ks[:3] == [0, 1, 2]
    # the run of deadline 2 ended at 5.5 periods: 3 and 4 coalesced, 5 then 0.5 period late (> the
    # 0.4 grace) skipped as well, so the next run is deadline 6, on time
    assert ks[3] == 6
    assert len(ks) == len(set(ks))  # no deadline ran twice
    assert sum(missed) == job.stats.missed >= 3


def test_failing_run_is_counted_and_the_schedule_goes_on() -> None:
    calls = [0]

    async def main() -> PeriodicJob:
        async def work() -> None:
            calls[0] += 1
            raise RuntimeError("boom")

        job = PeriodicJob("failing", work, period_s=PERIOD_S, misfire_grace_s=PERIOD_S)
        job.start()
        await asyncio.sleep(3.5 * PERIOD_S)
        await job.stop()
        return job

    job = asyncio.run(main())
    assert calls[0] >= 3 and job.stats.failures == calls[0] and not job.running


def test_stop_lets_a_run_in_flight_finish_and_starts_no_new_one() -> None:
    log: list[str] = []

    async def main() -> bool:
        async def work() -> None:
            log.append("start")
            await asyncio.sleep(2 * PERIOD_S)
            log.append("end")

        job = PeriodicJob("slow", work, period_s=PERIOD_S / 2, misfire_grace_s=math.inf)
        job.start()
        await asyncio.sleep(PERIOD_S / 4)
        job.halt()
        finished = await job.stop(finish_wall_s=1.0)
        await asyncio.sleep(2 * PERIOD_S)
        return finished

    assert asyncio.run(main()) is True
    assert log == ["start", "end"]
