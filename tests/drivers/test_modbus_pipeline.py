"""Pipelined snapshot reads (``pipeline_reads``) against a station that queues pipelined requests."""
from __future__ import annotations

import asyncio
import dataclasses
import itertools
import logging
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from pydantic import ValidationError
from pymodbus.constants import ExcCodes

from rtmd.drivers.codec import InputImage
from rtmd.drivers.modbus import IR_CURRENTS, SNAPSHOT_READS, ModbusOptions, ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import StationModel, build_station_model
from rtmd.drivers.station import InputSnapshot, StationExceptionReply, StationProtocolError, StationTimeout
from tests.drivers.contract import free_port, rig_fixtures
from tests.drivers.test_modbus import _cancel_read_in_flight, image_strategy

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
#: Client answer timeout of these tests, s.
REQUEST_TIMEOUT_S = 0.15
#: How long the hanging request of the timeout test is held by the station, s (past the client's timeout).
HOLD_S = 3 * REQUEST_TIMEOUT_S
#: The heartbeats of the round-trip examples, one after the other.
HEARTBEATS = itertools.count(1)


class Rig:
    """A queueing server over a model, a sequential and a pipelined client, one private event loop."""

    def __init__(self, *, pipelined_server: bool = True) -> None:
        self.loop = asyncio.new_event_loop()
        self.model: StationModel = build_station_model("S1", resolution="coarse")
        self.port = free_port()
        self.server = StationModbusServer(self.model, port=self.port, pipelined=pipelined_server)
        self.run(self.server.start())
        self.sequential = self.connect(pipeline_reads=False)
        self.pipelined = self.connect(pipeline_reads=True)

    def connect(self, **kw: Any) -> ModbusStation:
        opts: dict[str, Any] = dict(host="127.0.0.1", port=self.port, timeout_s=REQUEST_TIMEOUT_S, retries=0,
                                    backoff_initial_s=0.05, backoff_max_s=0.2, watchdog_timeout_s=10,
                                    clock=lambda: self.model.time_s)
        opts.update(kw)
        client = ModbusStation(**opts)
        self.run(client.connect())
        return client

    def run(self, coro: Any) -> Any:
        return self.loop.run_until_complete(coro)

    def close(self) -> None:
        self.run(self.sequential.close())
        self.run(self.pipelined.close())
        self.run(self.server.stop())
        self.loop.close()


rig, shared_rig = rig_fixtures(Rig)


def _same(a: InputSnapshot, b: InputSnapshot) -> None:
    """Two snapshots carry the same inputs (NaN where a channel failed, in both)."""
    np.testing.assert_array_equal(a.temperatures_c, b.temperatures_c)
    assert list(a.status) == list(b.status)
    np.testing.assert_array_equal(a.currents_a, b.currents_a)
    assert (a.fault_mask, a.heartbeat, a.watchdog_tripped, a.contactor_closed, a.estop_pressed, a.enabled) == (
        b.fault_mask, b.heartbeat, b.watchdog_tripped, b.contactor_closed, b.estop_pressed, b.enabled)
    assert (a.watchdog_timeout_s, a.watchdog_expected_s, a.extra) == (b.watchdog_timeout_s, b.watchdog_expected_s,
                                                                      b.extra)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(image=image_strategy)
def test_a_pipelined_snapshot_is_the_sequential_one(shared_rig: Rig, image: InputImage) -> None:
    r = shared_rig
    # a heartbeat that moves on by one per example: neither client re-arms (a jump back is a restart)
    r.model.override_image(dataclasses.replace(image, heartbeat=next(HEARTBEATS)))
    r.model.enabled = bool(image.enabled)
    before = r.server.datastore.requests
    seq = r.run(r.sequential.read_inputs())
    between = r.server.datastore.requests
    pipe = r.run(r.pipelined.read_inputs())
    _same(seq, pipe)
    # the same six requests reach the station's table (no address gap read, nothing more)
    assert r.server.datastore.requests - between == between - before == len(SNAPSHOT_READS)


