"""Issue 14 items 1, 2, 4, 5 at the daemon: a latched trip ends with the heaters really off.

The loop runs against the in-process simulated station (explicit clock), which is made to misbehave
as a hostile or broken station would (``StationModel.set_misbehaviour``). What is asserted comes
from the station model itself (enable, duty registers, watchdog latch, kicks it received), never
from what the daemon believes.
"""
from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np

from rtmd.daemon.notify import SystemdNotifier
from rtmd.daemon.service import ALARM_OUTPUTS_NOT_OFF
from rtmd.drivers.station import StationProtocolError
from tests.daemon.conftest import TEST_SUPERVISION_S, make_config, make_loop
from tests.daemon.test_service import SHORT

#: Station watchdog of these tests, plant s.
WATCHDOG_S = 30.0
#: Plant s of the run before the fault (heaters energised on the ramp).
WARM_S = 400.0


class StationWatch:
    """Records, per 100 ms station tick, whether any heater is energised, and every kick received."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.energised: list[tuple[float, bool]] = []
        self.kicks: list[float] = []
        real_kick = model.kick_watchdog

        def kick() -> None:
            self.kicks.append(model.time_s)
            real_kick()
        model.kick_watchdog = kick
        model.tick_listeners.append(self._tick)

    def _tick(self, m: Any) -> None:
        self.energised.append((m.time_s, bool(m.contactor_closed and np.any(m._latched_duty > 0))))

    def last_on_after(self, t0: float) -> float | None:
        """Station time of the last energised tick after ``t0`` (None: never energised after it)."""
        on = [t for t, e in self.energised if t >= t0 and e]
        return on[-1] if on else None


async def _heating(cfg: Any, components: Any) -> tuple[Any, Any, Any, StationWatch]:
    """A loop running the short recipe for WARM_S (heaters energised), with a watch on its station."""
    loop, drv, model = make_loop(cfg, components)
    watch = StationWatch(model)
    await drv.start()
    loop.start_recipe(SHORT, drv.t_s)
    await drv.run_until(drv.t_s + WARM_S)
    assert model.enabled and np.any(model.duty_counts > 0), "heating before the fault"
    return loop, drv, model, watch


def _trip_three_sensors(model: Any) -> None:
    for ch in (1, 2, 3):  # min_healthy_control = 4 of 6: sensors_insufficient, a latched trip
        model.set_sensor_fault(ch, "open")


def test_station_refusing_the_off_writes_is_not_kicked_and_its_watchdog_drops_the_heaters(tmp_path: Path,
                                                                                        components) -> None:
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": WATCHDOG_S})

    async def main() -> tuple[Any, ...]:
        loop, drv, model, watch = await _heating(cfg, components)
        model.set_misbehaviour("refuse_output_writes")
        _trip_three_sensors(model)
        t_fault = drv.t_s
        await drv.run_until(t_fault + TEST_SUPERVISION_S)
        assert loop.mode == "fault"
        await drv.run_until(t_fault + WATCHDOG_S + 3 * TEST_SUPERVISION_S)
        status = loop.status(drv.t_s)
        await loop.shutdown("test")
        return watch, model, t_fault, status, loop

    watch, model, t_fault, status, loop = asyncio.run(main())
    kicks_before_off = [t for t in watch.kicks if t_fault < t <= model.time_s and not model.watchdog_tripped]
    assert model.watchdog_tripped, "the station's own watchdog acted"
    last_on = watch.last_on_after(t_fault)
    assert last_on is not None and last_on - t_fault <= WATCHDOG_S + TEST_SUPERVISION_S + 2.0
    trip_t = min(t for t, e in watch.energised if t > t_fault and not e)
    assert not [t for t in watch.kicks if t_fault < t < trip_t], "no kick while the outputs read on"
    assert ALARM_OUTPUTS_NOT_OFF in status["alarms"]
    assert "enable coil reads 1" in status["alarms"][ALARM_OUTPUTS_NOT_OFF]
    assert kicks_before_off == [] or max(kicks_before_off) > trip_t
    assert loop.off_read_back, "once the watchdog dropped the outputs they read back off"


def test_outputs_forced_back_on_while_latched_are_written_off_and_left_to_the_watchdog(tmp_path: Path,
                                                                                      components) -> None:
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": WATCHDOG_S})

    async def main() -> tuple[Any, ...]:
        loop, drv, model, watch = await _heating(cfg, components)
        _trip_three_sensors(model)
        await drv.run_until(drv.t_s + 3 * TEST_SUPERVISION_S)
        assert loop.mode == "fault" and loop.off_read_back and not model.enabled
        kicks_confirmed = len(watch.kicks)
        model.set_misbehaviour("force_outputs_on", duty=0.5)  # a second master on the bus
        t_force = drv.t_s
        writes: list[float] = []
        real = model.write_duty_counts

        def counted(counts: Any, start: int = 0) -> None:
            writes.append(model.time_s)
            real(counts, start)
        model.write_duty_counts = counted
        await drv.run_until(t_force + WATCHDOG_S + 3 * TEST_SUPERVISION_S)
        status = loop.status(drv.t_s)
        await loop.shutdown("test")
        return watch, model, t_force, status, writes, kicks_confirmed

    watch, model, t_force, status, writes, kicks_confirmed = asyncio.run(main())
    assert kicks_confirmed > 0, "latched and confirmed off: kicked"
    assert model.watchdog_tripped and not model.enabled
    last_on = watch.last_on_after(t_force)
    assert last_on is not None and last_on - t_force <= WATCHDOG_S + TEST_SUPERVISION_S + 2.0
    trip_t = min(t for t, e in watch.energised if t > t_force and not e and model.watchdog_tripped) \
        if model.watchdog_tripped else None
    assert trip_t is not None
    assert not [t for t in watch.kicks if t_force < t <= last_on], "no kick while the outputs read on"
    assert any(t_force < t <= last_on for t in writes), "the daemon wrote off again"
    msg = status["alarms"][ALARM_OUTPUTS_NOT_OFF]
    assert "enable coil reads 1" in msg and "duty registers" in msg and "U1=0.50" in msg


def test_frozen_heartbeat_is_station_stale_within_its_timeout_not_bus_loss(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": WATCHDOG_S, "bus_loss_timeout_s": 200.0})

    async def main() -> tuple[Any, ...]:
        loop, drv, model, watch = await _heating(cfg, components)
        model.set_misbehaviour("freeze_heartbeat")
        t_fault = drv.t_s
        await drv.run_until(t_fault + 60.0)
        alarms, mode = loop.alarm_messages(), loop.mode
        await loop.shutdown("test")
        return watch, loop, t_fault, alarms, mode

    watch, loop, t_fault, alarms, mode = asyncio.run(main())
    assert mode == "fault"  # latched before the stop (after it the mode is stopping)
    assert "station_stale" in alarms and "bus_loss" not in alarms
    # stale after the driver's 3 s freshness limit (or the safety layer's two ticks), acted on that tick
    limit = max(3.0, loop.safety_settings.heartbeat_timeout_s) + TEST_SUPERVISION_S + 2.0
    last_on = watch.last_on_after(t_fault)
    assert last_on is not None and last_on - t_fault <= limit


def test_watchdog_rearm_that_never_reads_back_alarms_counts_and_trips(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": WATCHDOG_S})
    n = 3

    async def main() -> tuple[Any, ...]:
        loop, drv, model, _ = await _heating(cfg, components)
        model.set_misbehaviour("watchdog_timeout_ignored")  # HR 30 reads 0 and ignores writes
        t_fault = drv.t_s
        seen: list[tuple[float, list[str], str]] = []

        def on_tick(t: float) -> None:
            seen.append((t, sorted(loop.alarm_messages()), loop.mode))
        await drv.run_until(t_fault + (n + 3) * TEST_SUPERVISION_S, on_tick=on_tick)
        metrics = loop.metrics.exposition().decode()
        await loop.shutdown("test")
        return seen, metrics, t_fault, model

    seen, metrics, t_fault, model = asyncio.run(main())
    first_alarm = next(t for t, a, _ in seen if "watchdog_rearm_failed" in a)
    trip = next(t for t, a, m in seen if "watchdog_not_armed" in a)
    assert first_alarm <= t_fault + 2 * TEST_SUPERVISION_S + 1e-6
    assert trip <= t_fault + (n + 1) * TEST_SUPERVISION_S + 1e-6
    assert next(m for t, _, m in seen if t == trip) == "fault"
    line = next(ln for ln in metrics.splitlines() if ln.startswith("rtmd_watchdog_rearm_failures_total "))
    assert float(line.split()[1]) >= n
    assert not model.enabled


def test_a_station_whose_reads_fail_is_not_kicked_while_the_daemon_is_blind(tmp_path: Path, components) -> None:
    # A station that answers reads with garbage but applies the writes it receives (a Modbus server
    # whose replies are corrupted does: fault matrix, answer_garbage). While its reads fail, before
    # the bus-loss timeout, the daemon sees nothing of the mold: a kick then would feed the station's
    # watchdog for a controller that is blind, so the watchdog must run from the last good read.
    bus_loss_s = 20.0
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": WATCHDOG_S, "bus_loss_timeout_s": bus_loss_s})

    async def main() -> tuple[Any, ...]:
        loop, drv, model, watch = await _heating(cfg, components)

        async def garbage() -> Any:
            raise StationProtocolError("garbage reply", where="inputs")

        loop.station.read_inputs = garbage
        pings: list[tuple[str, ...]] = []
        loop.notifier = SystemdNotifier(env={"WATCHDOG_USEC": "2"})  # WATCHDOG=1 on every tick that may
        loop.notifier.notify = lambda *fields: pings.append(fields) or True  # type: ignore[method-assign]
        t_fault = drv.t_s
        await drv.run_until(t_fault + bus_loss_s - TEST_SUPERVISION_S)
        blind_mode = loop.mode
        await loop.shutdown("test")
        return watch, t_fault, blind_mode, pings

    watch, t_fault, blind_mode, pings = asyncio.run(main())
    # systemd's watchdog is still told the loop is alive: a bus fault is no hang a restart would cure
    assert sum("WATCHDOG=1" in f for f in pings) >= 2, pings
    assert [t for t in watch.kicks if t < t_fault], "kicked while it could read"
    assert not [t for t in watch.kicks if t > t_fault], f"kicked blind at {[t for t in watch.kicks if t > t_fault]}"
    assert blind_mode in ("auto", "fault"), blind_mode
