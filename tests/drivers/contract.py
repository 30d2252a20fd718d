"""The datasheet's rules written out independently of drivers/ (tests compare the drivers against these)."""
from __future__ import annotations

import math
import socket
from collections.abc import Callable, Iterator
from typing import Any, Protocol, TypeVar

import pytest
from hypothesis import strategies as st

from rtmd.drivers.station import ChannelStatus

#: Thermocouple words: the whole int16 range, with the special values and range bounds drawn often.
temperature_words = st.one_of(
    st.integers(-32768, 32767),
    st.sampled_from([32767, -32768, -500, -501, 4000, 4001, 0, 1805]),
)


def expected_channel(count: int) -> tuple[float, ChannelStatus]:
    """One thermocouple word as io-map.md says: 0x7FFF open, 0x8000 short, outside -50..400 C a fault."""
    if count == 32767:
        return math.nan, ChannelStatus.OPEN
    if count == -32768:
        return math.nan, ChannelStatus.SHORT
    value = count / 10
    if value < -50 or value > 400:
        return math.nan, ChannelStatus.OUT_OF_RANGE
    return value, ChannelStatus.OK


def expected_status(counts: list[int], mask: int) -> list[ChannelStatus]:
    """Per-channel status: the word's own verdict, or OUT_OF_RANGE when only the station's mask bit says fault."""
    out = []
    for k, c in enumerate(counts):
        s = expected_channel(c)[1]
        if s == ChannelStatus.OK and mask & (1 << k):
            s = ChannelStatus.OUT_OF_RANGE
        out.append(s)
    return out


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Closable(Protocol):
    def close(self) -> None: ...


R = TypeVar("R", bound=_Closable)


def rig_fixtures(make: Callable[[], R]) -> tuple[Any, Any]:
    """The ``rig`` (one per test) and ``shared_rig`` (one per module) fixtures of a test rig class,
    each closed after use: ``rig, shared_rig = rig_fixtures(Rig)`` in the test module."""

    def one() -> Iterator[R]:
        r = make()
        yield r
        r.close()

    return pytest.fixture(name="rig")(one), pytest.fixture(scope="module", name="shared_rig")(one)