def test_an_exception_reply_mid_batch_names_its_request_and_nothing_is_half_applied(
        rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    m = rig.model
    client = rig.connect(pipeline_reads=True, watchdog_timeout_s=30)
    rig.run(client.read_inputs())
    m.advance(3.0)
    m.power_cycle()          # the next snapshot must report the restart (and re-arm once)
    store = rig.server.datastore
    answer = store.async_getValues

    async def refuse_currents(device_id: int, func_code: int, address: int, count: int = 1) -> Any:
        if func_code == 4 and address == IR_CURRENTS:
            return ExcCodes.ILLEGAL_ADDRESS
        return await answer(device_id, func_code, address, count)

    monkeypatch.setattr(store, "async_getValues", refuse_currents)
    with pytest.raises(StationExceptionReply) as err:
        rig.run(client.read_inputs())
    assert err.value.code == 2 and "IR 20..39" in str(err.value)
    assert client.rearms == 0 and m.watchdog_timeout_s == 10   # nothing acted on: the station's default stands
    monkeypatch.undo()   # answered normally again
    snap = rig.run(client.read_inputs())
    # the restart the refused batch's answers showed was not consumed by it: reported now, re-armed now
    assert snap.extra["station_restarted"] and client.rearms == 1
    assert m.watchdog_timeout_s == 30 and client.reconnects == 0   # the link carried on
    assert not rig.run(client.read_inputs()).extra["station_restarted"]   # reported once
    rig.run(client.close())


def test_the_first_bad_answer_in_request_order_is_reported(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    store = rig.server.datastore
    answer = store.async_getValues

    async def refuse_two(device_id: int, func_code: int, address: int, count: int = 1) -> Any:
        if func_code == 2:
            return ExcCodes.ILLEGAL_VALUE
        if func_code == 3:
            return ExcCodes.DEVICE_FAILURE
        return await answer(device_id, func_code, address, count)

    monkeypatch.setattr(store, "async_getValues", refuse_two)
    with pytest.raises(StationExceptionReply) as err:
        rig.run(rig.pipelined.read_inputs())
    assert err.value.code == 3 and "DI 0..1" in str(err.value)


def test_an_unanswered_request_times_out_naming_it_and_the_link_is_remade(
        rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    store = rig.server.datastore
    answer = store.async_getValues
    held = []

    async def hold_heartbeat(device_id: int, func_code: int, address: int, count: int = 1) -> Any:
        if func_code == 4 and address == SNAPSHOT_READS[2].address and not held:
            held.append(address)
            await asyncio.sleep(HOLD_S)   # answered long after the client gave up
        return await answer(device_id, func_code, address, count)

    monkeypatch.setattr(store, "async_getValues", hold_heartbeat)
    client = rig.pipelined
    with pytest.raises(StationTimeout) as err:
        rig.run(client.read_inputs())
    assert "IR 50..51" in str(err.value) and not client.connected
    rig.run(asyncio.sleep(HOLD_S))   # the late answers arrive on the dropped link only
    snap = rig.run(client.read_inputs())
    assert client.reconnects == 1
    _same(snap, rig.run(rig.sequential.read_inputs()))


def test_garbage_and_exception_answers_are_typed_errors(rig: Rig) -> None:
    m, client = rig.model, rig.pipelined
    m.set_answer_mode("exception", code=4)
    with pytest.raises(StationExceptionReply) as err:
        rig.run(client.read_inputs())
    assert err.value.code == 4 and "IR 0..14" in str(err.value) and client.connected
    m.set_answer_mode("garbage")
    with pytest.raises(StationProtocolError, match="no valid reply"):
        rig.run(client.read_inputs())
    assert not client.connected   # bytes that are no answer: the link is remade
    m.set_answer_mode("normal")
    rig.run(client.read_inputs())
    assert client.reconnects == 1


def test_a_cancelled_batch_drops_the_link_and_heaters_off_goes_out_on_a_fresh_one(rig: Rig) -> None:
    m, client = rig.model, rig.pipelined
    _cancel_read_in_flight(rig, client)  # the batch is on the wire, unanswered, then cancelled
    assert not client.connected
    rig.server.set_busy(False)
    rig.run(client.write_duties(np.zeros(20)))
    rig.run(client.set_enable(False))
    assert m.duty_counts.tolist() == [0] * 20 and m.enabled is False and client.reconnects == 1


def test_a_one_transaction_station_leaves_the_batch_unanswered() -> None:
    # why the option is off by default: pymodbus' own server (and many couplers) answer only the
    # first request of a segment, the others wait for the next bytes on the link
    r = Rig(pipelined_server=False)
    try:
        with pytest.raises(StationTimeout):
            r.run(r.pipelined.read_inputs())
        r.run(r.sequential.read_inputs())
    finally:
        r.close()


def test_pipelining_is_modbus_tcp_only() -> None:
    with pytest.raises(ValueError, match="pipeline_reads needs Modbus TCP"):
        ModbusStation(serial_port="/dev/ttyUSB0", pipeline_reads=True)
    with pytest.raises(ValidationError, match="pipeline_reads needs Modbus TCP"):
        ModbusOptions(serial_port="/dev/ttyUSB0", pipeline_reads=True)
    assert ModbusOptions(host="127.0.0.1").pipeline_reads is False
    with pytest.raises(ValueError, match="Modbus TCP only"):
        StationModbusServer(build_station_model("S1", resolution="coarse"), serial_port="/dev/null",
                            pipelined=True)
