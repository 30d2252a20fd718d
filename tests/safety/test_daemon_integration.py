"""The safety layer inside the daemon's control loop (issue 8's integration), on the explicit clock.

The loop runs the default controller over the simulated S1 station with the default 1 s
supervision tick; faults are injected into the station model, and the *true* (noiseless) plant
temperatures at the 14 thermocouple positions judge the outcome:

- a control thermocouple failing open mid-run is masked and the run goes on on the other five,
  the true spread staying within twice the healthy run's;
- three control thermocouples failing is a safe stop on the tick (heaters off);
- an open cartridge is seen from its current within two PWM cycles and excluded (Umax = 0),
  the MPC redistributing its power; the spread is compared with the same fault left to the
  controller (no exclusion).

The scenario runner is shared with ``benchmarks/bench_daemon.py`` (the figures of docs/safety.md).
"""
from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rtmd.daemon.config import DaemonConfig
from rtmd.daemon.service import Components, build_components
from rtmd.recipe import Recipe
from tests.daemon.conftest import make_config, make_loop

__all__ = ["Scenario", "ScenarioResult", "run_scenario", "RAMP_HOLD", "FAULT_T_S", "WINDOW"]

#: Ramp 23 -> 120 C at 2 C/min (about 2900 s), hold 120 C until 6000 s (the first half of S1).
RAMP_HOLD = Recipe.from_toml("""
name = "ramp-hold"
[[segments]]
kind = "ramp"
name = "ramp to 120"
target_c = 120.0
rate_c_per_min = 2.0
[[segments]]
kind = "hold"
name = "hold 120"
until_s = 6000.0
[[segments]]
kind = "end"
action = "hold"
""", source="ramp-hold")
#: Mid-run fault time for the sensor fault (hold settled) and the heater fault (ramp: duties high), s.
FAULT_T_S = {"sensor": 3600.0, "heater": 1500.0}
#: Heater fault time of the fast test, s (third cycle of the ramp: every duty above 20 %).
FAST_HEATER_FAULT_T_S = 600.0
#: Window in which the true spread is judged, s (recipe time): the settled hold after the faults.
WINDOW = (4200.0, 6000.0)
#: Sample period of the true temperatures, s.
SAMPLE_S = 10.0
#: Duty register counts at 100 % (0.01 % per count, io-map.md).
DUTY_COUNTS_FULL = 1e4
#: Supervision tick of these runs, s (the default: the heater check sees every PWM cycle).
SUPERVISION_S = 1.0
#: Two PWM cycles of the station, s (the open-circuit detection budget of issue 8).
TWO_PWM_CYCLES_S = 4.0
#: The cartridge failed in the heater scenarios and the control channels failed in the others.
FAILED_HEATER = "U6"
FAILED_SENSOR = 2
THREE_SENSORS = (1, 2, 3)


@dataclass
class Scenario:
    """A run: the recipe, when it ends, and what is injected when (recipe time s -> action on the model)."""

    name: str
    t_end_s: float
    faults: dict[float, Callable[[Any], None]] = field(default_factory=dict)
    exclude_heaters: bool = True
    controller: str | None = None


@dataclass
class ScenarioResult:
    """What a run did: true temperatures sampled every SAMPLE_S, the loop's view, the alarm events."""

    t_s: np.ndarray
    true_c: np.ndarray
    modes: list[str]
    events: list[dict]
    first_event_t: dict[str, float]
    umax_at_end: np.ndarray
    duties_at_end: np.ndarray
    status: dict

    def spread(self, window: tuple[float, float] = WINDOW) -> tuple[float, float]:
        """(mean, max) over the window of the true spread (max - min over the 14 positions), C."""
        sel = (self.t_s >= window[0]) & (self.t_s <= window[1])
        s = np.ptp(self.true_c[sel], axis=1)
        return float(s.mean()), float(s.max())


def run_scenario(tmp: Path, components: Components, sc: Scenario) -> ScenarioResult:
    """Run ``sc`` through a ControlLoop on the explicit clock and return what happened."""
    extra: dict[str, Any] = {"service": {"supervision_period_s": SUPERVISION_S}}
    if sc.controller is not None:
        extra["controller"] = {"variant": sc.controller}
        components = build_components(make_config(tmp, **extra))
    cfg = make_config(tmp, **extra)
    ts: list[float] = []
    true: list[np.ndarray] = []
    modes: list[str] = []

    async def main() -> ScenarioResult:
        loop, drv, model = make_loop(cfg, components)
        events: list[dict] = []
        first: dict[str, float] = {}
        apply = loop._apply_verdict

        async def apply_verdict(t_s: float, verdict: Any) -> None:
            for ev in verdict.events:
                d = {"t_s": t_s - t0, **ev.to_dict()}
                events.append(d)
                first.setdefault(f"{d['code']}:{d['source']}" if d["source"] else d["code"], t_s - t0)
            if not sc.exclude_heaters:  # the fault left to the controller: no Umax = 0
                verdict = dataclasses.replace(verdict, excluded_heaters=())
            await apply(t_s, verdict)

        loop._apply_verdict = apply_verdict  # type: ignore[method-assign]
        await drv.start()
        t0 = drv.t_s
        loop.start_recipe(RAMP_HOLD, t0)
        pending = sorted(sc.faults.items())

        def on_tick(t: float) -> None:
            rt = t - t0
            while pending and rt + 1e-9 >= pending[0][0]:
                pending.pop(0)[1](model)
            if abs(rt / SAMPLE_S - round(rt / SAMPLE_S)) < 1e-6:
                ts.append(rt)
                true.append(model.true_temperatures().copy())
                modes.append(loop.mode)

        await drv.run_until(t0 + sc.t_end_s, on_tick=on_tick)
        st = loop.status(drv.t_s)
        st["exposition"] = loop.metrics.exposition().decode()
        res = ScenarioResult(np.array(ts), np.array(true), modes, events, first, loop.umax.copy(),
                             model.duty_counts / DUTY_COUNTS_FULL, st)
        await loop.shutdown("test")
        return res

    return asyncio.run(main())


