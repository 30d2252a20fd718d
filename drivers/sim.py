"""The simulated I/O station: the thermal plant behind the exact station semantics of io-map.md.

:class:`StationModel` is pure (no sockets, no wall clock): it holds the
station's registers and the :class:`~rtmd.plant.thermal.ThermalPlant`, and
:meth:`StationModel.advance` moves station time (= plant time) forward in
100 ms input-refresh ticks:

* inputs (temperatures, fault mask, currents, heartbeat, flags) are refreshed
  every 100 ms; between refreshes the image does not change;
* duties are latched at the start of each 2 s PWM cycle (time-proportional
  drive); the plant receives the cycle's mean physical duty, i.e. the latched
  duty during the ticks in which the contactor was closed (enable, no e-stop,
  no trip); an open heater draws nothing, a stuck-on one is full on while the
  contactor is closed; the load current is the mean over the last cycle at
  230 V (I = P / 230);
* the watchdog counts station seconds since the last kick (or timeout write,
  or reset); on expiry the enable drops, every duty is forced to 0 and the
  trip latches until the reset code; while tripped, duty and enable writes
  are accepted and have no effect;
* the heartbeat increments every station second and wraps at 65535;
* e-stop pressed drops the enable, and enabling is refused while pressed;
* power-on defaults: enable 0, watchdog 10 s, duties 0, heartbeat 0.

The fault-injection API (sensor open/short/stuck/drift, heater open/stuck-on,
e-stop, stall, power cycle, exception or garbage answers) acts on the model;
every transport (in-process :class:`SimStation`, the Modbus TCP server of
:mod:`rtmd.drivers.modbus_server`, the CAN node of :mod:`rtmd.drivers.can_node`) reads it
the same way. :class:`ModelClock` drives a model from the wall clock at a time
scale S (plant seconds per wall second) for HIL benches.
"""
from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, field_validator

from rtmd.drivers.codec import (
    DUTY_FULL_COUNTS,
    HEARTBEAT_MODULUS,
    TEMP_OPEN_COUNT,
    TEMP_SHORT_COUNT,
    UINT16_MAX,
    InputImage,
    counts_to_duties,
    currents_to_counts,
    decode_image,
    duties_to_counts,
    encode_temperatures,
    status_codes,
)
from rtmd.drivers.heartbeat import DEFAULT_STALE_AFTER_S, HeartbeatMonitor
from rtmd.drivers.station import (
    N_HEATERS,
    N_TEMPERATURES,
    BackendOptions,
    InputSnapshot,
    StationConnectionError,
    StationExceptionReply,
    StationProtocolError,
    StationTimeout,
    StationValueError,
    validate_duties,
)
from rtmd.plant.grid import RESOLUTIONS
from rtmd.plant.thermal import PlantSettings, ThermalPlant

__all__ = [
    "StationTiming", "SensorFaultKind", "AnswerMode", "Misbehaviour", "MISBEHAVIOURS", "SensorFault", "StationScenario",
    "SCENARIOS", "StationModel", "build_station_model", "ModelClock", "SimOptions", "SimStation",
]

SensorFaultKind = Literal["open", "short", "stuck", "drift"]
AnswerMode = Literal["normal", "exception", "garbage"]
#: The hostile or broken stations the model can play (fault matrix, issue 14):
#: ``refuse_output_writes`` answers every duty and enable write with an exception (kicks accepted);
#: ``force_outputs_on`` is a second master that keeps the enable on at a duty while not tripped;
#: ``freeze_heartbeat`` answers from an image whose heartbeat no longer changes;
#: ``watchdog_timeout_ignored`` reads back 0 in HR 30 (watchdog disabled) and ignores writes to it.
Misbehaviour = Literal["refuse_output_writes", "force_outputs_on", "freeze_heartbeat", "watchdog_timeout_ignored"]
MISBEHAVIOURS: tuple[str, ...] = ("refuse_output_writes", "force_outputs_on", "freeze_heartbeat",
                                  "watchdog_timeout_ignored")
