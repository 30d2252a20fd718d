"""Plain data for the pipeline stages' tests: snapshots, a recording station."""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rtmd.core.snapshot import N_HEATERS, N_TEMPERATURES, ChannelStatus, InputSnapshot
from rtmd.drivers.station import StationTimeout


def snapshot(temps: list[float] | None = None, status: dict[int, ChannelStatus] | None = None,
             enabled: bool | None = False) -> InputSnapshot:
    """A station snapshot: the temperatures (C; default 20..33), every channel OK unless ``status`` says."""
    t = np.arange(20.0, 20.0 + N_TEMPERATURES) if temps is None else np.asarray(temps, dtype=float)
    st = [ChannelStatus.OK] * N_TEMPERATURES
    for i, s in (status or {}).items():
        st[i] = s
    return InputSnapshot(temperatures_c=t, status=tuple(st), fault_mask=0, currents_a=np.zeros(N_HEATERS),
                         heartbeat=1, watchdog_tripped=False, contactor_closed=False, estop_pressed=False,
                         enabled=enabled)


class RecordingStation:
    """A station that records every output call (and can be told to fail one)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.fail: set[str] = set()

    async def write_duties(self, duties: Any) -> None:
        if "duties" in self.fail:
            raise StationTimeout("no answer", where="duties")
        self.calls.append(("duties", np.array(duties, dtype=float)))

    async def set_enable(self, enabled: bool) -> None:
        if "enable" in self.fail:
            raise StationTimeout("no answer", where="enable")
        self.calls.append(("enable", bool(enabled)))


@pytest.fixture
def station() -> RecordingStation:
    return RecordingStation()
