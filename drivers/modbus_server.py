"""The simulated station as a Modbus server: TCP (on 127.0.0.1 by default) or RTU on a serial line.

RTU serves the same datastore with pymodbus' serial server on a serial device (an RS-485 adapter,
or one end of a pty pair such as ``socat pty,raw,echo=0,link=A pty,raw,echo=0,link=B``), with the
line settings of io-map.md (19200 baud, 8 data bits, even parity, 1 stop bit by default).

A custom datastore maps the datasheet's tables onto a
:class:`~rtmd.drivers.sim.StationModel` (no pymodbus data blocks, so holding and
input registers can never share memory). Every request is checked whole before
anything changes: an address not in the table answers exception 2 (illegal
data address), a duty above 10000 or a wrong kick/reset code exception 3
(illegal data value), and nothing is written. The model's fault modes act here
too: a stalled station does not answer, the "exception" mode answers its code
to everything, the "garbage" mode replaces every reply with junk bytes.
:meth:`StationModbusServer.set_busy` makes the server stop reading its open
connections (a station busy with its own scan): requests queue in the socket.

Like many couplers, the server handles one transaction at a time by default: of several
requests that arrive in one TCP segment only the first is answered, the rest
wait for the next bytes on the link (pymodbus 3.16.1 server). With ``pipelined=True``
(Modbus TCP only) it queues them instead, as a station that accepts pipelined requests does:
every request of a segment is decoded, served in arrival order and answered with its own
transaction id (the client option ``pipeline_reads`` needs such a station).
"""
from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Sequence
from typing import Any

from pymodbus import FramerType
from pymodbus.constants import ExcCodes
from pymodbus.datastore import ModbusServerContext
from pymodbus.exceptions import ModbusIOException, NoSuchIdException
from pymodbus.pdu import ExceptionResponse, ModbusPDU
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler

from rtmd.drivers.codec import DUTY_FULL_COUNTS, UINT16_MAX, WATCHDOG_KICK_CODE, WATCHDOG_RESET_CODE, int16_to_register
from rtmd.drivers.modbus import (
    COILS,
    DEFAULT_UNIT_ID,
    DI_CONTACTOR,
    DISCRETE_INPUTS,
    HOLDING_REGISTERS,
    HR_DUTIES,
    HR_WATCHDOG_KICK,
    HR_WATCHDOG_RESET,
    HR_WATCHDOG_TIMEOUT,
    INPUT_REGISTERS,
    IR_CURRENTS,
    IR_FAULT_MASK,
    IR_HEARTBEAT,
    IR_TEMPERATURES,
    IR_WATCHDOG_TRIPPED,
    RTU_BAUDRATE,
    RTU_BYTESIZE,
    RTU_PARITY,
    RTU_STOPBITS,
)
from rtmd.drivers.sim import StationModel
from rtmd.drivers.station import N_HEATERS, N_TEMPERATURES

__all__ = ["StationDatastore", "StationModbusServer", "GARBAGE_REPLY"]

#: What the "garbage" answer mode sends instead of a reply (not a Modbus frame).
GARBAGE_REPLY = b"\x13\x37\xde\xad\xbe\xef\x00"
#: Poll period while a stalled request waits for the stall to end, s.
STALL_POLL_S = 0.005

_READ_TABLE = {1: "coil", 5: "coil", 15: "coil", 2: "di", 3: "hr", 6: "hr", 16: "hr", 23: "hr", 4: "ir"}
_ADDRESSES = {"coil": COILS, "di": DISCRETE_INPUTS, "hr": HOLDING_REGISTERS, "ir": INPUT_REGISTERS}


