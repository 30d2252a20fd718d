"""The commissioning run: check and excitation on the mold through its station and its interlocks.

:class:`CommissioningRunner` drives one station (the same driver as the daemon:
``open_station`` from the configuration, or a SimStation in tests) on a plant
clock (:class:`ExplicitClock` advances a simulated station in lock step;
:class:`ScaledClock` follows the wall clock at a time scale, as ``rtmd run``).

Every supervision period (plant s) it reads the station, runs the safety
:class:`~rtmd.safety.interlocks.Supervisor` on the read with the duties and
enable written last (as the daemon does: the interval closes on the duties in
force), applies the :class:`~rtmd.commissioning.excitation.TemperatureGuard`,
writes the duties the plan wants (excluded heaters at 0, the enable on only
while some duty is), and kicks the watchdog. Any trip, a failed read past the
bus-loss timeout, or a stop request ends with every heater off, confirmed by
reading the station back (:meth:`CommissioningRunner.heaters_off_confirmed`). At
start the heaters are written off and a latched station watchdog (left by the
previous stop: nobody kicked it) is reset, as an operator's reset would.

The plan, in control periods of Ts:

==========  =====================================================================
rest        :data:`REST_PERIODS`, heaters off: channel status and levels
currents    each heater alone at the check duty for one check window
pulses      each heater alone at full duty for one period (faces in turn)
tail        :data:`TAIL_PERIODS` periods off
excitation  the profile of :func:`~rtmd.commissioning.excitation.plan_excitation`
==========  =====================================================================

Heater faults and sensor status faults stop the run after the currents; the
thermal sensor check (swaps, no response) after the tail. Progress is saved
in the output folder at every period (``progress.json``, ``data.npz``,
``fine.npz``, atomically); ``resume=True`` continues a stopped excitation in
a new segment (a stop during the check restarts the check).

Units: C, s (plant), duty 0..1, A.
"""
from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rtmd.commissioning.checks import (
    CURRENT_CHECK_DUTY,
    CheckReport,
    check_heater_currents,
    check_heater_outputs,
    check_sensors,
)
from rtmd.commissioning.data import Segment, load_segments, save_segments
from rtmd.commissioning.excitation import ExcitationController, TemperatureGuard, plan_excitation
from rtmd.commissioning.greybox import levels_at_rest
from rtmd.core.atomic import atomic_open, write_text_atomic
from rtmd.drivers.station import N_HEATERS, ChannelStatus, InputSnapshot, Station, StationError
from rtmd.model.excitation import ExcitationDesign
from rtmd.model.rom import ReducedOrderModel
from rtmd.mold import Mold
from rtmd.safety.alarms import Severity
from rtmd.safety.interlocks import SupervisionInput, Supervisor
from rtmd.safety.settings import SafetySettings

__all__ = [
    "CommissionSettings",
    "RunOutcome",
    "PlantClock",
    "ExplicitClock",
    "ScaledClock",
    "CommissioningRunner",
    "commission",
    "REST_PERIODS",
    "TAIL_PERIODS",
    "CURRENT_CHECK_S",
    "PROGRESS_FILE",
    "DATA_FILE",
    "FINE_FILE",
    "DEFAULT_BUDGET_H",
    "DEFAULT_MAX_C",
]

#: Default budget, plant hours (heat-up included).
DEFAULT_BUDGET_H = 12.0
#: Default highest reading allowed, C.
DEFAULT_MAX_C = 185.0
#: Control periods at rest before the first pulse.
REST_PERIODS = 2
#: Control periods with the heaters off after the last pulse.
TAIL_PERIODS = 3
#: Shortest current-check window per heater, plant s (five 2 s PWM cycles).
CURRENT_CHECK_S = 10.0
#: The mean current is taken over the last this fraction of a heater's check window.
CURRENT_SETTLED_FRACTION = 0.5
#: Files in the output folder.
PROGRESS_FILE = "progress.json"
DATA_FILE = "data.npz"
FINE_FILE = "fine.npz"
#: Version of the progress file layout.
PROGRESS_VERSION = 1
#: Seconds per hour.
HOUR_S = 3600.0
#: Time after the heaters-off write before the station is read back: PWM cycles to let the
#: currents show it (the station reports the last complete cycle).
OFF_CONFIRM_PWM_CYCLES = 3


class PlantClock(Protocol):
    """Plant time: ``now()`` in s, ``sleep_until(t)`` returns at plant time >= t."""

    def now(self) -> float: ...
    async def sleep_until(self, t_s: float) -> None: ...


