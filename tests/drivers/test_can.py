"""CanStation and the simulated station's CAN node on python-can's virtual bus."""
from __future__ import annotations

import asyncio
import itertools
import math
import struct
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtmd.daemon.config import CAN_LIVENESS_SUPERVISION_PERIODS, parse_config
from rtmd.drivers import can as can_driver
from rtmd.drivers.can import (
    CAN_WATCHDOG_S,
    DBC_PATH,
    DEFAULT_LIVENESS_S,
    ID_COMMAND,
    ID_CONTROLLER_HEARTBEAT,
    ID_CURRENTS,
    ID_DUTIES,
    ID_STATION_HEARTBEAT,
    ID_TEMPERATURES,
    CanStation,
    encode_frame,
    load_dbc,
)
from rtmd.drivers.can_node import StationCanNode
from rtmd.drivers.codec import InputImage
from rtmd.drivers.sim import ModelClock, StationModel, build_station_model
from rtmd.drivers.station import (
    ChannelStatus,
    InputSnapshot,
    StaleDataError,
    StationTimeout,
    StationValueError,
    open_station,
)
from tests.drivers.contract import expected_channel, expected_status, rig_fixtures, temperature_words

_channels = itertools.count()


def wait_until(loop: asyncio.AbstractEventLoop, cond: Callable[[], bool], timeout_s: float = 2.0) -> None:
    """Let the loop run until ``cond`` holds (frames cross the virtual bus through python-can's thread)."""
    async def go() -> None:
        t0 = time.monotonic()
        while not cond():
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError("condition not reached on the virtual bus")
            await asyncio.sleep(0.001)
    loop.run_until_complete(go())


async def connect_while_station_sends(client: CanStation, node: StationCanNode) -> None:
    """Connect ``client``; once its bus is open (connect's first step), the node sends a full set of frames."""
    task = asyncio.ensure_future(client.connect())
    while client.bus is None and not task.done():
        await asyncio.sleep(0)
    node.pump(force=True)
    await task


class CanRig:
    """A station node and a client on a fresh virtual channel, in one private loop."""

    def __init__(self, **client_kw: Any) -> None:
        self.loop = asyncio.new_event_loop()
        self.channel = f"rtmd-test-{next(_channels)}"
        self.model: StationModel = build_station_model("S1", resolution="coarse")
        self.node_bus = can.Bus(interface="virtual", channel=self.channel, ignore_config=True)
        self.last_sent: dict[int, bytes] = {}   # the node's latest payload per frame id (what sync waits for)
        send = self.node_bus.send

        def recording_send(msg: can.Message, timeout: float | None = None) -> None:
            self.last_sent[msg.arbitration_id] = bytes(msg.data)
            send(msg, timeout)

        self.node_bus.send = recording_send  # type: ignore[method-assign]
        self.node = StationCanNode(self.model, self.node_bus)
        self.node.start(self.loop)
        opts: dict[str, Any] = dict(interface="virtual", channel=self.channel, clock=lambda: self.model.time_s,
                                    stale_margin_s=0.0)
        opts.update(client_kw)
        self.client = CanStation(**opts)
        self.run(connect_while_station_sends(self.client, self.node))
        self.sync()

    def run(self, coro: Any) -> Any:
        return self.loop.run_until_complete(coro)

    def sync(self) -> None:
        """Pump the node and wait until the client holds, for every station frame, what the node sent
        last, received at this station time.

        Content as well as arrival time: frames of an earlier pump still queued when the station
        time moved on arrive stamped with the new time while carrying the old image.
        """
        self.node.pump(force=True)
        store = self.client.store
        now = self.model.time_s

        def caught_up() -> bool:
            for fid in (*ID_TEMPERATURES, *ID_CURRENTS, ID_STATION_HEARTBEAT):
                got, data = store.latest.get(fid), self.last_sent.get(fid)
                if got is None or data is None or got.at != now:
                    return False
                want = store.accept[fid].decode(data, decode_choices=False, scaling=False)
                if got.signals != {k: int(v) for k, v in want.items()}:
                    return False
            return True

        wait_until(self.loop, caught_up)

    def step(self, dt: float) -> None:
        self.model.advance(dt)
        self.sync()

    def close(self) -> None:
        self.run(self.client.close())
        self.node.stop()
        self.node_bus.shutdown()
        self.loop.close()


rig, shared_rig = rig_fixtures(CanRig)


