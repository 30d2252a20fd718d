"""One closed-loop run of a scenario through the daemon's own control loop.

The run is the daemon's code path, in process: a :class:`~rtmd.daemon.service.ControlLoop`
(recipe runner -> Kalman perturbation observer -> controller -> validated duties ->
station) over the in-process :class:`~rtmd.drivers.sim.SimStation` of a
:class:`~rtmd.drivers.sim.StationModel` around the high-fidelity
:class:`~rtmd.plant.thermal.ThermalPlant` (variable convection, thermocouple
model, injection and exotherm in S2), driven by the
:class:`~rtmd.daemon.service.ExplicitClockDriver`. The controller only ever sees
the shipped reference ROM (identified on the nominal constant-h plant) and the
station's readings; the plant's true temperatures are sampled beside the
readings for judging only.

Every ``sample_period_s`` (10 s, as the paper) the harness records the readings
the daemon read, the true temperatures at the 14 thermocouple tips, the
reference, the duties in force and the plant's electrical energy and degree of
cure. The indicators (Eqs. RMSE_eq1..4) are computed from those samples over the
recipe runner's own window (t_i, t_f), from the readings and from the truth.

Bench speed-ups (:class:`BenchSettings`): the daemon supervises every 10 s
(instead of 1 s), the station refreshes its inputs every 2 s instead of 100 ms,
the plant integrates ten 2 s PWM cycles (their mean duty) per 20 s step, and the
per-cycle checkpoint (only used to resume after a restart) is skipped. The
control cycle itself (read, observer, recipe, controller, validated write,
record) is the daemon's, unchanged. Times plant s, temperatures C, energies kWh.
"""
from __future__ import annotations

import asyncio
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.core.indicators import (
    JOULES_PER_KWH,
    Indicators,
    SurfaceIndicators,
    compute_indicators,
    compute_surface_indicators,
    field_error_rms,
    field_error_z_rms,
    max_abs_deviation,
    window_mask,
)
from rtmd.daemon.config import DaemonConfig, parse_config
from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import Components, ControlLoop, ExplicitClockDriver, build_components
from rtmd.drivers.sim import SimStation, StationModel, StationTiming
from rtmd.experiment.overrides import PlantOverrides
from rtmd.experiment.scenarios import Scenario, final_hold_index, get_scenario
from rtmd.mold import load_mold
from rtmd.plant.surface import cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant
from rtmd.recipe import Recipe, RecipeRunner

__all__ = [
    "BenchSettings",
    "RunSamples",
    "RunResult",
    "RunFailed",
    "run_closed_loop",
    "run_closed_loop_async",
    "ProgressCallback",
    "projected_end_s",
]

#: Progress callback: (plant time now, expected plant time at the end), s.
ProgressCallback = Callable[[float, float], None]
#: A run that has not finished this many times its expected length is stopped as failed.
OVERRUN_FACTOR = 1.5
#: Duty counted as full in :attr:`RunResult.ramp_saturation` (the station's duty resolution is 1e-4).
FULL_DUTY = 0.999
#: Length assumed for a recipe whose end cannot be projected (a guaranteed soak), plant s.
FALLBACK_LENGTH_S = 86400.0
#: Plant seconds advanced per call of the driver (the progress bar's granularity).
CHUNK_S = 200.0


class RunFailed(RuntimeError):
    """The closed loop latched a fault or the recipe did not finish; the message says which and when."""


