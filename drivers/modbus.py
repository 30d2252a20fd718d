"""Modbus backend ("modbus"): the station over Modbus TCP or RTU (19200 8E1) with the pymodbus async client.

The register map is the datasheet's (``shared/spec/io-map.md``), zero-based
protocol addresses, unit id 1 by default. Only addresses of the table are ever
read or written, so the client works against a strict station that refuses
reads of unlisted registers as well as against a lax one.

Failure model (every error a :class:`~rtmd.drivers.station.StationError`):

* a Modbus exception reply -> :class:`StationExceptionReply` with its code;
* no answer within ``timeout_s`` after ``retries`` retries -> :class:`StationTimeout` (the link is
  dropped so that a late answer cannot be taken for the next request's; the next call reconnects
  at once and re-arms the watchdog);
* an answer of the wrong length, or bytes that never decode into the answer
  -> :class:`StationProtocolError`;
* connection refused / lost -> :class:`StationConnectionError`; the next call
  reconnects, no sooner than a capped exponential backoff allows;
* a heartbeat unchanged for ``stale_after_s`` station seconds -> :class:`StaleDataError`;
* a request cancelled in flight (a daemon guard, SIGTERM) leaves its answer on the way: the
  next request first waits for that answer and discards it (at most the rest of the cancelled
  request's ``timeout_s``; if it never comes the link is dropped and remade), so it neither
  meets the late answer nor reaches a station that is still busy with the cancelled request.

Every request runs under the driver's own I/O lock, one at a time in arrival order: the
daemon's shutdown heaters-off write waits for the request in flight (or its cancellation and
drain) and then goes out alone on the link. Why the drain matters: the simulated station
(pymodbus' server) and many real couplers handle one transaction at a time; a write sent
while a cancelled request is still unanswered reaches them in the same TCP segment and is
left unread until the client's retry (one ``timeout_s`` later, measured at 0.5 s).

Pipelined reads (``pipeline_reads``, Modbus TCP only, off by default): the six reads of a snapshot
go out in one write with distinct transaction ids and their answers are matched by id
(:mod:`rtmd.drivers.modbus_pipeline`), one round trip instead of six. Only for a station that queues
pipelined requests and answers each (the Modbus TCP specification allows it; a station that serves
one transaction at a time leaves the later requests unread and the snapshot times out). The
snapshot is decoded only once every answer is in; the answers are checked in request order and the
first bad one is reported by its register range, as the sequential reads would. A batch cancelled
or timed out with answers outstanding drops the link (the next call reconnects at once and re-arms
the watchdog): a late answer is never taken for another request's.

Duties are validated before anything is sent and go out in one FC16 request.
The watchdog timeout is written after every connect and reconnect, and again
whenever the read-back timeout (HR 30) differs or the heartbeat jumps back:
that is a station that power-cycled and came back with its defaults.
"""
from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from typing import Any, ClassVar, Final, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, field_validator, model_validator
from pymodbus.client import AsyncModbusSerialClient, AsyncModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.framer import FramerType
from pymodbus.pdu import ModbusPDU

from rtmd.drivers.codec import (
    UINT16_MAX,
    WATCHDOG_KICK_CODE,
    WATCHDOG_RESET_CODE,
    InputImage,
    counts_to_duties,
    decode_image,
    duties_to_counts,
    register_to_int16,
)
from rtmd.drivers.heartbeat import DEFAULT_STALE_AFTER_S, HeartbeatMonitor
from rtmd.drivers.modbus_pipeline import PipelinedReads, PipelineLost, PipelineUndecodable, ReadRequest
from rtmd.drivers.station import (
    N_HEATERS,
    N_TEMPERATURES,
    BackendOptions,
    InputSnapshot,
    StationConnectionError,
    StationExceptionReply,
    StationProtocolError,
    StationTimeout,
    StationValueError,
    check_host,
    validate_duties,
)