class ExplicitClock:
    """Lock-step clock over a simulated station model: sleeping advances the model (tests, benchmarks)."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def now(self) -> float:
        """Station time, s."""
        return float(self.model.time_s)

    async def sleep_until(self, t_s: float) -> None:
        """Advance the model to ``t_s``."""
        dt = t_s - self.now()
        if dt > 0:
            self.model.advance(dt)


class ScaledClock:
    """Plant time from the monotonic clock at ``time_scale`` plant s per wall s (as ``rtmd run``)."""

    def __init__(self, time_scale: float, *, t0_s: float = 0.0) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time scale must be > 0, got {time_scale}")
        self.time_scale = float(time_scale)
        self._t0 = float(t0_s)
        self._m0 = time.monotonic()

    def now(self) -> float:
        """Plant s since the clock's origin."""
        return self._t0 + (time.monotonic() - self._m0) * self.time_scale

    async def sleep_until(self, t_s: float) -> None:
        """Sleep the wall time until plant time ``t_s``."""
        dt = (t_s - self.now()) / self.time_scale
        if dt > 0:
            await asyncio.sleep(dt)


@dataclass(frozen=True)
class CommissionSettings:
    """What to run: budget, temperature limit, periods, seeds.

    Attributes
    ----------
    budget_s : plant time of the whole experiment (check + excitation), s.
    max_c : no reading may exceed this, C.
    Ts_s : control (sample) period, s (the ROM's).
    supervision_s : supervision period, s.
    bus_loss_timeout_s : reads may fail this long before it is a trip, s.
    seed : seed of the per-heater perturbation.
    ambient_c : the ambient if the operator gives it, C (None: estimated at rest).
    unfitted : channel ids not fitted.
    current_window_s : heater-current lag allowance of the safety settings, s.
    supply_v : heater supply voltage, V.
    """

    budget_s: float = DEFAULT_BUDGET_H * HOUR_S
    max_c: float = DEFAULT_MAX_C
    Ts_s: float = 200.0
    supervision_s: float = 1.0
    bus_loss_timeout_s: float = 5.0
    seed: int = 1
    ambient_c: float | None = None
    unfitted: tuple[str, ...] = ()
    current_window_s: float = 4.5
    supply_v: float = 230.0

    @property
    def check_window_s(self) -> float:
        """Each heater's current-check window, s: long enough for the current to settle twice over."""
        return max(CURRENT_CHECK_S, 2.0 * self.current_window_s + 2.0 * self.supervision_s)


@dataclass
class RunOutcome:
    """How the run ended and what it gathered.

    Attributes
    ----------
    status : "complete", "stopped", "tripped", "wiring fault", "bus lost" ("failed" is only saved in
        the progress file: the error propagates).
    reason : why it ended (trip messages, stop reason, the wiring faults).
    segments : the Ts data gathered (all segments of the run, resumed ones included).
    checks : the check tables (None if the check did not finish).
    levels_c, levels_se_c : levels at rest and their errors, C.
    heaters_off : the read-back after the final heaters-off (confirmed, enabled, max current A).
    plant_s : plant time of the experiment so far (every segment), s.
    wall_s : wall time of this call, s.
    hottest_c : highest reading seen, C.
    guard_cuts : how often the temperature guard cut the duties.
    design : the excitation design (dict).
    """

    status: str
    reason: str
    segments: list[Segment]
    checks: CheckReport | None
    levels_c: NDArray[np.float64] | None
    levels_se_c: NDArray[np.float64] | None
    heaters_off: dict = field(default_factory=dict)
    plant_s: float = 0.0
    wall_s: float = 0.0
    hottest_c: float = -math.inf
    guard_cuts: int = 0
    design: dict = field(default_factory=dict)
    electrical_ratio: NDArray[np.float64] | None = None


class _Stop(Exception):
    def __init__(self, status: str, reason: str) -> None:
        super().__init__(reason)
        self.status = status
        self.reason = reason


