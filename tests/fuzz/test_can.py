"""Fuzz: CAN frames into the controller's listener and decoder (``rtmd.drivers.can``).

Arbitrary frames (any 11- or 29-bit id, DLC 0..8 or CAN FD lengths, any payload, remote and
error flags) are fed to the :class:`~rtmd.drivers.can.FrameStore` of a :class:`~rtmd.drivers.can.CanStation`,
mixed with well-formed station frames carrying arbitrary signal values. Properties: the listener
never raises and counts every frame exactly once (accepted, unknown id, wrong length or
undecodable); a following ``read_inputs`` gives a well-formed snapshot or a StationError naming
the frame or bus; a frame that was refused never changes what the station reports.
"""
from __future__ import annotations

import asyncio

import can
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from rtmd.drivers.can import ID_CURRENTS, ID_STATION_HEARTBEAT, ID_TEMPERATURES, CanStation, encode_frame, load_dbc
from rtmd.drivers.station import N_HEATERS, N_TEMPERATURES, InputSnapshot, StationError
from tests.fuzz.conftest import assert_clear, fuzz

STATION_IDS = (*ID_TEMPERATURES, *ID_CURRENTS, ID_STATION_HEARTBEAT)
FD_LENGTHS = (12, 16, 20, 24, 32, 48, 64)


class Clock:
    """A settable reader clock, s."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


raw_frames = st.builds(
    lambda fid, ext, data, remote, error: can.Message(arbitration_id=fid, is_extended_id=ext, data=data,
                                                      is_remote_frame=remote, is_error_frame=error,
                                                      is_fd=len(data) > 8, check=False),
    st.one_of(st.sampled_from(STATION_IDS), st.integers(0, 0x7FF)), st.booleans(),
    st.one_of(st.binary(max_size=8), st.sampled_from(FD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n))),
    st.booleans(), st.booleans(),
)


@st.composite
def station_frames(draw: st.DrawFn) -> can.Message:
    """A well-formed station frame whose signals take arbitrary raw values of their bit width."""
    fid = draw(st.sampled_from(STATION_IDS))
    msg = load_dbc().get_message_by_frame_id(fid)
    signals = {}
    for sig in msg.signals:
        half = 1 << (sig.length - 1)
        lo, hi = (-half, half - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
        signals[sig.name] = draw(st.integers(lo, hi))
    return encode_frame(fid, signals)


def _check_snapshot(snap: InputSnapshot) -> None:
    assert snap.temperatures_c.shape == (N_TEMPERATURES,) and len(snap.status) == N_TEMPERATURES
    assert snap.currents_a.shape == (N_HEATERS,)
    finite = snap.temperatures_c[np.isfinite(snap.temperatures_c)]
    assert np.all((finite >= -50) & (finite <= 400))


async def _read(station: CanStation) -> InputSnapshot | None:
    try:
        return await station.read_inputs()
    except StationError as err:
        assert_clear(err)
        assert err.where, repr(err)
        return None


@fuzz(120)
@given(frames=st.lists(st.tuples(st.one_of(raw_frames, station_frames()), st.floats(0, 2)), max_size=30))
def test_arbitrary_frames(frames: list[tuple[can.Message, float]]) -> None:
    clock = Clock()
    station = CanStation(bus=None, clock=clock)
    store = station.store
    for msg, dt in frames:
        clock.t += dt
        store.on_message_received(msg)      # must never raise
        snap = asyncio.run(_read(station))
        if snap is not None:
            _check_snapshot(snap)
    assert store.received + store.unknown_id + store.wrong_length + store.undecodable == len(frames)


@fuzz(60)
@given(good=st.lists(station_frames(), min_size=1, max_size=12), bad=raw_frames)
def test_a_refused_frame_changes_nothing(good: list[can.Message], bad: can.Message) -> None:
    store = CanStation(bus=None, clock=Clock()).store
    for msg in good:
        store.on_message_received(msg)
    before = {fid: dict(r.signals) for fid, r in store.latest.items()}
    accepted = store.received
    store.on_message_received(bad)
    if store.received == accepted:          # refused (unknown id, remote/error, wrong length)
        assert {fid: r.signals for fid, r in store.latest.items()} == before