__all__ = [
    "DEFAULT_UNIT_ID", "DEFAULT_TCP_PORT", "RTU_BAUDRATE", "RTU_PARITY", "RTU_STOPBITS", "RTU_BYTESIZE",
    "IR_TEMPERATURES", "IR_FAULT_MASK", "IR_CURRENTS", "IR_HEARTBEAT", "IR_WATCHDOG_TRIPPED",
    "HR_DUTIES", "HR_WATCHDOG_TIMEOUT", "HR_WATCHDOG_KICK", "HR_WATCHDOG_RESET",
    "COIL_ENABLE", "DI_CONTACTOR", "DI_ESTOP",
    "INPUT_REGISTERS", "HOLDING_REGISTERS", "COILS", "DISCRETE_INPUTS",
    "SNAPSHOT_READS", "ModbusOptions", "ModbusStation",
]

DEFAULT_UNIT_ID = 1
#: Highest Modbus unit id (0 is broadcast, 248..255 reserved).
MAX_UNIT_ID = 247
DEFAULT_TCP_PORT = 502
#: RTU line settings of the datasheet: 19200 baud, 8 data bits, even parity, 1 stop bit.
RTU_BAUDRATE: Final = 19200
RTU_BYTESIZE: Final = 8
RTU_PARITY: Final = "E"
RTU_STOPBITS: Final = 1

# input registers (FC4)
IR_TEMPERATURES = 0          # 0..13: T1..T14, int16, 0.1 C
IR_FAULT_MASK = 14           # bit k = channel k+1
IR_CURRENTS = 20             # 20..39: U1..U20 load current, uint16, 0.01 A
IR_HEARTBEAT = 50
IR_WATCHDOG_TRIPPED = 51
# holding registers (FC3/FC6/FC16)
HR_DUTIES = 0                # 0..19: duty U1..U20, uint16, 0.01 %
HR_WATCHDOG_TIMEOUT = 30     # s
HR_WATCHDOG_KICK = 31        # write 0x5A5A
HR_WATCHDOG_RESET = 32       # write 0xA5A5
# coils (FC1/FC5) and discrete inputs (FC2)
COIL_ENABLE = 0
DI_CONTACTOR = 0
DI_ESTOP = 1

#: The addresses of each table that exist on the station (anything else: exception 2).
INPUT_REGISTERS = frozenset([*range(IR_TEMPERATURES, IR_TEMPERATURES + N_TEMPERATURES), IR_FAULT_MASK,
                             *range(IR_CURRENTS, IR_CURRENTS + N_HEATERS), IR_HEARTBEAT, IR_WATCHDOG_TRIPPED])
HOLDING_REGISTERS = frozenset([*range(HR_DUTIES, HR_DUTIES + N_HEATERS),
                               HR_WATCHDOG_TIMEOUT, HR_WATCHDOG_KICK, HR_WATCHDOG_RESET])
COILS = frozenset([COIL_ENABLE])
DISCRETE_INPUTS = frozenset([DI_CONTACTOR, DI_ESTOP])



def _where(fc: int, address: int, count: int) -> str:
    """How a read is named in errors: its table and register range (``"IR 20..39"``)."""
    table = {1: "coil", 2: "DI", 3: "HR", 4: "IR"}[fc]
    return f"{table} {address}..{address + count - 1}"


#: The reads of one snapshot, in the order they are sent: the datasheet's address gaps are never
#: read, so the input registers take three requests; then the discrete inputs, the enable coil and
#: the armed watchdog timeout.
SNAPSHOT_READS: tuple[ReadRequest, ...] = tuple(ReadRequest(fc, a, n, _where(fc, a, n)) for fc, a, n in (
    (4, IR_TEMPERATURES, N_TEMPERATURES + 1),   # T1..T14 + fault mask
    (4, IR_CURRENTS, N_HEATERS),
    (4, IR_HEARTBEAT, 2),                       # heartbeat + trip flag
    (2, DI_CONTACTOR, 2),
    (1, COIL_ENABLE, 1),
    (3, HR_WATCHDOG_TIMEOUT, 1),
))

