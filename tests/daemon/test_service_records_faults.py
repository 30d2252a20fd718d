"""The loop when its records or its checkpoint cannot be written (full disk): one latched
``records_unwritable`` alarm with the file and the error, heaters off, a stop that completes every
step and says the records were lost; and the saturation report."""
from __future__ import annotations

import asyncio
import errno
import os
from pathlib import Path

import numpy as np
import structlog

from rtmd.daemon import checkpoint as checkpoint_module
from rtmd.daemon.metrics import SATURATED_DUTY, DaemonMetrics, saturated_fraction
from rtmd.daemon.service import ALARM_RECORDS_UNWRITABLE, EXIT_RECORDS_UNWRITABLE, Daemon
from tests.daemon.conftest import SHORT, make_config, make_loop, timed_daemon_bench
from tests.daemon.test_records import DISK_FULL, FullDiskConnection

#: Control cycles run while the records stay unwritable (each would have logged once before the fix).
LATCHED_CYCLES = 4


def _records_gauge(metrics: DaemonMetrics) -> float | None:
    return metrics.registry.get_sample_value("rtmd_trip_active", {"code": ALARM_RECORDS_UNWRITABLE})


def test_a_full_records_disk_latches_one_alarm_heaters_off_and_the_stop_completes(tmp_path: Path,
                                                                                  components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = make_loop(cfg, components)
        assert _records_gauge(loop.metrics) == 0.0  # pre-created with every code
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 3 * loop.Ts_s)
        assert model.enabled and model.duty_counts.max() > 0
        real = loop.recorder._db
        loop.recorder._db = FullDiskConnection(real)
        with structlog.testing.capture_logs() as logs:
            await drv.run_until(drv.t_s + (LATCHED_CYCLES + 1) * loop.Ts_s)
        st = loop.status(drv.t_s)
        assert st["mode"] == "fault" and not model.enabled and np.all(model.duty_counts == 0)
        msg = st["alarms"][ALARM_RECORDS_UNWRITABLE]
        assert DISK_FULL in msg and str(cfg.records.path) in msg and "rollback" not in msg, msg
        assert "control_cycle_failed" not in st["alarms"]
        failed = [e for e in logs if e["event"] == "control_cycle_failed"]
        latched = [e for e in logs if e["event"] == "fault_latched"]
        assert len(failed) == 1 and len(latched) == 1, [e["event"] for e in logs]
        assert latched[0]["reason"].startswith(f"{ALARM_RECORDS_UNWRITABLE}: ")
        assert loop.metrics.registry.get_sample_value("rtmd_cycle_failures_total") == 1.0
        assert _records_gauge(loop.metrics) == 1.0
        # SIGTERM: every step runs though the records' are refused; no exception escapes
        with structlog.testing.capture_logs() as stop_logs:
            await loop.shutdown("SIGTERM")
        assert loop.records_lost and any(DISK_FULL in e for e in loop.records_errors)
        steps = [e["step"] for e in stop_logs if e["event"] == "shutdown_step_failed"]
        assert steps == [f"mark run {loop.recorder.run_id} stopped", "close records"], stop_logs
        stopped = [e for e in stop_logs if e["event"] == "daemon_stopped"]
        assert stopped and stopped[0]["records_lost"] and DISK_FULL in stopped[0]["error"]
        assert not model.enabled and np.all(model.duty_counts == 0)
        assert not loop.station.connected  # the station was closed after the records step failed

    asyncio.run(main())


def test_a_failed_checkpoint_write_is_a_records_alarm_with_the_file(tmp_path: Path, components, monkeypatch) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 3 * loop.Ts_s)
        assert model.enabled

        def full(_fd: int) -> None:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(checkpoint_module.os, "fsync", full)
        with structlog.testing.capture_logs() as logs:
            await drv.run_until(drv.t_s + LATCHED_CYCLES * loop.Ts_s)
        st = loop.status(drv.t_s)
        assert st["mode"] == "fault" and not model.enabled and np.all(model.duty_counts == 0)
        msg = st["alarms"][ALARM_RECORDS_UNWRITABLE]
        assert str(cfg.checkpoint.path) in msg and os.strerror(errno.ENOSPC) in msg, msg
        assert len([e for e in logs if e["event"] == "fault_latched"]) == 1
        assert len([e for e in logs if e["event"] == "control_cycle_failed"]) == 1
        await loop.shutdown("test")
        assert loop.records_lost

    asyncio.run(main())


#: The daemon of the exit-status test: plant s per wall s, station watchdog plant s, wall s before
#: the disk fills and after it.
TIME_SCALE = 100.0
WATCHDOG_S = 100.0
BEFORE_WALL_S = 1.0
AFTER_WALL_S = 3.0


def test_the_daemon_exits_with_the_records_status_when_its_records_fail(tmp_path: Path, components) -> None:
    cfg, model, station = timed_daemon_bench(tmp_path, watchdog_s=WATCHDOG_S, time_scale=TIME_SCALE)

    async def main():
        daemon = Daemon(cfg, time_scale=TIME_SCALE, station=station, components=components)
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(BEFORE_WALL_S)
        daemon.loop.recorder._db = FullDiskConnection(daemon.loop.recorder._db)
        await asyncio.sleep(AFTER_WALL_S)
        st = daemon.loop.status(daemon.plant_time())
        daemon.request_stop("SIGTERM")
        return await asyncio.wait_for(task, timeout=10.0), st

    rc, st = asyncio.run(main())
    assert rc == EXIT_RECORDS_UNWRITABLE != 0
    assert st["mode"] == "fault" and ALARM_RECORDS_UNWRITABLE in st["alarms"], st
    assert not model.enabled and np.all(model.duty_counts == 0)


def test_saturation_gauge_and_status_report_the_heaters_at_full_duty(tmp_path: Path, components) -> None:
    n = 20
    metrics = DaemonMetrics(sensor_ids=["T1"], sensor_roles=["control"], heater_ids=[f"U{j + 1}" for j in range(n)])
    gauge = "rtmd_heaters_saturated_ratio"
    assert metrics.registry.get_sample_value(gauge) == 0.0
    u = np.full(n, 0.5)
    u[:5] = 1.0
    u[5] = SATURATED_DUTY          # at the threshold: full duty
    u[6] = SATURATED_DUTY - 0.01   # below it: not
    metrics.set_duties(u, np.ones(n))
    assert metrics.registry.get_sample_value(gauge) == 6 / n
    metrics.set_duties(np.zeros(n), np.ones(n))
    assert metrics.registry.get_sample_value(gauge) == 0.0
    assert saturated_fraction([]) == 0.0

    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        duties = np.zeros(n)
        duties[[0, 3]] = 1.0
        await loop.command("manual", {"duties": duties.tolist()}, drv.t_s)
        with structlog.testing.capture_logs() as logs:
            await drv.run_until(drv.t_s + loop.Ts_s)
        st = loop.status(drv.t_s)
        assert st["saturated"] == 2 / n and st["saturated_heaters"] == ["U1", "U4"]
        assert loop.metrics.registry.get_sample_value(gauge) == 2 / n
        cycles = [e for e in logs if e["event"] == "control_cycle"]
        assert cycles and cycles[-1]["saturated"] == 2 / n
        await loop.shutdown("test")
        assert not loop.records_lost

    asyncio.run(main())