#: Duty a ``force_outputs_on`` second master writes, 0..1.
DEFAULT_FORCED_DUTY = 0.5
#: Modbus exception code answered in "exception" mode unless told otherwise (device failure).
DEFAULT_ANSWER_EXCEPTION_CODE = 4
#: Relative tolerance when counting whole ticks in an advance (float time steps).
_TICK_EPS = 1e-9


@dataclass(frozen=True)
class StationTiming:
    """The station's fixed timing and electrical constants (datasheet values).

    Parameters
    ----------
    refresh_s : input refresh period, s.
    pwm_cycle_s : time-proportional output cycle, s (a multiple of ``refresh_s``).
    heartbeat_period_s : heartbeat increment period, s (a multiple of ``refresh_s``).
    supply_v : heater supply voltage, V.
    default_watchdog_s : power-on watchdog timeout, s.
    """

    refresh_s: float = 0.1
    pwm_cycle_s: float = 2.0
    heartbeat_period_s: float = 1.0
    supply_v: float = 230.0
    default_watchdog_s: int = 10

    def ticks(self, period_s: float, name: str) -> int:
        """``period_s`` as a whole number of refresh ticks."""
        n = period_s / self.refresh_s
        if not (n >= 1 and abs(n - round(n)) < 1e-6):
            raise ValueError(f"StationTiming.{name} = {period_s} s must be a multiple of "
                             f"refresh_s = {self.refresh_s} s")
        return int(round(n))


@dataclass
class SensorFault:
    """An injected thermocouple fault: open, short, stuck at the count it had, or drifting (C/s)."""

    kind: SensorFaultKind
    since_s: float
    stuck_count: int = 0
    drift_c_per_s: float = 0.0


@dataclass(frozen=True)
class StationScenario:
    """How a scenario of shared/spec/scenarios.md sets up the station's plant.

    Parameters
    ----------
    cavity : initial cavity content.
    fitted : number of thermocouples fitted (T1..T<fitted>; the others read open).
    injection_s : plant time of the resin injection (None: no injection).
    """

    cavity: Literal["empty", "dry_preform", "panel"] = "empty"
    fitted: int = N_TEMPERATURES
    injection_s: float | None = None


#: S1 empty mold, all 14 fitted; S2 molding, dry preform, T1..T6 only, scripted injection at 6000 s.
SCENARIOS: dict[str, StationScenario] = {
    "S1": StationScenario(cavity="empty", fitted=N_TEMPERATURES, injection_s=None),
    "S2": StationScenario(cavity="dry_preform", fitted=6, injection_s=6000.0),
}


