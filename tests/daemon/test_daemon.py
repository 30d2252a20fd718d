"""``Daemon`` with the real APScheduler (AsyncIOScheduler) on the wall clock at a time scale.

The sim station's model is driven by its own wall-clock ModelClock at the same time scale, so the
schedule, the supervision period and the station's watchdog all run in (scaled) real time.
"""
from __future__ import annotations

import asyncio
import gc
from pathlib import Path

import numpy as np

from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import Daemon
from tests.daemon.conftest import timed_daemon_bench

#: Plant seconds per wall second: Ts = 200 s is 2 s of wall time, supervision 5 s is 50 ms.
TIME_SCALE = 100.0
#: Station watchdog, plant s (1 s of wall time at TIME_SCALE: the daemon's floor).
WATCHDOG_S = 100.0
#: Wall time the daemon runs, s (about 3 control cycles).
RUN_WALL_S = 5.0
#: Plant-time jitter allowed between two scheduled cycles, s (20 ms of wall time, a loaded CI host).
CYCLE_JITTER_S = 0.02 * TIME_SCALE
#: Fewer objects than the imported modules' alone would mean the start-up heap was not frozen.
MIN_FROZEN_OBJECTS = 10_000


def test_daemon_runs_the_schedule_at_a_time_scale_and_stops_with_heaters_off(tmp_path: Path, components) -> None:
    cfg, model, station = timed_daemon_bench(tmp_path, watchdog_s=WATCHDOG_S, time_scale=TIME_SCALE)

    async def main():
        daemon = Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components)
        assert daemon.loop.safety_settings.time_scale == TIME_SCALE  # wall-time allowances scale with S
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(RUN_WALL_S)
        st = daemon.loop.status(daemon.plant_time())
        heating = (model.enabled, int(model.duty_counts.max()), model.watchdog_tripped)
        frozen = gc.get_freeze_count()
        daemon.request_stop("test over")
        rc = await asyncio.wait_for(task, timeout=10.0)
        return rc, st, heating, frozen

    rc, st, heating, frozen = asyncio.run(main())
    assert rc == 0
    # the start-up's heap is out of the collector's reach: the daemon, its model and matrices at least
    assert frozen > MIN_FROZEN_OBJECTS, frozen
    assert st["mode"] == "auto" and st["recipe"] == "short" and not st["alarms"], st
    assert heating[0] and heating[1] > 0 and not heating[2]  # heating, the watchdog kept alive by the ticks
    assert not model.enabled and np.all(model.duty_counts == 0)  # stop: heaters off
    reader = RecordsReader(cfg.records.path)
    info = reader.run(-1)
    assert info.status == "stopped" and info.reason == "test over"
    cyc = reader.cycles(info.id)
    n_expected = RUN_WALL_S * TIME_SCALE / 200.0
    assert n_expected - 1 <= len(cyc["t_s"]) <= n_expected + 1
    assert np.all(np.abs(np.diff(cyc["t_s"]) - 200.0) < CYCLE_JITTER_S)  # one cycle per Ts, never twice
