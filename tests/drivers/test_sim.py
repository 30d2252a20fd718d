"""The simulated station's semantics (io-map.md) on an explicit clock, and the in-process backend."""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

from rtmd.drivers.codec import TEMP_OPEN_COUNT, TEMP_SHORT_COUNT
from rtmd.drivers.sim import SimStation, StationModel, build_station_model
from rtmd.drivers.station import (
    ChannelStatus,
    StaleDataError,
    StationExceptionReply,
    StationProtocolError,
    StationTimeout,
    StationValueError,
    open_station,
)
from rtmd.mold import reference_mold

SUPPLY_V = 230.0
RATED_W = np.asarray(reference_mold().rated_power_w, dtype=float)


def model(**kw) -> StationModel:
    return build_station_model(kw.pop("scenario", "S1"), resolution="coarse", **kw)


def running(m: StationModel, counts: int | np.ndarray = 5000) -> StationModel:
    """Enable, write duties, and disable the watchdog so the test controls time freely."""
    m.set_watchdog_timeout(0)
    m.set_enable(True)
    m.write_duty_counts(np.broadcast_to(counts, (20,)))
    return m


def currents(m: StationModel) -> np.ndarray:
    return np.asarray(m.image.current_counts) / 100


def test_currents_are_mean_power_over_230v() -> None:
    m = running(model(), 5000)
    m.advance(4.0)   # cycle 0 latched zero duties; cycle 1 ran at 50 %
    assert np.allclose(currents(m), np.round(0.5 * RATED_W / SUPPLY_V, 2))


def test_duty_takes_effect_at_next_pwm_cycle() -> None:
    m = running(model(), 0)
    m.advance(2.0)                     # duties latched at t = 2 s: 0
    m.advance(0.5)
    m.write_duty_counts(np.full(20, 10000))
    m.advance(1.5)                     # cycle 2..4 s still at the latched 0
    assert np.all(currents(m) == 0)
    m.advance(2.0)
    assert np.allclose(currents(m), np.round(RATED_W / SUPPLY_V, 2))


def test_open_heater_draws_nothing_stuck_heater_full() -> None:
    m = running(model(), 3000)
    m.set_heater_fault("U3", "open")
    m.set_heater_fault(4, "stuck_on")
    m.advance(4.0)
    i = currents(m)
    assert i[2] == 0.0
    assert i[4] == round(RATED_W[4] / SUPPLY_V, 2)
    assert i[0] == round(0.3 * RATED_W[0] / SUPPLY_V, 2)
    m.set_enable(False)                # contactor open: even the stuck SSR is dead
    m.advance(2.0)
    assert np.all(currents(m) == 0)


def test_plant_receives_the_mean_power() -> None:
    m = running(model(), 2500)
    m.advance(2.0)
    e0 = m.plant.ledger.electrical_j
    m.advance(20.0)
    assert m.plant.ledger.electrical_j - e0 == pytest.approx(0.25 * RATED_W.sum() * 20.0, rel=1e-12)


def test_half_cycle_enable_halves_the_energy() -> None:
    m = running(model(), 10000)
    m.advance(2.0)
    e0 = m.plant.ledger.electrical_j
    m.advance(1.0)
    m.set_enable(False)
    m.advance(1.0)
    assert m.plant.ledger.electrical_j - e0 == pytest.approx(RATED_W.sum() * 1.0, rel=1e-12)
    assert np.allclose(currents(m), np.round(0.5 * RATED_W / SUPPLY_V, 2))


def test_inputs_refresh_every_100_ms_only() -> None:
    m = running(model(), 5000)
    first = m.image
    m.advance(0.05)
    assert m.image is first
    m.advance(0.05)
    assert m.image is not first


def test_heartbeat_counts_station_seconds_and_wraps() -> None:
    m = model()
    m.set_watchdog_timeout(0)
    m.advance(5.0)
    assert m.image.heartbeat == 5
    m.heartbeat = 65534
    m.advance(2.0)
    assert m.image.heartbeat == 0


def test_watchdog_trips_latches_and_resets() -> None:
    m = model()
    m.set_enable(True)
    m.write_duty_counts(np.full(20, 8000))
    for _ in range(12):            # kicked every 5 s for 60 s: alive
        m.advance(5.0)
        m.kick_watchdog()
    assert m.enabled and not m.watchdog_tripped
    m.advance(9.9)
    assert not m.watchdog_tripped
    m.advance(0.1)                 # 10 s after the last kick
    assert m.watchdog_tripped and not m.enabled and np.all(m.duty_counts == 0)
    assert m.image.watchdog_tripped and not m.image.contactor_closed
    m.set_enable(True)
    m.write_duty_counts(np.full(20, 5000))
    m.kick_watchdog()
    m.advance(30.0)
    assert m.watchdog_tripped and not m.enabled and np.all(m.duty_counts == 0)   # latched
    m.advance(2.0)
    assert np.all(currents(m) == 0)
    m.reset_watchdog()
    assert not m.watchdog_tripped and not m.enabled   # outputs stay off until re-enabled
    m.set_enable(True)
    m.write_duty_counts(np.full(20, 5000))
    m.advance(4.0)
    assert np.allclose(currents(m), np.round(0.5 * RATED_W / SUPPLY_V, 2))