@dataclass(frozen=True)
class BenchSettings:
    """How the bench runs the loop and the plant (fixed: a rerun gives the same figures).

    Parameters
    ----------
    resolution : plant grid ("coarse", "test", "paper").
    supervision_period_s : the daemon's supervision tick, plant s (a divisor of the sample period).
    sample_period_s : period of the indicator samples, s (the paper: 10 s).
    station_refresh_s : the sim station's input refresh, s (the real station: 0.1 s).
    plant_cycles_per_step : 2 s PWM cycles integrated per plant step (their mean duty).
    watchdog_timeout_s : the station watchdog the daemon arms, plant s.
    seed : sensor-noise seed of the plant.
    checkpoints : write the daemon's checkpoint every cycle (False: skipped; serialising the
        observer's covariance costs about 0.1 s a cycle and a bench never resumes).

    The safety layer runs as in the daemon, with its tick at the supervision period (its frozen-sensor
    window spans at least ``safety.frozen_min_ticks`` ticks by itself, so the 10 s tick needs no override).
    """

    resolution: str = "test"
    supervision_period_s: float = 10.0
    sample_period_s: float = 10.0
    station_refresh_s: float = 2.0
    plant_cycles_per_step: int = 10
    watchdog_timeout_s: float = 60.0
    seed: int = 0
    checkpoints: bool = False

    def __post_init__(self) -> None:
        ratio = self.sample_period_s / self.supervision_period_s
        if not (self.supervision_period_s > 0 and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ValueError(f"BenchSettings: sample_period_s ({self.sample_period_s} s) must be a whole multiple "
                             f"of supervision_period_s ({self.supervision_period_s} s)")

    def timing(self) -> StationTiming:
        """The sim station's timing: inputs and heartbeat every ``station_refresh_s``, 2 s PWM."""
        base = StationTiming()
        pwm = max(base.pwm_cycle_s, self.station_refresh_s)
        return replace(base, refresh_s=self.station_refresh_s, pwm_cycle_s=pwm,
                       heartbeat_period_s=max(base.heartbeat_period_s, self.station_refresh_s))


@dataclass
class RunSamples:
    """The samples of a run, one row every ``sample_period_s`` from the recipe start.

    Attributes
    ----------
    t_s : (k,) plant time, s.
    readings_c : (k, 14) what the daemon read, C (NaN: unfitted or invalid).
    true_c : (k, 14) the plant's noiseless temperatures at the thermocouple tips, C.
    reference_c : (k,) the recipe's reference, C.
    duties : (k, 20) duties in force, 0..1.
    energy_kwh : (k,) electrical energy since the recipe start, kWh.
    degree_of_cure : (k,) volume-averaged degree of cure of the panel (0 before injection).
    estimates_c : (k, 14) the observer's estimates at the 14 channels, C (None if not sampled).
    field_t_s : (j,) times of the field samples, s: the control cycles and t_f (issue 17; the
        indicators use every sample, only these are kept).
    field_true_c : (j, n) the plant's true cavity surface field at its own nodes, C.
    field_est_c, field_est_std_c : (j, m) the estimated field at the field map's nodes and its
        standard deviation, C (None without a field map for the ROM; NaN before the first estimate).
    field_true_at_est_c : (j, m) the plant's true field at the field map's nodes, C.
    field_est_fresh : (j,) the sample is the first one of a new estimate (taken at its control
        cycle; the others hold it up to one control period old).
    """

    t_s: NDArray[np.float64]
    readings_c: NDArray[np.float64]
    true_c: NDArray[np.float64]
    reference_c: NDArray[np.float64]
    duties: NDArray[np.float64]
    energy_kwh: NDArray[np.float64]
    degree_of_cure: NDArray[np.float64]
    estimates_c: NDArray[np.float64] | None = None
    field_t_s: NDArray[np.float64] | None = None
    field_true_c: NDArray[np.float64] | None = None
    field_est_c: NDArray[np.float64] | None = None
    field_est_std_c: NDArray[np.float64] | None = None
    field_true_at_est_c: NDArray[np.float64] | None = None
    field_est_fresh: NDArray[np.bool_] | None = None


@dataclass
class RunResult:
    """What one closed-loop run produced.

    Attributes
    ----------
    scenario, controller : what ran.
    overrides : the plant overrides (nominal: none).
    controller_settings : the controller settings keys given (besides the defaults).
    field_cost : whether the controller weighed the cavity surface field (the setting as the daemon
        resolved it: on by default for the extended and symmetric MPC on a ROM with a field map).
    window_s : (t_i, t_f) from the recipe runner, s.
    final_hold_s : (start, end) of the final hold, s.
    fitted : the sensor ids the indicators use.
    from_readings, from_truth : the indicators over ``fitted`` (Eqs. RMSE_eq1..4).
    final_hold_max_dev_readings_c, final_hold_max_dev_true_c : max |T - T_ref| in the final hold, C.
    settled_max_dev_true_c : max |T - T_ref| (true) in the final hold once one prediction horizon
        (Np Ts) has passed since its start, C: the hold without the ramp's lag carried into it.
    ramp_saturation : mean fraction of the heaters at full duty over the samples from t_i to the final
        hold (near 1: the ramp asks more than the heaters can give, its lag is physics, not tuning).
    energy_kwh : electrical energy from the recipe start to t_f, kWh.
    degree_of_cure : at t_f (0 without resin).
    samples : the samples.
    rated_w : (20,) rated powers, W (to turn duties into power commands).
    sensor_ids, heater_ids : channel names.
    daemon_summary : the daemon's own run summary (from its records), as a dict.
    alarms : alarms the daemon's safety layer raised during the run (records events).
    n_cycles, n_fallbacks : control cycles, and those whose QP fell back.
    max_solve_s : slowest controller step, wall s.
    wall_s : wall time of the run, s.
    rom : which ROM the daemon ran ("nominal": the shipped one; else the ``rom_path`` given).
    surface_true, surface_est : homogeneity of the true and of the estimated cavity surface field
        over (t_i, t_f), the ramp into the final hold for its max - min (issue 17; None if not sampled).
    field_error_holds_rms_c, field_error_holds_max_c : the estimated field against the truth at the
        field map's nodes over the recipe's holds, at the samples where the estimate is fresh (its
        control cycle), C (NaN without a field map).
    field_error_holds_z_rms : the same errors over their stated standard deviation, RMS (about 1:
        the uncertainty is right; below 1: conservative).
    virtual_error_final_hold_rms_c : the observer's estimates at the channels not fitted (the virtual
        nodes: T7..T14 in S2) against the truth over the final hold, each when it is made (its control
        cycle), RMS, C (NaN: every channel fitted).
    """

    scenario: str
    controller: str
    overrides: PlantOverrides
    controller_settings: dict[str, Any]
    window_s: tuple[float, float]
    final_hold_s: tuple[float, float]
    fitted: tuple[str, ...]
    from_readings: Indicators
    from_truth: Indicators
    final_hold_max_dev_readings_c: float
    final_hold_max_dev_true_c: float
    settled_max_dev_true_c: float
    ramp_saturation: float
    energy_kwh: float
    degree_of_cure: float
    samples: RunSamples
    rated_w: NDArray[np.float64]
    sensor_ids: tuple[str, ...]
    heater_ids: tuple[str, ...]
    daemon_summary: dict[str, Any] | None
    alarms: list[dict[str, Any]]
    n_cycles: int
    n_fallbacks: int
    max_solve_s: float
    wall_s: float
    bench: BenchSettings = field(default_factory=BenchSettings)
    rom: str = "nominal"
    surface_true: SurfaceIndicators | None = None
    surface_est: SurfaceIndicators | None = None
    field_error_holds_rms_c: float = float("nan")
    field_error_holds_max_c: float = float("nan")
    field_error_holds_z_rms: float = float("nan")
    virtual_error_final_hold_rms_c: float = float("nan")
    field_cost: bool = False

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready figures of the run (no samples): keys named after the indicators."""
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "plant": self.overrides.label(),
            "rom": self.rom,
            "controller_settings": dict(self.controller_settings),
            "field_cost": self.field_cost,
            "resolution": self.bench.resolution,
            "fitted_sensors": list(self.fitted),
            "t_i_s": self.window_s[0],
            "t_f_s": self.window_s[1],
            "final_hold_s": list(self.final_hold_s),
            "from_readings": self.from_readings.as_dict(),
            "from_true_temperatures": self.from_truth.as_dict(),
            "final_hold_max_abs_deviation_readings_c": self.final_hold_max_dev_readings_c,
            "final_hold_max_abs_deviation_true_c": self.final_hold_max_dev_true_c,
            "final_hold_settled_max_abs_deviation_true_c": self.settled_max_dev_true_c,
            "ramp_saturation": self.ramp_saturation,
            "energy_kwh": self.energy_kwh,
            "degree_of_cure": self.degree_of_cure,
            "alarms": [f"{a.get('t_s', 0):.0f} s {a.get('code')}: {a.get('message')}" for a in self.alarms],
            "n_cycles": self.n_cycles,
            "n_fallbacks": self.n_fallbacks,
            "max_solve_s": self.max_solve_s,
            "wall_s": self.wall_s,
            "surface_true": None if self.surface_true is None else self.surface_true.as_dict(),
            "surface_estimate": None if self.surface_est is None else self.surface_est.as_dict(),
            "field_error_holds_rms_c": self.field_error_holds_rms_c,
            "field_error_holds_max_c": self.field_error_holds_max_c,
            "field_error_holds_z_rms": self.field_error_holds_z_rms,
            "virtual_error_final_hold_rms_c": self.virtual_error_final_hold_rms_c,
        }


def _config(state_dir: Path, controller: str, settings: dict[str, Any], bench: BenchSettings,
            unfitted: list[str], rom_path: Path | None = None,
            model_config: dict[str, Any] | None = None) -> DaemonConfig:
    """The daemon configuration of a bench run (state files in ``state_dir``, no exporter).

    The safety layer is told which channels are not fitted (S2: T7..T14). ``rom_path``: the
    ``[model] rom_path`` (None: the shipped ROM); ``model_config``: other ``[model]`` keys.
    """
    section: dict[str, Any] = dict(model_config or {})
    if rom_path is not None:
        section["rom_path"] = str(Path(rom_path).resolve())
    model: dict[str, Any] = {"model": section} if section else {}
    return parse_config({**model,
        "service": {"state_directory": str(state_dir), "supervision_period_s": bench.supervision_period_s},
        "station": {"watchdog_timeout_s": bench.watchdog_timeout_s},
        "controller": {"variant": controller, "settings": dict(settings)},
        "records": {"sample_period_s": bench.sample_period_s},
        "metrics": {"enabled": False},
        "safety": {"unfitted_channels": list(unfitted)},
    }, base=state_dir)


def _station(components: Components, scenario: Scenario, overrides: PlantOverrides,
             bench: BenchSettings) -> StationModel:
    """The station model over a fresh plant set up for ``scenario`` with ``overrides``."""
    mold = components.mold
    base = PlantSettings(resolution=bench.resolution, convection="variable", cavity=scenario.cavity, seed=bench.seed)
    plant = ThermalPlant(mold, overrides.apply(base, mold))
    if scenario.inject_on_release:
        if scenario.release_s is None:
            raise ValueError(f"scenario {scenario.name}: injection on release needs a release time")
        plant.schedule_injection(scenario.release_s)
    fitted = np.zeros(len(mold.sensor_ids), dtype=bool)
    fitted[scenario.fitted_indices(mold)] = True
    return StationModel(plant, timing=bench.timing(), fitted=fitted, plant_cycles_per_step=bench.plant_cycles_per_step)


def _alarms(records_path: Path) -> list[dict[str, Any]]:
    """The alarm events the daemon recorded in the last run of ``records_path`` (raised ones only)."""
    reader = RecordsReader(records_path)
    try:
        runs = reader.runs()
        if not runs:
            return []
        return [dict(detail, t_s=t) for t, kind, detail in reader.events(runs[-1].id)
                if kind == "alarm" and isinstance(detail, dict) and detail.get("kind") == "raised"]
    finally:
        reader.close()


def projected_end_s(recipe: Recipe, runner: RecipeRunner, release_s: float | None) -> float:
    """Plant time the recipe ends when its wait is released at ``release_s`` (a shadow runner plays it).

    A guaranteed soak cannot be projected without readings: then the start plus :data:`FALLBACK_LENGTH_S`.
    """
    shadow = RecipeRunner(recipe)
    shadow.set_state(runner.get_state())
    t = shadow.state.t_s
    if release_s is not None and release_s >= t:
        if shadow.advance(release_s).waiting_for_operator:
            shadow.release(release_s)
    shadow.advance(t + FALLBACK_LENGTH_S)
    window = shadow.indicator_window()
    return window[1] if window is not None else t + FALLBACK_LENGTH_S


async def run_closed_loop_async(scenario: str | Scenario, controller: str, *,
                                overrides: PlantOverrides | None = None,
                                controller_settings: dict[str, Any] | None = None,
                                bench: BenchSettings | None = None,
                                progress: ProgressCallback | None = None,
                                state_dir: str | Path | None = None,
                                rom_path: str | Path | None = None,
                                model_config: dict[str, Any] | None = None) -> RunResult:
    """Run ``scenario`` with ``controller`` in closed loop (coroutine; see :func:`run_closed_loop`)."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    bench = bench or BenchSettings()
    overrides = overrides or PlantOverrides()
    settings = dict(controller_settings or {})
    recipe = sc.load_recipe()
    wall0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rtmd-experiment-", dir=state_dir) as tmp:
        mold = load_mold(None)
        unfitted = [s for s in mold.sensor_ids if s not in sc.fitted]
        cfg = _config(Path(tmp), controller, settings, bench, unfitted,
                      None if rom_path is None else Path(rom_path), model_config)
        components = build_components(cfg)
        mold = components.mold
        model = _station(components, sc, overrides, bench)
        plant = model.plant
        loop = ControlLoop(cfg, SimStation(model, watchdog_timeout_s=bench.watchdog_timeout_s), components,
                           checkpoints=bench.checkpoints)  # a bench run is never resumed
        drv = ExplicitClockDriver(loop, model)
        await drv.start()
        t0 = drv.t_s
        loop.start_recipe(recipe, t0)
        runner = loop.runner
        assert runner is not None
        e0 = plant.ledger.electrical_j
        rows: dict[str, list[Any]] = {k: [] for k in ("t", "y", "true", "ref", "u", "e", "cure", "est",
                                                      "ftrue", "fest", "fstd", "ftrue_m", "ffresh", "efresh")}
        surf = cavity_surface(plant.grid, mold)
        fmap = components.field_map
        at_map = None if fmap is None else plant.interpolation_matrix(fmap.points_mm)
        field_cache: list[Any] = [None, None, None]  # estimate object, field, std
        est_seen: list[Any] = [None]  # the last estimate sampled
        next_sample = t0
        released = sc.release_s is None
        solve_times: list[float] = []
        n_fallbacks = 0
        seen_result: list[Any] = [None]

        async def on_tick(t: float) -> None:
            nonlocal next_sample, released, n_fallbacks
            res = loop.last_result
            if res is not None and res is not seen_result[0]:
                seen_result[0] = res
                solve_times.append(float(res.solve_time_s))
                n_fallbacks += int(bool(res.fallback))
            if not released and sc.release_s is not None and t + 1e-9 >= sc.release_s:
                await loop.command("release", {}, t)
                released = True
            if t + 1e-9 >= next_sample:
                snap = loop.last_snapshot
                assert snap is not None  # a cycle has run: the loop keeps its snapshot
                rows["t"].append(t)
                rows["y"].append(np.where(snap.valid_mask(), snap.temperatures_c, np.nan))
                rows["true"].append(model.true_temperatures())
                rows["ref"].append(runner.reference_at(t))
                rows["u"].append(loop.u_prev.copy())
                rows["e"].append((plant.ledger.electrical_j - e0) / JOULES_PER_KWH)
                rows["cure"].append(plant.degree_of_cure())
                est = loop.last_estimate
                rows["est"].append(np.full(len(mold.sensor_ids), np.nan) if est is None else est.temperatures_c)
                rows["efresh"].append(est is not None and est is not est_seen[0])  # first sample of this estimate
                est_seen[0] = est
                rows["ftrue"].append(plant.T[surf.cells].copy())
                if fmap is not None and at_map is not None:
                    rows["ftrue_m"].append(at_map @ plant.T)
                    rows["ffresh"].append(est is not None and field_cache[0] is not est)
                    if est is None:
                        rows["fest"].append(np.full(fmap.n_nodes, np.nan))
                        rows["fstd"].append(np.full(fmap.n_nodes, np.nan))
                    else:
                        if field_cache[0] is not est:  # once per control cycle: the estimate's field and std
                            x = np.asarray(est.x_m, dtype=float)
                            cov = getattr(loop.observer, "covariance", None)
                            Cm = fmap.augmented(x.size)
                            std = (np.full(fmap.n_nodes, np.nan) if cov is None else
                                   np.sqrt(np.clip(np.einsum("ij,jk,ik->i", Cm, cov[:x.size, :x.size], Cm), 0, None)))
                            field_cache[:] = [est, Cm @ x + est.ambient_c, std]
                        rows["fest"].append(field_cache[1])
                        rows["fstd"].append(field_cache[2])
                next_sample += bench.sample_period_s

        await on_tick(t0)
        expected = projected_end_s(recipe, runner, sc.release_s)
        t_limit = t0 + OVERRUN_FACTOR * (expected - t0)
        while loop.runner is not None and drv.t_s < t_limit:
            if loop.mode == "fault":
                break
            await drv.run_until(min(drv.t_s + CHUNK_S, t_limit), on_tick=on_tick)
            if progress is not None:
                progress(drv.t_s - t0, expected - t0)
        summary = loop.last_summary.as_dict() if loop.last_summary is not None else None
        mode, reason = loop.mode, loop.fault_reason
        n_cycles = loop.cycle_no
        settle_s = loop.horizon * loop.Ts_s
        await loop.shutdown("experiment finished")
        alarms = _alarms(cfg.records.path)
    if mode == "fault":
        raise RunFailed(f"{sc.name} with {controller} ({overrides.label()}): the loop latched a fault at "
                        f"t = {drv.t_s:.0f} s: {reason}")
    window = runner.indicator_window()
    if window is None:
        raise RunFailed(f"{sc.name} with {controller} ({overrides.label()}): the recipe did not finish by "
                        f"t = {drv.t_s:.0f} s")
    samples = RunSamples(
        t_s=np.asarray(rows["t"]), readings_c=np.asarray(rows["y"]), true_c=np.asarray(rows["true"]),
        reference_c=np.asarray(rows["ref"]), duties=np.asarray(rows["u"]),
        energy_kwh=np.asarray(rows["e"]), degree_of_cure=np.asarray(rows["cure"]),
        estimates_c=np.asarray(rows["est"]))
    f_true = np.asarray(rows["ftrue"])
    f_est = np.asarray(rows["fest"]) if fmap is not None else None
    f_true_m = np.asarray(rows["ftrue_m"]) if fmap is not None else None
    f_fresh = np.asarray(rows["ffresh"], dtype=bool) if fmap is not None else None
    cols = sc.fitted_indices(mold)
    t_i, t_f = window
    hold_start = runner.segment_start_times()[final_hold_index(recipe)]
    assert hold_start is not None
    at_tf = int(np.flatnonzero(samples.t_s <= t_f + 1e-6)[-1])
    ind = {}
    for name, temps in (("readings", samples.readings_c), ("truth", samples.true_c)):
        ind[name] = (compute_indicators(samples.t_s, temps[:, cols], samples.reference_c, t_i, t_f),
                     max_abs_deviation(samples.t_s, temps[:, cols], samples.reference_c, hold_start, t_f))
    settled = max_abs_deviation(samples.t_s, samples.true_c[:, cols], samples.reference_c,
                                min(hold_start + settle_s, t_f), t_f)
    ramp = window_mask(samples.t_s, t_i, hold_start)
    saturation = float(np.mean(samples.duties[ramp] >= FULL_DUTY)) if ramp.any() else 0.0
    surface_true = compute_surface_indicators(samples.t_s, f_true, surf.area_m2, t_i, t_f, float(hold_start))
    surface_est = None
    err_rms, err_max, err_z = float("nan"), float("nan"), float("nan")
    if f_est is not None and f_true_m is not None and fmap is not None:
        est_ok = np.all(np.isfinite(f_est), axis=1)
        if est_ok[window_mask(samples.t_s, t_i, t_f)].all():
            surface_est = compute_surface_indicators(samples.t_s, f_est, fmap.area_m2, t_i, t_f, float(hold_start))
        err_rms, err_max = field_error_rms(samples.t_s, f_est, f_true_m,
                                           hold_windows(recipe, runner.segment_start_times(), t_f), mask=f_fresh)
        err_z = field_error_z_rms(samples.t_s, f_est, f_true_m, np.asarray(rows["fstd"]),
                                  hold_windows(recipe, runner.segment_start_times(), t_f), mask=f_fresh)
    virtual = [i for i, ch in enumerate(mold.sensor_ids) if ch not in sc.fitted]
    vn_rms = float("nan")
    if virtual and samples.estimates_c is not None:
        # each estimate against the truth when it is made (its control cycle), as the field's error
        hold = window_mask(samples.t_s, float(hold_start), t_f) & np.all(np.isfinite(samples.estimates_c), axis=1)
        hold &= np.asarray(rows["efresh"], dtype=bool)
        if hold.any():
            e = samples.estimates_c[np.ix_(hold, virtual)] - samples.true_c[np.ix_(hold, virtual)]
            vn_rms = float(np.sqrt(np.mean(e ** 2)))
    # the fields are kept at the control cycles and t_f only (480 nodes x 3 fields every 10 s would
    # hold ~20 MB per run, and the robustness sets keep dozens of runs)
    keep = np.zeros(samples.t_s.size, dtype=bool)
    keep[:: max(1, int(round(loop.Ts_s / bench.sample_period_s)))] = True
    keep[at_tf] = True
    if f_fresh is not None:
        keep |= f_fresh
    samples.field_t_s = samples.t_s[keep]
    samples.field_true_c = f_true[keep]
    if f_est is not None and f_true_m is not None and f_fresh is not None:
        samples.field_est_c, samples.field_true_at_est_c = f_est[keep], f_true_m[keep]
        samples.field_est_std_c, samples.field_est_fresh = np.asarray(rows["fstd"])[keep], f_fresh[keep]
    return RunResult(
        scenario=sc.name, controller=controller, overrides=overrides, controller_settings=settings,
        field_cost=components.field_cost,
        window_s=(t_i, t_f), final_hold_s=(float(hold_start), t_f), fitted=tuple(sc.fitted),
        from_readings=ind["readings"][0], from_truth=ind["truth"][0],
        final_hold_max_dev_readings_c=ind["readings"][1], final_hold_max_dev_true_c=ind["truth"][1],
        settled_max_dev_true_c=settled, ramp_saturation=saturation,
        energy_kwh=float(samples.energy_kwh[at_tf]), degree_of_cure=float(samples.degree_of_cure[at_tf]),
        samples=samples, rated_w=np.asarray(mold.rated_power_w, dtype=float),
        sensor_ids=tuple(mold.sensor_ids), heater_ids=tuple(mold.heater_ids), daemon_summary=summary,
        alarms=alarms, n_cycles=n_cycles, n_fallbacks=n_fallbacks, max_solve_s=max(solve_times, default=0.0),
        wall_s=time.perf_counter() - wall0, bench=bench,
        rom=str(rom_path) if rom_path is not None else _builtin_label(model_config),
        surface_true=surface_true, surface_est=surface_est, field_error_holds_rms_c=err_rms,
        field_error_holds_max_c=err_max, field_error_holds_z_rms=err_z, virtual_error_final_hold_rms_c=vn_rms)


def hold_windows(recipe: Recipe, starts: list[float | None], t_end_s: float) -> list[tuple[float, float]]:
    """(start, end) of every hold and wait-for-operator segment the run reached, s (end: next start or t_end)."""
    out = []
    for i, seg in enumerate(recipe.segments):
        if seg.kind not in ("hold", "wait_for_operator") or starts[i] is None:
            continue
        nxt = next((t for t in starts[i + 1:] if t is not None), t_end_s)
        out.append((float(starts[i]), float(nxt)))  # type: ignore[arg-type]
    return out


def _builtin_label(model_config: dict[str, Any] | None) -> str:
    """The ROM label of a run without ``rom_path``: "nominal" (the paper's shipped ROM) or the built-in named."""
    name = (model_config or {}).get("rom", "paper")
    return "nominal" if name == "paper" else f"built-in {name}"


def run_closed_loop(scenario: str | Scenario, controller: str, *, overrides: PlantOverrides | None = None,
                    controller_settings: dict[str, Any] | None = None, bench: BenchSettings | None = None,
                    progress: ProgressCallback | None = None, state_dir: str | Path | None = None,
                    rom_path: str | Path | None = None,
                    model_config: dict[str, Any] | None = None) -> RunResult:
    """Run ``scenario`` ("S1", "S2") with ``controller`` ("pid", "standard", "extended", "symmetric").

    Parameters
    ----------
    scenario : the scenario or its name.
    controller : the controller variant.
    overrides : plant overrides (robustness); the controller and ROM stay nominal.
    controller_settings : keys of :class:`~rtmd.control.base.ControllerSettings` (e.g. the solver).
    bench : bench settings (resolution, periods, seed).
    progress : called every 200 plant s with (elapsed, expected total), s.
    state_dir : where the run's temporary records and checkpoint live (default: the system's temp).
    rom_path : the ROM artifact the daemon loads (``[model] rom_path``; None: the shipped ROM), e.g.
        one commissioned on the plant under test.
    model_config : other keys of the daemon's ``[model]`` section (e.g. ``heater_power_from_currents``).

    Raises
    ------
    RunFailed
        The loop latched a fault, or the recipe did not finish in 1.5 times its expected length.
    ValueError
        Unknown scenario or controller, bad overrides or settings.
    """
    return asyncio.run(run_closed_loop_async(scenario, controller, overrides=overrides,
                                             controller_settings=controller_settings, bench=bench,
                                             progress=progress, state_dir=state_dir, rom_path=rom_path,
                                             model_config=model_config))