# ------------------------------------------------------------ the DBC vs the datasheet
int16s = st.integers(-32768, 32767)
uint16s = st.integers(0, 0xFFFF)


@given(st.lists(int16s, min_size=4, max_size=4))
def test_temperature_frames_are_four_little_endian_int16(values: list[int]) -> None:
    for j, fid in enumerate(ID_TEMPERATURES[:3]):
        msg = encode_frame(fid, {f"T{4 * j + i + 1}": v for i, v in enumerate(values)})
        assert bytes(msg.data) == struct.pack("<4h", *values)


@given(int16s, int16s, uint16s, uint16s)
def test_frame_0x184_layout(t13: int, t14: int, mask: int, hb: int) -> None:
    msg = encode_frame(0x184, {"T13": t13, "T14": t14, "FaultMask": mask, "Heartbeat": hb})
    assert bytes(msg.data) == struct.pack("<hhHH", t13, t14, mask, hb)


@given(st.lists(uint16s, min_size=4, max_size=4), st.lists(st.integers(0, 10000), min_size=4, max_size=4))
def test_current_and_duty_frames_are_four_uint16(amps: list[int], duties: list[int]) -> None:
    for j, fid in enumerate(ID_CURRENTS):
        assert bytes(encode_frame(fid, {f"I{4 * j + i + 1}": v for i, v in enumerate(amps)}).data) == \
            struct.pack("<4H", *amps)
    for j, fid in enumerate(ID_DUTIES):
        assert bytes(encode_frame(fid, {f"U{4 * j + i + 1}": v for i, v in enumerate(duties)}).data) == \
            struct.pack("<4H", *duties)


@given(st.integers(0, 1), st.integers(0, 255), st.integers(0, 255), st.booleans(), st.booleans())
def test_command_and_heartbeat_frames(enable: int, reset: int, state: int, contactor: bool, estop: bool) -> None:
    assert bytes(encode_frame(ID_COMMAND, {"MasterEnable": enable, "WatchdogReset": reset}).data) == \
        bytes([enable, reset])
    assert bytes(encode_frame(ID_STATION_HEARTBEAT, {"State": state, "Contactor": int(contactor),
                                                     "EStop": int(estop)}).data) == \
        bytes([state, int(contactor) | (int(estop) << 1)])
    assert bytes(encode_frame(ID_CONTROLLER_HEARTBEAT, {"State": 0x05}).data) == b"\x05"


def test_dbc_periods_and_ids() -> None:
    db = load_dbc()
    assert DBC_PATH.name == "rtmd_station.dbc"
    periods = {m.frame_id: m.cycle_time for m in db.messages}
    assert all(periods[f] == 100 for f in ID_TEMPERATURES)
    assert all(periods[f] == 1000 for f in (*ID_CURRENTS, *ID_DUTIES, ID_STATION_HEARTBEAT,
                                             ID_CONTROLLER_HEARTBEAT))
    assert not periods[ID_COMMAND]
    assert all(not m.is_extended_frame for m in db.messages)