class StationDatastore(ModbusServerContext):
    """pymodbus server context answering from a StationModel (one unit id).

    Parameters
    ----------
    model : the station model.
    unit_id : the Modbus unit id the station answers to.
    """

    def __init__(self, model: StationModel, *, unit_id: int = DEFAULT_UNIT_ID) -> None:
        # deliberately not calling ModbusServerContext.__init__ (it builds data blocks)
        self.model = model
        self.unit_id = int(unit_id)
        self.old_simulator = True   # makes pymodbus use this object's async_getValues/async_setValues
        self.simdevices = []
        self.requests = 0

    def device_ids(self) -> list[int]:
        """The one unit id this station answers."""
        return [self.unit_id]

    async def _gate(self, device_id: int) -> ExcCodes | None:
        if device_id != self.unit_id:
            raise NoSuchIdException(f"unit id {device_id} is not this station ({self.unit_id})")
        self.requests += 1
        while self.model.stalled:
            await asyncio.sleep(STALL_POLL_S)
        if self.model.answer_mode == "exception":
            return ExcCodes(self.model.answer_code)
        return None

    def _hr_value(self, address: int) -> int:
        m = self.model
        if address == HR_WATCHDOG_TIMEOUT:
            return int(m.watchdog_timeout_s)
        if address == HR_WATCHDOG_KICK:
            return int(m.last_kick_code)
        if address == HR_WATCHDOG_RESET:
            return int(m.last_reset_code)
        return int(m.duty_counts[address - HR_DUTIES])

    def _ir_value(self, address: int) -> int:
        img = self.model.image
        if IR_TEMPERATURES <= address < IR_TEMPERATURES + N_TEMPERATURES:
            return int(int16_to_register(img.temperature_counts[address - IR_TEMPERATURES]))
        if address == IR_FAULT_MASK:
            return int(img.fault_mask)
        if IR_CURRENTS <= address < IR_CURRENTS + N_HEATERS:
            return int(img.current_counts[address - IR_CURRENTS])
        if address == IR_HEARTBEAT:
            return int(img.heartbeat)
        if address == IR_WATCHDOG_TRIPPED:
            return int(img.watchdog_tripped)
        raise KeyError(f"input register {address} is not in the table")   # callers check first

    def _bit_value(self, table: str, address: int) -> bool:
        if table == "coil":
            return bool(self.model.enabled)
        img = self.model.image
        return bool(img.contactor_closed if address == DI_CONTACTOR else img.estop_pressed)

    async def async_getValues(self, device_id: int, func_code: int, address: int,
                              count: int = 1) -> list[int] | list[bool] | ExcCodes:
        """Answer a read (or the read-back of a write) from the model."""
        gated = await self._gate(device_id)
        if gated is not None:
            return gated
        table = _READ_TABLE.get(func_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        span = range(address, address + count)
        if count < 1 or any(a not in _ADDRESSES[table] for a in span):
            return ExcCodes.ILLEGAL_ADDRESS
        if table == "hr":
            return [self._hr_value(a) for a in span]
        if table == "ir":
            return [self._ir_value(a) for a in span]
        return [self._bit_value(table, a) for a in span]

    async def async_setValues(self, device_id: int, func_code: int, address: int,
                              values: Sequence[int] | Sequence[bool]) -> ExcCodes | None:
        """Apply a write: checked whole first (exception 2 / 3, nothing changed), then applied."""
        gated = await self._gate(device_id)
        if gated is not None:
            return gated
        table = _READ_TABLE.get(func_code)
        if table not in ("coil", "hr") or func_code in (1, 3):
            return ExcCodes.ILLEGAL_FUNCTION
        span = list(range(address, address + len(values)))
        if not span or any(a not in _ADDRESSES[table] for a in span):
            return ExcCodes.ILLEGAL_ADDRESS
        m = self.model
        refusal = m.output_write_refusal()
        if refusal is not None and (table == "coil" or any(HR_DUTIES <= a < HR_DUTIES + N_HEATERS for a in span)):
            return ExcCodes(refusal)
        if table == "coil":
            m.set_enable(bool(values[-1]))
            return None
        words = [int(v) for v in values]
        for a, v in zip(span, words, strict=False):
            if not 0 <= v <= UINT16_MAX:
                return ExcCodes.ILLEGAL_VALUE
            if HR_DUTIES <= a < HR_DUTIES + N_HEATERS and v > DUTY_FULL_COUNTS:
                return ExcCodes.ILLEGAL_VALUE
            if a == HR_WATCHDOG_KICK and v != WATCHDOG_KICK_CODE:
                return ExcCodes.ILLEGAL_VALUE
            if a == HR_WATCHDOG_RESET and v != WATCHDOG_RESET_CODE:
                return ExcCodes.ILLEGAL_VALUE
        duty_idx = [i for i, a in enumerate(span) if HR_DUTIES <= a < HR_DUTIES + N_HEATERS]
        if duty_idx:
            m.write_duty_counts([words[i] for i in duty_idx], start=span[duty_idx[0]] - HR_DUTIES)
        for a, v in zip(span, words, strict=False):
            if a == HR_WATCHDOG_TIMEOUT:
                m.set_watchdog_timeout(v)
            elif a == HR_WATCHDOG_KICK:
                m.last_kick_code = v
                m.kick_watchdog()
            elif a == HR_WATCHDOG_RESET:
                m.last_reset_code = v
                m.reset_watchdog()
        return None


class _QueueingRequestHandler(ServerRequestHandler):
    """One TCP connection of a station that queues pipelined requests: every whole request in the
    bytes received is decoded, and the requests are served one after the other in arrival order,
    each answered with its own transaction id (pymodbus' handler decodes one per segment)."""

    def __init__(self, owner: Any, trace_packet: Any, trace_pdu: Any, trace_connect: Any) -> None:
        super().__init__(owner, trace_packet, trace_pdu, trace_connect)
        self._queue: deque[tuple[ModbusPDU, tuple[Any, ...] | None]] = deque()
        self._serving: asyncio.Task[None] | None = None

    def callback_data(self, data: bytes, addr: tuple[Any, ...] | None = None) -> int:
        """Queue every whole request of ``data``; returns the bytes used (a partial request waits)."""
        used = 0
        while used < len(data):
            try:
                n, pdu = self.framer.handleFrame(self.trace_packet(False, data[used:]), 0, 0)
            except ModbusIOException as exc:   # as pymodbus' handler: illegal function, the rest dropped
                fc = 0x00 if exc.fcode is None else exc.fcode
                self.server_send(ExceptionResponse(fc, exception_code=ExcCodes.ILLEGAL_FUNCTION,
                                                   device_id=exc.dev_id, transaction=exc.transaction_id), addr)
                return len(data)
            used += n
            if pdu is None:
                break
            self._queue.append((self.trace_pdu(False, pdu), addr))
        if self._queue and (self._serving is None or self._serving.done()):
            self._serving = asyncio.get_running_loop().create_task(self._serve_queue())
        return used

    async def _serve_queue(self) -> None:
        while self._queue:
            pdu, addr = self._queue.popleft()
            try:
                response = await pdu.datastore_update(self.server.context, pdu.dev_id)
            except NoSuchIdException:
                response = ExceptionResponse(pdu.function_code, ExcCodes.GATEWAY_NO_RESPONSE)
            except Exception:   # as pymodbus' handler: the datastore failed, the client is told so
                response = ExceptionResponse(pdu.function_code, ExcCodes.DEVICE_FAILURE)
            response.transaction_id = pdu.transaction_id
            response.dev_id = pdu.dev_id
            if self.transport is None:
                return   # the connection went while this request was served
            self.server_send(response, addr)


class _QueueingTcpServer(ModbusTcpServer):
    """pymodbus' TCP server with connections that queue pipelined requests."""

    def callback_new_connection(self) -> ServerRequestHandler:
        """Handle an incoming connection."""
        return _QueueingRequestHandler(self, self.trace_packet, self.trace_pdu, self.trace_connect)


class StationModbusServer:
    """A Modbus server exposing a StationModel, TCP or RTU; start/stop in the running asyncio loop.

    Parameters
    ----------
    model : the station model.
    host, port : where to listen over TCP (127.0.0.1 only by default; port 0 is not supported by
        pymodbus' listener, pick a free port).
    serial_port : serve Modbus RTU on this serial device instead of TCP.
    baudrate, bytesize, parity, stopbits : the RTU line (io-map.md: 19200 8E1).
    unit_id : Modbus unit id (1).
    pipelined : queue and answer every request of a TCP segment (a station that accepts pipelined
        requests); default: one transaction at a time, as many couplers.
    """

    def __init__(self, model: StationModel, *, host: str = "127.0.0.1", port: int = 502,
                 serial_port: str | None = None, baudrate: int = RTU_BAUDRATE, bytesize: int = RTU_BYTESIZE,
                 parity: str = RTU_PARITY, stopbits: int = RTU_STOPBITS, unit_id: int = DEFAULT_UNIT_ID,
                 pipelined: bool = False) -> None:
        if pipelined and serial_port is not None:
            raise ValueError("a pipelined station serves Modbus TCP only (RTU carries one request at a time)")
        self.model = model
        self.pipelined = bool(pipelined)
        self.host, self.port = host, int(port)
        self.serial_port = serial_port
        self.line: dict[str, Any] = dict(baudrate=int(baudrate), bytesize=int(bytesize), parity=parity,
                                         stopbits=int(stopbits))
        self.datastore = StationDatastore(model, unit_id=unit_id)
        self._server: ModbusTcpServer | ModbusSerialServer | None = None

    @property
    def address(self) -> str:
        """Where it serves: ``HOST:PORT`` or ``DEVICE (RTU)``."""
        return f"{self.host}:{self.port}" if self.serial_port is None else f"{self.serial_port} (RTU)"

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if sending and self.model.answer_mode == "garbage":
            return GARBAGE_REPLY
        return data

    @property
    def running(self) -> bool:
        """True while listening."""
        return self._server is not None

    async def start(self) -> None:
        """Start listening (returns once the socket is bound)."""
        if self._server is not None:
            return
        if self.serial_port is None:
            server_cls = _QueueingTcpServer if self.pipelined else ModbusTcpServer
            self._server = server_cls(self.datastore, address=(self.host, self.port),
                                      trace_packet=self._trace_packet)
        else:
            self._server = ModbusSerialServer(self.datastore, framer=FramerType.RTU, port=self.serial_port,
                                              trace_packet=self._trace_packet, **self.line)
        await self._server.serve_forever(background=True)

    async def stop(self) -> None:
        """Stop listening and drop every connection."""
        if self._server is not None:
            await self._server.shutdown()
            self._server = None

    def set_busy(self, busy: bool) -> None:
        """Stop (True) or resume (False) reading requests on the connections open now.

        While busy, requests queue unread in the sockets and are read together on resume;
        a connection made meanwhile is served normally.
        """
        if self._server is None:
            return
        for conn in list(self._server.active_connections.values()):
            transport = getattr(conn, "transport", None)
            if transport is None or transport.is_closing():
                continue
            if busy:
                transport.pause_reading()
            else:
                transport.resume_reading()

    async def power_cycle(self) -> None:
        """Power-cycle the station: connections drop, defaults are restored, the server comes back."""
        await self.stop()
        self.model.power_cycle()
        await self.start()