#: Defaults of the client's failure handling.
DEFAULT_TIMEOUT_S = 0.5
DEFAULT_RETRIES = 1
DEFAULT_CONNECT_ATTEMPTS = 3
DEFAULT_BACKOFF_INITIAL_S = 0.2
DEFAULT_BACKOFF_MAX_S = 5.0


class ModbusOptions(BackendOptions):
    """The options a configuration may give the "modbus" backend (``station.options``).

    The keyword arguments of :class:`ModbusStation` that a file can set, with the same defaults:
    give ``host`` (TCP; an IP address or host name) or ``serial_port`` (RTU), not both. The watchdog
    timeout and the time scale are the daemon's (``station.watchdog_timeout_s``, ``service.time_scale``).
    """

    host: str | None = None
    port: int = Field(default=DEFAULT_TCP_PORT, ge=1, le=UINT16_MAX)
    serial_port: str | None = Field(default=None, min_length=1)
    baudrate: int = Field(default=RTU_BAUDRATE, gt=0)
    bytesize: Literal[5, 6, 7, 8] = RTU_BYTESIZE
    parity: Literal["N", "E", "O"] = RTU_PARITY
    stopbits: Literal[1, 2] = RTU_STOPBITS
    device_id: int = Field(default=DEFAULT_UNIT_ID, ge=0, le=MAX_UNIT_ID)
    timeout_s: float = Field(default=DEFAULT_TIMEOUT_S, gt=0)
    retries: int = Field(default=DEFAULT_RETRIES, ge=0)
    connect_attempts: int = Field(default=DEFAULT_CONNECT_ATTEMPTS, ge=1)
    backoff_initial_s: float = Field(default=DEFAULT_BACKOFF_INITIAL_S, gt=0)
    backoff_max_s: float = Field(default=DEFAULT_BACKOFF_MAX_S, gt=0)
    stale_after_s: float = Field(default=DEFAULT_STALE_AFTER_S, gt=0)
    pipeline_reads: bool = False

    @field_validator("host")
    @classmethod
    def _host(cls, v: str | None) -> str | None:
        return None if v is None else check_host(v)

    @model_validator(mode="after")
    def _check(self) -> ModbusOptions:
        if (self.host is None) == (self.serial_port is None):
            raise ValueError("the modbus backend needs exactly one of host (Modbus TCP) or serial_port (RTU)")
        if self.pipeline_reads and self.host is None:
            raise ValueError("pipeline_reads needs Modbus TCP (host): RTU carries one request at a time")
        if self.backoff_initial_s > self.backoff_max_s:
            raise ValueError(f"backoff_initial_s {self.backoff_initial_s:g} s exceeds backoff_max_s "
                             f"{self.backoff_max_s:g} s")
        return self


