"""One test per interlock: it fires on its fault, within one tick where it trips, and the heaters go off.

Every fault starts from the same warm, alarm-free S1 run (coarse plant, 1 s
ticks, P controller mid-ramp at ~90 % duty) and is injected through the
emulated station, so the supervisor sees what the daemon would see.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rtmd.drivers.station import ChannelStatus, InputSnapshot
from rtmd.mold import reference_mold
from rtmd.safety.alarms import AlarmCode, Severity
from rtmd.safety.interlocks import SupervisionInput, Supervisor
from rtmd.safety.settings import SafetySettings

from .bench import PWM_CYCLE_S, first, run_hooked


def _status_hook(channels: dict[int, ChannelStatus]):
    def hook(t, y, status):
        for i, st in channels.items():
            status[i] = st
        return y, status
    return hook


# ---------------------------------------------------------------- over-temperature
def test_overtemp_reading_trips_on_the_tick_and_refuses_reset_while_hot(warm):
    bench, sv = warm.restore()
    limit = sv.settings.overtemp_limit_c
    hot = {"on": True}

    def hook(t, y, status):
        if hot["on"]:
            y[2] = limit + 1.0
        return y, status
    bench.sensor_hook = hook
    v = run_hooked(bench, sv, 1)[0]
    assert v.heaters_off and v.has(AlarmCode.OVERTEMP, "T3")
    assert "T3" in next(a.message for a in v.alarms if a.code is AlarmCode.OVERTEMP)
    run_hooked(bench, sv, 3)
    res = sv.reset(bench.t)
    assert not res.accepted and any("overtemp" in r for r in res.reasons)
    hot["on"] = False
    vs = run_hooked(bench, sv, 3)
    assert vs[-1].heaters_off, "the trip latches after the cause has gone"
    assert sv.reset(bench.t).accepted
    assert not run_hooked(bench, sv, 1)[0].heaters_off


def test_overtemp_virtual_node_estimate_trips(warm):
    bench, sv = warm.restore()
    est = np.full(8, 60.0)
    est[2] = sv.settings.overtemp_limit_c + 0.5  # T9, the cavity centre
    v = run_hooked(bench, sv, 1, on_input=lambda inp: dataclasses.replace(inp, estimates_c=est))[0]
    assert v.heaters_off and v.has(AlarmCode.OVERTEMP_ESTIMATE, "T9")


def test_overtemp_just_below_limit_does_not_trip(warm):
    bench, sv = warm.restore()

    def hook(t, y, status):
        y[2] = min(y[2] + 0.5, sv.settings.overtemp_limit_c - 0.1)
        return y, status
    bench.sensor_hook = hook
    assert not any(v.has(AlarmCode.OVERTEMP) for v in run_hooked(bench, sv, 5))


#: Channels not fitted in a molding run (S2): the auxiliary ones, T7..T14 (0-based 6..13).
MOLDING_UNFITTED = tuple(f"T{i}" for i in range(7, 15))
#: A reading far above the 220 C limit and inside the 400 C measuring range, C.
HOT_READING_C = 300.0


@pytest.mark.parametrize("channel", range(6))
def test_every_control_channel_is_checked_for_overtemp_when_the_auxiliaries_are_unfitted(warm, channel):
    # issue 14 item 3: a channel that feeds the observer and the controller is never skipped
    settings = SafetySettings(unfitted_channels=MOLDING_UNFITTED)
    bench, sv = warm.restore(settings)
    assert sv.control[channel] and sv.fitted[channel]

    def hook(t, y, status):
        y[channel] = HOT_READING_C
        return y, status
    bench.sensor_hook = hook
    v = run_hooked(bench, sv, 1)[0]
    name = f"T{channel + 1}"
    assert v.heaters_off and v.has(AlarmCode.OVERTEMP, name)
    assert f"{name} at {HOT_READING_C:.1f} C" in next(a.message for a in v.alarms if a.code is AlarmCode.OVERTEMP)
    # the same reading on an unfitted auxiliary channel (not wired: nothing to judge) raises nothing
    bench2, sv2 = warm.restore(settings)

    def aux_hook(t, y, status):
        y[6] = HOT_READING_C
        return y, status
    bench2.sensor_hook = aux_hook
    assert not run_hooked(bench2, sv2, 1)[0].has(AlarmCode.OVERTEMP)


# ---------------------------------------------------------------- sensors
@pytest.mark.parametrize("status, code", [
    (ChannelStatus.OPEN, AlarmCode.SENSOR_OPEN), (ChannelStatus.SHORT, AlarmCode.SENSOR_SHORT),
    (ChannelStatus.OUT_OF_RANGE, AlarmCode.SENSOR_OUT_OF_RANGE), (ChannelStatus.STALE, AlarmCode.SENSOR_STALE),
])
def test_failed_control_sensor_is_masked_and_control_continues(warm, status, code):
    bench, sv = warm.restore()
    bench.sensor_hook = _status_hook({1: status})
    vs = run_hooked(bench, sv, 3)
    v = vs[0]
    assert v.has(code, "T2") and 1 in v.masked_sensors and not v.heaters_off
    assert v.healthy_control == 5
    assert all(not x.heaters_off for x in vs)


def test_reading_outside_the_valid_range_is_a_sensor_fault(warm):
    bench, sv = warm.restore()

    def hook(t, y, status):
        y[4] = 450.0  # status OK but beyond 400 C (contract: a sensor fault)
        return y, status
    bench.sensor_hook = hook
    v = run_hooked(bench, sv, 1)[0]
    assert v.has(AlarmCode.SENSOR_OUT_OF_RANGE, "T5") and 4 in v.masked_sensors


def test_three_failed_control_sensors_safe_stop_on_the_tick(warm):
    bench, sv = warm.restore()
    bench.sensor_hook = _status_hook({0: ChannelStatus.OPEN, 3: ChannelStatus.SHORT})
    vs = run_hooked(bench, sv, 5)
    assert not any(v.heaters_off for v in vs), "4 of 6 healthy: control continues"
    bench.sensor_hook = _status_hook({0: ChannelStatus.OPEN, 3: ChannelStatus.SHORT, 5: ChannelStatus.OPEN})
    v = run_hooked(bench, sv, 1)[0]
    assert v.safe_stop and v.heaters_off and v.has(AlarmCode.SENSORS_INSUFFICIENT)
    assert v.healthy_control == 3


def test_auxiliary_failures_never_stop(warm):
    bench, sv = warm.restore()
    bench.sensor_hook = _status_hook(dict.fromkeys(range(6, 14), ChannelStatus.OPEN))
    vs = run_hooked(bench, sv, 10)
    assert all(not v.heaters_off and not v.safe_stop for v in vs)
    assert set(vs[-1].failed_sensors) == set(range(6, 14)) and vs[-1].masked_sensors == ()


def test_frozen_sensor_is_stuck_after_the_frozen_window(warm):
    bench, sv = warm.restore()
    frozen = {}

    def hook(t, y, status):
        frozen.setdefault("v", y[3])
        y[3] = frozen["v"]
        return y, status
    bench.sensor_hook = hook
    w = sv.settings.frozen_window_s
    vs = run_hooked(bench, sv, int(w) + 3)
    k, v = first(vs, AlarmCode.SENSOR_STUCK, "T4")
    assert k is not None and w - 1 <= k + 1 <= w + 2, f"stuck raised after {k + 1} s"
    assert 3 in v.masked_sensors and not v.heaters_off


def test_sensor_changing_less_than_noise_is_stuck_while_others_rise(warm):
    bench, sv = warm.restore()
    rng = np.random.default_rng(7)
    base = {}

    def hook(t, y, status):
        base.setdefault("v", y[3])
        y[3] = round(base["v"] + rng.normal(0.0, 0.1), 1)  # noisy but not moving: detached
        return y, status
    bench.sensor_hook = hook
    vs = run_hooked(bench, sv, int(sv.window_s) + 20)
    k, v = first(vs, AlarmCode.SENSOR_STUCK, "T4")
    assert k is not None and k + 1 <= sv.window_s + 20
    assert not any(x.has(AlarmCode.LOOP_BREAK) for x in vs)
    assert set(v.masked_sensors) == {3}


def test_implausible_jump_masks_the_channel_until_it_comes_back(warm):
    bench, sv = warm.restore()
    spike = {"t": None}

    def hook(t, y, status):
        if spike["t"] is None:
            spike["t"] = t
        if t == spike["t"]:
            y[0] += 4 * sv.settings.jump_limit_c
        return y, status
    bench.sensor_hook = hook
    vs = run_hooked(bench, sv, 3)
    assert vs[0].has(AlarmCode.SENSOR_JUMP, "T1") and 0 in vs[0].masked_sensors and not vs[0].heaters_off
    assert not vs[1].has(AlarmCode.SENSOR_JUMP) and 0 not in vs[1].masked_sensors
    assert any(e.kind == "cleared" and e.alarm.code is AlarmCode.SENSOR_JUMP for e in vs[1].events)


def test_station_heartbeat_stopped_trips_after_timeout(warm):
    bench, sv = warm.restore()
    bench.heartbeat_frozen = True
    vs = run_hooked(bench, sv, int(sv.settings.heartbeat_timeout_s) + 2)
    k, v = first(vs, AlarmCode.STATION_STALE)
    assert k is not None and k + 1 == sv.settings.heartbeat_timeout_s
    assert v.heaters_off and not any(x.heaters_off for x in vs[:k])


def test_station_that_stalled_is_not_stale_on_its_first_answer_from_the_old_image(warm):
    """A stall (no answers, no refresh) longer than the timeout, then one answer from the pre-stall
    image (the heartbeat not yet refreshed): the gap counts one tick, so no trip; the next answers
    carry a moving heartbeat again (fault matrix case stall_30s)."""
    bench, sv = warm.restore()
    timeout = sv.settings.heartbeat_timeout_s
    run_hooked(bench, sv, 2)
    bench.heartbeat_frozen = True
    for _ in range(int(2 * timeout / bench.tick_s)):  # the stall: ticks that never reach the supervisor
        bench.tick()
    after = sv.evaluate(bench.tick())                  # first answer: old heartbeat
    assert not after.has(AlarmCode.STATION_STALE) and not after.heaters_off
    bench.heartbeat_frozen = False
    later = run_hooked(bench, sv, 3)
    assert not any(v.has(AlarmCode.STATION_STALE) for v in later)


def test_frozen_station_answering_between_gaps_still_trips(warm):
    """A frozen image answered only every other tick (a gap before each answer): each gap counts one
    tick, so the stale trip comes after timeout / tick answers, not never."""
    bench, sv = warm.restore()
    timeout = sv.settings.heartbeat_timeout_s
    run_hooked(bench, sv, 1)
    bench.heartbeat_frozen = True
    answers = []
    for _ in range(int(timeout / bench.tick_s) + 2):
        bench.tick()                                   # a tick whose read was lost
        answers.append(sv.evaluate(bench.tick()))
    k, v = first(answers, AlarmCode.STATION_STALE)
    assert k is not None and v.heaters_off
    assert k + 1 <= timeout / bench.tick_s + 1


# ---------------------------------------------------------------- heaters
@pytest.mark.parametrize("phase", [0.0, 1.0])
def test_open_cartridge_detected_within_two_pwm_cycles_and_excluded(warm, phase):
    bench, sv = warm.restore()
    run_hooked(bench, sv, int(phase))
    t0 = bench.t
    bench.plant.set_heater_fault("U5", "open")
    vs = run_hooked(bench, sv, 6)
    k, v = first(vs, AlarmCode.HEATER_OPEN, "U5")
    assert k is not None and vs[k].t_s - t0 <= 2 * PWM_CYCLE_S
    assert v.excluded_heaters == (4,) and v.umax[4] == 0 and not v.heaters_off
    assert "U5" in next(a.message for a in v.alarms if a.code is AlarmCode.HEATER_OPEN)


def test_current_with_duty_zero_trips_and_refuses_reset_while_flowing(warm):
    bench, sv = warm.restore()
    forced = bench.duties.copy()
    forced[11] = 0.0
    bench.force_duties = forced
    run_hooked(bench, sv, 6)  # U12 commanded 0 for three cycles
    t0 = bench.t
    bench.plant.set_heater_fault("U12", "stuck_on")
    vs = run_hooked(bench, sv, 6)
    k, v = first(vs, AlarmCode.HEATER_STUCK_ON, "U12")
    assert k is not None and vs[k].t_s - t0 <= 2 * PWM_CYCLE_S
    assert v.heaters_off and not any(x.heaters_off for x in vs[:k])
    run_hooked(bench, sv, 4)  # enable now off, current still flows
    res = sv.reset(bench.t)
    assert not res.accepted and any("heater_stuck_on" in r and "U12" in r for r in res.reasons)
    bench.plant.set_heater_fault("U12", None)
    run_hooked(bench, sv, 6)
    assert sv.reset(bench.t).accepted


# ---------------------------------------------------------------- loop break / runaway
def test_loop_break_heat_not_arriving_trips_within_one_window(warm):
    bench, sv = warm.restore()
    rated = bench.plant.rated_w / 230.0
    bench.current_hook = lambda t, cur: bench.duties * rated  # the station reports normal currents
    t0 = bench.t
    bench.plant.power_scale[:] = 0.0  # ... but no heat reaches the steel
    vs = run_hooked(bench, sv, int(sv.window_s) + 5)
    k, v = first(vs, AlarmCode.LOOP_BREAK)
    assert k is not None and vs[k].t_s - t0 <= sv.window_s + 1
    assert v.heaters_off and not any(x.heaters_off for x in vs[:k])
    # rise at 2 C/min would be many degrees over the window: it must not fire long before most of it
    assert vs[k].t_s - t0 > 0.5 * sv.window_s


def test_runaway_rise_without_command_trips(warm):
    bench, sv = warm.restore()
    bench.force_duties = np.zeros(20)
    vs = run_hooked(bench, sv, int(sv.window_s) + 10)  # heaters commanded off for a window: cooling
    assert not any(v.heaters_off for v in vs)  # (the deviation from the ramp alarms, rightly)
    t0 = bench.t
    for j in range(20):
        bench.plant.set_heater_fault(j, "stuck_on")  # contactor welded and every SSR on ...
    bench.current_hook = lambda t, cur: np.zeros_like(cur)  # ... and the current sensing lost
    vs = run_hooked(bench, sv, int(sv.window_s))
    k, v = first(vs, AlarmCode.RUNAWAY)
    assert k is not None and v.heaters_off and vs[k].t_s - t0 < sv.window_s
    # at ~2.4 C/min the band is crossed in about band / rate seconds (plus the lag)
    rate = sv.dynamics.full_power_rate_c_per_s(60.0)
    assert vs[k].t_s - t0 < 4 * sv.runaway_band_c / rate


# ---------------------------------------------------------------- process
def test_deviation_warning_then_alarm(warm):
    bench, sv = warm.restore()
    s = sv.settings
    off = s.deviation_band_ramp_c + 2.0
    vs = run_hooked(bench, sv, int(s.deviation_alarm_s) + 2,
                    on_input=lambda inp: dataclasses.replace(inp, reference_c=inp.reference_c + off))
    kw, _ = first(vs, AlarmCode.DEVIATION_WARNING)
    ka, v = first(vs, AlarmCode.DEVIATION_ALARM)
    assert kw is not None and ka is not None
    assert abs(kw - s.deviation_warning_s) <= 2 and abs(ka - s.deviation_alarm_s) <= 2
    assert v.alarms[0].severity is Severity.ALARM and not v.heaters_off


def test_spread_of_control_sensors_warns_then_alarms(warm):
    bench, sv = warm.restore()
    s = sv.settings
    t0 = bench.t

    def hook(t, y, status):
        y[5] -= min(0.03 * (t - t0), s.spread_band_c + 3.0)  # T6 drifts away slowly (no jump)
        return y, status
    bench.sensor_hook = hook
    vs = run_hooked(bench, sv, int(s.spread_alarm_s) + 400)
    kw, _ = first(vs, AlarmCode.SPREAD_WARNING)
    ka, v = first(vs, AlarmCode.SPREAD_ALARM)
    assert kw is not None and ka is not None and ka - kw == pytest.approx(s.spread_alarm_s - s.spread_warning_s, abs=2)
    assert not v.heaters_off and "T6" in next(a.message for a in v.alarms if a.code is AlarmCode.SPREAD_ALARM)


# ---------------------------------------------------------------- plant inputs
@pytest.mark.parametrize("attr, code", [("estop", AlarmCode.ESTOP), ("watchdog_tripped", AlarmCode.WATCHDOG_TRIPPED)])
def test_station_flag_trips_on_the_tick_and_latches(warm, attr, code):
    bench, sv = warm.restore()
    setattr(bench, attr, True)
    v = run_hooked(bench, sv, 1)[0]
    assert v.heaters_off and v.has(code)
    run_hooked(bench, sv, 3)
    assert not sv.reset(bench.t).accepted
    setattr(bench, attr, False)
    vs = run_hooked(bench, sv, 3)
    assert vs[-1].heaters_off
    assert sv.reset(bench.t).accepted


def test_contactor_feedback_mismatch_trips_after_settling(warm):
    bench, sv = warm.restore()
    bench.contactor_stuck = False  # enable on, contactor does not close
    settle = sv.settings.contactor_settle_s
    vs = run_hooked(bench, sv, int(settle) + 3)
    k, v = first(vs, AlarmCode.CONTACTOR_MISMATCH)
    assert k is not None and k == int(settle) and v.heaters_off
    assert not any(x.heaters_off for x in vs[:k])


def test_contactor_welded_after_trip_refuses_reset(warm):
    bench, sv = warm.restore()
    bench.estop = True
    run_hooked(bench, sv, 1)
    bench.estop = False
    bench.contactor_stuck = True  # enable dropped but the contactor stays closed
    vs = run_hooked(bench, sv, int(sv.settings.contactor_settle_s) + 2)
    assert vs[-1].has(AlarmCode.CONTACTOR_MISMATCH)
    res = sv.reset(bench.t)
    assert not res.accepted and any("contactor" in r for r in res.reasons)


def test_bus_loss_trips_and_needs_reset_after_reconnect(warm):
    bench, sv = warm.restore()
    bench.bus_down = True
    vs = run_hooked(bench, sv, 3)
    assert vs[0].heaters_off and vs[0].has(AlarmCode.BUS_LOSS)
    assert not sv.reset(bench.t).accepted
    bench.bus_down = False
    vs = run_hooked(bench, sv, 3)
    assert vs[-1].heaters_off, "reconnecting does not re-arm the heaters"
    assert sv.reset(bench.t).accepted


# ---------------------------------------------------------------- checkpoint and input checks
def test_checkpoint_resume_gives_identical_verdicts(warm):
    bench_a, sv_a = warm.restore()
    bench_a.sensor_hook = _status_hook({1: ChannelStatus.OPEN})
    inputs = [bench_a.tick() for _ in range(20)]
    for inp in inputs[:10]:
        sv_a.evaluate(inp)
    state = sv_a.get_state()
    _, sv_b = warm.restore()
    sv_b.set_state(state)
    for inp in inputs[10:]:
        va, vb = sv_a.evaluate(inp), sv_b.evaluate(inp)
        assert va.alarms == vb.alarms and va.masked_sensors == vb.masked_sensors


def test_bad_input_is_rejected_naming_the_field(warm):
    bench, sv = warm.restore()
    inp = bench.tick()
    with pytest.raises(ValueError, match="U3"):
        sv.evaluate(dataclasses.replace(inp, duties=np.r_[0.5, 0.5, 1.5, np.zeros(17)]))
    sv.evaluate(inp)
    with pytest.raises(ValueError, match="does not advance"):
        sv.evaluate(inp)


# ------------------------------------------ tick-count and wall-time windows (synthetic steady hold)

#: The daemon's supervision tick on the benches and the soak, plant s.
BENCH_TICK_S = 10.0
#: The contract's reporting step and the reference mold's sensor noise, C.
RESOLUTION_C, NOISE_C = 0.1, 0.1
#: A steady hold right on a reporting step: the worst case for a chance repeat of readings.
HOLD_C = 150.0
#: Duty of every heater during the synthetic hold: the heaters "work" (>= stuck_min_duty 20 %)
#: while the commanded power stays under the loop-break threshold (50 % of installed).
HOLD_DUTY = 0.3


def _tick_settings(**kw) -> SafetySettings:
    return SafetySettings(tick_s=BENCH_TICK_S, heartbeat_timeout_s=2 * BENCH_TICK_S, **kw)


def _input(sv: Supervisor, t: float, readings, duties, currents, enabled: bool = True) -> SupervisionInput:
    n = len(readings)
    snap = InputSnapshot(temperatures_c=np.asarray(readings, dtype=float), status=(ChannelStatus.OK,) * n,
                         fault_mask=0, currents_a=np.asarray(currents, dtype=float), heartbeat=int(t) % 65536,
                         watchdog_tripped=False, contactor_closed=enabled, estop_pressed=False, enabled=enabled)
    return SupervisionInput(t_s=t, snapshot=snap, duties=np.asarray(duties, dtype=float), enabled=enabled)


def _steady_hold(sv: Supervisor, n_ticks: int, *, seed: int, freeze: dict[int, int] | None = None):
    """Verdicts of a steady hold: 0.1 C-quantised readings with 0.1 C noise, every heater at HOLD_DUTY.

    ``freeze``: channel -> tick index from which its reading stays at the value read then.
    """
    rng = np.random.default_rng(seed)
    duties = np.full(sv.n_h, HOLD_DUTY)
    currents = duties * sv.rated_a               # the station's mean over a completed PWM cycle
    held: dict[int, float] = {}
    out = []
    for k in range(n_ticks):
        y = np.round((HOLD_C + rng.normal(0.0, NOISE_C, sv.n_ch)) / RESOLUTION_C) * RESOLUTION_C
        for ch, k0 in (freeze or {}).items():
            if k >= k0:
                y[ch] = held.setdefault(ch, y[ch])
        out.append(sv.evaluate(_input(sv, BENCH_TICK_S * (k + 1), y, duties, currents)))
    return out


def _stuck_sensors(verdicts) -> set[str]:
    return {a.source for v in verdicts for a in v.alarms if a.code is AlarmCode.SENSOR_STUCK}


def test_live_quantised_sensors_do_not_trip_at_a_10_s_tick():
    # 1000 ticks (2.8 plant h) of a steady hold: with the old 60 s window (7 readings) a live
    # channel repeats by chance (P ~ 1e-3 per tick and channel, docs/safety.md); 60 ticks never
    n = 1000
    old = Supervisor(_tick_settings(frozen_min_ticks=2), reference_mold())
    assert old.frozen_span_s == 60.0
    assert len(_stuck_sensors(_steady_hold(old, n, seed=1))) >= 3     # the soak's false alarms
    sv = Supervisor(_tick_settings(), reference_mold())
    assert sv.frozen_span_s == 600.0
    verdicts = _steady_hold(sv, n, seed=1)
    assert _stuck_sensors(verdicts) == set() and not any(v.heaters_off for v in verdicts)


def test_truly_frozen_sensor_trips_within_its_documented_span_at_a_10_s_tick():
    sv = Supervisor(_tick_settings(), reference_mold())
    k0 = 70                                       # frozen from the reading at tick 70 (700 s) on
    verdicts = _steady_hold(sv, k0 + 70, seed=2, freeze={3: k0})
    k, v = first(verdicts, AlarmCode.SENSOR_STUCK, "T4")
    assert k is not None, "a frozen T4 was never reported"
    after_s = (k - k0) * BENCH_TICK_S
    # reported once the span (600 s) holds only frozen readings; a live reading may equal the frozen
    # one by chance just before the freeze (a tick or two earlier), never later than the span
    assert sv.frozen_span_s - 2 * BENCH_TICK_S <= after_s <= sv.frozen_span_s, after_s
    assert 3 in v.masked_sensors and _stuck_sensors(verdicts) == {"T4"} and not v.heaters_off


def _duty_step(sv: Supervisor, u_from: float, u_to: float, lag_s: float, *, stuck: int | None = None,
               n_after: int = 8, at_write: str = "evaluate", first_after_s: float = 5.0):
    """Hold ``u_from``, write ``u_to`` at t_w, then ticks 5 s after the write and every tick on. The
    reported currents follow the new duties ``lag_s`` plant s after the write; heater ``stuck`` keeps
    drawing the old current. ``at_write``: what the daemon tells the safety layer at the write:
    ``evaluate`` (a tick at the write's instant), ``note`` (:meth:`Supervisor.note_write`, as the
    control cycle's actuate stage does: its one read was judged before it computed) or ``nothing``."""
    n = sv.n_h
    y = np.full(sv.n_ch, HOLD_C)
    old, new = np.full(n, u_from), np.full(n, u_to)
    out, t = [], 0.0
    for _ in range(12):                           # settle on u_from
        t += BENCH_TICK_S
        out.append(sv.evaluate(_input(sv, t, y + 0.1 * (len(out) % 2), old, old * sv.rated_a)))
    t_w = t + 3.0
    if at_write == "evaluate":
        out.append(sv.evaluate(_input(sv, t_w, y, old, old * sv.rated_a)))   # the write closes the interval
    else:
        out.append(out[-1])  # keep the verdict count: callers drop the settling ticks by index
        if at_write == "note":
            sv.note_write(t_w, old, True)
    times = [t_w + first_after_s + BENCH_TICK_S * k for k in range(n_after)]
    for k, tk in enumerate(times):
        cur = (new if tk - t_w >= lag_s else old) * sv.rated_a
        if stuck is not None:
            cur[stuck] = u_from * sv.rated_a[stuck]
        out.append(sv.evaluate(_input(sv, tk, y + 0.1 * (k % 2), new, cur)))
    return out[13:], [tk - t_w for tk in times]


def _codes(verdicts, code) -> set[str]:
    return {a.source for v in verdicts for a in v.alarms if a.code is code}


@pytest.mark.parametrize("u_from, u_to, code", [(0.0, 0.5, AlarmCode.HEATER_OPEN),
                                                (0.5, 0.0, AlarmCode.HEATER_STUCK_ON)])
def test_current_lag_at_a_high_time_scale_is_no_heater_fault(u_from, u_to, code):
    # the soak's burst at S = 100: currents that follow a duty step 0.2 s of wall time (20 plant s)
    # plus the PWM cycles late; within the wall-time tolerance (0.5 s) they are no fault
    lag_s = 20.0 + 2 * PWM_CYCLE_S
    plant_only = Supervisor(_tick_settings(current_lag_wall_s=0.0, time_scale=100.0), reference_mold())
    assert _codes(_duty_step(plant_only, u_from, u_to, lag_s)[0], code)      # two PWM cycles: false alarm
    sv = Supervisor(_tick_settings(time_scale=100.0), reference_mold())
    verdicts, _ = _duty_step(sv, u_from, u_to, lag_s)
    assert not _codes(verdicts, code) and not any(v.heaters_off for v in verdicts)


def test_stuck_on_heater_still_trips_once_the_lag_tolerance_has_passed():
    # U12 keeps drawing current after its duty went to 0: a trip on the first tick whose current
    # window (two PWM cycles + 0.5 wall s at S = 100 = 54 plant s) holds only the zero duty
    sv = Supervisor(_tick_settings(time_scale=100.0), reference_mold())
    verdicts, after = _duty_step(sv, 0.5, 0.0, 2 * PWM_CYCLE_S, stuck=11)
    k, v = first(verdicts, AlarmCode.HEATER_STUCK_ON, "U12")
    assert k is not None and v.heaters_off
    assert after[k] >= sv.current_window_s and after[k] < sv.current_window_s + BENCH_TICK_S
    assert _codes(verdicts, AlarmCode.HEATER_STUCK_ON) == {"U12"}


@pytest.mark.parametrize("u_from, u_to, code", [(0.0, 0.5, AlarmCode.HEATER_OPEN),
                                                (0.5, 0.0, AlarmCode.HEATER_STUCK_ON)])
def test_a_write_between_ticks_is_allowed_for_when_noted_and_a_false_fault_when_not(u_from, u_to, code):
    # one read per control cycle: the write comes seconds of plant time after the cycle's judged read
    # (here 3 s after a tick, at S = 100 that is 30 ms of wall time); the currents follow it two PWM
    # cycles late. Told of the write, the safety layer allows for the duties before it; not told, the
    # tick whose window no longer holds the last evaluated tick sees new duties against old currents
    settings = _tick_settings(current_lag_wall_s=0.0, time_scale=100.0)
    blind = Supervisor(settings, reference_mold())
    window = blind.current_window_s
    lag_s = window - 0.5  # the currents follow within the window the safety layer allows
    # the first tick after the write: its window no longer reaches the cycle's read (3 s before the
    # write), while the currents still show the duties before the write
    first = window - 1.0
    assert _codes(_duty_step(blind, u_from, u_to, lag_s, at_write="nothing", first_after_s=first)[0], code)
    sv = Supervisor(settings, reference_mold())
    verdicts, _ = _duty_step(sv, u_from, u_to, lag_s, at_write="note", first_after_s=first)
    assert not _codes(verdicts, code) and not any(v.heaters_off for v in verdicts)


def test_a_noted_write_does_not_hide_a_heater_stuck_on_after_its_window():
    sv = Supervisor(_tick_settings(time_scale=100.0), reference_mold())
    verdicts, after = _duty_step(sv, 0.5, 0.0, 2 * PWM_CYCLE_S, stuck=11, at_write="note")
    k, v = first(verdicts, AlarmCode.HEATER_STUCK_ON, "U12")
    assert k is not None and v.heaters_off
    assert after[k] >= sv.current_window_s and after[k] < sv.current_window_s + BENCH_TICK_S
    assert _codes(verdicts, AlarmCode.HEATER_STUCK_ON) == {"U12"}
