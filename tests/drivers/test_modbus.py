"""ModbusStation against the simulated station's Modbus TCP server (loopback, port chosen at runtime)."""
from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtmd.drivers.codec import InputImage
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import StationModel, build_station_model
from rtmd.drivers.station import (
    StaleDataError,
    StationConnectionError,
    StationExceptionReply,
    StationProtocolError,
    StationTimeout,
    StationValueError,
    open_station,
)
from tests.drivers.contract import expected_channel, expected_status, free_port, rig_fixtures, temperature_words

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
REQUEST_TIMEOUT_S = 0.15


class Rig:
    """A server over a model and a connected client, in one private event loop."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.model: StationModel = build_station_model("S1", resolution="coarse")
        self.port = free_port()
        self.server = StationModbusServer(self.model, port=self.port)
        self.client = self.new_client()
        self.run(self.server.start())
        self.run(self.client.connect())

    def new_client(self, **kw: Any) -> ModbusStation:
        opts: dict[str, Any] = dict(host="127.0.0.1", port=self.port, timeout_s=REQUEST_TIMEOUT_S, retries=0,
                                    backoff_initial_s=0.05, backoff_max_s=0.2, watchdog_timeout_s=10,
                                    clock=lambda: self.model.time_s)
        opts.update(kw)
        return ModbusStation(**opts)

    def run(self, coro: Any) -> Any:
        return self.loop.run_until_complete(coro)

    def raw(self, method: str, *args: Any, **kw: Any) -> Any:
        """A raw pymodbus request through the client's connection (for the contract's error cases)."""
        return self.run(getattr(self.client._client, method)(*args, device_id=1, **kw))

    def close(self) -> None:
        self.run(self.client.close())
        self.run(self.server.stop())
        self.loop.close()


rig, shared_rig = rig_fixtures(Rig)


image_strategy = st.builds(
    InputImage,
    temperature_counts=st.tuples(*[temperature_words] * 14),
    fault_mask=st.integers(0, 0xFFFF),
    current_counts=st.tuples(*[st.integers(0, 0xFFFF)] * 20),
    heartbeat=st.integers(0, 0xFFFF),
    watchdog_tripped=st.booleans(),
    contactor_closed=st.booleans(),
    estop_pressed=st.booleans(),
    enabled=st.booleans(),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(image=image_strategy)
def test_every_input_round_trips(shared_rig: Rig, image: InputImage) -> None:
    r = shared_rig
    r.model.override_image(image)
    r.model.enabled = bool(image.enabled)
    snap = r.run(r.client.read_inputs())
    counts = list(image.temperature_counts)
    status = expected_status(counts, image.fault_mask)
    assert list(snap.status) == status
    for k, c in enumerate(counts):
        if status[k].name == "OK":
            assert snap.temperatures_c[k] == expected_channel(c)[0]
        else:
            assert math.isnan(snap.temperatures_c[k])
    assert snap.fault_mask == image.fault_mask
    assert snap.currents_a.tolist() == [c / 100 for c in image.current_counts]
    assert snap.heartbeat == image.heartbeat
    assert (snap.watchdog_tripped, snap.contactor_closed, snap.estop_pressed, snap.enabled) == (
        image.watchdog_tripped, image.contactor_closed, image.estop_pressed, image.enabled)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(counts=st.lists(st.integers(0, 10000), min_size=20, max_size=20),
       enable=st.booleans(), timeout=st.integers(0, 0xFFFF))
def test_every_output_round_trips(shared_rig: Rig, counts: list[int], enable: bool, timeout: int) -> None:
    r = shared_rig
    r.model.watchdog_tripped = False
    r.run(r.client.write_duties(np.asarray(counts) / 10000))
    assert r.model.duty_counts.tolist() == counts
    assert r.raw("read_holding_registers", 0, count=20).registers == counts   # FC3 read-back
    r.run(r.client.set_enable(enable))
    assert r.model.enabled is enable
    r.run(r.client.arm_watchdog(timeout))
    assert r.model.watchdog_timeout_s == timeout
    assert r.raw("read_holding_registers", 30, count=1).registers == [timeout]
    r.run(r.client.arm_watchdog(10))


def test_one_fc16_for_all_duties(rig: Rig) -> None:
    before = rig.server.datastore.requests
    rig.run(rig.client.write_duties(np.full(20, 0.5)))
    # pymodbus' FC16 handler calls setValues once (the request itself)
    assert rig.server.datastore.requests - before == 1


def test_contract_exceptions_change_nothing(rig: Rig) -> None:
    m = rig.model
    rig.run(rig.client.write_duties(np.full(20, 0.25)))
    before = m.duty_counts.copy()
    rr = rig.raw("write_registers", 0, [5000] * 19 + [10001])
    assert rr.isError() and rr.exception_code == 3
    assert np.array_equal(m.duty_counts, before)
    rr = rig.raw("write_registers", 15, [100] * 10)          # spans 20..24, not in the table
    assert rr.isError() and rr.exception_code == 2
    assert np.array_equal(m.duty_counts, before)
    for address in (20, 29, 33, 100):
        rr = rig.raw("write_register", address, 1)
        assert rr.isError() and rr.exception_code == 2
    rr = rig.raw("read_input_registers", 15, count=1)
    assert rr.isError() and rr.exception_code == 2
    rr = rig.raw("write_coil", 1, True)
    assert rr.isError() and rr.exception_code == 2
    rr = rig.raw("write_register", 31, 0x1234)               # not the kick code
    assert rr.isError() and rr.exception_code == 3
    # ...and the client turns them into typed errors naming the address
    with pytest.raises(StationExceptionReply) as e:
        rig.run(rig.client._write_register(25, 1))
    assert e.value.code == 2 and "HR 25" in str(e.value)
    with pytest.raises(StationExceptionReply) as e:
        rig.run(rig.client._call("HR 0..19", lambda c: c.write_registers(0, [10001] * 20, device_id=1)))
    assert e.value.code == 3
    # a duty the contract does not allow is refused before anything is sent
    n = rig.server.datastore.requests
    with pytest.raises(StationValueError, match="U3"):
        rig.run(rig.client.write_duties(np.r_[0.1, 0.2, 1.2, np.zeros(17)]))
    assert rig.server.datastore.requests == n and np.array_equal(m.duty_counts, before)


def test_watchdog_expiry_over_modbus(rig: Rig) -> None:
    m, c = rig.model, rig.client
    rig.run(c.arm_watchdog(5))
    rig.run(c.set_enable(True))
    rig.run(c.write_duties(np.full(20, 0.6)))
    for _ in range(4):
        m.advance(4.0)
        rig.run(c.kick_watchdog())
    assert not rig.run(c.read_inputs()).watchdog_tripped
    m.advance(5.0)
    snap = rig.run(c.read_inputs())
    assert snap.watchdog_tripped and snap.enabled is False and not snap.contactor_closed
    assert rig.raw("read_holding_registers", 0, count=20).registers == [0] * 20
    rig.run(c.set_enable(True))
    rig.run(c.write_duties(np.full(20, 0.6)))
    m.advance(4.0)
    snap = rig.run(c.read_inputs())
    assert snap.watchdog_tripped and snap.enabled is False and np.all(snap.currents_a == 0)   # latched
    rig.run(c.reset_watchdog())
    snap = rig.run(c.read_inputs())
    assert not snap.watchdog_tripped and snap.enabled is False
    rig.run(c.set_enable(True))
    rig.run(c.write_duties(np.full(20, 0.6)))
    m.advance(4.0)
    assert np.all(rig.run(c.read_inputs()).currents_a > 0)


def test_power_cycle_detected_and_rearmed(rig: Rig) -> None:
    m = rig.model
    client = rig.new_client(watchdog_timeout_s=30)
    rig.run(client.connect())
    assert m.watchdog_timeout_s == 30
    # the first connect found the station at another timeout (10 s): armed, but no restart
    assert not rig.run(client.read_inputs()).extra["station_restarted"] and client.rearms == 0
    # a station behind a gateway restarts without dropping the TCP link: seen from HR 30
    m.advance(3.0)
    m.power_cycle()
    snap = rig.run(client.read_inputs())
    assert snap.extra["station_restarted"] and m.watchdog_timeout_s == 30 and client.rearms == 1
    # a station that drops the link: reconnect and re-arm
    rig.run(rig.server.power_cycle())
    assert m.watchdog_timeout_s == 10
    rig.run(asyncio.sleep(0.01))      # the link drop reaches the client
    snap = None
    for _ in range(5):                # the link dropped: reconnect (maybe after a failed call), re-arm
        try:
            snap = rig.run(client.read_inputs())
            break
        except (StationConnectionError, StationTimeout):
            rig.run(asyncio.sleep(0.3))
    assert client.reconnects == 1 and m.watchdog_timeout_s == 30
    # the re-arm on reconnect does not hide the restart from the daemon
    assert snap is not None and snap.extra["station_restarted"]
    assert not rig.run(client.read_inputs()).extra["station_restarted"]  # reported once
    rig.run(client.close())


#: Client answer timeout of the cancel tests, s: long, so that one timeout is far from the drain's cost.
CANCEL_TEST_TIMEOUT_S = 2.0


def _cancel_read_in_flight(rig: Rig, client: ModbusStation) -> None:
    """Heaters on, station busy, a snapshot read sent and then cancelled before its answer."""
    rig.run(client.write_duties(np.full(20, 0.5)))
    rig.run(client.set_enable(True))
    rig.server.set_busy(True)

    async def cancel() -> None:
        task = asyncio.ensure_future(client.read_inputs())
        await asyncio.sleep(0.05)                     # the read is on the wire, unanswered
        assert not task.done()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    rig.run(cancel())


async def _heaters_off(client: ModbusStation) -> float:
    """Zero duties, enable off (the daemon's shutdown writes); returns the wall time taken, s."""
    t0 = time.monotonic()
    await client.write_duties(np.zeros(20))
    await client.set_enable(False)
    return time.monotonic() - t0


def test_heaters_off_after_a_cancelled_read_goes_out_at_once(rig: Rig) -> None:
    # SIGTERM during a supervision read: the shutdown writes meet the read's late answer. Before the
    # drain, the write reached the busy station in the same segment as the read and waited for the
    # client's retry (one timeout); now it waits only for the read's answer and goes out alone.
    client = rig.new_client(timeout_s=CANCEL_TEST_TIMEOUT_S, retries=1)
    rig.run(client.connect())
    before = rig.server.datastore.requests
    rig.run(_heaters_off(client))
    per_heaters_off = rig.server.datastore.requests - before   # datastore calls of the two writes
    _cancel_read_in_flight(rig, client)
    before = rig.server.datastore.requests

    async def release() -> None:
        await asyncio.sleep(0.02)
        rig.server.set_busy(False)

    async def shutdown() -> float:
        asyncio.ensure_future(release())
        return await _heaters_off(client)
    elapsed = rig.run(shutdown())
    assert rig.model.duty_counts.tolist() == [0] * 20 and rig.model.enabled is False
    # the cancelled read, then the two writes once each: no retry was needed
    assert rig.server.datastore.requests - before == 1 + per_heaters_off
    assert (client.drained, client.drain_drops, client.reconnects) == (1, 0, 0)
    assert elapsed < CANCEL_TEST_TIMEOUT_S / 2
    assert rig.run(client.read_inputs()).enabled is False   # the link carries on in step
    rig.run(client.close())


def test_cancelled_read_never_answered_drops_the_link_then_heaters_off(rig: Rig) -> None:
    # the busy station never answers the cancelled read: after its timeout the link is remade and
    # the heaters-off writes go out on the fresh one (the old connection stays unread)
    client = rig.new_client(timeout_s=REQUEST_TIMEOUT_S, retries=0)
    rig.run(client.connect())
    _cancel_read_in_flight(rig, client)
    rig.run(_heaters_off(client))
    assert rig.model.duty_counts.tolist() == [0] * 20 and rig.model.enabled is False
    assert (client.drained, client.drain_drops, client.reconnects) == (0, 1, 1)
    rig.run(client.close())


def test_server_not_running_at_start_then_comes_up() -> None:
    loop = asyncio.new_event_loop()
    port = free_port()
    m = build_station_model("S1", resolution="coarse")
    c = ModbusStation(host="127.0.0.1", port=port, timeout_s=0.1, connect_attempts=3,
                      backoff_initial_s=0.05, backoff_max_s=1.0)
    t0 = time.monotonic()
    with pytest.raises(StationConnectionError, match=f"127.0.0.1:{port}.*|.*3 attempts"):
        loop.run_until_complete(c.connect())
    assert time.monotonic() - t0 >= 0.05 + 0.1 - 0.01    # two backoff waits between three attempts
    server = StationModbusServer(m, port=port)
    loop.run_until_complete(server.start())
    loop.run_until_complete(c.connect())
    assert m.watchdog_timeout_s == 10
    loop.run_until_complete(c.close())
    loop.run_until_complete(server.stop())
    loop.close()


def test_server_stops_mid_run_backoff_and_reconnect(rig: Rig) -> None:
    m, c = rig.model, rig.client
    rig.run(c.read_inputs())
    rig.run(rig.server.stop())
    errors = []
    for _ in range(3):
        try:
            rig.run(c.read_inputs())
        except (StationConnectionError, StationTimeout) as exc:
            errors.append(exc)
    assert len(errors) == 3
    assert any("next reconnect attempt" in str(e) for e in errors)     # backoff: no hammering
    m.set_watchdog_timeout(99)        # will be overwritten by the re-arm
    rig.run(rig.server.start())
    rig.run(asyncio.sleep(0.25))
    rig.run(c.read_inputs())
    assert c.reconnects == 1 and m.watchdog_timeout_s == 10


def test_stall_garbage_exception_and_stale(rig: Rig) -> None:
    m, c = rig.model, rig.client
    rig.run(c.read_inputs())
    m.stall(50.0)
    with pytest.raises(StationTimeout, match="no answer"):
        rig.run(c.read_inputs())
    m.advance(51.0)
    m.set_watchdog_timeout(99)
    snap = rig.run(c.read_inputs())    # first call after the stall: fresh link, watchdog re-armed
    assert m.watchdog_timeout_s == 10 and snap.heartbeat == m.image.heartbeat
    m.set_answer_mode("garbage")
    with pytest.raises(StationProtocolError):
        rig.run(c.read_inputs())
    m.set_answer_mode("exception", code=4)
    with pytest.raises(StationExceptionReply) as e:
        rig.run(c.kick_watchdog())
    assert e.value.code == 4
    m.set_answer_mode("normal")
    rig.run(c.read_inputs())
    m._ticks_per_beat = 10 ** 9       # heartbeat frozen, everything else alive
    m.advance(2.0)
    rig.run(c.read_inputs())
    m.advance(2.0)
    with pytest.raises(StaleDataError, match="heartbeat"):
        rig.run(c.read_inputs())


def test_registered_backend_and_config_errors() -> None:
    st_ = open_station("modbus", host="127.0.0.1", port=1502)
    assert isinstance(st_, ModbusStation) and st_.address == "127.0.0.1:1502"
    with pytest.raises(ValueError, match="exactly one"):
        ModbusStation()
    rtu = ModbusStation(serial_port="/dev/ttyUSB0")
    assert rtu.line == dict(baudrate=19200, bytesize=8, parity="E", stopbits=1)
    async def build() -> Any:
        return rtu._new_client()
    client = asyncio.run(build())
    assert client.comm_params.baudrate == 19200 and client.comm_params.parity == "E"
    assert client.comm_params.bytesize == 8 and client.comm_params.stopbits == 1
