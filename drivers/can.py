"""CAN backend ("can"): the station's CAN head with python-can, frames encoded and decoded from the DBC.

``drivers/rtmd_station.dbc`` is the contract's CAN table (io-map.md) and the only
description of the frames: cantools encodes and decodes every payload from it
(raw counts, ``scaling=False``; scaling and special values are the codec's).
The frame periods come from the DBC's ``GenMsgCycleTime``.

* A :class:`FrameStore` listener keeps the latest raw signals of each station
  frame with its receive time; frames of unknown id, of the wrong length, or
  that do not decode are counted and ignored (the listener never raises).
* :meth:`CanStation.read_inputs` builds one snapshot from the latest frames;
  a frame older than ``stale_factor`` (3) x its period marks its channels
  STALE (temperatures NaN, currents NaN) and the frozen heartbeat raises
  :class:`~rtmd.drivers.station.StaleDataError` as on every backend.
* :meth:`CanStation.connect` returns once the first frame of every station
  frame (0x181..0x184, 0x281..0x285, 0x701) has arrived, so the first
  :meth:`~CanStation.read_inputs` has data; a station that stays silent for
  ``first_frames_timeout_s`` raises :class:`~rtmd.drivers.station.StationTimeout`
  naming the missing frames (and the bus is closed again).
* Duties go out on change and at least every second; 0x206 (enable, reset)
  on each call; the controller heartbeat 0x710 every second from a task that
  :meth:`stop_heartbeat` stops -- and that sends only while
  :meth:`kick_watchdog` (or :meth:`arm_watchdog`) was called within
  ``liveness_s`` station seconds: the controller's kicks are its liveness, as
  on Modbus, so a dead or hung control loop that stops kicking lets the
  station's watchdog (fixed 10 s on CAN) trip. ``liveness_s=None`` sends
  unconditionally (the watchdog then only sees the process die: unsafe for a
  controller, kept for benches that never kick).

Works on any python-can interface (socketcan ``can0``/``vcan0``, ``virtual``
in tests, ``udp_multicast`` between processes); ``ignore_config=True`` always.
"""
from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, cast

import can
import can.interfaces
import cantools
import numpy as np
from numpy.typing import NDArray
from pydantic import Field, field_validator

from rtmd.drivers.codec import CAN_WATCHDOG_RESET_BYTE, InputImage, decode_image, duties_to_counts
from rtmd.drivers.heartbeat import DEFAULT_STALE_AFTER_S, HeartbeatMonitor
from rtmd.drivers.station import (
    N_HEATERS,
    N_TEMPERATURES,
    BackendOptions,
    ChannelStatus,
    InputSnapshot,
    StaleDataError,
    StationConnectionError,
    StationTimeout,
    StationValueError,
    validate_duties,
)

__all__ = [
    "DBC_PATH", "load_dbc", "frame_id", "numbered_frame_ids", "ID_TEMPERATURES", "ID_CURRENTS", "ID_DUTIES",
    "ID_COMMAND",
    "ID_STATION_HEARTBEAT", "ID_CONTROLLER_HEARTBEAT", "STATE_OPERATIONAL", "STATE_TRIPPED",
    "CAN_WATCHDOG_S", "DEFAULT_BITRATE", "DEFAULT_LIVENESS_S", "DEFAULT_FIRST_FRAMES_TIMEOUT_S", "FrameStore",
    "CanOptions", "CanStation", "encode_frame",
]

log = logging.getLogger(__name__)
#: The contract's CAN table as a DBC file shipped with the package: the one place of the frame ids.
DBC_PATH = Path(__file__).with_name("rtmd_station.dbc")


@lru_cache(maxsize=1)
def load_dbc() -> cantools.database.can.Database:
    """The shipped DBC (loaded once)."""
    db = cantools.database.load_file(str(DBC_PATH))
    if not isinstance(db, cantools.database.can.Database):
        raise TypeError(f"{DBC_PATH}: not a CAN database")
    return db


def frame_id(name: str) -> int:
    """The id of the DBC's message ``name``."""
    return int(load_dbc().get_message_by_name(name).frame_id)