class CommissioningRunner:
    """Runs the check and the excitation (module docstring).

    Parameters
    ----------
    station : the I/O station (not connected yet).
    mold : the mold definition. prior : the FE-derived ROM (the check's prediction).
    safety : the ``[safety]`` settings as the supervisor runs them (tick = supervision period).
    settings : :class:`CommissionSettings`.
    out_dir : folder of the progress files.
    clock : plant clock.
    stop : set it to stop (heaters off, progress saved).
    """

    def __init__(self, *, station: Station, mold: Mold, prior: ReducedOrderModel, safety: SafetySettings,
                 settings: CommissionSettings, out_dir: str | Path, clock: PlantClock,
                 stop: asyncio.Event | None = None) -> None:
        if settings.max_c >= safety.overtemp_limit_c:
            raise ValueError(f"--max-c {settings.max_c:g} C must be below the safety layer's over-temperature "
                             f"limit safety.overtemp_limit_c = {safety.overtemp_limit_c:g} C")
        if abs(prior.Ts_s - settings.Ts_s) > 1e-9:
            raise ValueError(f"the prior ROM has Ts = {prior.Ts_s:g} s, the run uses {settings.Ts_s:g} s")
        self.station = station
        self.mold = mold
        self.prior = prior
        self.safety = safety
        self.s = settings
        self.out = Path(out_dir)
        self.clock = clock
        self.stop = stop or asyncio.Event()
        self.supervisor = Supervisor(safety, mold)
        self.n_u = len(mold.heaters)
        self.ids_y = list(mold.sensor_ids)
        self.ids_u = list(mold.heater_ids)
        self.rated = np.asarray(mold.rated_power_w, dtype=float)
        self.ctrl = list(mold.control_indices)
        self.guard = TemperatureGuard(settings.max_c)
        self.u_written = np.zeros(self.n_u)
        self.enabled = False
        self.umax = np.ones(self.n_u)
        self._last_read_ok: float | None = None
        self._last_sup_t = -math.inf
        self.last_snapshot: InputSnapshot | None = None
        self.watchdog_reset_at_start = False
        # refuse a budget that cannot hold the check and an excitation before touching the mold
        ambient = settings.ambient_c if settings.ambient_c is not None else float(mold.ambient_c)
        left = settings.budget_s - self.n_check_periods * settings.Ts_s
        try:
            plan_excitation(budget_s=left, ambient_c=ambient, max_c=settings.max_c, Ts_s=settings.Ts_s)
        except ValueError as err:
            raise ValueError(f"--budget-h {settings.budget_s / HOUR_S:g} / --max-c {settings.max_c:g}: the check "
                             f"takes {self.n_check_periods * settings.Ts_s / HOUR_S:.2f} h; {err}") from None

    # ------------------------------------------------------------------ plan
    @property
    def pulse_order(self) -> list[int]:
        """Heaters in pulse order: round robin over upper cartridges, lower cartridges and belts.

        Consecutive pulses heat different faces, so no group of sensors sees several in a row (the
        safety layer's runaway check compares the median control-sensor rise with the lumped mold's).
        """
        groups: dict[str, list[int]] = {}
        for j, h in enumerate(self.mold.heaters):
            key = h.kind if h.kind != "cartridge" else ("upper" if (h.z_mm or 0.0) > 0 else "lower")
            groups.setdefault(key, []).append(j)
        lists = list(groups.values())
        order: list[int] = []
        for i in range(max(len(g) for g in lists)):
            order += [g[i] for g in lists if i < len(g)]
        return order

    @property
    def n_current_periods(self) -> int:
        """Control periods of the current check."""
        return int(math.ceil(self.n_u * self.s.check_window_s / self.s.Ts_s))

    @property
    def n_check_periods(self) -> int:
        """Control periods of the whole check (rest, currents, pulses, tail)."""
        return REST_PERIODS + self.n_current_periods + self.n_u + TAIL_PERIODS

    def phase_of(self, k: int) -> str:
        """Phase of period ``k``."""
        if k < REST_PERIODS:
            return "rest"
        k -= REST_PERIODS
        if k < self.n_current_periods:
            return "currents"
        k -= self.n_current_periods
        if k < self.n_u:
            return "pulses"
        k -= self.n_u
        return "tail" if k < TAIL_PERIODS else "excitation"

    def _planned(self, k: int, t_in_s: float) -> NDArray[np.float64]:
        """Duties the plan wants at ``t_in_s`` into check period ``k`` (the excitation has its own)."""
        u = np.zeros(self.n_u)
        ph = self.phase_of(k)
        if ph == "currents":
            t = (k - REST_PERIODS) * self.s.Ts_s + t_in_s
            j = int(t // self.s.check_window_s)
            if j < self.n_u:
                u[j] = CURRENT_CHECK_DUTY
        elif ph == "pulses":
            u[self.pulse_order[k - REST_PERIODS - self.n_current_periods]] = 1.0
        return u

    # ------------------------------------------------------------------ station I/O
    async def _read(self, t: float) -> InputSnapshot | None:
        try:
            snap = await self.station.read_inputs()
        except StationError:
            if self._last_read_ok is None or t - self._last_read_ok >= self.s.bus_loss_timeout_s:
                raise _Stop("bus lost", f"the station has not answered for {self.s.bus_loss_timeout_s:g} s") from None
            return None
        self._last_read_ok = t
        self.last_snapshot = snap
        return snap

    def _supervise(self, t: float, snap: InputSnapshot | None) -> None:
        if t <= self._last_sup_t:
            return
        v = self.supervisor.evaluate(SupervisionInput(t_s=t, snapshot=snap, duties=self.u_written.copy(),
                                                      enabled=self.enabled))
        self._last_sup_t = t
        if v.heaters_off:
            trips = "; ".join(f"{a.code.value}{':' + a.source if a.source else ''}: {a.message}"
                              for a in v.alarms if a.severity is Severity.TRIP)
            raise _Stop("tripped", trips or "safety layer: heaters off")
        self.umax = v.umax

    async def _write(self, u: NDArray[np.float64]) -> None:
        u = np.minimum(np.clip(u, 0.0, 1.0), self.umax)
        if np.array_equal(u, self.u_written) and self.enabled == bool(np.any(u > 0)):
            return
        await self.station.write_duties(u)
        self.u_written = u
        want = bool(np.any(u > 0))
        if want != self.enabled:
            await self.station.set_enable(want)
            self.enabled = want

    async def heaters_off_confirmed(self) -> dict:
        """Zero duties, enable off, then read back after a few PWM cycles: enable, contactor, currents."""
        errors = []
        for step in (lambda: self.station.write_duties(np.zeros(N_HEATERS)), lambda: self.station.set_enable(False)):
            try:
                await step()
            except StationError as err:
                errors.append(str(err))
        self.u_written = np.zeros(self.n_u)
        self.enabled = False
        t_end = self.clock.now() + OFF_CONFIRM_PWM_CYCLES * self.safety.pwm_cycle_s + self.s.current_window_s
        while self.clock.now() < t_end:
            await self.clock.sleep_until(min(t_end, self.clock.now() + self.s.supervision_s))
            try:
                await self.station.kick_watchdog()
            except StationError:
                pass
        try:
            snap = await self.station.read_inputs()
        except StationError as err:
            return {"confirmed": False, "error": str(err), "write_errors": errors}
        near_zero = self.safety.current_near_zero_fraction * self.rated / self.s.supply_v
        max_i = float(np.max(snap.currents_a))
        ok = (snap.enabled is not True) and not snap.contactor_closed and bool(np.all(snap.currents_a <= near_zero))
        return {"confirmed": bool(ok and not errors), "enabled": snap.enabled,
                "contactor_closed": snap.contactor_closed, "max_current_a": max_i, "write_errors": errors}

    # ------------------------------------------------------------------ progress
    def _save(self, state_text: str, segments: list[Segment], fine_t: NDArray[np.float64],
              fine_y: NDArray[np.float64]) -> None:
        """Write the progress files (runs in a worker thread: an fsync must not stall the event loop,
        where a simulated station's clock and the supervision run)."""
        self.out.mkdir(parents=True, exist_ok=True)
        save_segments(self.out / DATA_FILE, segments)
        with atomic_open(self.out / FINE_FILE, "wb") as fh:
            np.savez(fh, t_s=fine_t, readings_c=fine_y)
        write_text_atomic(self.out / PROGRESS_FILE, state_text)

    def _base_state(self) -> dict:
        return {"version": PROGRESS_VERSION, "mold_fingerprint": self.mold.fingerprint(),
                "settings": asdict(self.s), "n_check_periods": self.n_check_periods}

    # ------------------------------------------------------------------ run
    async def run(self, *, resume: bool = False) -> RunOutcome:
        """Run (or resume) the experiment; heaters off confirmed at the end whatever happens."""
        wall0 = time.perf_counter()
        state = self._base_state()
        segments: list[Segment] = []
        fine: dict[str, list] = {"t": [], "y": []}
        k = 0
        if resume:
            state, segments, fine = self._load_progress()
            k = int(state["k"])
            if k < self.n_check_periods:
                k = 0  # a stop during the check restarts the check
                segments, fine = [], {"t": [], "y": []}
        await self.station.connect()
        # start from heaters off; a watchdog latched by the last stop (no kicks while nobody ran) is
        # cleared, as the operator's reset would: starting the command is the operator's request
        await self.station.write_duties(np.zeros(N_HEATERS))
        await self.station.set_enable(False)
        first = await self.station.read_inputs()
        self.watchdog_reset_at_start = bool(first.watchdog_tripped)
        if first.watchdog_tripped:
            await self.station.reset_watchdog()
        # until the run completes or stops on purpose, an exception is a failure (heaters off all the same)
        status, reason = "failed", "unexpected error"
        self.seg_t: list[float] = []
        self.seg_y: list[NDArray[np.float64]] = []
        self.seg_u: list[NDArray[np.float64]] = []
        self.seg_phase: list[str] = []
        checks: CheckReport | None = _checks_from(state.get("checks"))
        levels = None if state.get("levels_c") is None else np.array(state["levels_c"], dtype=float)
        levels_se = None if state.get("levels_se_c") is None else np.array(state["levels_se_c"], dtype=float)
        elec = None if state.get("electrical_ratio") is None else np.array(state["electrical_ratio"], dtype=float)
        # a check restarted by a resume runs on a mold that is no longer at rest: the levels measured
        # at the first attempt's rest (same mold, same sensors) are kept, and the segment is not at rest
        keep_levels = resume and levels is not None
        at_rest = k == 0 and not keep_levels
        controller: ExcitationController | None = None
        if "design" in state and k >= self.n_check_periods:
            controller = ExcitationController.build(_design_from(state["design"]), start_c=state["excitation_start_c"],
                                                    n_inputs=self.n_u, seed=self.s.seed)
            controller.set_state(state["controller"])
        currents: dict[int, list[NDArray[np.float64]]] = {}
        status_at_rest: list[str] = []
        rest_reads: list[NDArray[np.float64]] = []
        pulse_start = np.full(self.n_u, np.nan)
        check_fine0 = len(fine["t"])
        t0 = self.clock.now()
        t_check_end = t0 + self.n_check_periods * self.s.Ts_s if k == 0 else -math.inf
        t_currents = t0 + REST_PERIODS * self.s.Ts_s

        def collect(snap: InputSnapshot | None, t: float) -> None:
            """Keep what the check needs from a read: fine readings, rest readings and status, currents."""
            if snap is None or t > t_check_end + 1e-9:
                return
            y = _readings(snap)
            fine["t"].append(t)
            fine["y"].append(y)
            if t <= t_currents + 1e-9:
                if t > t0:
                    rest_reads.append(y)
                status_at_rest[:] = [_status_name(st) for st in snap.status]
                return
            tt = t - t_currents
            j = int((tt - 1e-9) // self.s.check_window_s)
            settled_s = (1 - CURRENT_SETTLED_FRACTION) * self.s.check_window_s
            if j < self.n_u and tt - j * self.s.check_window_s >= settled_s:
                currents.setdefault(j, []).append(np.asarray(snap.currents_a, dtype=float))

        try:
            t_next = t0
            while True:
                if self.stop.is_set():
                    raise _Stop("stopped", "stop requested")
                phase = self.phase_of(k)
                if phase == "excitation" and controller is None:
                    if checks is None:
                        raise _Stop("stopped", "the check did not complete")
                    assert levels is not None  # measured at rest by the check, before the excitation
                    ambient = self.s.ambient_c if self.s.ambient_c is not None else float(np.nanmedian(levels))
                    design = plan_excitation(budget_s=self.s.budget_s - self.n_check_periods * self.s.Ts_s,
                                             ambient_c=ambient, max_c=self.s.max_c, Ts_s=self.s.Ts_s)
                    start_c = float(np.nanmean(self.seg_y[-1][self.ctrl])) if self.seg_y else ambient
                    controller = ExcitationController.build(design, start_c=start_c, n_inputs=self.n_u,
                                                            seed=self.s.seed)
                    state["design"] = _design_dict(design)
                    state["excitation_start_c"] = start_c
                if controller is not None and controller.done:
                    await self.clock.sleep_until(t_next)
                    self.seg_t.append(t_next)
                    self.seg_y.append(_readings(await self._tick(t_next, None)))
                    status, reason = "complete", ""
                    break
                # ---- sample at the start of period k
                t_k = t_next
                await self.clock.sleep_until(t_k)
                snap = await self._tick(t_k, None)
                collect(snap, t_k)
                y = _readings(snap)
                self.seg_t.append(t_k)
                self.seg_y.append(y)
                if len(self.seg_t) > 1:
                    await self._save_progress(state, segments, fine, k, at_rest, controller, checks, levels,
                                              levels_se, elec)
                if phase == "excitation":
                    assert controller is not None
                    mean_ctrl = float(np.nanmean(y[self.ctrl])) if np.any(np.isfinite(y[self.ctrl])) else math.nan
                    if not math.isfinite(mean_ctrl):
                        raise _Stop("tripped", "no control sensor answers")
                    u_period = controller.next_duties(mean_ctrl)
                else:
                    u_period = None
                if phase == "pulses":
                    j = self.pulse_order[k - REST_PERIODS - self.n_current_periods]
                    if math.isnan(pulse_start[j]):
                        pulse_start[j] = t_k
                # ---- the period's ticks
                integral = np.zeros(self.n_u)
                t = t_k
                n_ticks = int(round(self.s.Ts_s / self.s.supervision_s))
                for i in range(n_ticks):
                    want = u_period if u_period is not None else self._planned(k, t - t_k)
                    if self.guard.cut:
                        want = np.zeros(self.n_u)
                    await self._write(want)
                    t_new = t_k + (i + 1) * self.s.supervision_s
                    integral += self.u_written * (t_new - t)
                    t = t_new
                    await self.clock.sleep_until(t)
                    if i == n_ticks - 1:
                        break  # the last tick is the next period's sample
                    snap = await self._tick(t, phase)
                    collect(snap, t)
                    if self.stop.is_set():
                        raise _Stop("stopped", "stop requested")
                self.seg_u.append(integral / self.s.Ts_s)
                self.seg_phase.append(phase)
                t_next = t_k + self.s.Ts_s
                k += 1
                # ---- end-of-phase checks
                if phase == "rest" and self.phase_of(k) != "rest":
                    if not keep_levels:
                        levels, levels_se = levels_at_rest(np.asarray(rest_reads))
                if phase == "currents" and self.phase_of(k) != "currents":
                    means = np.array([np.mean(currents[j], axis=0)[j] if j in currents else math.nan
                                      for j in range(self.n_u)])
                    hc = check_heater_currents(self.ids_u, self.rated, CURRENT_CHECK_DUTY, means,
                                               supply_v=self.s.supply_v)
                    elec = np.array([h.ratio if h.status != "open" else math.nan for h in hc])
                    state["heater_checks"] = [h.__dict__ for h in hc]
                    faults = [h for h in hc if h.fault]
                    sensor_faults = [self.ids_y[i] for i, st in enumerate(status_at_rest)
                                     if st != "ok" and self.ids_y[i] not in self.s.unfitted]
                    if faults or sensor_faults:
                        checks = CheckReport(tuple(hc), tuple(_status_only(self.ids_y, status_at_rest, levels,
                                                                           self.s.unfitted)))
                        raise _Stop("wiring fault", "; ".join(checks.faults()))
                if phase == "tail" and self.phase_of(k) != "tail":
                    checks = self._sensor_checks(state, status_at_rest, levels, pulse_start, fine, check_fine0)
                    state["checks"] = checks.as_dict()
                    if checks.faults():
                        raise _Stop("wiring fault", "; ".join(checks.faults()))
        except _Stop as stop:
            status, reason = stop.status, stop.reason
        except BaseException as err:  # a bug or a station error: heaters off below, then it propagates
            status, reason = "failed", f"{type(err).__name__}: {err}"
            raise
        finally:
            off = await self.heaters_off_confirmed()
            self._close_segment(segments, at_rest)
            state["status"] = status
            await self._save_progress(state, segments, fine, k, at_rest, controller, checks, levels, levels_se, elec,
                                closed=True)
            try:
                await self.station.close()
            except StationError:
                pass
        plant_s = sum(s.n_samples for s in segments) * self.s.Ts_s
        return RunOutcome(status=status, reason=reason, segments=segments, checks=checks, levels_c=levels,
                          levels_se_c=levels_se, heaters_off=off, plant_s=plant_s,
                          wall_s=time.perf_counter() - wall0, hottest_c=self.guard.hottest_c,
                          guard_cuts=self.guard.cuts, design=state.get("design", {}), electrical_ratio=elec)

    async def _tick(self, t: float, phase: str | None) -> InputSnapshot | None:
        """One supervision tick: read, interlocks, guard, kick."""
        snap = await self._read(t)  # a read failing past the bus-loss timeout stops the run
        if snap is not None:
            self._supervise(t, snap)
        if snap is not None:
            ok = snap.valid_mask()
            fitted = np.array([i not in self.s.unfitted for i in self.ids_y])
            self.guard.update(np.where(ok & fitted, snap.temperatures_c, np.nan))
        try:
            await self.station.kick_watchdog()
        except StationError:
            pass
        return snap

    def _sensor_checks(self, state: dict, status_at_rest: list[str], levels: NDArray[np.float64] | None,
                       pulse_start: NDArray[np.float64], fine: dict[str, list], fine0: int) -> CheckReport:
        hc = tuple(_heater_checks_from(state["heater_checks"]))
        assert levels is not None
        y = np.asarray(self.seg_y, dtype=float)  # samples 0..k-1 (sample k is taken next)
        u = np.asarray(self.seg_u[:len(self.seg_y) - 1], dtype=float)
        sc = check_sensors(self.prior.arx, channel_ids=self.ids_y, heater_ids=self.ids_u,
                           rest_status=status_at_rest, levels_c=levels, readings_c=y,
                           duties=u, pulse_start_s=pulse_start, fine_t_s=np.asarray(fine["t"][fine0:]),
                           fine_readings_c=np.asarray(fine["y"][fine0:]).reshape(-1, len(self.ids_y)),
                           unfitted=self.s.unfitted)
        answering = np.array([c.status in ("ok", "swapped", "no response") for c in sc])
        hc = tuple(check_heater_outputs(self.prior.arx, heaters=hc, answering=answering, levels_c=levels,
                                        readings_c=y, duties=u))
        return CheckReport(hc, tuple(sc))

    def _close_segment(self, segments: list[Segment], at_rest: bool) -> None:
        if self.seg_u and len(self.seg_y) == len(self.seg_u):  # stopped between a period's end and the next sample
            self.seg_u.pop()
            self.seg_phase.pop()
        n = len(self.seg_u)
        if n == 0:
            return
        seg = Segment(t_s=np.asarray(self.seg_t[:n + 1], float), readings_c=np.asarray(self.seg_y[:n + 1], float),
                      duties=np.asarray(self.seg_u, float), phase=tuple(self.seg_phase), at_rest=at_rest)
        if seg.readings_c.shape[0] == n + 1:
            segments.append(seg)
        self.seg_t, self.seg_y, self.seg_u, self.seg_phase = [], [], [], []

    async def _save_progress(self, state: dict, segments: list[Segment], fine: dict[str, list], k: int, at_rest: bool,
                       controller: ExcitationController | None, checks: CheckReport | None,
                       levels: NDArray[np.float64] | None, levels_se: NDArray[np.float64] | None,
                       elec: NDArray[np.float64] | None, *, closed: bool = False) -> None:
        open_seg = []
        n = len(self.seg_u)
        if not closed and n > 0 and len(self.seg_y) >= n + 1:
            open_seg = [Segment(t_s=np.asarray(self.seg_t[:n + 1], float),
                                readings_c=np.asarray(self.seg_y[:n + 1], float),
                                duties=np.asarray(self.seg_u, float), phase=tuple(self.seg_phase), at_rest=at_rest)]
        state = dict(state)
        state.update({"k": k, "controller": None if controller is None else controller.get_state(),
                      "checks": None if checks is None else checks.as_dict(),
                      "levels_c": None if levels is None else _list(levels),
                      "levels_se_c": None if levels_se is None else _list(levels_se),
                      "electrical_ratio": None if elec is None else _list(elec),
                      "hottest_c": self.guard.hottest_c if math.isfinite(self.guard.hottest_c) else None,
                      "guard_cuts": self.guard.cuts})
        # snapshot here (the loop appends to the lists), write in a worker thread
        text = json.dumps(state, indent=1, sort_keys=True)
        fine_t = np.asarray(fine["t"], float)
        fine_y = np.asarray(fine["y"], float).reshape(-1, len(self.ids_y))
        await asyncio.to_thread(self._save, text, list(segments) + open_seg, fine_t, fine_y)

    def _load_progress(self) -> tuple[dict, list[Segment], dict[str, list]]:
        p = self.out / PROGRESS_FILE
        if not p.is_file():
            raise ValueError(f"--resume: no {PROGRESS_FILE} in {self.out}")
        try:
            state = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"--resume: {p} is not valid JSON ({err})") from None
        if state.get("version") != PROGRESS_VERSION:
            raise ValueError(f"--resume: {p} has layout version {state.get('version')!r}, expected {PROGRESS_VERSION}")
        if state.get("mold_fingerprint") != self.mold.fingerprint():
            raise ValueError(f"--resume: {p} was made for another mold definition")
        if state.get("status") == "complete":
            raise ValueError(f"--resume: the run in {self.out} is complete")
        for key in ("budget_s", "max_c", "Ts_s", "seed"):
            if state["settings"].get(key) != getattr(self.s, key):
                raise ValueError(f"--resume: {key} was {state['settings'].get(key)!r}, now {getattr(self.s, key)!r}")
        segments = load_segments(self.out / DATA_FILE)
        with np.load(self.out / FINE_FILE) as z:
            fine = {"t": list(np.asarray(z["t_s"], float)), "y": list(np.asarray(z["readings_c"], float))}
        if state.get("guard_cuts"):
            self.guard.cuts = int(state["guard_cuts"])
        if state.get("hottest_c") is not None:
            self.guard.hottest_c = float(state["hottest_c"])
        return state, segments, fine


def _list(a: NDArray[np.float64]) -> list:
    return [None if not math.isfinite(float(v)) else float(v) for v in np.asarray(a, dtype=float)]


def _readings(snap: InputSnapshot | None) -> NDArray[np.float64]:
    if snap is None:
        return np.full(14, np.nan)
    return np.where(snap.valid_mask(), snap.temperatures_c, np.nan)


_STATUS_NAMES = {ChannelStatus.OK: "ok", ChannelStatus.OPEN: "open", ChannelStatus.SHORT: "short",
                 ChannelStatus.OUT_OF_RANGE: "out of range", ChannelStatus.STALE: "stale"}


def _status_name(s: ChannelStatus) -> str:
    return _STATUS_NAMES.get(s, str(s))


def _status_only(ids: list[str], status: list[str], levels: NDArray[np.float64] | None,
                 unfitted: tuple[str, ...]) -> list:
    from rtmd.commissioning.checks import SensorCheck

    out = []
    for i, ch in enumerate(ids):
        st = "not fitted" if ch in unfitted else (status[i] if status else "open")
        lv = math.nan if levels is None else float(levels[i])
        out.append(SensorCheck(ch, st, lv, math.nan, math.nan, math.nan))
    return out


def _heater_checks_from(rows: list[dict]) -> list:
    from rtmd.commissioning.checks import HeaterCheck

    return [HeaterCheck(**r) for r in rows]


def _checks_from(d: dict | None) -> CheckReport | None:
    if not d:
        return None
    from rtmd.commissioning.checks import SensorCheck

    def sensor(r: dict[str, Any]) -> SensorCheck:
        fields: dict[str, Any] = {k: (math.nan if v is None else v) for k, v in r.items()}
        return SensorCheck(**fields)

    return CheckReport(tuple(_heater_checks_from(d["heaters"])), tuple(sensor(r) for r in d["sensors"]))


def _design_dict(d: ExcitationDesign) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(d).items()}


