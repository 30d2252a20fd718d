"""The control loop over Modbus TCP against the simulated station's server (drivers/modbus_server.py).

The server runs in-process on 127.0.0.1 over a StationModel that the explicit clock advances: the
loop sees the station only through the wire (registers, coils, exception replies, dropped sockets).
"""
from __future__ import annotations

import asyncio
import socket
from pathlib import Path

import numpy as np

from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import ControlLoop, ExplicitClockDriver
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import build_station_model
from tests.daemon.conftest import SHORT, TEST_PLANT_CYCLES, make_config

#: Plant time of the recipe run over Modbus, s (ramp 360 s, then hold 35 C).
MODBUS_RUN_S = 1200
#: Bus-loss timeout of the bus-loss test, plant s (two failed supervision reads, then the trip).
BUS_LOSS_S = 8.0
#: Wall pause between ticks while waiting for the client's reconnect backoff, s.
RECONNECT_PAUSE_WALL_S = 0.25


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (pymodbus' listener cannot bind port 0)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def modbus_loop(cfg, components, port: int):
    model = build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES)
    server = StationModbusServer(model, port=port)
    station = ModbusStation(host="127.0.0.1", port=port, watchdog_timeout_s=cfg.station.watchdog_timeout_s)
    loop = ControlLoop(cfg, station, components)
    return loop, ExplicitClockDriver(loop, model), model, server, station


def test_short_recipe_over_modbus_tcp(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model, server, _ = modbus_loop(cfg, components, free_port())
        await server.start()
        try:
            await drv.start()
            loop.start_recipe(SHORT, drv.t_s)
            await drv.run_until(drv.t_s + MODBUS_RUN_S)
            st = loop.status(drv.t_s)
            await loop.shutdown("test")
        finally:
            await server.stop()
        return st, model

    st, model = asyncio.run(main())
    assert st["mode"] == "auto" and not st["alarms"], st["alarms"]
    # shut down mid-run: heaters off through the wire, the run kept resumable
    assert not model.enabled and np.all(model.duty_counts == 0) and not model.watchdog_tripped
    info = RecordsReader(cfg.records.path).run(-1)
    assert info.status == "stopped"
    cyc = RecordsReader(cfg.records.path).cycles(info.id)
    np.testing.assert_allclose(np.diff(cyc["t_s"]), 200.0)
    assert len(cyc["t_s"]) == MODBUS_RUN_S // 200  # one per Ts after the start, none lost
    hold = cyc["t_s"] >= 800.0
    assert np.max(np.abs(cyc["readings_c"][hold][:, :6] - 35.0)) < 1.5


def test_bus_loss_trips_the_station_watchdog_acts_and_reset_needs_the_reconnect(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, station={"bus_loss_timeout_s": BUS_LOSS_S})

    async def main():
        loop, drv, model, server, station = modbus_loop(cfg, components, free_port())
        await server.start()
        try:
            await drv.start()
            loop.start_recipe(SHORT, drv.t_s)
            await drv.run_until(drv.t_s + 300.0)
            assert model.enabled and model.duty_counts.max() > 0
            await server.stop()  # the cable is pulled
            t_cut = drv.t_s
            await drv.run_until(t_cut + BUS_LOSS_S + cfg.service.supervision_period_s)
            st_lost = loop.status(drv.t_s)
            # the daemon cannot write any more: the station's own watchdog drops the outputs
            await drv.run_until(t_cut + cfg.station.watchdog_timeout_s + 2 * cfg.service.supervision_period_s)
            tripped = (model.watchdog_tripped, model.enabled, int(model.duty_counts.max()))
            refused = None
            try:
                await loop.command("reset", {}, drv.t_s)
            except RuntimeError as err:
                refused = str(err)
            await server.start()  # the cable is back: reconnect with backoff, watchdog re-armed
            for _ in range(40):
                await asyncio.sleep(RECONNECT_PAUSE_WALL_S)
                await drv.run_until(drv.t_s + cfg.service.supervision_period_s)
                if loop._last_read_ok_t is not None and loop._last_read_ok_t >= drv.t_s:
                    break
            res = await loop.command("reset", {}, drv.t_s)
            st = loop.status(drv.t_s)
            await loop.shutdown("test")
        finally:
            await server.stop()
        return st_lost, tripped, refused, res, st, station, model

    st_lost, tripped, refused, res, st, station, model = asyncio.run(main())
    assert st_lost["mode"] == "fault" and "bus_loss" in st_lost["alarms"]
    assert tripped == (True, False, 0)
    assert refused is not None and "cannot read the station" in refused
    assert station.reconnects >= 1 and model.watchdog_timeout_s == cfg.station.watchdog_timeout_s
    assert res["mode"] == "idle" and "bus_loss" in res["cleared"] and "watchdog_tripped" in res["cleared"]
    assert not model.watchdog_tripped and not model.enabled
    assert st["mode"] == "idle" and not st["alarms"]