def numbered_frame_ids(prefix: str) -> tuple[int, ...]:
    """The ids of the DBC's messages ``<prefix>1``, ``<prefix>2``, ... in that order.

    Raises
    ------
    ValueError
        If the numbers are not 1..n (a frame missing from the DBC).
    """
    found = {int(m.name[len(prefix):]): int(m.frame_id) for m in load_dbc().messages
             if m.name.startswith(prefix) and m.name[len(prefix):].isdigit()}
    if sorted(found) != list(range(1, len(found) + 1)):
        raise ValueError(f"{DBC_PATH.name}: messages {prefix}N are numbered {sorted(found)}, expected 1..{len(found)}")
    return tuple(found[k] for k in sorted(found))


#: Frame ids of the contract's CAN table (shared/spec/io-map.md), read from the DBC.
ID_TEMPERATURES = numbered_frame_ids("StationTemperatures")
ID_CURRENTS = numbered_frame_ids("StationCurrents")
ID_DUTIES = numbered_frame_ids("ControllerDuties")
ID_COMMAND = frame_id("ControllerCommand")
ID_STATION_HEARTBEAT = frame_id("StationHeartbeat")
ID_CONTROLLER_HEARTBEAT = frame_id("ControllerHeartbeat")
#: 0x701 / 0x710 byte 0 states.
STATE_OPERATIONAL = 0x05
STATE_TRIPPED = 0x7F
#: The CAN head's watchdog timeout (fixed), s.
CAN_WATCHDOG_S = 10
DEFAULT_BITRATE = 500_000
#: Station frames the controller listens to.
STATION_FRAMES = (*ID_TEMPERATURES, *ID_CURRENTS, ID_STATION_HEARTBEAT)
#: A frame older than this many periods is stale.
DEFAULT_STALE_FACTOR = 3.0
#: Receive-poll timeout of the python-can notifier thread, s (bounds the time close() takes).
NOTIFIER_POLL_S = 0.05
#: Wall-clock burstiness allowed by default on top of the frame periods (scaled by time_scale), s.
BURST_ALLOWANCE_WALL_S = 0.02
#: Signals per 8-byte frame of four values.
VALUES_PER_FRAME = 4
#: Default window after the last kick in which the heartbeat task keeps sending 0x710, station s: half the
#: head's fixed watchdog, so a controller kicking at least every 5 s never leaves a gap, and one that stops
#: kicking is tripped at most this + one heartbeat period + the watchdog after its last kick.
DEFAULT_LIVENESS_S = CAN_WATCHDOG_S / 2
#: Default wait of :meth:`CanStation.connect` for the station's first frames, station s: ten periods of the
#: slowest station frame (1 s), long enough for a station that boots together with the controller.
DEFAULT_FIRST_FRAMES_TIMEOUT_S = 10.0
#: Poll period of connect's wait for the first frames, wall s.
FIRST_FRAMES_POLL_WALL_S = 0.005


def encode_frame(frame_id: int, signals: dict[str, int]) -> can.Message:
    """A python-can message for ``frame_id`` with raw signal values, encoded by cantools from the DBC."""
    db = load_dbc()
    data = db.encode_message(frame_id, signals, scaling=False, strict=False)
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


def period_s(frame_id: int) -> float:
    """The frame's period from the DBC's GenMsgCycleTime, s (inf for event frames)."""
    ct = load_dbc().get_message_by_frame_id(frame_id).cycle_time
    return math.inf if not ct else ct / 1000.0


@dataclass
class Received:
    """The latest raw signals of one frame and the reader's clock when it arrived."""

    signals: dict[str, int]
    at: float