# ------------------------------------------------------------ through node and client
image_strategy = st.builds(
    InputImage,
    temperature_counts=st.tuples(*[temperature_words] * 14),
    fault_mask=uint16s,
    current_counts=st.tuples(*[uint16s] * 20),
    heartbeat=uint16s,
    watchdog_tripped=st.booleans(),
    contactor_closed=st.booleans(),
    estop_pressed=st.booleans(),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(image=image_strategy)
def test_every_station_frame_round_trips(shared_rig: CanRig, image: InputImage) -> None:
    r = shared_rig
    r.model.override_image(image)
    r.model.tick += 1          # a new station instant, so the wait sees fresh frames
    r.sync()
    r.client._monitor.reset()
    snap = r.run(r.client.read_inputs())
    counts = list(image.temperature_counts)
    status = expected_status(counts, image.fault_mask)
    assert list(snap.status) == status
    for k, c in enumerate(counts):
        assert (snap.temperatures_c[k] == expected_channel(c)[0]) if status[k].name == "OK" \
            else math.isnan(snap.temperatures_c[k])
    assert snap.currents_a.tolist() == [c / 100 for c in image.current_counts]
    assert (snap.fault_mask, snap.heartbeat) == (image.fault_mask, image.heartbeat)
    assert (snap.watchdog_tripped, snap.contactor_closed, snap.estop_pressed) == (
        image.watchdog_tripped, image.contactor_closed, image.estop_pressed)
    assert snap.enabled is None


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(counts=st.lists(st.integers(0, 10000), min_size=20, max_size=20), enable=st.booleans())
def test_every_controller_frame_round_trips(shared_rig: CanRig, counts: list[int], enable: bool) -> None:
    r = shared_rig
    r.model.watchdog_tripped = False
    r.run(r.client.write_duties(np.asarray(counts) / 10000))
    r.run(r.client.set_enable(enable))
    wait_until(r.loop, lambda: r.model.duty_counts.tolist() == counts and r.model.enabled is enable)


def test_duties_on_change_and_refreshed(rig: CanRig) -> None:
    c = rig.client
    rig.run(c.write_duties(np.full(20, 0.5)))
    sent = c.frames_sent
    rig.run(c.write_duties(np.full(20, 0.5)))        # nothing changed: nothing sent
    assert c.frames_sent == sent
    u = np.full(20, 0.5)
    u[5] = 0.7                                        # U6 lives in 0x202 only
    rig.run(c.write_duties(u))
    assert c.frames_sent == sent + 1
    with pytest.raises(StationValueError):
        rig.run(c.write_duties(np.r_[np.zeros(19), 2.0]))
    assert c.frames_sent == sent + 1
    # the refresher resends the 5 duty frames at least every second
    before = c.frames_sent
    rig.run(asyncio.sleep(1.1))
    assert c.frames_sent - before >= 5


def test_bad_frames_counted_and_ignored(rig: CanRig) -> None:
    c, m = rig.client, rig.model
    good = dict(c.store.latest[0x181].signals)
    bus = rig.node_bus
    bus.send(can.Message(arbitration_id=0x181, data=b"\x01\x02\x03", is_extended_id=False))   # wrong length
    bus.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))          # unknown id
    bus.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=True))           # 29-bit id
    wait_until(rig.loop, lambda: c.store.wrong_length == 1 and c.store.unknown_id == 2)
    assert c.store.latest[0x181].signals == good
    rig.step(0.1)                                     # the listener still works
    assert c.store.received > 0 and rig.run(c.read_inputs()).heartbeat == m.image.heartbeat
    # the node side: wrong length, unknown id, and a duty above 10000 are ignored
    before = m.duty_counts.copy()
    c.bus.send(can.Message(arbitration_id=0x201, data=b"\x10\x27", is_extended_id=False))
    c.bus.send(can.Message(arbitration_id=0x2FF, data=bytes(8), is_extended_id=False))
    c.bus.send(can.Message(arbitration_id=0x201, data=struct.pack("<4H", 100, 100, 10001, 100),
                           is_extended_id=False))
    wait_until(rig.loop, lambda: rig.node.store.wrong_length == 1 and rig.node.store.unknown_id >= 1
               and rig.node.rejected == 1)
    assert np.array_equal(m.duty_counts, before)


def test_stale_frames_mark_channels() -> None:
    rig = CanRig(stale_after_s=5.0)
    c, m = rig.client, rig.model
    rig.step(1.0)
    assert all(s == ChannelStatus.OK for s in rig.run(c.read_inputs()).status)
    m.advance(0.5)                                    # no frames for 0.5 s > 3 x 100 ms
    snap = rig.run(c.read_inputs())
    assert all(s == ChannelStatus.STALE for s in snap.status) and np.all(np.isnan(snap.temperatures_c))
    assert not np.any(np.isnan(snap.currents_a))      # currents: 1 s period, still fresh
    m.advance(2.6)
    snap = rig.run(c.read_inputs())
    assert np.all(np.isnan(snap.currents_a)) and "0x701" in snap.extra["stale_frames"]
    m.advance(2.0)                                    # heartbeat unchanged for > 5 s
    with pytest.raises(StaleDataError):
        rig.run(c.read_inputs())
    rig.close()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # python-can's thread ends so
