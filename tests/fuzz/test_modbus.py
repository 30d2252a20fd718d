"""Fuzz: the Modbus client's decoding path (``rtmd.drivers.modbus.ModbusStation``) on arbitrary answers.

Two levels:

* a fake pymodbus client returning, per request, an arbitrary response object (register or
  bit lists of any length and value, exception replies with any code, ``None``, objects
  without the attribute) or raising pymodbus' own exceptions: every station call either
  succeeds with a well-formed result or raises a :class:`~rtmd.drivers.station.StationError` whose
  message names the register range (``where``);
* a tiny in-process TCP server answering every request with arbitrary bytes, or with a
  well-framed MBAP header (transaction id echoed) around an arbitrary PDU, so pymodbus' own
  framer and decoder see the garbage: the same property, within the request timeout (no hang).
"""
from __future__ import annotations

import asyncio
import math
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymodbus.exceptions import ConnectionException, ModbusIOException

from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.station import N_HEATERS, N_TEMPERATURES, InputSnapshot, StationError
from tests.fuzz.conftest import assert_clear, fuzz

#: Request timeout of the fuzzed client, wall s (small: every garbled answer costs at most this).
TIMEOUT_S = 0.1
#: Upper bound of one example's wall time on the garbage server, s.
EXAMPLE_BUDGET_S = 4.0


class FakeResponse:
    """A pymodbus-like response: ``registers``/``bits`` lists and ``isError()``."""

    def __init__(self, *, registers: Any = None, bits: Any = None, error: bool = False, code: Any = 0,
                 omit: bool = False) -> None:
        if not omit:
            self.registers = registers
            self.bits = bits
        self._error = error
        self.exception_code = code

    def isError(self) -> bool:
        return self._error


#: One answer of the fake client: a response, None, or an exception pymodbus raises.
answers = st.one_of(
    st.builds(lambda regs: FakeResponse(registers=regs, bits=regs),
              st.lists(st.integers(0, 0xFFFF), min_size=0, max_size=25)),
    st.builds(lambda regs: FakeResponse(registers=regs, bits=regs),
              st.lists(st.integers(-(2 ** 20), 2 ** 20), max_size=25)),
    st.builds(lambda bits: FakeResponse(registers=[], bits=bits), st.lists(st.booleans(), max_size=10)),
    st.builds(lambda code: FakeResponse(error=True, code=code), st.integers(0, 255)),
    st.just(FakeResponse(omit=True)),
    st.just(None),
    st.sampled_from([ModbusIOException("No response received"), ModbusIOException("garbled"),
                     ConnectionException("reset by peer"), TimeoutError(), OSError("broken pipe")]),
)


class FakeClient:
    """Stands in for AsyncModbusTcpClient: every request draws its answer from ``draw``."""

    connected = True

    def __init__(self, draw: Any) -> None:
        self._draw = draw
        self.requests: list[str] = []

    async def _answer(self, name: str) -> Any:
        self.requests.append(name)
        a = self._draw(answers)
        if isinstance(a, BaseException):
            raise a
        return a

    def __getattr__(self, name: str) -> Any:
        if name.startswith(("read_", "write_")):
            async def request(*args: Any, **kwargs: Any) -> Any:
                return await self._answer(name)
            return request
        raise AttributeError(name)

    def close(self) -> None:
        self.connected = False


def _check_snapshot(snap: InputSnapshot) -> None:
    assert snap.temperatures_c.shape == (N_TEMPERATURES,) and len(snap.status) == N_TEMPERATURES
    assert snap.currents_a.shape == (N_HEATERS,)
    ok = np.isfinite(snap.temperatures_c)
    assert np.all(snap.temperatures_c[ok] >= -50) and np.all(snap.temperatures_c[ok] <= 400)
    assert 0 <= snap.heartbeat <= 0xFFFF


async def _exercise(station: ModbusStation) -> None:
    """Every Station call once; each succeeds well-formed or raises a StationError naming where."""
    calls = (station.read_inputs, lambda: station.write_duties(np.full(N_HEATERS, 0.5)),
             lambda: station.set_enable(False), station.kick_watchdog, station.reset_watchdog,
             lambda: station.arm_watchdog(10.0))
    for call in calls:
        try:
            res = await call()
        except StationError as err:
            assert_clear(err)
            assert err.where, f"{err!r} names no register"
            continue
        if isinstance(res, InputSnapshot):
            _check_snapshot(res)