class FrameStore(can.Listener):
    """Listener keeping the latest decoded frame of each accepted id; counts and drops the rest.

    Parameters
    ----------
    accept : frame ids to decode (others counted in ``unknown_id``).
    clock : the reader's clock, s.
    """

    def __init__(self, accept: tuple[int, ...], clock: Callable[[], float]) -> None:
        self.db = load_dbc()
        self.accept = {fid: self.db.get_message_by_frame_id(fid) for fid in accept}
        self.clock = clock
        self.latest: dict[int, Received] = {}
        self.received = 0
        self.unknown_id = 0
        self.wrong_length = 0
        self.undecodable = 0
        #: Why the bus's receive stopped (``"<error type>: <message>"``), or None while it runs.
        self.receive_error: str | None = None
        self.callbacks: list[Callable[[int, dict[str, int]], None]] = []

    def on_message_received(self, msg: can.Message) -> None:
        """Decode and store one frame; never raises."""
        try:
            fid = msg.arbitration_id
            message = self.accept.get(fid)
            if message is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
                self.unknown_id += 1
                return
            if len(msg.data) != message.length:
                self.wrong_length += 1
                return
            # a plain (not container) message decodes to {signal: raw value}
            signals = cast("dict[str, int]", message.decode(bytes(msg.data), decode_choices=False, scaling=False))
            self.latest[fid] = Received({k: int(v) for k, v in signals.items()}, self.clock())
            self.received += 1
            for cb in self.callbacks:
                cb(fid, self.latest[fid].signals)
        except Exception:   # a garbled frame must never kill the listener
            self.undecodable += 1

    def on_error(self, exc: Exception) -> None:
        """The bus's receive failed (a bus shut down or gone: ``recv`` raised). python-can's notifier
        ends its thread on it; the error is kept for :meth:`CanStation.read_inputs` to name."""
        self.receive_error = f"{type(exc).__name__}: {exc}"


class CanOptions(BackendOptions):
    """The options a configuration may give the "can" backend (``station.options``).

    The keyword arguments of :class:`CanStation` that a file can set, with the same defaults;
    ``interface`` is one of python-can's. ``liveness_s`` left out: the daemon derives it from its
    supervision period. The time scale is the daemon's (``service.time_scale``), and the CAN head's
    watchdog is fixed.
    """

    interface: str = "socketcan"
    channel: str = Field(default="can0", min_length=1)
    bitrate: int = Field(default=DEFAULT_BITRATE, gt=0)
    stale_factor: float = Field(default=DEFAULT_STALE_FACTOR, gt=0)
    stale_margin_s: float | None = Field(default=None, ge=0)
    stale_after_s: float = Field(default=DEFAULT_STALE_AFTER_S, gt=0)
    liveness_s: float | None = Field(default=DEFAULT_LIVENESS_S, gt=0)
    first_frames_timeout_s: float = Field(default=DEFAULT_FIRST_FRAMES_TIMEOUT_S, ge=0)

    @field_validator("interface")
    @classmethod
    def _interface(cls, v: str) -> str:
        known = sorted(can.interfaces.VALID_INTERFACES)
        if v not in known:
            raise ValueError(f"{v!r} is not a python-can interface; known: {', '.join(known)}")
        return v