class ModbusStation:
    """The I/O station over Modbus (TCP or RTU). Keyword-only; give ``host`` or ``serial_port``.

    Parameters
    ----------
    host, port : Modbus TCP address (port 502 by default).
    serial_port : RS-485 device for Modbus RTU (19200 8E1 unless overridden).
    baudrate, bytesize, parity, stopbits : RTU line settings.
    device_id : Modbus unit id (1).
    timeout_s : per-request answer timeout, s (wall clock).
    retries : retries of an unanswered request before StationTimeout.
    connect_attempts : attempts of the initial :meth:`connect` before StationConnectionError.
    backoff_initial_s, backoff_max_s : reconnect backoff, doubling from the first to the cap, s.
    watchdog_timeout_s : watchdog timeout armed after every (re)connect, station s (0 disables).
    stale_after_s : heartbeat freshness limit, station s.
    time_scale : station seconds per second of ``clock`` (faster-than-real-time benches).
    clock : the reader's monotonic clock, s (snapshot timestamps and staleness).
    pipeline_reads : send the six reads of a snapshot at once, answers matched by transaction id
        (Modbus TCP only; only for a station that queues pipelined requests; off by default).
    """

    #: What a configuration file may set (``station.options``).
    OPTIONS: ClassVar[type[BackendOptions]] = ModbusOptions

    def __init__(self, *, host: str | None = None, port: int = DEFAULT_TCP_PORT, serial_port: str | None = None,
                 baudrate: int = RTU_BAUDRATE, bytesize: int = RTU_BYTESIZE, parity: str = RTU_PARITY,
                 stopbits: int = RTU_STOPBITS, device_id: int = DEFAULT_UNIT_ID,
                 timeout_s: float = DEFAULT_TIMEOUT_S, retries: int = DEFAULT_RETRIES,
                 connect_attempts: int = DEFAULT_CONNECT_ATTEMPTS,
                 backoff_initial_s: float = DEFAULT_BACKOFF_INITIAL_S, backoff_max_s: float = DEFAULT_BACKOFF_MAX_S,
                 watchdog_timeout_s: float = 10.0, stale_after_s: float = DEFAULT_STALE_AFTER_S,
                 time_scale: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 pipeline_reads: bool = False) -> None:
        if (host is None) == (serial_port is None):
            raise ValueError("ModbusStation needs exactly one of host= (TCP) or serial_port= (RTU)")
        if pipeline_reads and host is None:
            raise ValueError("pipeline_reads needs Modbus TCP (host=): RTU carries one request at a time")
        if not 0 <= device_id <= MAX_UNIT_ID:
            raise ValueError(f"device_id must be 0..247, got {device_id}")
        if not (timeout_s > 0 and retries >= 0 and connect_attempts >= 1
                and 0 < backoff_initial_s <= backoff_max_s):
            raise ValueError("need timeout_s > 0, retries >= 0, connect_attempts >= 1, "
                             "0 < backoff_initial_s <= backoff_max_s")
        self.host, self.port, self.serial_port = host, int(port), serial_port
        self.line: dict[str, Any] = dict(baudrate=baudrate, bytesize=bytesize, parity=parity, stopbits=stopbits)
        self.device_id = int(device_id)
        self.timeout_s, self.retries = float(timeout_s), int(retries)
        self.connect_attempts = int(connect_attempts)
        self.backoff_initial_s, self.backoff_max_s = float(backoff_initial_s), float(backoff_max_s)
        self.watchdog_timeout_s = self._watchdog_word(watchdog_timeout_s)
        self._monitor = HeartbeatMonitor(stale_after_s=stale_after_s, time_scale=time_scale)
        self._clock = clock
        self.pipeline_reads = bool(pipeline_reads)
        self._client: AsyncModbusTcpClient | AsyncModbusSerialClient | None = None
        self._backoff_s = self.backoff_initial_s
        self._next_attempt_at = 0.0
        self._rx_bytes = 0
        # the driver's I/O lock (bound to the loop it is first used in) and the task holding it
        self._io_lock: asyncio.Lock | None = None
        self._io_loop: asyncio.AbstractEventLoop | None = None
        self._io_owner: asyncio.Task[Any] | None = None
        # (transaction id, wall monotonic send time) of the request sent and not yet answered
        self._in_flight: tuple[int, float] | None = None
        self._drain_waiter: asyncio.Future[None] | None = None
        #: counters the daemon can export
        self.reconnects = 0
        self.rearms = 0
        self.drained = 0   # late answers of cancelled requests waited for and discarded
        self.drain_drops = 0   # cancelled requests whose answer never came: link dropped
        self._restart_seen = False  # a restart seen (HR 30 or reconnect) and not yet reported

    # ---------------------------------------------------------- connection
    @property
    def address(self) -> str:
        """Human-readable station address."""
        return f"{self.host}:{self.port}" if self.host is not None else f"{self.serial_port} (RTU)"

    @staticmethod
    def _watchdog_word(timeout_s: float) -> int:
        t = int(round(timeout_s))
        if not 0 <= t <= UINT16_MAX:
            raise StationValueError(f"watchdog timeout {timeout_s} s outside 0..65535", where="HR 30")
        return t

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            self._rx_bytes += len(data)
        return data

    def _trace_pdu(self, sending: bool, pdu: ModbusPDU) -> ModbusPDU:
        """Track the request on the link: sent (or re-sent by a retry) -> in flight; its answer -> none."""
        tid = int(pdu.transaction_id)
        if sending:
            self._in_flight = (tid, time.monotonic())
        elif self._in_flight is not None and tid in (self._in_flight[0], 0):   # RTU answers carry tid 0
            self._in_flight = None
            if self._drain_waiter is not None and not self._drain_waiter.done():
                self._drain_waiter.set_result(None)
        return pdu

    def _new_client(self) -> AsyncModbusTcpClient | AsyncModbusSerialClient:
        common: dict[str, Any] = dict(timeout=self.timeout_s, retries=self.retries, reconnect_delay=0,
                                      trace_packet=self._trace_packet, trace_pdu=self._trace_pdu)
        if self.host is not None:
            return AsyncModbusTcpClient(self.host, port=self.port, **common)
        assert self.serial_port is not None  # __init__ requires host or serial_port
        return AsyncModbusSerialClient(self.serial_port, framer=FramerType.RTU, **self.line, **common)

    @property
    def connected(self) -> bool:
        """True while the transport is up."""
        return self._client is not None and bool(self._client.connected)

    async def _open_once(self) -> bool:
        if self._client is not None:
            self._client.close()
        self._in_flight = None   # a fresh link has nothing in flight
        self._client = self._new_client()
        try:
            return bool(await self._client.connect())
        except (OSError, ModbusException):
            return False

    def _station_restarted(self, timeout_word: int, *, report: bool = True) -> bool:
        """True if HR 30 reads back another timeout than the one armed (io-map: a station that
        power-cycled comes back with its default); with ``report``, the next snapshot says so.

        The one place the restart flag is decided: after a reconnect (the link was down while the
        station restarted) and in every snapshot (a station behind a gateway keeps the link).
        """
        restarted = timeout_word != self.watchdog_timeout_s
        if restarted and report:
            self._restart_seen = True
        return restarted

    async def _after_connect(self, *, reconnect: bool = False) -> None:
        """Make sure the watchdog is armed with our timeout after a (re)connect.

        The timeout is read back first and written only when it differs (a power-cycled station
        comes back with its default): a write of HR 30 restarts the station's timer, so
        re-writing it on every reconnect would let a station that keeps answering garbage (and
        so keeps being reconnected) never trip while the daemon's heaters-off writes fail.
        """
        self._monitor.reset()
        self._backoff_s = self.backoff_initial_s
        (current,) = await self._read_registers(3, HR_WATCHDOG_TIMEOUT, 1)
        # on the first connect another timeout is only the station's default, not a restart
        if self._station_restarted(current, report=reconnect):
            await self.arm_watchdog(self.watchdog_timeout_s)

    async def connect(self) -> None:
        """Connect (``connect_attempts`` tries with backoff) and arm the watchdog.

        Raises StationConnectionError naming the address if the station cannot be reached.
        """
        delay = self.backoff_initial_s
        for attempt in range(1, self.connect_attempts + 1):
            async with self._exclusive():
                if await self._open_once():
                    await self._after_connect()
                    return
            if attempt < self.connect_attempts:
                await asyncio.sleep(delay)
                delay = min(2 * delay, self.backoff_max_s)
        self._next_attempt_at = time.monotonic() + delay
        raise StationConnectionError(f"cannot reach the Modbus station after {self.connect_attempts} attempts",
                                     where=self.address)

    async def close(self) -> None:
        """Close the connection (no error if already closed).

        Not under the I/O lock: closing is what ends a request that hangs. The daemon closes
        only after its heaters-off writes.
        """
        self._in_flight = None
        if self._client is not None:
            self._client.close()
            self._client = None

    async def _ensure_connected(self, where: str) -> None:
        if self.connected:
            return
        now = time.monotonic()
        if now < self._next_attempt_at:
            raise StationConnectionError(
                f"not connected; next reconnect attempt in {self._next_attempt_at - now:.2f} s", where=where)
        if not await self._open_once():
            self._next_attempt_at = now + self._backoff_s
            self._backoff_s = min(2 * self._backoff_s, self.backoff_max_s)
            raise StationConnectionError("reconnect failed", where=f"{self.address}, {where}")
        self.reconnects += 1
        await self._after_connect(reconnect=True)

    # ------------------------------------------------------------ requests
    @contextlib.asynccontextmanager
    async def _exclusive(self) -> AsyncIterator[None]:
        """Hold the driver's I/O lock (re-entrant within one task: a reconnect inside a request)."""
        task = asyncio.current_task()
        if task is not None and task is self._io_owner:
            yield
            return
        loop = asyncio.get_running_loop()
        if self._io_lock is None or self._io_loop is not loop:
            self._io_lock, self._io_loop = asyncio.Lock(), loop
        async with self._io_lock:
            self._io_owner = task
            try:
                yield
            finally:
                self._io_owner = None

    async def _drain_cancelled(self) -> None:
        """Wait for (and discard) the answer of a request cancelled in flight, under the I/O lock.

        Waits at most until the cancelled request's own timeout (``timeout_s`` after it was sent,
        wall clock); an answer that does not come by then may still come, so the link is dropped
        and the next request reconnects at once. pymodbus discards the answer itself ("received
        pdu without a corresponding request"): this only makes the next request wait for it.
        """
        pending = self._in_flight
        if pending is None:
            return
        if not self.connected:
            self._in_flight = None
            return
        _, sent_at = pending
        self._drain_waiter = asyncio.get_running_loop().create_future()
        try:
            await asyncio.wait_for(self._drain_waiter, max(0.0, sent_at + self.timeout_s - time.monotonic()))
            self.drained += 1
        except TimeoutError:
            self.drain_drops += 1
            await self.close()
            self._next_attempt_at = 0.0
        finally:
            self._drain_waiter = None

    async def _call(self, where: str, request: Callable[[Any], Awaitable[Any]]) -> Any:
        """Run one request under the I/O lock; translate every failure into a StationError naming ``where``."""
        async with self._exclusive():
            await self._drain_cancelled()
            await self._ensure_connected(where)
            return await self._request(where, request)

    async def _request(self, where: str, request: Callable[[Any], Awaitable[Any]]) -> Any:
        assert self._client is not None
        rx_before = self._rx_bytes
        try:
            rr = await request(self._client)
        except ConnectionException as exc:
            await self.close()
            raise StationConnectionError(f"connection lost: {exc}", where=where) from exc
        except ModbusIOException as exc:
            if "No response" in str(exc):
                # drop the link: a late answer to this request must not be taken for the next one's
                await self.close()
                self._next_attempt_at = 0.0
                if self._rx_bytes > rx_before:
                    raise StationProtocolError("the station answered bytes that are no valid reply",
                                               where=where) from exc
                raise StationTimeout(f"no answer within {self.timeout_s} s after {self.retries} retries",
                                     where=where) from exc
            raise StationProtocolError(f"invalid reply: {exc}", where=where) from exc
        except (TimeoutError, ModbusException, OSError) as exc:
            await self.close()
            raise StationProtocolError(f"request failed: {exc!r}", where=where) from exc
        if rr is None:
            raise StationProtocolError("no reply object", where=where)
        if rr.isError():
            raise StationExceptionReply("Modbus exception reply", code=int(getattr(rr, "exception_code", 0)),
                                        where=where)
        return rr

    @staticmethod
    def _registers_of(rr: Any, count: int, where: str) -> list[int]:
        """The registers of a read's answer; StationProtocolError unless exactly ``count``."""
        regs = list(getattr(rr, "registers", []) or [])
        if len(regs) != count:
            raise StationProtocolError(f"expected {count} registers, got {len(regs)}", where=where)
        return regs

    @staticmethod
    def _bits_of(rr: Any, count: int, where: str) -> list[bool]:
        """The first ``count`` bits of a read's answer; StationProtocolError if it has fewer."""
        bits = list(getattr(rr, "bits", []) or [])
        if len(bits) < count:
            raise StationProtocolError(f"expected {count} bits, got {len(bits)}", where=where)
        return [bool(b) for b in bits[:count]]

    async def _read_registers(self, fc: int, address: int, count: int) -> list[int]:
        where = _where(fc, address, count)
        method = "read_input_registers" if fc == 4 else "read_holding_registers"
        rr = await self._call(where, lambda c: getattr(c, method)(address, count=count, device_id=self.device_id))
        return self._registers_of(rr, count, where)

    async def _read_bits(self, fc: int, address: int, count: int) -> list[bool]:
        where = _where(fc, address, count)
        method = "read_coils" if fc == 1 else "read_discrete_inputs"
        rr = await self._call(where, lambda c: getattr(c, method)(address, count=count, device_id=self.device_id))
        return self._bits_of(rr, count, where)

    def _drop_link(self) -> None:
        """Close the link now and let the next call reconnect at once (a late answer must not be
        taken for another request's)."""
        self._in_flight = None
        if self._client is not None:
            self._client.close()
            self._client = None
        self._next_attempt_at = 0.0

    async def _read_pipelined(self, reads: Sequence[ReadRequest]) -> list[ModbusPDU]:
        """Send ``reads`` at once under the I/O lock and return their answers in request order.

        Every answer is in and checked (device id, exception reply, in request order) before
        anything is returned; the first bad one raises, naming its register range.
        """
        where = "pipelined " + ", ".join(r.where for r in reads)
        async with self._exclusive():
            await self._drain_cancelled()
            await self._ensure_connected(where)
            assert self._client is not None
            ctx = self._client.ctx
            transport = ctx.transport
            if not isinstance(transport, asyncio.Transport):
                raise StationConnectionError("no stream transport to pipeline on", where=where)
            batch = PipelinedReads(ctx, ctx.framer, self._trace_packet)
            pdus = [r.pdu(self.device_id, ctx.getNextTID()) for r in reads]
            rx_before = self._rx_bytes
            complete = False
            transport.set_protocol(batch)
            try:
                answers, complete = await batch.run(transport, pdus, timeout_s=self.timeout_s,
                                                    retries=self.retries)
            except PipelineLost as exc:
                raise StationConnectionError(str(exc), where=where) from exc
            except PipelineUndecodable as exc:
                raise StationProtocolError(f"invalid reply: {exc}", where=where) from exc
            finally:
                if complete and not transport.is_closing():
                    transport.set_protocol(ctx)
                else:   # answers outstanding (timeout, cancelled, link lost): never met by another request
                    self._drop_link()
        got: list[ModbusPDU] = []
        for r, maybe in zip(reads, answers, strict=True):
            if maybe is None:   # the first request left unanswered is named
                if self._rx_bytes > rx_before and batch.garbage_pending:
                    raise StationProtocolError("the station answered bytes that are no valid reply", where=r.where)
                raise StationTimeout(f"no answer within {self.timeout_s} s after {self.retries} retries",
                                     where=r.where)
            got.append(maybe)
        for r, rr in zip(reads, got, strict=True):
            if self.device_id and int(rr.dev_id) != self.device_id:
                raise StationProtocolError(f"answer from unit id {rr.dev_id}, not {self.device_id}", where=r.where)
            if rr.isError():
                raise StationExceptionReply("Modbus exception reply", code=int(getattr(rr, "exception_code", 0)),
                                            where=r.where)
        return got

    async def _read_snapshot_words(self) -> tuple[list[int], list[int], list[int], list[bool], bool, int]:
        """The six reads of a snapshot (:data:`SNAPSHOT_READS`), pipelined or one after the other."""
        ir_head, ir_amps, ir_tail, di, coil, hr = SNAPSHOT_READS
        if self.pipeline_reads:
            a = await self._read_pipelined(SNAPSHOT_READS)
            head = self._registers_of(a[0], ir_head.count, ir_head.where)
            amps = self._registers_of(a[1], ir_amps.count, ir_amps.where)
            tail = self._registers_of(a[2], ir_tail.count, ir_tail.where)
            bits = self._bits_of(a[3], di.count, di.where)
            (enabled,) = self._bits_of(a[4], coil.count, coil.where)
            (timeout_word,) = self._registers_of(a[5], hr.count, hr.where)
        else:
            head = await self._read_registers(ir_head.fc, ir_head.address, ir_head.count)
            amps = await self._read_registers(ir_amps.fc, ir_amps.address, ir_amps.count)
            tail = await self._read_registers(ir_tail.fc, ir_tail.address, ir_tail.count)
            bits = await self._read_bits(di.fc, di.address, di.count)
            (enabled,) = await self._read_bits(coil.fc, coil.address, coil.count)
            (timeout_word,) = await self._read_registers(hr.fc, hr.address, hr.count)
        return head, amps, tail, bits, enabled, timeout_word

    async def _write_register(self, address: int, value: int) -> None:
        await self._call(f"HR {address}", lambda c: c.write_register(address, int(value), device_id=self.device_id))

    # ------------------------------------------------------- Station protocol
    async def read_inputs(self) -> InputSnapshot:
        """Read every input of the table (FC4, FC2, FC1) and the armed timeout (FC3): one snapshot."""
        head, amps, tail, di, enabled, timeout_word = await self._read_snapshot_words()
        now = self._clock()
        try:
            image = InputImage(
                temperature_counts=tuple(register_to_int16(head[:N_TEMPERATURES]).tolist()),
                fault_mask=head[N_TEMPERATURES], current_counts=tuple(amps), heartbeat=tail[0],
                watchdog_tripped=tail[1] != 0, contactor_closed=di[0], estop_pressed=di[1], enabled=enabled)
        except StationValueError as exc:
            raise StationProtocolError(f"undecodable input image: {exc}", where="inputs") from exc
        self._station_restarted(timeout_word)
        restarted, self._restart_seen = self._restart_seen, False   # reported once, in this snapshot
        expected = self.watchdog_timeout_s
        verdict = self._monitor.observe(image.heartbeat, now)
        if restarted or verdict.restarted:
            self.rearms += 1
            await self.arm_watchdog(self.watchdog_timeout_s)
        return decode_image(image, received_at=now, extra={"station_restarted": restarted or verdict.restarted},
                            watchdog_timeout_s=float(timeout_word), watchdog_expected_s=float(expected))

    async def read_duties(self) -> NDArray[np.float64]:
        """Read the 20 duty registers back (FC3 HR 0..19), 0..1: what the station will drive."""
        regs = await self._read_registers(3, HR_DUTIES, N_HEATERS)
        return counts_to_duties(np.asarray(regs, dtype=np.int64))

    async def write_duties(self, duties: NDArray[np.float64]) -> None:
        """Write all 20 duties (0..1) in one FC16 request; refused before sending if any is invalid."""
        counts = duties_to_counts(validate_duties(duties)).tolist()
        await self._call(f"HR {HR_DUTIES}..{HR_DUTIES + N_HEATERS - 1}",
                         lambda c: c.write_registers(HR_DUTIES, counts, device_id=self.device_id))

    async def set_enable(self, enabled: bool) -> None:
        """Write the master heater enable (coil 0)."""
        await self._call(f"coil {COIL_ENABLE}",
                         lambda c: c.write_coil(COIL_ENABLE, bool(enabled), device_id=self.device_id))

    async def arm_watchdog(self, timeout_s: float) -> None:
        """Write the watchdog timeout (HR 30, whole station seconds, 0 disables); re-armed on every reconnect."""
        word = self._watchdog_word(timeout_s)
        self.watchdog_timeout_s = word
        await self._write_register(HR_WATCHDOG_TIMEOUT, word)

    async def kick_watchdog(self) -> None:
        """Write the kick code 0x5A5A to HR 31."""
        await self._write_register(HR_WATCHDOG_KICK, WATCHDOG_KICK_CODE)

    async def reset_watchdog(self) -> None:
        """Write the reset code 0xA5A5 to HR 32 (the enable must be set again afterwards)."""
        await self._write_register(HR_WATCHDOG_RESET, WATCHDOG_RESET_CODE)