@fuzz(150)
@given(data=st.data())
def test_arbitrary_responses_from_the_client(data: st.DataObject) -> None:
    station = ModbusStation(host="127.0.0.1", port=1, timeout_s=TIMEOUT_S, retries=0)
    station._client = FakeClient(data.draw)
    station._next_attempt_at = math.inf
    asyncio.run(_exercise(station))


def test_the_fake_client_seam_decodes_a_valid_image() -> None:
    """The seam is real: well-formed answers through the fake client give the decoded snapshot."""
    temps = [235] * N_TEMPERATURES                   # 23.5 C in 0.1 C counts
    plan = {("read_input_registers", N_TEMPERATURES + 1): temps + [0], ("read_input_registers", N_HEATERS): [150] * 20,
            ("read_input_registers", 2): [7, 0], ("read_holding_registers", 1): [10]}

    class Valid(FakeClient):
        def __getattr__(self, name: str) -> Any:
            async def request(address: int, *, count: int = 1, device_id: int = 1, **_: Any) -> Any:
                if name.startswith("write_"):
                    return FakeResponse(registers=[])
                if name in ("read_coils", "read_discrete_inputs"):
                    return FakeResponse(bits=[True, False][:count] + [False] * 8)
                return FakeResponse(registers=plan[(name, count)])
            return request

    station = ModbusStation(host="127.0.0.1", port=1, watchdog_timeout_s=10.0)
    station._client = Valid(None)
    snap = asyncio.run(station.read_inputs())
    assert np.allclose(snap.temperatures_c, 23.5) and np.allclose(snap.currents_a, 1.5) and snap.heartbeat == 7


# ------------------------------------------------------------------ garbage on the wire
#: MBAP header: transaction id, protocol id, length, unit id (big-endian).
MBAP = struct.Struct(">HHHB")

replies = st.one_of(
    st.binary(max_size=40).map(lambda b: ("raw", b)),
    st.tuples(st.integers(0, 255), st.binary(max_size=60), st.one_of(st.none(), st.integers(0, 0xFFFF)))
      .map(lambda t: ("framed", t)),
    st.just(("silent", b"")),
    st.just(("close", b"")),
)


async def _garbage_server(script: list[tuple[str, Any]]) -> tuple[asyncio.AbstractServer, int]:
    queue = list(script)

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                head = await reader.readexactly(MBAP.size)
                tid, _, length, unit = MBAP.unpack(head)
                pdu = await reader.readexactly(max(0, length - 1))
                kind, body = queue.pop(0) if len(queue) > 1 else queue[0]
                if kind == "raw":
                    writer.write(body)
                elif kind == "framed":
                    fc, payload, claimed = body
                    pdu_out = bytes([fc if fc else pdu[0]]) + payload
                    n = len(pdu_out) + 1 if claimed is None else claimed
                    writer.write(MBAP.pack(tid, 0, n, unit) + pdu_out)
                elif kind == "close":
                    writer.close()
                    return
                await writer.drain()
        except (asyncio.IncompleteReadError, ConnectionError, IndexError):
            pass
        finally:
            writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


async def _against_garbage(script: list[tuple[str, Any]]) -> None:
    server, port = await _garbage_server(script)
    station = ModbusStation(host="127.0.0.1", port=port, timeout_s=TIMEOUT_S, retries=0, connect_attempts=1,
                            backoff_initial_s=TIMEOUT_S, backoff_max_s=TIMEOUT_S)
    try:
        async with asyncio.timeout(EXAMPLE_BUDGET_S):
            try:
                await station.connect()
            except StationError as err:
                assert_clear(err)
            await _exercise(station)
    finally:
        await station.close()
        server.close()
        await server.wait_closed()


@pytest.mark.timeout(120)
@fuzz(10)
@given(script=st.lists(replies, min_size=1, max_size=8))
def test_garbage_on_the_wire(script: list[tuple[str, Any]]) -> None:
    asyncio.run(_against_garbage(script))