class CanStation:
    """The I/O station over CAN. Keyword-only.

    Parameters
    ----------
    interface, channel, bitrate : python-can bus (``bus`` given: used as is, not shut down by us).
    bus : an existing python-can bus.
    time_scale : station seconds per second of ``clock`` (benches faster than real time).
    clock : the reader's monotonic clock, s.
    stale_factor : a frame older than this many periods (station s) is stale.
    stale_margin_s : extra allowance in station s (frames in bursts on time-scaled benches);
        None: ``time_scale`` x 20 ms of wall time.
    stale_after_s : heartbeat freshness limit, station s.
    watchdog_timeout_s : the timeout the daemon asks for; the CAN head's is fixed at 10 s, so
        any other value is logged as not applicable (the heartbeat keeps the station alive).
    liveness_s : the heartbeat task sends 0x710 only while :meth:`kick_watchdog` (or
        :meth:`arm_watchdog`) was called within this many station seconds, so a control loop
        that stops kicking lets the station trip (default :data:`DEFAULT_LIVENESS_S`; the daemon
        derives it from its supervision period). None: send unconditionally (unsafe; benches only).
    first_frames_timeout_s : how long :meth:`connect` waits for the first frame of every station
        frame, station s (converted to wall time with ``time_scale``); 0: do not wait.
    """

    #: What a configuration file may set (``station.options``).
    OPTIONS: ClassVar[type[BackendOptions]] = CanOptions

    def __init__(self, *, interface: str = "socketcan", channel: str = "can0", bitrate: int = DEFAULT_BITRATE,
                 bus: can.BusABC | None = None, time_scale: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 stale_factor: float = DEFAULT_STALE_FACTOR, stale_margin_s: float | None = None,
                 stale_after_s: float = DEFAULT_STALE_AFTER_S, liveness_s: float | None = DEFAULT_LIVENESS_S,
                 watchdog_timeout_s: float = CAN_WATCHDOG_S,
                 first_frames_timeout_s: float = DEFAULT_FIRST_FRAMES_TIMEOUT_S) -> None:
        if stale_margin_s is None:
            stale_margin_s = time_scale * BURST_ALLOWANCE_WALL_S
        if not (time_scale > 0 and stale_factor > 0 and stale_margin_s >= 0):
            raise ValueError("need time_scale > 0, stale_factor > 0, stale_margin_s >= 0")
        if liveness_s is not None and not (math.isfinite(liveness_s) and liveness_s > 0):
            raise ValueError(f"liveness_s must be a finite number of station s > 0 (or None), got {liveness_s!r}")
        if not (math.isfinite(first_frames_timeout_s) and first_frames_timeout_s >= 0):
            raise ValueError(f"first_frames_timeout_s must be a finite number of station s >= 0, "
                             f"got {first_frames_timeout_s!r}")
        self.interface, self.channel, self.bitrate = interface, channel, int(bitrate)
        self._external_bus = bus
        self.bus: can.BusABC | None = None
        self.time_scale = float(time_scale)
        self._clock = clock
        self.stale_factor, self.stale_margin_s = float(stale_factor), float(stale_margin_s)
        self.liveness_s = None if liveness_s is None else float(liveness_s)
        self.first_frames_timeout_s = float(first_frames_timeout_s)
        self.requested_watchdog_s = float(watchdog_timeout_s)
        self._monitor = HeartbeatMonitor(stale_after_s=stale_after_s, time_scale=time_scale)
        self.store = FrameStore(STATION_FRAMES, clock)
        self._notifier: can.Notifier | None = None
        self._tasks: dict[str, asyncio.Task] = {}
        self._duty_payloads: dict[int, bytes] = {}
        self._enable = False
        self._last_kick: float | None = None
        self.frames_sent = 0
        self.heartbeats_sent = 0
        self.send_errors = 0
        self._warned_watchdog = False

    # ---------------------------------------------------------------- bus
    @property
    def address(self) -> str:
        """Human-readable bus address."""
        return f"{self.interface}:{self.channel}"

    async def connect(self) -> None:
        """Open the bus, start the listener, wait for the station's first frames, start the tasks.

        Returns once every station frame (:data:`STATION_FRAMES`) has been received since the call,
        so the first :meth:`read_inputs` has data. Raises :class:`StationTimeout` naming the frames
        still missing after ``first_frames_timeout_s`` station s (the bus is closed again, nothing
        is left running), :class:`StationConnectionError` if the bus cannot be opened.
        """
        since = self._clock()
        if self.bus is None:
            if self._external_bus is not None:
                self.bus = self._external_bus
            else:
                try:
                    self.bus = can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate,
                                       ignore_config=True)
                except (can.CanError, OSError, ValueError, ImportError) as exc:
                    raise StationConnectionError(f"cannot open CAN bus: {exc}", where=self.address) from exc
            self.store.receive_error = None  # a new receive
            self._notifier = can.Notifier(self.bus, [self.store], timeout=NOTIFIER_POLL_S,
                                          loop=asyncio.get_running_loop())
        missing = await self._await_first_frames(since)
        if missing:
            await self.close()
            wait_wall_s = self._wall(self.first_frames_timeout_s)
            raise StationTimeout(
                f"no frame {', '.join(f'0x{fid:03X}' for fid in missing)} from the station within "
                f"{self.first_frames_timeout_s:g} station s ({wait_wall_s:g} s wall) of connecting",
                where=self.address)
        self._monitor.reset()
        self._start_task("duties", self._duty_refresher)
        self.start_heartbeat()

    def missing_frames(self, since: float) -> list[int]:
        """Station frames not received at or after ``since`` (reader's clock, s)."""
        latest = self.store.latest
        return [fid for fid in STATION_FRAMES if fid not in latest or latest[fid].at < since]

    async def _await_first_frames(self, since: float) -> list[int]:
        """Wait (wall-clock bound, the reader's clock may be a frozen model) for every station frame."""
        deadline = time.monotonic() + self._wall(self.first_frames_timeout_s)
        missing = self.missing_frames(since)
        while missing and self.first_frames_timeout_s > 0 and time.monotonic() < deadline:
            await asyncio.sleep(FIRST_FRAMES_POLL_WALL_S)
            missing = self.missing_frames(since)
        return missing if self.first_frames_timeout_s > 0 else []

    async def close(self) -> None:
        """Stop the tasks and the listener; shut the bus down if we opened it."""
        for name in list(self._tasks):
            await self._stop_task(name)
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if self.bus is not None and self._external_bus is None:
            self.bus.shutdown()
        self.bus = None

    def _send(self, msg: can.Message) -> None:
        if self.bus is None:
            raise StationConnectionError("CAN station not connected", where=f"0x{msg.arbitration_id:03X}")
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise StationConnectionError(f"CAN send failed: {exc}", where=f"0x{msg.arbitration_id:03X}") from exc
        self.frames_sent += 1

    # -------------------------------------------------------------- tasks
    def _wall(self, station_s: float) -> float:
        return station_s / self.time_scale

    def _start_task(self, name: str, fn: Callable[[], Any]) -> None:
        task = self._tasks.get(name)
        if task is None or task.done():
            self._tasks[name] = asyncio.get_running_loop().create_task(fn(), name=f"can-{name}")

    async def _stop_task(self, name: str) -> None:
        task = self._tasks.pop(name, None)
        if task is not None:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass

    def start_heartbeat(self) -> None:
        """Start sending the controller heartbeat 0x710 every second (station time)."""
        self._start_task("heartbeat", self._heartbeat_loop)

    async def stop_heartbeat(self) -> None:
        """Stop the controller heartbeat: the station trips after its 10 s watchdog."""
        await self._stop_task("heartbeat")

    @property
    def heartbeat_running(self) -> bool:
        """True while the heartbeat task runs."""
        t = self._tasks.get("heartbeat")
        return t is not None and not t.done()

    def _alive(self) -> bool:
        """Whether the controller kicked within ``liveness_s`` (its liveness, as the daemon kicks only while alive)."""
        if self.liveness_s is None:
            return True
        if self._last_kick is None:
            return False
        return (self._clock() - self._last_kick) * self.time_scale <= self.liveness_s

    async def _heartbeat_loop(self) -> None:
        period = period_s(ID_CONTROLLER_HEARTBEAT)
        while True:
            if self._alive():
                try:
                    self._send(encode_frame(ID_CONTROLLER_HEARTBEAT, {"State": STATE_OPERATIONAL}))
                    self.heartbeats_sent += 1
                except StationConnectionError:
                    self.send_errors += 1
            await asyncio.sleep(self._wall(period))

    async def _duty_refresher(self) -> None:
        period = min(period_s(f) for f in ID_DUTIES)
        while True:
            await asyncio.sleep(self._wall(period))
            for fid, data in list(self._duty_payloads.items()):
                try:
                    self._send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                except StationConnectionError:
                    self.send_errors += 1

    # ------------------------------------------------------- Station protocol
    def _fresh(self, fid: int, now: float) -> bool:
        r = self.store.latest.get(fid)
        if r is None:
            return False
        return (now - r.at) * self.time_scale <= self.stale_factor * period_s(fid) + self.stale_margin_s

    async def read_inputs(self) -> InputSnapshot:
        """A snapshot from the latest frames; stale frames mark their channels STALE.

        Raises
        ------
        StaleDataError
            Before the station's first temperature frame; and when the bus's receive has stopped
            (its error named): no frame can arrive any more, so the daemon judges the station stale
            at once rather than reading frames that only age.
        """
        if self.store.receive_error is not None:
            raise StaleDataError(f"CAN receive stopped: {self.store.receive_error}", where=self.address)
        now = self._clock()
        latest = self.store.latest
        if ID_TEMPERATURES[-1] not in latest:
            raise StaleDataError("no heartbeat frame 0x184 received from the station yet", where=self.address)
        counts = np.zeros(N_TEMPERATURES, dtype=np.int64)
        stale_t = np.zeros(N_TEMPERATURES, dtype=bool)
        for k in range(N_TEMPERATURES):
            fid = ID_TEMPERATURES[k // VALUES_PER_FRAME]
            r = latest.get(fid)
            counts[k] = r.signals[f"T{k + 1}"] if r else 0
            stale_t[k] = not self._fresh(fid, now)
        currents = np.zeros(N_HEATERS, dtype=np.int64)
        stale_i = np.zeros(N_HEATERS, dtype=bool)
        for k in range(N_HEATERS):
            fid = ID_CURRENTS[k // VALUES_PER_FRAME]
            r = latest.get(fid)
            currents[k] = r.signals[f"I{k + 1}"] if r else 0
            stale_i[k] = not self._fresh(fid, now)
        tail = latest[ID_TEMPERATURES[-1]].signals
        hb = latest.get(ID_STATION_HEARTBEAT)
        hb_sig = hb.signals if hb else {"State": STATE_OPERATIONAL, "Contactor": 0, "EStop": 0}
        image = InputImage(
            temperature_counts=tuple(counts.tolist()), fault_mask=tail["FaultMask"],
            current_counts=tuple(currents.tolist()), heartbeat=tail["Heartbeat"],
            watchdog_tripped=hb_sig["State"] == STATE_TRIPPED, contactor_closed=bool(hb_sig["Contactor"]),
            estop_pressed=bool(hb_sig["EStop"]), enabled=None)
        verdict = self._monitor.observe(image.heartbeat, now)
        stale_frames = [f"0x{fid:03X}" for fid in STATION_FRAMES if not self._fresh(fid, now)]
        snap = decode_image(image, received_at=now, extra={
            "station_restarted": verdict.restarted, "stale_frames": stale_frames,
            "wrong_length": self.store.wrong_length, "unknown_id": self.store.unknown_id})
        status = tuple(ChannelStatus.STALE if stale_t[k] else s for k, s in enumerate(snap.status))
        temps = np.where(stale_t, np.nan, snap.temperatures_c)
        amps = np.where(stale_i, np.nan, snap.currents_a)
        return InputSnapshot(temperatures_c=temps, status=status, fault_mask=snap.fault_mask, currents_a=amps,
                             heartbeat=snap.heartbeat, watchdog_tripped=snap.watchdog_tripped,
                             contactor_closed=snap.contactor_closed, estop_pressed=snap.estop_pressed,
                             enabled=None, received_at=now, extra=snap.extra)

    async def write_duties(self, duties: NDArray[np.float64]) -> None:
        """Send the duty frames whose content changed (all 20 validated first; nothing sent if any is bad)."""
        counts = duties_to_counts(validate_duties(duties))
        msgs = []
        for j, fid in enumerate(ID_DUTIES):
            sig = {f"U{VALUES_PER_FRAME * j + i + 1}": int(counts[VALUES_PER_FRAME * j + i])
                   for i in range(VALUES_PER_FRAME)}
            msgs.append(encode_frame(fid, sig))
        for msg in msgs:
            if self._duty_payloads.get(msg.arbitration_id) != bytes(msg.data):
                self._send(msg)
                self._duty_payloads[msg.arbitration_id] = bytes(msg.data)

    async def set_enable(self, enabled: bool) -> None:
        """Send 0x206 with the master enable."""
        self._enable = bool(enabled)
        self._send(encode_frame(ID_COMMAND, {"MasterEnable": int(self._enable), "WatchdogReset": 0}))

    async def arm_watchdog(self, timeout_s: float) -> None:
        """Start the controller heartbeat (arming counts as a kick). The CAN head's watchdog is fixed at 10 s.

        A different ``timeout_s`` cannot be applied; it is logged once and recorded in
        ``requested_watchdog_s``. Negative or non-finite values are refused.
        """
        if not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise StationValueError(f"watchdog timeout must be >= 0 s, got {timeout_s}", where="0x710")
        self.requested_watchdog_s = float(timeout_s)
        if int(round(timeout_s)) != CAN_WATCHDOG_S and not self._warned_watchdog:
            self._warned_watchdog = True
            log.warning("CAN station watchdog is fixed at %d s; requested %g s not applicable", CAN_WATCHDOG_S,
                        timeout_s)
        self._last_kick = self._clock()
        self.start_heartbeat()

    async def kick_watchdog(self) -> None:
        """Send a controller heartbeat now and mark the control loop alive."""
        self._last_kick = self._clock()
        self._send(encode_frame(ID_CONTROLLER_HEARTBEAT, {"State": STATE_OPERATIONAL}))
        self.heartbeats_sent += 1

    async def reset_watchdog(self) -> None:
        """Send 0x206 with the reset byte 0xA5 and enable 0 (re-enable afterwards)."""
        self._enable = False
        self._send(encode_frame(ID_COMMAND, {"MasterEnable": 0, "WatchdogReset": CAN_WATCHDOG_RESET_BYTE}))
