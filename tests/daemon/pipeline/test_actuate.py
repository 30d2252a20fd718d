"""Actuate stage: one validation at the driver boundary, duties before the enable, a trip always wins."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

from rtmd.core.snapshot import N_HEATERS
from rtmd.daemon.applied_duties import AppliedDuties
from rtmd.daemon.pipeline.actuate import Actuator
from rtmd.drivers.station import StationError, StationTimeout, StationValueError

from .conftest import RecordingStation


def _write(act: Actuator, u: np.ndarray, *, stopped: bool = False, held_off: bool = False,
           enable_reads: bool | None = None):
    return asyncio.run(act.write(5.0, u, stopped=lambda: stopped, held_off=lambda: held_off,
                                 enable_reads=enable_reads))


def test_duties_go_first_then_the_enable_and_the_applied_record_follows(station: RecordingStation) -> None:
    act = Actuator(station, N_HEATERS)  # type: ignore[arg-type]
    act.applied = AppliedDuties(0.0, np.zeros(N_HEATERS))
    u = np.full(N_HEATERS, 0.25)
    res = _write(act, u)
    assert [c[0] for c in station.calls] == ["duties", "enable"] and station.calls[1][1] is True
    assert res.written and res.enabled and not act.off_confirmed
    np.testing.assert_array_equal(act.duties, u)
    np.testing.assert_allclose(act.applied.period_means(10.0, 1)[0], 0.125)  # off 0..5 s, 0.25 over 5..10 s


def test_the_enable_is_not_rewritten_when_the_coil_and_the_last_write_agree(station: RecordingStation) -> None:
    act = Actuator(station, N_HEATERS)  # type: ignore[arg-type]
    _write(act, np.full(N_HEATERS, 0.2))
    station.calls.clear()
    _write(act, np.full(N_HEATERS, 0.3), enable_reads=True)
    assert [c[0] for c in station.calls] == ["duties"]
    _write(act, np.zeros(N_HEATERS), enable_reads=True)  # all zero: the enable drops
    assert station.calls[-1] == ("enable", False) and act.off_confirmed


def test_invalid_duties_are_refused_before_anything_is_written(station: RecordingStation) -> None:
    act = Actuator(station, N_HEATERS)  # type: ignore[arg-type]
    for bad in (np.full(N_HEATERS, np.nan), np.full(N_HEATERS, 1.5), np.zeros(N_HEATERS - 1)):
        with pytest.raises(StationValueError):
            _write(act, bad)
    assert station.calls == [] and not act.duties.any()


def test_a_trip_during_the_cycle_writes_zeros_and_a_stop_writes_nothing(station: RecordingStation) -> None:
    act = Actuator(station, N_HEATERS)  # type: ignore[arg-type]
    res = _write(act, np.full(N_HEATERS, 0.5), held_off=True)
    assert not res.duties.any() and station.calls[-1] == ("enable", False) and act.off_confirmed
    station.calls.clear()
    res = _write(act, np.full(N_HEATERS, 0.5), stopped=True)
    assert not res.written and station.calls == []


def test_heaters_off_and_the_rewrite_that_tries_both_outputs(station: RecordingStation) -> None:
    act = Actuator(station, N_HEATERS)  # type: ignore[arg-type]
    _write(act, np.full(N_HEATERS, 0.5))
    asyncio.run(act.off(7.0))
    assert station.calls[-2][0] == "duties" and not station.calls[-2][1].any()
    assert station.calls[-1] == ("enable", False) and act.off_confirmed and not act.enabled
    station.fail = {"duties"}
    with pytest.raises(StationTimeout):
        asyncio.run(act.off(8.0))
    assert not act.off_confirmed
    failed: list[tuple[str, StationError]] = []
    station.calls.clear()
    asyncio.run(act.rewrite_off(9.0, lambda what, err: failed.append((what, err))))
    assert [w for w, _ in failed] == ["duties"] and station.calls == [("enable", False)]  # the enable still tried


def test_each_write_reports_the_outputs_in_force_before_it(station: RecordingStation) -> None:
    """What the safety layer allows for while the currents lag a write: the previous duties and enable."""
    act = Actuator(station, N_HEATERS)  # type: ignore[arg-type]
    first = _write(act, np.full(N_HEATERS, 0.4))
    assert first.enabled_before is False and not first.duties_before.any()
    second = _write(act, np.full(N_HEATERS, 0.1))
    assert second.enabled_before is True
    np.testing.assert_array_equal(second.duties_before, np.full(N_HEATERS, 0.4))
    off = asyncio.run(act.off(9.0))
    assert off.enabled_before is True and not off.enabled
    np.testing.assert_array_equal(off.duties_before, np.full(N_HEATERS, 0.1))
    # the copy is taken at the write: a later write does not change what an earlier one reported
    _write(act, np.full(N_HEATERS, 0.7))
    np.testing.assert_array_equal(second.duties_before, np.full(N_HEATERS, 0.4))
