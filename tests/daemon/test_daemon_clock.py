"""A step of the wall clock mid-run moves nothing the daemon schedules (issue 7, finding 1).

The daemon is given a wall clock that jumps by +1 h or -1 h while it runs (``time.time`` is
stepped the same way for every module that reads it). The control cycles must keep the plant rate
(one per Ts, on the grid), the supervision must keep kicking the station's watchdog and systemd's,
and no alarm may come of it.
"""
from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.notify import SystemdNotifier
from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import Daemon
from tests.daemon.conftest import timed_daemon_bench

#: Plant seconds per wall second: Ts = 200 s is 2 s of wall time, supervision 5 s is 50 ms.
TIME_SCALE = 100.0
#: Station watchdog, plant s (1 s of wall time at TIME_SCALE).
WATCHDOG_S = 100.0
#: Wall time the daemon runs, s (3 control cycles after the first), and when the clock jumps.
RUN_WALL_S = 6.5
JUMP_AT_WALL_S = 1.0
#: Plant-time jitter allowed between two scheduled cycles, s (20 ms of wall time, a loaded CI host).
CYCLE_JITTER_S = 0.02 * TIME_SCALE
#: systemd's WatchdogSec of the fake notifier, us (WATCHDOG=1 every 0.1 s of wall time).
WATCHDOG_USEC = 200_000


class SteppedWallClock:
    """``time.time`` plus an offset that the test steps."""

    def __init__(self) -> None:
        self.real = time.time
        self.offset_s = 0.0

    def __call__(self) -> float:
        return self.real() + self.offset_s


class RecordingNotifier(SystemdNotifier):
    """A notifier whose messages are kept with their monotonic time instead of being sent."""

    def __init__(self) -> None:
        super().__init__(env={"WATCHDOG_USEC": str(WATCHDOG_USEC)})
        self.sent: list[tuple[float, tuple[str, ...]]] = []

    def notify(self, *fields: str) -> bool:
        self.sent.append((time.monotonic(), fields))
        return True


@pytest.mark.parametrize("jump_s", [3600.0, -3600.0], ids=["forward_1h", "back_1h"])
def test_wall_clock_jump_mid_run_keeps_the_plant_rate_and_raises_no_alarm(
        tmp_path: Path, components, monkeypatch: pytest.MonkeyPatch, jump_s: float) -> None:
    cfg, model, station = timed_daemon_bench(tmp_path, watchdog_s=WATCHDOG_S, time_scale=TIME_SCALE)
    wall = SteppedWallClock()
    monkeypatch.setattr(time, "time", wall)
    notifier = RecordingNotifier()

    async def main():
        daemon = Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components, notifier=notifier,
                        wall_clock=wall)
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(JUMP_AT_WALL_S)
        jumped_at = time.monotonic()
        wall.offset_s = jump_s
        await asyncio.sleep(RUN_WALL_S - JUMP_AT_WALL_S)
        st = daemon.loop.status(daemon.plant_time())
        heating = (model.enabled, int(model.duty_counts.max()), model.watchdog_tripped)
        missed = daemon.jobs["control_cycle"].stats.missed
        wall_jobs = [(j.id, str(j.trigger)) for j in daemon.scheduler.get_jobs()]
        assert "\nrtmd_time_scale 100.0\n" in daemon.loop.metrics.exposition().decode()
        daemon.request_stop("test over")
        rc = await asyncio.wait_for(task, timeout=10.0)
        return rc, st, heating, missed, jumped_at, wall_jobs

    rc, st, heating, missed, jumped_at, wall_jobs = asyncio.run(main())
    assert rc == 0
    # APScheduler holds only the wall-clock job: the daily records housekeeping on a cron trigger
    assert [j for j, _ in wall_jobs] == ["records_housekeeping"] and "cron" in wall_jobs[0][1]
    assert st["mode"] == "auto" and not st["alarms"], st
    assert heating[0] and heating[1] > 0 and not heating[2]  # still heating, station watchdog kept alive
    assert missed == 0
    reader = RecordsReader(cfg.records.path)
    cyc = reader.cycles(reader.run(-1).id)
    n_expected = RUN_WALL_S * TIME_SCALE / 200.0
    assert n_expected - 1 <= len(cyc["t_s"]) <= n_expected + 1
    assert np.all(np.abs(np.diff(cyc["t_s"]) - 200.0) < CYCLE_JITTER_S)  # one per Ts across the jump
    assert np.all(np.isin(cyc["mode"], ["auto"]))
    # the records' wall column did take the jump (the clock was really stepped)
    assert np.any(np.abs(np.diff(cyc["wall"]) - 2.0 - jump_s) < 1.0)
    # WATCHDOG=1 to systemd went on after the jump, at its interval
    kicks = np.array([t for t, f in notifier.sent if "WATCHDOG=1" in f])
    after = kicks[kicks > jumped_at]
    assert after.size >= (RUN_WALL_S - JUMP_AT_WALL_S) / (WATCHDOG_USEC / 2e6) * 0.5
    assert np.max(np.diff(after)) < 1.0