def test_watchdog_zero_disables() -> None:
    m = model()
    m.set_watchdog_timeout(0)
    m.set_enable(True)
    m.advance(100.0)
    assert m.enabled and not m.watchdog_tripped


def test_estop_drops_enable_and_blocks_it() -> None:
    m = running(model(), 5000)
    m.set_estop(True)
    assert not m.enabled and m.image.estop_pressed and not m.image.contactor_closed
    m.set_enable(True)
    assert not m.enabled
    m.set_estop(False)
    assert not m.enabled
    m.set_enable(True)
    assert m.enabled


def test_power_cycle_restores_defaults() -> None:
    m = running(model(), 5000)
    m.set_watchdog_timeout(30)
    m.advance(3.0)
    m.power_cycle()
    assert (m.enabled, m.watchdog_timeout_s, m.heartbeat) == (False, 10, 0)
    assert np.all(m.duty_counts == 0)


def test_sensor_faults_and_unfitted_channels() -> None:
    m = running(model(scenario="S2"), 10000)
    counts = np.asarray(m.image.temperature_counts)
    assert np.all(counts[6:] == TEMP_OPEN_COUNT) and np.all(counts[:6] != TEMP_OPEN_COUNT)
    assert m.image.fault_mask == 0b11111111000000
    m.set_sensor_fault(1, "open")
    m.set_sensor_fault(2, "short")
    m.set_sensor_fault(3, "stuck")
    stuck = m.image.temperature_counts[2]
    m.advance(0.1)
    drift_base = m.image.temperature_counts[3]
    m.set_sensor_fault(4, "drift", drift_c_per_s=0.5)
    m.advance(100.0)
    c = m.image.temperature_counts
    assert c[0] == TEMP_OPEN_COUNT and c[1] == TEMP_SHORT_COUNT
    assert c[2] == stuck and c[4] > stuck      # T3 frozen while the mold heats
    assert c[3] - drift_base > 0.5 * 100 * 10 * 0.8
    assert m.image.fault_mask & 0b111 == 0b011
    m.set_sensor_fault(1, None)
    assert m.image.temperature_counts[0] != TEMP_OPEN_COUNT


def test_duty_write_is_all_or_nothing() -> None:
    m = running(model(), 1000)
    bad = np.full(20, 2000)
    bad[7] = 10001
    with pytest.raises(StationValueError, match="U8"):
        m.write_duty_counts(bad)
    assert np.all(m.duty_counts == 1000)


def test_s2_schedules_injection() -> None:
    m = model(scenario="S2")
    assert m.plant.settings.cavity == "dry_preform"
    assert m.plant.get_state()["injection"][0] == 6000.0


def run(coro):
    return asyncio.run(coro)


def test_sim_station_protocol_round_trip() -> None:
    m = model()
    st = open_station("sim", model=m, watchdog_timeout_s=20)
    async def go():
        await st.connect()
        assert m.watchdog_timeout_s == 20
        await st.set_enable(True)
        u = np.linspace(0, 1, 20)
        await st.write_duties(u)
        assert np.array_equal(m.duty_counts, np.rint(u * 10000))
        m.advance(4.0)
        snap = await st.read_inputs()
        assert np.allclose(snap.currents_a, np.round(u * RATED_W / SUPPLY_V, 2))
        assert np.allclose(snap.temperatures_c, np.asarray(m.image.temperature_counts) / 10)
        assert all(s == ChannelStatus.OK for s in snap.status) and snap.enabled
        with pytest.raises(StationValueError):
            await st.write_duties(np.full(20, 1.5))
        await st.close()
    run(go())


def test_sim_station_rearms_after_power_cycle_and_sees_stale() -> None:
    m = model()
    st = SimStation(m, watchdog_timeout_s=30)
    async def go():
        await st.connect()
        await st.read_inputs()
        m.advance(2.0)
        m.power_cycle()
        snap = await st.read_inputs()
        assert snap.extra["station_restarted"] and m.watchdog_timeout_s == 30 and st.rearms == 1
        m.stall(5.0)
        m.advance(1.0)
        with pytest.raises(StationTimeout):
            await st.read_inputs()
        m.advance(5.0)
        await st.read_inputs()
        m.set_answer_mode("exception", code=4)
        with pytest.raises(StationExceptionReply) as e:
            await st.kick_watchdog()
        assert e.value.code == 4
        m.set_answer_mode("garbage")
        with pytest.raises(StationProtocolError):
            await st.read_inputs()
        m.set_answer_mode("normal")
        await st.read_inputs()
        # heartbeat frozen (station alive but its image stuck): stale after 3 s
        m.heartbeat = m.image.heartbeat
        m._ticks_per_beat = 10 ** 9
        m.advance(2.0)
        await st.read_inputs()
        m.advance(2.0)
        with pytest.raises(StaleDataError):
            await st.read_inputs()
    run(go())