def open_sensor(*channels: int) -> Callable[[Any], None]:
    """An action failing thermocouple channels (1-based) open."""
    return lambda model: [model.set_sensor_fault(c, "open") for c in channels] and None


def open_heater(heater: str) -> Callable[[Any], None]:
    """An action making a heater open circuit."""
    return lambda model: model.set_heater_fault(heater, "open")


@pytest.fixture(scope="module")
def components() -> Components:
    """The default configuration's mold, ROM and controller factories."""
    return build_components(DaemonConfig())


def test_three_failed_control_sensors_are_a_safe_stop_on_the_tick(tmp_path: Path, components) -> None:
    t_fault = 600.0
    res = run_scenario(tmp_path, components, Scenario("three", t_fault + 30.0,
                                                      {t_fault: open_sensor(*THREE_SENSORS)}))
    assert res.first_event_t["sensors_insufficient"] == pytest.approx(t_fault + SUPERVISION_S)
    assert res.status["mode"] == "fault" and "sensors_insufficient" in res.status["alarms"]
    assert np.all(res.duties_at_end == 0) and res.status["power_w"] == 0.0
    for c in THREE_SENSORS:
        assert f"sensor_open:T{c}" in res.status["alarms"]
        assert f'rtmd_sensor_masked{{channel="T{c}"}} 1.0' in res.status["exposition"]
    assert 'rtmd_sensor_masked{channel="T4"} 0.0' in res.status["exposition"]
    assert 'rtmd_trip_active{code="sensors_insufficient"} 1.0' in res.status["exposition"]
    # an open sensor alone is an alarm (control goes on without it), not a trip
    assert 'rtmd_alarm_active{code="sensor_open",severity="alarm"} 1.0' in res.status["exposition"]
    assert 'rtmd_trip_active{code="sensor_open"' not in res.status["exposition"]


def test_open_cartridge_is_detected_within_two_pwm_cycles_and_excluded(tmp_path: Path, components) -> None:
    t_fault = FAST_HEATER_FAULT_T_S
    res = run_scenario(tmp_path, components, Scenario("heater", t_fault + 250.0,
                                                      {t_fault: open_heater(FAILED_HEATER)}))
    t_det = res.first_event_t[f"heater_open:{FAILED_HEATER}"]
    # the station reports the mean current of the last completed 2 s cycle: seen within two cycles
    assert t_fault < t_det <= t_fault + TWO_PWM_CYCLES_S + SUPERVISION_S
    j = components.mold.heater_ids.index(FAILED_HEATER)
    assert res.umax_at_end[j] == 0.0 and res.duties_at_end[j] == 0.0  # excluded at once, and stays out
    assert res.status["mode"] == "auto" and res.status["excluded_heaters"] == [FAILED_HEATER]
    assert not [e for e in res.events if e["severity"] == "trip"]
    assert res.duties_at_end.max() > 0  # the others keep heating
    # the alarm is exported as an alarm, and no trip gauge says "heaters off" while control goes on
    assert 'rtmd_alarm_active{code="heater_open",severity="alarm"} 1.0' in res.status["exposition"]
    assert not [line for line in res.status["exposition"].splitlines()
                if line.startswith("rtmd_trip_active{") and not line.endswith(" 0.0")]


@pytest.mark.slow
def test_t2_failed_open_mid_run_continues_on_five_within_twice_the_healthy_spread(tmp_path: Path,
                                                                                   components) -> None:
    t_end = WINDOW[1]
    healthy = run_scenario(tmp_path / "a", components, Scenario("healthy", t_end))
    failed = run_scenario(tmp_path / "b", components, Scenario(
        "T2 open", t_end, {FAULT_T_S["sensor"]: open_sensor(FAILED_SENSOR)}))
    # only warnings in the healthy run (the cold start of the ramp lags the reference at the rate limit)
    assert not [e for e in healthy.events if e["severity"] != "warning"], healthy.events
    assert failed.first_event_t[f"sensor_open:T{FAILED_SENSOR}"] == pytest.approx(FAULT_T_S["sensor"] + SUPERVISION_S)
    assert set(failed.modes) == {"auto"} and failed.status["masked_sensors"] == [f"T{FAILED_SENSOR}"]
    (h_mean, h_max), (f_mean, f_max) = healthy.spread(), failed.spread()
    print(f"true spread healthy mean {h_mean:.2f} max {h_max:.2f} C; T2 failed mean {f_mean:.2f} max {f_max:.2f} C")
    assert f_max <= 2.0 * h_max


@pytest.mark.slow
def test_open_cartridge_excluded_compensates_better_than_left_to_the_controller(tmp_path: Path,
                                                                               components) -> None:
    t_end = WINDOW[1]
    fault = {FAULT_T_S["heater"]: open_heater(FAILED_HEATER)}
    excl = run_scenario(tmp_path / "a", components, Scenario("excluded", t_end, fault))
    kept = run_scenario(tmp_path / "b", components, Scenario("not excluded", t_end, fault, exclude_heaters=False))
    (e_mean, e_max), (k_mean, k_max) = excl.spread(), kept.spread()
    print(f"true spread with exclusion mean {e_mean:.2f} max {e_max:.2f} C; "
          f"without mean {k_mean:.2f} max {k_max:.2f} C")
    assert set(excl.modes) == set(kept.modes) == {"auto"}
    assert e_max <= k_max + 0.1
