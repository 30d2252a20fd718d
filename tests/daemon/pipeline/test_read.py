"""Read stage: one station read per cycle, a failed one tried once more."""
from __future__ import annotations

import asyncio

import pytest

from rtmd.daemon.pipeline.read import CYCLE_READ_ATTEMPTS, read_station
from rtmd.drivers.station import InputSnapshot, StationError, StationTimeout

from .conftest import snapshot


def test_a_good_read_is_one_call() -> None:
    calls: list[int] = []
    snap = snapshot()

    async def read() -> InputSnapshot:
        calls.append(1)
        return snap

    r = asyncio.run(read_station(read, 12.5))
    assert len(calls) == 1 and r.snapshot is snap and r.t_s == 12.5


def test_a_failed_read_is_tried_again_and_each_failure_reported() -> None:
    errors: list[StationError] = []
    answers: list[InputSnapshot | StationError] = [StationTimeout("late", where="IR 0"), snapshot()]

    async def read() -> InputSnapshot:
        a = answers.pop(0)
        if isinstance(a, StationError):
            raise a
        return a

    r = asyncio.run(read_station(read, 1.0, on_error=errors.append))
    assert len(errors) == 1 and not answers and r.t_s == 1.0


def test_the_last_failure_is_raised_after_every_attempt() -> None:
    calls: list[int] = []

    async def read() -> InputSnapshot:
        calls.append(1)
        raise StationTimeout(f"late {len(calls)}", where="IR 0")

    with pytest.raises(StationTimeout, match=f"late {CYCLE_READ_ATTEMPTS}"):
        asyncio.run(read_station(read, 0.0))
    assert len(calls) == CYCLE_READ_ATTEMPTS
    with pytest.raises(ValueError, match="at least 1"):
        asyncio.run(read_station(read, 0.0, attempts=0))
