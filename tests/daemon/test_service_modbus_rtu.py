"""The control loop over Modbus RTU on a serial line (issue 18, item 8): the station's RTU server on one
end of a socat pty pair, the daemon's RTU backend (drivers/modbus.py) on the other; the cable pulled
by ending socat.

As the TCP tests (test_service_modbus.py): the StationModel is advanced by the explicit clock and
the loop sees the station only through the line. Assertions are on the station model (what the
heaters really do), not on what the daemon believes.
"""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import ControlLoop, ExplicitClockDriver
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import build_station_model
from rtmd.drivers.station import open_station
from tests.daemon.conftest import SHORT, TEST_PLANT_CYCLES, make_config
from tests.drivers import test_modbus_rtu
from tests.drivers.test_modbus_rtu import PTY_PARITY, RTU_TIMEOUT_S, PtyCable

#: the pty cable fixture of the RTU driver tests, used here by name
cable = test_modbus_rtu.cable

#: Bus-loss timeout, plant s (two failed supervision reads of 5 s, then the trip).
BUS_LOSS_S = 8.0
#: Plant time run before the cable is pulled: the first cycle, then the next Ts (two control cycles).
RUN_BEFORE_PULL_S = 400.0



def _rtu_loop(cfg, components, cable: PtyCable):
    """The station model, its RTU server on the cable's station end, and a ControlLoop over the daemon's
    RTU station built from ``cfg`` as Daemon builds it (explicit clock)."""
    model = build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES)
    server = StationModbusServer(model, serial_port=cable.station, parity=PTY_PARITY)
    station = open_station(cfg.station.backend, **cfg.station.options,
                           watchdog_timeout_s=cfg.station.watchdog_timeout_s)
    loop = ControlLoop(cfg, station, components)
    return model, server, station, loop, ExplicitClockDriver(loop, model)


def test_the_daemon_controls_over_rtu_and_a_pulled_cable_ends_in_bus_loss_with_heaters_off(
        tmp_path: Path, components, cable: PtyCable) -> None:
    # the daemon's station as a config file gives it (validated by ModbusOptions), built as Daemon builds it
    cfg = make_config(tmp_path, station={
        "backend": "modbus", "bus_loss_timeout_s": BUS_LOSS_S,
        "options": {"serial_port": cable.daemon, "parity": PTY_PARITY, "timeout_s": RTU_TIMEOUT_S, "retries": 0,
                    "backoff_initial_s": 0.05, "backoff_max_s": 0.2}})
    model, server, station, loop, drv = _rtu_loop(cfg, components, cable)
    assert isinstance(station, ModbusStation) and station.address == f"{cable.daemon} (RTU)"

    async def main():
        await server.start()
        try:
            await drv.start()
            loop.start_recipe(SHORT, drv.t_s)
            await drv.run_until(drv.t_s + RUN_BEFORE_PULL_S)
            st_run = loop.status(drv.t_s)
            on = (model.enabled, model.duty_counts.copy(), model.watchdog_timeout_s, model.watchdog_tripped)
            cable.pull()
            t_cut = drv.t_s
            await drv.run_until(t_cut + BUS_LOSS_S + cfg.service.supervision_period_s)
            st_lost = loop.status(drv.t_s)
            # the daemon's heaters-off writes cannot reach the station: its own watchdog drops the outputs
            await drv.run_until(t_cut + cfg.station.watchdog_timeout_s + 2 * cfg.service.supervision_period_s)
            off = (model.watchdog_tripped, model.enabled, int(model.duty_counts.max()))
            await loop.shutdown("test")
        finally:
            await server.stop()
        return st_run, on, st_lost, off

    st_run, on, st_lost, off = asyncio.run(main())
    # a full control cycle over RTU: auto, no alarm, the station armed and driven with the daemon's duties
    assert st_run["mode"] == "auto" and not st_run["alarms"], st_run["alarms"]
    enabled, counts, armed, tripped = on
    assert enabled and not tripped and armed == cfg.station.watchdog_timeout_s
    np.testing.assert_array_equal(counts, np.round(np.asarray(list(st_run["duties"].values())) * 10000))
    assert counts.max() > 0
    reader = RecordsReader(cfg.records.path)
    cyc = reader.cycles(reader.run(-1).id)
    assert len(cyc["t_s"]) >= 2 and cyc["mode"][:2] == ["auto", "auto"]
    # cable pulled: bus loss latched, and the station itself has its heaters off
    assert st_lost["mode"] == "fault" and "bus_loss" in st_lost["alarms"], st_lost["alarms"]
    assert off == (True, False, 0)


def test_exception_replies_over_rtu_latch_a_fault_and_the_station_ends_with_heaters_off(
        tmp_path: Path, components, cable: PtyCable) -> None:
    cfg = make_config(tmp_path, station={
        "backend": "modbus",
        "options": {"serial_port": cable.daemon, "parity": PTY_PARITY, "timeout_s": RTU_TIMEOUT_S, "retries": 0,
                    "backoff_initial_s": 0.05, "backoff_max_s": 0.2}})
    model, server, station, loop, drv = _rtu_loop(cfg, components, cable)

    async def main():
        await server.start()
        try:
            await drv.start()
            loop.start_recipe(SHORT, drv.t_s)
            await drv.run_until(drv.t_s + RUN_BEFORE_PULL_S)
            on = (model.enabled, int(model.duty_counts.max()))
            # the station answers every duty and enable write with exception 4 (device failure)
            model.set_misbehaviour("refuse_output_writes", code=4)
            t0 = drv.t_s
            await drv.run_until(t0 + cfg.model.Ts_s)
            st = loop.status(drv.t_s)
            await drv.run_until(t0 + cfg.model.Ts_s + cfg.station.watchdog_timeout_s
                                + 2 * cfg.service.supervision_period_s)
            off = (model.watchdog_tripped, model.enabled, int(model.duty_counts.max()))
            await loop.shutdown("test")
        finally:
            await server.stop()
        return on, st, off

    on, st, off = asyncio.run(main())
    assert on[0] and on[1] > 0
    assert st["mode"] == "fault", st
    assert any("exception code 4" in msg or "code 4" in msg for msg in st["alarms"].values()), st["alarms"]
    assert off == (True, False, 0)