class StationModel:
    """The remote I/O station around a thermal plant, driven by an explicit clock.

    Parameters
    ----------
    plant : the thermal plant (20 heaters, 14 thermocouples). Its heater faults
        move into the station (the SSRs and heaters are the station's side).
    timing : :class:`StationTiming`.
    fitted : (14,) which thermocouple channels are fitted (unfitted read open).
    plant_cycles_per_step : PWM cycles integrated per plant step (1: exact; more
        for fast benches, with the cycles' mean duty).
    """

    def __init__(self, plant: ThermalPlant, *, timing: StationTiming | None = None,
                 fitted: ArrayLike | None = None, plant_cycles_per_step: int = 1) -> None:
        if plant.n_heaters != N_HEATERS or plant.n_sensors != N_TEMPERATURES:
            raise ValueError(f"the station has {N_HEATERS} outputs and {N_TEMPERATURES} thermocouple inputs; "
                             f"plant has {plant.n_heaters} heaters and {plant.n_sensors} sensors")
        if int(plant_cycles_per_step) < 1:
            raise ValueError(f"plant_cycles_per_step must be >= 1, got {plant_cycles_per_step}")
        self.plant = plant
        self.timing = timing or StationTiming()
        self._ticks_per_cycle = self.timing.ticks(self.timing.pwm_cycle_s, "pwm_cycle_s")
        self._ticks_per_beat = self.timing.ticks(self.timing.heartbeat_period_s, "heartbeat_period_s")
        self.fitted = np.ones(N_TEMPERATURES, bool) if fitted is None else np.asarray(fitted, dtype=bool)
        if self.fitted.shape != (N_TEMPERATURES,):
            raise ValueError(f"fitted must have {N_TEMPERATURES} entries, got shape {self.fitted.shape}")
        self.plant_cycles_per_step = int(plant_cycles_per_step)
        self.heater_faults: dict[int, str] = dict(plant.heater_faults)
        plant.heater_faults.clear()
        self._full_power_w = plant.heater_power_w(np.ones(N_HEATERS))
        self.sensor_faults: dict[int, SensorFault] = {}
        self._bit_weights = 1 << np.arange(N_TEMPERATURES)
        self.estop = False
        self.tick = 0
        self._time_base_s = float(plant.time_s)
        self._carry_s = 0.0
        self.power_cycles = 0
        self.answer_mode: AnswerMode = "normal"
        self.answer_code = DEFAULT_ANSWER_EXCEPTION_CODE
        self.stall_until_s: float | None = None
        #: active misbehaviours (see :data:`MISBEHAVIOURS`) -> their parameter (exception code, duty)
        self.misbehaviours: dict[str, float] = {}
        #: called with the model after every 100 ms tick (recorders; keep them cheap)
        self.tick_listeners: list[Callable[[StationModel], Any]] = []
        self._restore_defaults()
        self._refresh_image()

    # ------------------------------------------------------------- state
    def _restore_defaults(self) -> None:
        """Power-on defaults: enable 0, watchdog default, duties 0, heartbeat 0, not tripped."""
        self.enabled = False
        self.watchdog_timeout_s = int(self.timing.default_watchdog_s)
        self.watchdog_tripped = False
        self._watchdog_start_s = self.time_s
        self.duty_counts = np.zeros(N_HEATERS, dtype=np.int64)
        self.heartbeat = 0
        self._latched_duty = np.zeros(N_HEATERS)
        self._cycle_sum = np.zeros(N_HEATERS)
        self._pending_sum = np.zeros(N_HEATERS)
        self._pending_cycles = 0
        self.current_counts = np.zeros(N_HEATERS, dtype=np.int64)
        self.last_kick_code = 0
        self.last_reset_code = 0

    @property
    def time_s(self) -> float:
        """Station (= plant) time, s."""
        return self._time_base_s + self.tick * self.timing.refresh_s

    @property
    def stalled(self) -> bool:
        """True while an injected stall lasts (no answers, no refresh)."""
        return self.stall_until_s is not None and self.time_s < self.stall_until_s

    @property
    def contactor_closed(self) -> bool:
        """Contactor feedback: closed when enabled, not tripped and no e-stop."""
        return bool(self.enabled and not self.estop and not self.watchdog_tripped)

    def watchdog_remaining_s(self) -> float:
        """Station seconds left before the watchdog trips (inf when disabled or tripped)."""
        if self.watchdog_timeout_s == 0 or self.watchdog_tripped:
            return math.inf
        return self.watchdog_timeout_s - (self.time_s - self._watchdog_start_s)

    def true_temperatures(self) -> NDArray[np.float64]:
        """Noiseless plant temperatures at the 14 thermocouple positions, C (for judging a run)."""
        return self.plant.true_sensor_temperatures()

    # --------------------------------------------------------- writes (bus semantics)
    def write_duty_counts(self, counts: ArrayLike, start: int = 0) -> None:
        """Write duty registers ``start..start+len-1`` (0.01 % counts); all or nothing.

        Raises StationValueError (nothing changed) for a count outside 0..10000
        or a range outside U1..U20. While tripped the write is accepted and the
        duties stay 0.
        """
        c = np.asarray(counts, dtype=np.int64).ravel()
        start = int(start)
        if start < 0 or start + c.size > N_HEATERS or c.size == 0:
            raise StationValueError(f"duty registers {start}..{start + c.size - 1} outside U1..U{N_HEATERS}",
                                    where="duties")
        bad = np.flatnonzero((c < 0) | (c > DUTY_FULL_COUNTS))
        if bad.size:
            raise StationValueError(
                "duty counts outside 0..10000: " + ", ".join(f"U{start + i + 1}={c[i]}" for i in bad),
                where="duties")
        if not self.watchdog_tripped:
            self.duty_counts[start:start + c.size] = c

    def set_enable(self, enabled: bool) -> None:
        """Write the master heater enable; enabling is ignored while tripped or e-stopped."""
        if enabled and (self.watchdog_tripped or self.estop):
            return
        self.enabled = bool(enabled)

    def set_watchdog_timeout(self, timeout_s: int) -> None:
        """Write the watchdog timeout (s, 0 disables, uint16); restarts the timer."""
        t = int(timeout_s)
        if not 0 <= t <= UINT16_MAX:
            raise StationValueError(f"watchdog timeout {timeout_s} outside 0..65535 s", where="watchdog timeout")
        if "watchdog_timeout_ignored" in self.misbehaviours:
            return
        self.watchdog_timeout_s = t
        self._watchdog_start_s = self.time_s

    def kick_watchdog(self) -> None:
        """The kick code was written: restart the watchdog timer (no effect on a trip)."""
        if not self.watchdog_tripped:
            self._watchdog_start_s = self.time_s

    def reset_watchdog(self) -> None:
        """The reset code was written: clear the latch and restart the timer (outputs stay off)."""
        self.watchdog_tripped = False
        self._watchdog_start_s = self.time_s
        self._refresh_flags()

    # -------------------------------------------------------------- faults
    def set_sensor_fault(self, channel: int, kind: SensorFaultKind | None, *, drift_c_per_s: float = 0.0) -> None:
        """Inject (or clear with None) a thermocouple fault on channel 1..14."""
        if not 1 <= int(channel) <= N_TEMPERATURES:
            raise ValueError(f"thermocouple channel must be 1..{N_TEMPERATURES}, got {channel}")
        k = int(channel) - 1
        if kind is None:
            self.sensor_faults.pop(k, None)
        elif kind in ("open", "short", "stuck", "drift"):
            self.sensor_faults[k] = SensorFault(kind, self.time_s, int(self.image.temperature_counts[k]),
                                                float(drift_c_per_s))
        else:
            raise ValueError(f"unknown sensor fault {kind!r}; expected open, short, stuck, drift or None")
        self._refresh_image()

    def set_heater_fault(self, heater: str | int, fault: Literal["open", "stuck_on"] | None) -> None:
        """Make heater ``heater`` (id "U7" or index 0..19) open circuit, stuck on, or healthy (None)."""
        i = self.plant.mold.heater_ids.index(heater) if isinstance(heater, str) else int(heater)
        if not 0 <= i < N_HEATERS:
            raise ValueError(f"heater index must be 0..{N_HEATERS - 1}, got {heater}")
        if fault is None:
            self.heater_faults.pop(i, None)
        elif fault in ("open", "stuck_on"):
            self.heater_faults[i] = fault
        else:
            raise ValueError(f"unknown heater fault {fault!r}; expected open, stuck_on or None")

    def set_estop(self, pressed: bool) -> None:
        """Press (True) or release the emergency stop; pressing drops the enable."""
        self.estop = bool(pressed)
        if self.estop:
            self.enabled = False
        self._refresh_flags()

    def stall(self, duration_s: float) -> None:
        """Freeze the station for ``duration_s`` station seconds: no answers, no input refresh."""
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"stall duration must be > 0 s, got {duration_s}")
        self.stall_until_s = self.time_s + float(duration_s)

    def power_cycle(self) -> None:
        """Switch the station off and on: defaults restored (enable 0, watchdog 10 s, heartbeat 0).

        The plant, the heater and sensor faults and the e-stop button are physical and stay.
        """
        self.power_cycles += 1
        self.stall_until_s = None
        self.answer_mode = "normal"
        broken_hr30 = "watchdog_timeout_ignored" in self.misbehaviours
        self.misbehaviours = {"watchdog_timeout_ignored": 0.0} if broken_hr30 else {}
        self._restore_defaults()
        if broken_hr30:
            self.watchdog_timeout_s = 0
        self._refresh_image()

    def set_answer_mode(self, mode: AnswerMode, *, code: int = DEFAULT_ANSWER_EXCEPTION_CODE) -> None:
        """Make the transports answer normally, with exception ``code``, or with garbage bytes."""
        if mode not in ("normal", "exception", "garbage"):
            raise ValueError(f"answer mode must be normal, exception or garbage, got {mode!r}")
        self.answer_mode = mode
        self.answer_code = int(code)

    def set_misbehaviour(self, kind: Misbehaviour, on: bool = True, *, code: int = DEFAULT_ANSWER_EXCEPTION_CODE,
                         duty: float = DEFAULT_FORCED_DUTY) -> None:
        """Make the station misbehave as ``kind`` (:data:`MISBEHAVIOURS`) from now on, or stop (``on=False``).

        ``code``: the exception of ``refuse_output_writes``; ``duty``: what ``force_outputs_on`` drives.
        A power cycle ends every misbehaviour but ``watchdog_timeout_ignored`` (a broken HR 30 stays broken).
        """
        if kind not in MISBEHAVIOURS:
            raise ValueError(f"unknown misbehaviour {kind!r}; known: {', '.join(MISBEHAVIOURS)}")
        if not on:
            self.misbehaviours.pop(kind, None)
            return
        if kind == "force_outputs_on" and not (math.isfinite(duty) and 0.0 < duty <= 1.0):
            raise ValueError(f"force_outputs_on duty must be within (0, 1], got {duty}")
        self.misbehaviours[kind] = float(code if kind == "refuse_output_writes" else duty)
        if kind == "watchdog_timeout_ignored":
            self.watchdog_timeout_s = 0
            self._watchdog_start_s = self.time_s
        if kind == "force_outputs_on":
            self._force_outputs()

    def output_write_refusal(self) -> int | None:
        """The exception code a duty or enable write gets now (``refuse_output_writes``), else None."""
        code = self.misbehaviours.get("refuse_output_writes")
        return None if code is None else int(code)

    def _force_outputs(self) -> None:
        """A second master: enable on and every duty at the forced duty (ignored while tripped or e-stopped)."""
        duty = self.misbehaviours.get("force_outputs_on")
        if duty is None or self.watchdog_tripped or self.estop:
            return
        self.enabled = True
        self.duty_counts[:] = int(round(duty * DUTY_FULL_COUNTS))

    def override_image(self, image: InputImage) -> None:
        """Publish ``image`` as the input image until the next refresh (tests of the encoding)."""
        self.image = image

    # --------------------------------------------------------------- clock
    def advance(self, dt_s: float) -> int:
        """Move station time forward by ``dt_s`` s (whole 100 ms ticks; the rest carries over).

        Returns the number of ticks processed.
        """
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"advance needs a finite dt >= 0 s, got {dt_s}")
        self._carry_s += float(dt_s)
        n = int(math.floor(self._carry_s / self.timing.refresh_s + _TICK_EPS))
        self._carry_s = max(0.0, self._carry_s - n * self.timing.refresh_s)
        for _ in range(n):
            self._tick()
        return n

    def _physical_duties(self) -> NDArray[np.float64]:
        """Duties the heaters actually see this tick (faults applied, contactor open -> 0)."""
        if not self.contactor_closed:
            return np.zeros(N_HEATERS)
        u = self._latched_duty.copy()
        for i, f in self.heater_faults.items():
            u[i] = 0.0 if f == "open" else 1.0
        return u

    def _tick(self) -> None:
        self.tick += 1
        now = self.time_s
        if self.watchdog_timeout_s > 0 and not self.watchdog_tripped \
                and now - self._watchdog_start_s >= self.watchdog_timeout_s - _TICK_EPS:
            self._trip()
        if "force_outputs_on" in self.misbehaviours:
            self._force_outputs()
        self._cycle_sum += self._physical_duties()
        if self.tick % self._ticks_per_cycle == 0:
            self._end_pwm_cycle()
        stalled = self.stalled
        if self.stall_until_s is not None and not stalled:
            self.stall_until_s = None
        if self.tick % self._ticks_per_beat == 0 and not stalled and "freeze_heartbeat" not in self.misbehaviours:
            self.heartbeat = (self.heartbeat + 1) % HEARTBEAT_MODULUS
        if not stalled:
            self._refresh_image()
        for listener in self.tick_listeners:
            listener(self)

    def _trip(self) -> None:
        self.watchdog_tripped = True
        self.enabled = False
        self.duty_counts[:] = 0

    def _end_pwm_cycle(self) -> None:
        mean = self._cycle_sum / self._ticks_per_cycle
        self.current_counts = currents_to_counts(mean * self._full_power_w / self.timing.supply_v)
        self._pending_sum += mean
        self._pending_cycles += 1
        if self._pending_cycles >= self.plant_cycles_per_step:
            self.plant.step(np.clip(self._pending_sum / self._pending_cycles, 0.0, 1.0),
                            self._pending_cycles * self.timing.pwm_cycle_s)
            self._pending_sum[:] = 0.0
            self._pending_cycles = 0
        self._latched_duty = counts_to_duties(self.duty_counts)
        self._cycle_sum[:] = 0.0

    def _temperature_counts(self) -> NDArray[np.int64]:
        readings = self.plant.readings()
        counts = encode_temperatures(readings)
        counts = np.where(self.fitted, counts, TEMP_OPEN_COUNT)
        for k, f in self.sensor_faults.items():
            if f.kind == "open":
                counts[k] = TEMP_OPEN_COUNT
            elif f.kind == "short":
                counts[k] = TEMP_SHORT_COUNT
            elif f.kind == "stuck":
                counts[k] = f.stuck_count
            else:
                counts[k] = encode_temperatures(readings[k] + f.drift_c_per_s * (self.time_s - f.since_s))
        return counts

    def _refresh_image(self) -> None:
        counts = self._temperature_counts()
        self.image = InputImage(
            temperature_counts=tuple(counts.tolist()),
            fault_mask=int(np.dot(status_codes(counts) != 0, self._bit_weights)),
            current_counts=tuple(self.current_counts.tolist()),
            heartbeat=self.heartbeat,
            watchdog_tripped=self.watchdog_tripped,
            contactor_closed=self.contactor_closed,
            estop_pressed=self.estop,
            enabled=self.enabled,
        )

    def _refresh_flags(self) -> None:
        """Discrete flags follow at once (they are wired inputs, not sampled channels)."""
        self.image = self.image.with_(watchdog_tripped=self.watchdog_tripped,
                                      contactor_closed=self.contactor_closed,
                                      estop_pressed=self.estop, enabled=self.enabled)


