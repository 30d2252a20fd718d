"""The simulated station as a CAN node on a python-can bus (the station side of the DBC).

:class:`StationCanNode` publishes a :class:`~rtmd.drivers.sim.StationModel`'s image
with the periods of the DBC (temperatures every 100 ms, currents and the
station heartbeat every 1 s, all in station time) and applies the controller's
frames: duties 0x201..0x205 (a frame with a duty above 10000 is ignored
whole), 0x206 enable / 0xA5 reset, 0x710 heartbeat = watchdog kick (the CAN
head's watchdog is fixed at 10 s). Unknown ids and wrong lengths are counted
and ignored. Call :meth:`pump` after advancing the model (a
:class:`~rtmd.drivers.sim.ModelClock` does it from ``on_advance``); when the model
has advanced several periods at once, each due frame is sent once with the
latest values. A stalled station sends nothing and ignores what it receives;
in "garbage" answer mode it sends frames of the wrong length.
"""
from __future__ import annotations

import asyncio

import can

from rtmd.drivers.can import (
    CAN_WATCHDOG_S,
    ID_COMMAND,
    ID_CONTROLLER_HEARTBEAT,
    ID_CURRENTS,
    ID_DUTIES,
    ID_STATION_HEARTBEAT,
    ID_TEMPERATURES,
    NOTIFIER_POLL_S,
    STATE_OPERATIONAL,
    STATE_TRIPPED,
    VALUES_PER_FRAME,
    FrameStore,
    encode_frame,
    period_s,
)
from rtmd.drivers.codec import CAN_WATCHDOG_RESET_BYTE, DUTY_FULL_COUNTS
from rtmd.drivers.sim import StationModel
from rtmd.drivers.station import N_TEMPERATURES

__all__ = ["StationCanNode"]

#: Tolerance when deciding a periodic frame is due (float station time), s.
_DUE_EPS_S = 1e-6


class StationCanNode:
    """The station's CAN head over a StationModel.

    Parameters
    ----------
    model : the station model.
    bus : a python-can bus (the node does not shut it down).
    """

    def __init__(self, model: StationModel, bus: can.BusABC) -> None:
        self.model = model
        self.bus = bus
        self.store = FrameStore((*ID_DUTIES, ID_COMMAND, ID_CONTROLLER_HEARTBEAT), clock=lambda: model.time_s)
        self.store.callbacks.append(self._apply)
        self._notifier: can.Notifier | None = None
        self._groups = {
            "temperatures": (period_s(ID_TEMPERATURES[0]), self._temperature_frames),
            "currents": (period_s(ID_CURRENTS[0]), self._current_frames),
            "heartbeat": (period_s(ID_STATION_HEARTBEAT), self._heartbeat_frames),
        }
        self._last_sent: dict[str, float] = {}
        self.rejected = 0
        self.frames_sent = 0
        self._power_cycles_seen = model.power_cycles
        model.set_watchdog_timeout(CAN_WATCHDOG_S)

    def start(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        """Start receiving (in ``loop`` if given, else python-can's thread) and send a first full set."""
        if self._notifier is None:
            self._notifier = can.Notifier(self.bus, [self.store], timeout=NOTIFIER_POLL_S, loop=loop)
        self.pump(force=True)

    def stop(self) -> None:
        """Stop receiving."""
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None

    # ------------------------------------------------------------ receive
    def _apply(self, fid: int, signals: dict[str, int]) -> None:
        m = self.model
        if m.stalled:
            return
        if fid in ID_DUTIES:
            j = ID_DUTIES.index(fid)
            counts = [signals[f"U{VALUES_PER_FRAME * j + i + 1}"] for i in range(VALUES_PER_FRAME)]
            if any(c > DUTY_FULL_COUNTS for c in counts):
                self.rejected += 1
                return
            m.write_duty_counts(counts, start=VALUES_PER_FRAME * j)
        elif fid == ID_COMMAND:
            if signals["WatchdogReset"] == CAN_WATCHDOG_RESET_BYTE:
                m.reset_watchdog()
            m.set_enable(bool(signals["MasterEnable"]))
        elif fid == ID_CONTROLLER_HEARTBEAT and signals["State"] == STATE_OPERATIONAL:
            m.kick_watchdog()

    # --------------------------------------------------------------- send
    def _temperature_frames(self) -> list[can.Message]:
        img = self.model.image
        t = img.temperature_counts
        msgs = []
        for j, fid in enumerate(ID_TEMPERATURES):
            sig = {f"T{k + 1}": int(t[k]) for k in range(VALUES_PER_FRAME * j,
                                                          min(VALUES_PER_FRAME * (j + 1), N_TEMPERATURES))}
            if fid == ID_TEMPERATURES[-1]:
                sig.update(FaultMask=int(img.fault_mask), Heartbeat=int(img.heartbeat))
            msgs.append(encode_frame(fid, sig))
        return msgs

    def _current_frames(self) -> list[can.Message]:
        c = self.model.image.current_counts
        return [encode_frame(fid, {f"I{k + 1}": int(c[k])
                                   for k in range(VALUES_PER_FRAME * j, VALUES_PER_FRAME * (j + 1))})
                for j, fid in enumerate(ID_CURRENTS)]

    def _heartbeat_frames(self) -> list[can.Message]:
        img = self.model.image
        return [encode_frame(ID_STATION_HEARTBEAT, {
            "State": STATE_TRIPPED if img.watchdog_tripped else STATE_OPERATIONAL,
            "Contactor": int(img.contactor_closed), "EStop": int(img.estop_pressed)})]

    def pump(self, *, force: bool = False) -> int:
        """Send every frame group that is due at the model's time; returns the frames sent."""
        m = self.model
        if m.power_cycles != self._power_cycles_seen:     # the CAN head restarts with its fixed watchdog
            self._power_cycles_seen = m.power_cycles
            m.set_watchdog_timeout(CAN_WATCHDOG_S)
        if m.stalled:
            return 0
        now = m.time_s
        sent = 0
        for name, (period, build) in self._groups.items():
            last = self._last_sent.get(name)
            if force or last is None or now - last >= period - _DUE_EPS_S:
                for msg in build():
                    if m.answer_mode == "garbage":
                        msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data[:3]),
                                          is_extended_id=False)
                    self.bus.send(msg)
                    sent += 1
                self._last_sent[name] = now
        self.frames_sent += sent
        return sent