def test_a_receive_that_stopped_is_named_by_the_next_read(rig: CanRig) -> None:
    c = rig.client
    assert c.store.receive_error is None and rig.run(c.read_inputs()).heartbeat == rig.model.image.heartbeat
    assert c.bus is not None
    c.bus.shutdown()                                  # the daemon's side of the bus goes (cable cut, interface down)
    wait_until(rig.loop, lambda: c.store.receive_error is not None)
    with pytest.raises(StaleDataError, match=r"CAN receive stopped: \w+") as err:
        rig.run(c.read_inputs())                      # not a snapshot of frames that can no longer arrive
    assert err.value.where == c.address
    rig.run(c.close())
    rig.run(connect_while_station_sends(c, rig.node))  # a reconnect receives again, the error cleared
    assert c.store.receive_error is None and rig.run(c.read_inputs()).heartbeat == rig.model.image.heartbeat


def test_watchdog_over_can_and_power_cycle(rig: CanRig) -> None:
    c, m = rig.client, rig.model
    rig.run(c.stop_heartbeat())
    rig.run(c.set_enable(True))
    rig.run(c.write_duties(np.full(20, 0.4)))
    wait_until(rig.loop, lambda: m.enabled and m.duty_counts[0] == 4000)
    for _ in range(5):                                # explicit kicks (0x710) keep it alive
        rig.step(4.0)
        rig.run(c.kick_watchdog())
        wait_until(rig.loop, lambda: m.watchdog_remaining_s() > 9.9)
    assert not rig.run(c.read_inputs()).watchdog_tripped
    rig.step(10.0)
    snap = rig.run(c.read_inputs())
    assert snap.watchdog_tripped and not snap.contactor_closed and np.all(m.duty_counts == 0)
    rig.run(c.set_enable(True))
    wait_until(rig.loop, lambda: rig.node.store.latest[ID_COMMAND].at == m.time_s)
    assert m.watchdog_tripped and not m.enabled       # latched
    rig.run(c.reset_watchdog())
    rig.run(c.set_enable(True))
    wait_until(rig.loop, lambda: m.enabled and not m.watchdog_tripped)
    rig.run(c.arm_watchdog(30))                       # not applicable on CAN: recorded, nothing sent
    assert c.requested_watchdog_s == 30 and m.watchdog_timeout_s == 10
    with pytest.raises(StationValueError):
        rig.run(c.arm_watchdog(-1))
    # power cycle: the heartbeat restarts from 0, the client sees it
    rig.run(c.kick_watchdog())
    rig.step(5.0)
    rig.run(c.read_inputs())
    m.power_cycle()
    rig.step(1.0)
    snap = rig.run(c.read_inputs())
    assert snap.extra["station_restarted"] and m.watchdog_timeout_s == 10 and not m.enabled


def test_heartbeat_task_stops_with_a_dead_control_loop() -> None:
    """HIL shape: model driven at 20x by the wall clock, the client's heartbeat tied to kicks."""
    scale = 20.0
    loop = asyncio.new_event_loop()
    channel = f"rtmd-test-{next(_channels)}"
    m = build_station_model("S1", resolution="coarse")
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    node = StationCanNode(m, bus)
    node.start(loop)
    clock = ModelClock(m, time_scale=scale, on_advance=[node.pump])
    c = CanStation(interface="virtual", channel=channel, time_scale=scale, liveness_s=3.0, stale_margin_s=2.0)

    async def go() -> tuple[bool, bool, float]:
        clock.start()
        await c.connect()
        await c.set_enable(True)
        t_end = m.time_s + 30.0
        while m.time_s < t_end:                       # alive loop kicking every ~2 station s
            await c.kick_watchdog()
            await asyncio.sleep(2.0 / scale)
        alive_ok = not m.watchdog_tripped and m.enabled
        snap = await c.read_inputs()
        fresh = all(s == ChannelStatus.OK for s in snap.status)
        dead_at = m.time_s
        while not m.watchdog_tripped and m.time_s < dead_at + 30.0:   # loop dead: no more kicks
            await asyncio.sleep(0.01)
        await c.close()
        await clock.stop()
        return alive_ok and fresh, m.watchdog_tripped, m.time_s - dead_at

    alive, tripped, after = loop.run_until_complete(go())
    node.stop()
    bus.shutdown()
    loop.close()
    assert alive and tripped
    assert 10.0 <= after <= 3.0 + 1.0 + 10.0 + 2.0    # liveness + one heartbeat period + watchdog + slack


def test_registered_backend_with_daemon_options() -> None:
    st_ = open_station("can", interface="virtual", channel="x", watchdog_timeout_s=300.0, time_scale=20.0)
    assert isinstance(st_, CanStation) and st_.stale_margin_s == pytest.approx(20.0 * 0.02)