def build_station_model(scenario: str | StationScenario | None = "S1", *,
                        settings: PlantSettings | None = None, resolution: str = "test", seed: int = 0,
                        plant_state: dict | None = None, timing: StationTiming | None = None,
                        plant_cycles_per_step: int = 1) -> StationModel:
    """A station over a fresh plant set up for a scenario of scenarios.md.

    Parameters
    ----------
    scenario : "S1", "S2", a :class:`StationScenario`, or None (plain plant).
    settings : plant settings (the scenario's cavity overrides theirs).
    resolution, seed : used when ``settings`` is None.
    plant_state : a saved :meth:`ThermalPlant.get_state` to resume from.
    """
    sc = SCENARIOS[scenario] if isinstance(scenario, str) else (scenario or StationScenario())
    if isinstance(scenario, str) and scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; known: {sorted(SCENARIOS)}")
    base = settings or PlantSettings(resolution=resolution, seed=seed)
    plant = ThermalPlant(None, replace(base, cavity=sc.cavity))
    if plant_state is not None:
        plant.set_state(plant_state)
    if sc.injection_s is not None and plant_state is None:
        plant.schedule_injection(sc.injection_s)
    fitted = np.arange(N_TEMPERATURES) < sc.fitted
    return StationModel(plant, timing=timing, fitted=fitted, plant_cycles_per_step=plant_cycles_per_step)


