"""One closed loop through each path (in-process, Modbus TCP, virtual CAN): the same plant trajectory."""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

import can
import numpy as np

from rtmd.drivers.can import ID_TEMPERATURES, CanStation
from rtmd.drivers.can_node import StationCanNode
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import SimStation, StationModel, build_station_model
from rtmd.drivers.station import Station
from tests.drivers.contract import free_port

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
#: Control cycles of the loop and plant seconds between them.
N_CYCLES = 40
CYCLE_S = 5.0   # below the 10 s watchdog: the loop keeps the station alive
SETPOINT_C = 30.0
GAIN_PER_C = 0.1
#: Upper bound on one closed loop's wall time (a hang fails the test instead of blocking it), s.
LOOP_TIMEOUT_S = 60.0


def decide(temps: np.ndarray) -> np.ndarray:
    """A small proportional law on the 14 readings, one heater slaved to each channel in turn."""
    t = np.nan_to_num(temps, nan=SETPOINT_C)
    return np.clip(GAIN_PER_C * (SETPOINT_C - t[np.arange(20) % 14]), 0.0, 1.0)


async def closed_loop(station: Station, model: StationModel,
                      after_write: Callable[[], Awaitable[None]], after_step: Callable[[], Awaitable[None]]
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    assert isinstance(station, Station)          # the runtime-checkable protocol
    if not isinstance(station, CanStation):
        await station.connect()
    await station.set_enable(True)
    readings, duties = [], []
    for _ in range(N_CYCLES):
        snap = await station.read_inputs()
        u = decide(snap.temperatures_c)
        await station.write_duties(u)
        await station.kick_watchdog()
        await after_write()
        model.advance(CYCLE_S)
        await after_step()
        readings.append(snap.temperatures_c)
        duties.append(model.duty_counts.copy())
    await station.close()
    return np.array(readings), np.array(duties), model.plant.T.copy()


async def _nothing() -> None:
    return None


def run_sim() -> Any:
    m = build_station_model("S1", resolution="coarse")
    return asyncio.run(closed_loop(SimStation(m), m, _nothing, _nothing))


def run_modbus() -> Any:
    m = build_station_model("S1", resolution="coarse")
    port = free_port()
    server = StationModbusServer(m, port=port)

    async def go() -> Any:
        await server.start()
        try:
            return await closed_loop(ModbusStation(host="127.0.0.1", port=port, clock=lambda: m.time_s),
                                     m, _nothing, _nothing)
        finally:
            await server.stop()
    return asyncio.run(go())


def run_can() -> Any:
    m = build_station_model("S1", resolution="coarse")
    loop = asyncio.new_event_loop()
    bus = can.Bus(interface="virtual", channel="rtmd-paths", ignore_config=True)
    node = StationCanNode(m, bus)
    node.start(loop)
    client = CanStation(interface="virtual", channel="rtmd-paths", clock=lambda: m.time_s)
    expected: dict[str, Any] = {}

    async def after_write() -> None:     # the duty frames and the kick cross the bus before time moves
        await asyncio.sleep(0)
        wanted = np.rint(expected["u"] * 10000) if "u" in expected else None
        while wanted is not None and not np.array_equal(m.duty_counts, wanted):
            await asyncio.sleep(0.001)
        while m.watchdog_remaining_s() < 10 - 1e-9 or not m.enabled:
            await asyncio.sleep(0.001)

    async def after_step() -> None:      # the station's frames of the new instant reach the client
        node.pump(force=True)
        now = m.time_s
        while not (ID_TEMPERATURES[-1] in client.store.latest
                   and client.store.latest[ID_TEMPERATURES[-1]].at == now):
            await asyncio.sleep(0.001)

    original_write = client.write_duties

    async def write_and_remember(u: np.ndarray) -> None:
        expected["u"] = np.asarray(u)
        await original_write(u)
    client.write_duties = write_and_remember  # type: ignore[method-assign]

    async def go() -> Any:
        connecting = asyncio.ensure_future(client.connect())   # waits for the station's first frames
        await asyncio.sleep(0)           # ...once its bus is open, the station sends them
        await after_step()               # first image of the station reaches the client
        await connecting
        return await asyncio.wait_for(closed_loop(client, m, after_write, after_step), LOOP_TIMEOUT_S)
    try:
        return loop.run_until_complete(go())
    finally:
        node.stop()
        bus.shutdown()
        loop.close()


def test_same_trajectory_through_every_path() -> None:
    sim_r, sim_u, sim_T = run_sim()
    mb_r, mb_u, mb_T = run_modbus()
    can_r, can_u, can_T = run_can()
    assert sim_u.max() > 0 and sim_r[-1].mean() > sim_r[0].mean() + 1.0      # the loop actually heated
    assert sim_u[-1].sum() < sim_u[0].sum()                                   # ...and reacted to it
    for r, u, T in ((mb_r, mb_u, mb_T), (can_r, can_u, can_T)):
        np.testing.assert_array_equal(r, sim_r)
        np.testing.assert_array_equal(u, sim_u)
        np.testing.assert_array_equal(T, sim_T)