# ------------------------------------------------- liveness: a hung control cycle trips the station
def test_hung_control_cycle_stops_the_heartbeat_and_the_station_drops_the_outputs() -> None:
    """The daemon's default CAN options: once the kicks stop (a hung cycle, event loop alive), the
    heartbeat task falls silent within ``liveness_s`` and the station's fixed 10 s watchdog trips."""
    scale, sup_s, hb_period_s, slack_s = 20.0, 1.0, 1.0, 1.0
    loop = asyncio.new_event_loop()
    channel = f"rtmd-test-{next(_channels)}"
    cfg = parse_config({"station": {"backend": "can", "options": {"interface": "virtual", "channel": channel}},
                        "service": {"supervision_period_s": sup_s}}, env={})
    liveness_s = cfg.station.options["liveness_s"]
    assert liveness_s == pytest.approx(CAN_LIVENESS_SUPERVISION_PERIODS * sup_s)
    m = build_station_model("S1", resolution="coarse")
    trips: list[float] = []
    m.tick_listeners.append(lambda mm: trips.append(mm.time_s) if mm.watchdog_tripped and not trips else None)
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    node = StationCanNode(m, bus)
    node.start(loop)
    clock = ModelClock(m, time_scale=scale, on_advance=[node.pump])
    # as the daemon builds it (rtmd.daemon.service.Daemon: watchdog and time scale by default)
    c = open_station("can", **{"watchdog_timeout_s": cfg.station.watchdog_timeout_s, "time_scale": scale,
                               **cfg.station.options})

    async def go() -> tuple[bool, float]:
        clock.start()
        await c.connect()
        await c.arm_watchdog(cfg.station.watchdog_timeout_s)
        await c.set_enable(True)
        await c.write_duties(np.full(20, 0.5))
        t_end = m.time_s + 10.0
        while m.time_s < t_end:                       # alive: one kick per supervision period
            await c.kick_watchdog()
            await asyncio.sleep(sup_s / scale)
        last_kick = m.time_s
        heating = m.enabled and not m.watchdog_tripped and bool(np.all(m.duty_counts == 5000))
        while not m.watchdog_tripped and m.time_s < last_kick + 30.0:   # hung: no kick, the loop lives on
            await asyncio.sleep(0.01)
        assert c.heartbeat_running                    # the task lives on, silent
        await c.close()
        await clock.stop()
        return heating, last_kick

    heating, last_kick = loop.run_until_complete(go())
    last_heartbeat = node.store.latest[ID_CONTROLLER_HEARTBEAT].at
    node.stop()
    bus.shutdown()
    loop.close()
    assert heating and trips, "the station must trip once the kicks stop"
    assert not m.enabled and np.all(m.duty_counts == 0)
    assert last_heartbeat <= last_kick + liveness_s + hb_period_s + slack_s
    assert CAN_WATCHDOG_S <= trips[0] - last_heartbeat <= CAN_WATCHDOG_S + slack_s
    assert trips[0] - last_kick <= liveness_s + hb_period_s + CAN_WATCHDOG_S + slack_s


def test_liveness_must_be_positive_or_none() -> None:
    with pytest.raises(ValueError, match="liveness_s"):
        CanStation(bus=None, liveness_s=0.0)
    with pytest.raises(ValueError, match="first_frames_timeout_s"):
        CanStation(bus=None, first_frames_timeout_s=-1.0)
    assert CanStation(bus=None).liveness_s == DEFAULT_LIVENESS_S and CanStation(bus=None, liveness_s=None)


# ------------------------------------------------------ connect waits for the station's first frames
def test_connect_waits_for_the_first_frames_of_a_station_that_starts_late() -> None:
    scale, late_wall_s = 10.0, 0.3
    loop = asyncio.new_event_loop()
    channel = f"rtmd-test-{next(_channels)}"
    m = build_station_model("S1", resolution="coarse")
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    node = StationCanNode(m, bus)
    clock = ModelClock(m, time_scale=scale, on_advance=[node.pump])
    c = CanStation(interface="virtual", channel=channel, time_scale=scale, stale_margin_s=2.0)

    async def go() -> tuple[bool, float, InputSnapshot]:
        t0 = time.monotonic()
        connecting = asyncio.ensure_future(c.connect())
        await asyncio.sleep(late_wall_s)
        waiting = not connecting.done()
        node.start(loop)
        clock.start()
        await connecting
        elapsed = time.monotonic() - t0
        snap = await c.read_inputs()                 # at once: no StaleDataError, nothing stale
        await c.close()
        await clock.stop()
        return waiting, elapsed, snap

    waiting, elapsed, snap = loop.run_until_complete(go())
    node.stop()
    bus.shutdown()
    loop.close()
    assert waiting and elapsed >= late_wall_s
    assert snap.extra["stale_frames"] == []
    assert all(s == ChannelStatus.OK for s in snap.status)
    assert np.all(np.isfinite(snap.currents_a)) and np.all(np.isfinite(snap.temperatures_c))