class ModelClock:
    """Drives a :class:`StationModel` from the wall clock at ``time_scale`` plant s per wall s.

    Parameters
    ----------
    model : the station model.
    time_scale : plant seconds per wall second (S).
    tick_wall_s : wall period of the driving task, s.
    on_advance : callbacks called after each advance (e.g. a CAN node sending frames).
    """

    def __init__(self, model: StationModel, *, time_scale: float = 1.0, tick_wall_s: float = 0.005,
                 on_advance: list[Callable[[], Any]] | None = None) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        self.model = model
        self.time_scale = float(time_scale)
        self.tick_wall_s = float(tick_wall_s)
        self.on_advance = list(on_advance or [])
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        """Start the driving task in the running loop."""
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self._run(), name="station-model-clock")

    async def stop(self) -> None:
        """Stop the driving task."""
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None

    async def _run(self) -> None:
        last = time.monotonic()
        while True:
            await asyncio.sleep(self.tick_wall_s)
            now = time.monotonic()
            self.model.advance((now - last) * self.time_scale)
            last = now
            for cb in self.on_advance:
                cb()


class SimOptions(BackendOptions):
    """The options a configuration may give the "sim" backend (``station.options``).

    The keyword arguments of :class:`SimStation` that a file can set, with the same defaults: the
    scenario of the simulated plant (one of :data:`SCENARIOS`) and its resolution. The watchdog
    timeout and the time scale are the daemon's (``station.watchdog_timeout_s``, ``service.time_scale``).
    """

    scenario: str | None = "S1"
    resolution: str = "test"
    stale_after_s: float = Field(default=DEFAULT_STALE_AFTER_S, gt=0)

    @field_validator("scenario")
    @classmethod
    def _scenario(cls, v: str | None) -> str | None:
        if v is not None and v not in SCENARIOS:
            raise ValueError(f"unknown scenario {v!r}; known: {', '.join(sorted(SCENARIOS))}")
        return v

    @field_validator("resolution")
    @classmethod
    def _resolution(cls, v: str) -> str:
        if v not in RESOLUTIONS:
            raise ValueError(f"unknown resolution {v!r}; known: {', '.join(sorted(RESOLUTIONS))}")
        return v


