"""Pipelined Modbus TCP reads: several read requests in flight at once on the client's one connection.

pymodbus' client (3.16.1) runs one transaction at a time (one lock, one answer future), so each
read of a snapshot costs a full round trip to the station. Modbus TCP lets a client send several
requests, each with its own transaction id (MBAP header), and match the answers by that id. A
station that queues them answers them in order; one that serves a single transaction at a time
(the simulated station's default, many couplers) leaves the later ones unread, so this is an option
of the driver (``ModbusOptions.pipeline_reads``, off by default) and never the only way to read.

:class:`PipelinedReads` borrows the client's transport for one batch: it becomes the transport's
protocol (``asyncio.BaseTransport.set_protocol``), sends every request in one write, collects
the answers by transaction id and gives the transport back to pymodbus. Only reads (FC1..FC4)
are ever pipelined: they change nothing on the station, so a retry of the unanswered ones is
harmless and an exception answer to one of them leaves nothing half-applied. The caller
(:meth:`~rtmd.drivers.modbus.ModbusStation.read_inputs`) decodes the snapshot only once every
answer is in, checks the answers in request order and reports the first bad one by its
register range, as the sequential reads would.
"""
from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

from pymodbus.exceptions import ModbusIOException
from pymodbus.framer import FramerBase
from pymodbus.pdu import ModbusPDU
from pymodbus.pdu.bit_message import ReadCoilsRequest, ReadDiscreteInputsRequest
from pymodbus.pdu.register_message import ReadHoldingRegistersRequest, ReadInputRegistersRequest

__all__ = ["READ_REQUESTS", "PipelineLost", "PipelineUndecodable", "PipelinedReads", "ReadRequest"]

#: The read function codes (Modbus FC -> pymodbus request class): the only ones ever pipelined.
READ_REQUESTS: Final[dict[int, type[ModbusPDU]]] = {
    1: ReadCoilsRequest, 2: ReadDiscreteInputsRequest, 3: ReadHoldingRegistersRequest,
    4: ReadInputRegistersRequest,
}


@dataclass(frozen=True)
class ReadRequest:
    """One read of a batch: function code (1..4), first zero-based address, count, and the
    register range it is reported by (``where``, e.g. ``"IR 20..39"``)."""

    fc: int
    address: int
    count: int
    where: str

    def pdu(self, device_id: int, transaction_id: int) -> ModbusPDU:
        """The pymodbus request of this read with its transaction id."""
        cls = READ_REQUESTS[self.fc]
        return cls(address=self.address, count=self.count, dev_id=device_id, transaction_id=transaction_id)


class PipelineLost(ConnectionError):
    """The connection was lost while answers of the batch were outstanding."""


class PipelineUndecodable(ValueError):
    """Bytes of an answer could not be decoded into a Modbus reply."""


class PipelinedReads(asyncio.Protocol):
    """The transport's protocol while one batch of reads is in flight.

    Parameters
    ----------
    owner : the protocol the transport belongs to (pymodbus' transaction manager): it gets the
        transport back after the batch and hears of a connection lost meanwhile.
    framer : the client's Modbus TCP framer (encodes the requests, decodes the answers).
    trace_packet : called with every chunk of bytes received (the driver counts them).
    """

    def __init__(self, owner: asyncio.BaseProtocol, framer: FramerBase,
                 trace_packet: Callable[[bool, bytes], bytes]) -> None:
        self._owner = owner
        self._framer = framer
        self._trace = trace_packet
        self._buffer = b""
        self._waiting: dict[int, asyncio.Future[ModbusPDU]] = {}
        self.unmatched = 0   # answers whose transaction id is none of the batch's (discarded)

    # ---------------------------------------------------------------- asyncio.Protocol
    def data_received(self, data: bytes) -> None:
        """Decode every whole answer in the bytes received so far; each resolves its request."""
        self._buffer += self._trace(False, data)
        while self._buffer:
            try:
                used, pdu = self._framer.handleFrame(self._buffer, 0, 0)
            except ModbusIOException as exc:
                self._fail(PipelineUndecodable(str(exc)))
                self._buffer = b""
                return
            self._buffer = self._buffer[used:]
            if pdu is None:
                return   # a partial answer: wait for the rest
            fut = self._waiting.get(int(pdu.transaction_id))
            if fut is None or fut.done():
                self.unmatched += 1
            else:
                fut.set_result(pdu)

    def connection_lost(self, exc: Exception | None) -> None:
        """Every outstanding answer fails; the owner hears of the loss as it would have."""
        self._fail(PipelineLost(f"connection lost: {exc}" if exc is not None else "connection closed"))
        self._owner.connection_lost(exc)

    def eof_received(self) -> bool | None:
        """The station closed its side: as pymodbus does, let the transport close."""
        return None

    # ---------------------------------------------------------------- the batch
    def _fail(self, exc: BaseException) -> None:
        for fut in self._waiting.values():
            if not fut.done():
                fut.set_exception(exc)

    @property
    def garbage_pending(self) -> bool:
        """Bytes were received that do not (yet) make an answer."""
        return bool(self._buffer)

    async def run(self, transport: asyncio.Transport, pdus: Sequence[ModbusPDU], *, timeout_s: float,
                  retries: int) -> tuple[list[ModbusPDU | None], bool]:
        """Send ``pdus`` in one write and wait for their answers, retrying the unanswered ones.

        Each attempt waits ``timeout_s`` (wall s) for every outstanding answer, then re-sends the
        ones still missing (``retries`` times), as pymodbus' client does one request at a time.

        Returns
        -------
        (answers, complete) : the answer of each request in request order (None: none came) and
            whether every request was answered.

        Raises
        ------
        PipelineLost, PipelineUndecodable
            The connection was lost, or answer bytes could not be decoded.
        """
        loop = asyncio.get_running_loop()
        futs = [loop.create_future() for _ in pdus]
        self._waiting = {int(p.transaction_id): f for p, f in zip(pdus, futs, strict=True)}
        for _attempt in range(retries + 1):
            missing = [p for p, f in zip(pdus, futs, strict=True) if not f.done()]
            transport.write(b"".join(self._framer.buildFrame(p) for p in missing))
            await asyncio.wait([f for f in futs if not f.done()], timeout=timeout_s)
            # a lost link or undecodable bytes end the batch at once (every error retrieved)
            errors = [e for e in (f.exception() for f in futs if f.done()) if e is not None]
            if errors:
                raise errors[0]
            if all(f.done() for f in futs):
                return [f.result() for f in futs], True
        answers = [f.result() if f.done() else None for f in futs]
        for f in futs:
            f.cancel()   # no-op on the answered ones
        return answers, False