def test_connect_to_a_silent_station_fails_after_the_timeout_naming_the_frames_and_can_be_retried() -> None:
    scale, timeout_s = 10.0, 2.0
    loop = asyncio.new_event_loop()
    channel = f"rtmd-test-{next(_channels)}"
    c = CanStation(interface="virtual", channel=channel, time_scale=scale, first_frames_timeout_s=timeout_s)

    async def silent() -> tuple[str, float]:
        t0 = time.monotonic()
        with pytest.raises(StationTimeout) as err:
            await c.connect()
        return str(err.value), time.monotonic() - t0

    msg, elapsed = loop.run_until_complete(silent())
    assert elapsed >= timeout_s / scale
    for fid in (*ID_TEMPERATURES, *ID_CURRENTS, ID_STATION_HEARTBEAT):
        assert f"0x{fid:03X}" in msg
    assert f"{timeout_s:g} station s" in msg and channel in msg
    assert c.bus is None and not c.heartbeat_running      # nothing left open or running

    # the station comes up: the same client connects
    m = build_station_model("S1", resolution="coarse")
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    node = StationCanNode(m, bus)
    node.start(loop)
    loop.run_until_complete(connect_while_station_sends(c, node))
    assert c.bus is not None and c.missing_frames(float("-inf")) == []
    loop.run_until_complete(c.close())
    node.stop()
    bus.shutdown()
    loop.close()


def test_connect_error_names_only_the_frames_still_missing() -> None:
    scale, timeout_s = 10.0, 1.0
    loop = asyncio.new_event_loop()
    channel = f"rtmd-test-{next(_channels)}"
    half = can.Bus(interface="virtual", channel=channel, ignore_config=True)   # a head sending temperatures only
    c = CanStation(interface="virtual", channel=channel, time_scale=scale, first_frames_timeout_s=timeout_s)

    async def go() -> str:
        async def temperatures_only() -> None:
            while True:
                for fid in ID_TEMPERATURES:
                    half.send(can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False))
                await asyncio.sleep(0.1 / scale)
        sender = asyncio.ensure_future(temperatures_only())
        try:
            with pytest.raises(StationTimeout) as err:
                await c.connect()
        finally:
            sender.cancel()
        return str(err.value)

    msg = loop.run_until_complete(go())
    half.shutdown()
    loop.close()
    assert all(f"0x{fid:03X}" in msg for fid in (*ID_CURRENTS, ID_STATION_HEARTBEAT))
    assert not any(f"0x{fid:03X}" in msg for fid in ID_TEMPERATURES)


def test_the_frame_ids_read_from_the_dbc_are_the_contracts() -> None:
    """shared/spec/io-map.md, CAN table: the ids the driver reads from the DBC (its only source)."""
    assert ID_TEMPERATURES == (0x181, 0x182, 0x183, 0x184)
    assert ID_CURRENTS == (0x281, 0x282, 0x283, 0x284, 0x285)
    assert ID_DUTIES == (0x201, 0x202, 0x203, 0x204, 0x205)
    assert (ID_COMMAND, ID_STATION_HEARTBEAT, ID_CONTROLLER_HEARTBEAT) == (0x206, 0x701, 0x710)


def test_a_dbc_with_a_frame_missing_from_a_numbered_series_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    names = ["StationCurrents1", "StationCurrents2", "StationCurrents4", "StationHeartbeat"]
    db = SimpleNamespace(messages=[SimpleNamespace(name=n, frame_id=0x281 + k) for k, n in enumerate(names)])
    monkeypatch.setattr(can_driver, "load_dbc", lambda: db)
    with pytest.raises(ValueError, match=r"StationCurrentsN are numbered \[1, 2, 4\], expected 1..3"):
        can_driver.numbered_frame_ids("StationCurrents")