class SimStation:
    """In-process backend "sim": the :class:`~rtmd.drivers.station.Station` protocol over a StationModel.

    Same semantics as the bus backends: values pass through the raw counts of
    the input image and the duty registers, the watchdog is armed on connect
    and re-armed when a station restart (power cycle) is seen, a frozen
    heartbeat raises StaleDataError, a stalled station StationTimeout, the
    answer modes StationExceptionReply / StationProtocolError.

    Parameters
    ----------
    model : the station model (default: ``build_station_model(scenario, resolution=...)``).
    scenario, resolution : used when ``model`` is None.
    watchdog_timeout_s : timeout armed on connect, station s.
    stale_after_s : heartbeat freshness limit, station s.
    time_scale : if given, a :class:`ModelClock` drives the model at this scale
        while connected; otherwise the owner advances the model explicitly.
    """

    #: What a configuration file may set (``station.options``).
    OPTIONS: ClassVar[type[BackendOptions]] = SimOptions

    def __init__(self, model: StationModel | None = None, *, scenario: str | None = "S1",
                 resolution: str = "test", watchdog_timeout_s: float = 10.0,
                 stale_after_s: float = DEFAULT_STALE_AFTER_S, time_scale: float | None = None) -> None:
        self.model = model or build_station_model(scenario, resolution=resolution)
        self.watchdog_timeout_s = int(round(watchdog_timeout_s))
        self._monitor = HeartbeatMonitor(stale_after_s=stale_after_s)
        self._clock = None if time_scale is None else ModelClock(self.model, time_scale=time_scale)
        self.connected = False
        self.rearms = 0

    def _answer(self, where: str) -> None:
        m = self.model
        if not self.connected:
            raise StationConnectionError("sim station not connected", where=where)
        if m.stalled:
            raise StationTimeout("simulated station does not answer (stalled)", where=where)
        if m.answer_mode == "exception":
            raise StationExceptionReply("simulated station answered an exception", code=m.answer_code, where=where)
        if m.answer_mode == "garbage":
            raise StationProtocolError("simulated station answered garbage", where=where)

    async def connect(self) -> None:
        """Connect (in-process: always succeeds) and arm the watchdog."""
        self.connected = True
        self._monitor.reset()
        if self._clock is not None:
            self._clock.start()
        await self.arm_watchdog(self.watchdog_timeout_s)

    async def close(self) -> None:
        """Disconnect (stops the model clock if this station drives it)."""
        self.connected = False
        if self._clock is not None:
            await self._clock.stop()

    async def read_inputs(self) -> InputSnapshot:
        """One consistent snapshot of the input image, in engineering units."""
        self._answer("inputs")
        m = self.model
        read_back = m.watchdog_timeout_s
        restarted = read_back != self.watchdog_timeout_s
        verdict = self._monitor.observe(m.image.heartbeat, m.time_s)
        if restarted or verdict.restarted:
            self.rearms += 1
            await self.arm_watchdog(self.watchdog_timeout_s)
        extra: dict[str, Any] = {"station_restarted": restarted or verdict.restarted}
        if m.plant.settings.cavity != "empty":  # the plant reports the resin's cure (records, run summary)
            extra["degree_of_cure"] = m.plant.degree_of_cure()
        return decode_image(m.image, received_at=m.time_s, extra=extra, watchdog_timeout_s=float(read_back),
                            watchdog_expected_s=float(self.watchdog_timeout_s))

    async def read_duties(self) -> NDArray[np.float64]:
        """The 20 duty registers read back, 0..1."""
        self._answer("duties read-back")
        return counts_to_duties(self.model.duty_counts)

    def _refuse_output_write(self, where: str) -> None:
        code = self.model.output_write_refusal()
        if code is not None:
            raise StationExceptionReply("simulated station refused the output write", code=code, where=where)

    async def write_duties(self, duties: NDArray[np.float64]) -> None:
        """Write all 20 duties (0..1) at once."""
        u = validate_duties(duties)
        self._answer("duties")
        self._refuse_output_write("duties")
        self.model.write_duty_counts(duties_to_counts(u))

    async def set_enable(self, enabled: bool) -> None:
        """Drive the master heater enable."""
        self._answer("enable")
        self._refuse_output_write("enable")
        self.model.set_enable(bool(enabled))

    async def arm_watchdog(self, timeout_s: float) -> None:
        """Write the watchdog timeout (whole station seconds, 0 disables)."""
        t = int(round(timeout_s))
        if not 0 <= t <= UINT16_MAX:
            raise StationValueError(f"watchdog timeout {timeout_s} s outside 0..65535", where="watchdog timeout")
        self._answer("watchdog timeout")
        self.watchdog_timeout_s = t
        self.model.set_watchdog_timeout(t)

    async def kick_watchdog(self) -> None:
        """Restart the station's watchdog."""
        self._answer("watchdog kick")
        self.model.kick_watchdog()

    async def reset_watchdog(self) -> None:
        """Clear a watchdog trip (outputs stay off until re-enabled)."""
        self._answer("watchdog reset")
        self.model.reset_watchdog()