def _design_from(d: dict) -> ExcitationDesign:
    fields: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
    return ExcitationDesign(**fields)


async def commission(*, station: Station, mold: Mold, prior: ReducedOrderModel, safety: SafetySettings,
                     settings: CommissionSettings, out_dir: str | Path, clock: PlantClock,
                     stop: asyncio.Event | None = None, resume: bool = False,
                     prior_path: str | Path | None = None) -> tuple[RunOutcome, Any]:
    """The whole of ``rtmd commission``: run (a) and (b), then (c)-(f) on the data if the run completed.
    ``prior_path``: the prior's file (its surface map lies beside it; None: the shipped ROM's).

    Returns
    -------
    (the run's outcome, the :class:`~rtmd.commissioning.pipeline.CommissionResult` or None)
    """
    from rtmd.commissioning.pipeline import commission_from_data

    runner = CommissioningRunner(station=station, mold=mold, prior=prior, safety=safety, settings=settings,
                                 out_dir=out_dir, clock=clock, stop=stop)
    outcome = await runner.run(resume=resume)
    if outcome.status != "complete":
        return outcome, None
    assert outcome.levels_c is not None
    fitted = np.isfinite(outcome.levels_c) & np.array([c not in settings.unfitted for c in mold.sensor_ids])
    run_info = {"budget_h": settings.budget_s / HOUR_S, "max_c": settings.max_c, "hottest_c": outcome.hottest_c,
                "guard_cuts": outcome.guard_cuts, "wall_s": outcome.wall_s, "design": outcome.design,
                "heaters_off": outcome.heaters_off, "plant_hours_used": outcome.plant_s / HOUR_S}
    result = commission_from_data(outcome.segments, prior, mold, levels_c=outcome.levels_c,
                                  levels_se_c=outcome.levels_se_c, fitted=fitted, out_dir=out_dir,
                                  source="rtmd commission", electrical_ratio=outcome.electrical_ratio,
                                  ambient_c=settings.ambient_c, checks=outcome.checks, run_info=run_info,
                                  seed=settings.seed, prior_path=prior_path)
    return outcome, result
