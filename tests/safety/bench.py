"""A closed-loop bench for the safety tests: plant + emulated station + proportional controller.

The plant (:class:`rtmd.plant.thermal.ThermalPlant`) is stepped one supervision
tick at a time; the station is emulated as the contract describes it
(``shared/spec/io-map.md``): readings in 0.1 C with a status per channel, load
currents as the mean over the last *completed* 2 s PWM cycle at 230 V, a
heartbeat that counts station seconds, contactor feedback following the enable.
A proportional controller follows an S1- or S2-like reference (2 C/min ramps,
holds) with the same duty on every heater, clipped to 0..1 (saturation).

Faults are injected through the hooks (``sensor_hook``, ``current_hook``, the
plant's heater faults, the station flags) so each test exercises one interlock
against a realistic trace.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rtmd.drivers.station import ChannelStatus, InputSnapshot
from rtmd.mold import Mold, reference_mold
from rtmd.plant.thermal import PlantSettings, ThermalPlant
from rtmd.safety.interlocks import SafetyVerdict, SupervisionInput, Supervisor

__all__ = ["Profile", "S1", "S2", "StationBench", "first", "run_hooked"]

RAMP_C_PER_S = 2.0 / 60.0
SUPPLY_V = 230.0
PWM_CYCLE_S = 2.0
#: Proportional gain of the bench controller, duty per C (stable against the ~60 s heater-to-sensor lag).
KP_PER_C = 0.25


@dataclass(frozen=True)
class Profile:
    """Piecewise reference: segments of (end time s, target C); ramps at 2 C/min, then holds."""

    segments: tuple[tuple[float, float], ...]
    start_c: float
    end_s: float

    def at(self, t: float) -> tuple[float, bool]:
        """(reference C, in_ramp) at time t."""
        ref, t0 = self.start_c, 0.0
        for t_end, target in self.segments:
            t_reach = t0 + abs(target - ref) / RAMP_C_PER_S
            if t < t_reach:
                return ref + math.copysign(RAMP_C_PER_S * (t - t0), target - ref), True
            if t < t_end:
                return target, False
            ref, t0 = target, t_end
        return ref, False


#: S1: ramp to 120, hold to 10000 s, ramp to 180, hold to 20000 s (shared/spec/scenarios.md).
S1 = Profile(((10000.0, 120.0), (20000.0, 180.0)), 23.0, 20000.0)
#: S2: ramp to 120, hold to 6600 s (release at 6000 s, injection 6000..6600 s), ramp to 185, hold 7200 s.
S2 = Profile(((6600.0, 120.0), (15750.0, 185.0)), 23.0, 15750.0)


@dataclass
class StationBench:
    """Plant + emulated station + P controller, one supervision tick per :meth:`tick`."""

    profile: Profile = S1
    resolution: str = "coarse"
    cavity: str = "empty"
    tick_s: float = 1.0
    seed: int = 0
    fitted: tuple[int, ...] | None = None
    injection_s: float | None = None
    #: factor on every heater's power (0.9: a supply 5 % low; full power then ramps < 2 C/min at 180 C)
    power_scale: float = 1.0
    mold: Mold = field(default_factory=reference_mold)
    #: (t, readings, status) -> (readings, status): sensor faults
    sensor_hook: Callable[[float, NDArray[np.float64], list[ChannelStatus]],
                          tuple[NDArray[np.float64], list[ChannelStatus]]] | None = None
    #: (t, currents) -> currents: current-measurement faults
    current_hook: Callable[[float, NDArray[np.float64]], NDArray[np.float64]] | None = None

    def __post_init__(self) -> None:
        self.plant = ThermalPlant(self.mold, PlantSettings(resolution=self.resolution, cavity=self.cavity,
                                                           seed=self.seed, heater_power_scale=self.power_scale))  # type: ignore[arg-type]
        if self.injection_s is not None:
            self.plant.schedule_injection(self.injection_s)
        n = self.plant.n_heaters
        self.t = 0.0
        self.duties = np.zeros(n)
        self.enabled = True
        self.heaters_off = False
        self.excluded: tuple[int, ...] = ()
        self.masked: tuple[int, ...] = ()
        self.estop = False
        self.watchdog_tripped = False
        self.heartbeat_frozen = False
        self.contactor_stuck: bool | None = None
        self.bus_down = False
        self.force_duties: NDArray[np.float64] | None = None
        #: ticks at which the P controller's duty was clipped at 1 (ramp at saturation)
        self.saturated_ticks = 0
        self._heartbeat = 0
        self._power_log: list[tuple[float, NDArray[np.float64]]] = []
        self.control_idx = self.mold.control_indices
        self.last_readings = self.plant.readings()

    # ---------------------------------------------------------------- station
    def _currents(self) -> NDArray[np.float64]:
        """Mean current over the last completed PWM cycle, A."""
        c_end = math.floor(self.t / PWM_CYCLE_S + 1e-9) * PWM_CYCLE_S
        rows = [p for (te, p) in self._power_log if c_end - PWM_CYCLE_S < te - 1e-9 and te <= c_end + 1e-9]
        self._power_log = [(te, p) for (te, p) in self._power_log if te > c_end - 2 * PWM_CYCLE_S]
        if not rows:
            return np.zeros(self.plant.n_heaters)
        return np.mean(rows, axis=0) / SUPPLY_V

    def _snapshot(self) -> InputSnapshot:
        y = self.plant.readings()
        status = [ChannelStatus.OK] * len(y)
        if self.fitted is not None:
            for i in range(len(y)):
                if i not in self.fitted:
                    status[i] = ChannelStatus.OPEN
        if self.sensor_hook is not None:
            y, status = self.sensor_hook(self.t, y.copy(), list(status))
        y = np.where([s == ChannelStatus.OK for s in status], y, np.nan)
        self.last_readings = y
        cur = self._currents()
        if self.current_hook is not None:
            cur = self.current_hook(self.t, cur.copy())
        contactor = self.enabled if self.contactor_stuck is None else self.contactor_stuck
        mask = sum(1 << i for i, s in enumerate(status) if s != ChannelStatus.OK)
        return InputSnapshot(
            temperatures_c=y, status=tuple(status), fault_mask=mask, currents_a=cur,
            heartbeat=self._heartbeat % 65536, watchdog_tripped=self.watchdog_tripped,
            contactor_closed=contactor, estop_pressed=self.estop, enabled=self.enabled,
        )

    # ---------------------------------------------------------------- loop
    def tick(self) -> SupervisionInput:
        """Advance the plant one tick with the duties in force; return what the supervisor sees."""
        applied = self.duties if self.enabled else np.zeros_like(self.duties)
        self.plant.step(applied, self.tick_s)
        self.t += self.tick_s
        self._power_log.append((self.t, self.plant.last_power_w.copy()))
        if not self.heartbeat_frozen:
            self._heartbeat = int(self.t)
        snap = None if self.bus_down else self._snapshot()
        ref, ramp = self.profile.at(self.t)
        return SupervisionInput(t_s=self.t, snapshot=snap, duties=self.duties.copy(), enabled=self.enabled,
                                reference_c=ref, in_ramp=ramp)

    def control(self, verdict: SafetyVerdict | None = None) -> None:
        """The daemon's reaction and the P controller's next duties (same duty on every heater)."""
        if verdict is not None:
            self.heaters_off = verdict.heaters_off
            self.excluded = verdict.excluded_heaters
            self.masked = verdict.masked_sensors
        if self.heaters_off:
            self.duties = np.zeros_like(self.duties)
            self.enabled = False
            return
        ref, _ = self.profile.at(self.t + self.tick_s)
        ctrl = [i for i in self.control_idx if i not in self.masked]
        y = self.last_readings[ctrl]
        y = y[np.isfinite(y)]
        u = float(np.clip(KP_PER_C * (ref - y.mean()), 0.0, 1.0)) if y.size else 0.0
        self.saturated_ticks += u >= 1.0
        d = np.full(self.plant.n_heaters, u)
        d[list(self.excluded)] = 0.0
        self.duties = d if self.force_duties is None else self.force_duties.copy()

    def run(self, supervisor, until_s: float, *, stop_on_trip: bool = False) -> list[SafetyVerdict]:
        """Tick until ``until_s`` (plant s); return every verdict."""
        out = []
        while self.t < until_s - 1e-9:
            v = supervisor.evaluate(self.tick())
            out.append(v)
            self.control(v)
            if stop_on_trip and v.heaters_off:
                break
        return out


def first(verdicts, code, source=None):
    """(index, verdict) of the first verdict with an active alarm ``code`` (and ``source``), or (None, None)."""
    for k, v in enumerate(verdicts):
        if v.has(code, source):
            return k, v
    return None, None


def run_hooked(bench: StationBench, sv: Supervisor, n_ticks: int, *, on_input=None):
    """Tick ``n_ticks`` times; ``on_input(inp) -> inp`` may alter what the supervisor sees."""
    out = []
    for _ in range(n_ticks):
        inp = bench.tick()
        if on_input is not None:
            inp = on_input(inp)
        v = sv.evaluate(inp)
        out.append(v)
        bench.control(v)
    return out
