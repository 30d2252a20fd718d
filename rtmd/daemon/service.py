"""The rtmd daemon: the control loop around the pure cores, its schedule, and its operator interface.

Two layers:

- :class:`ControlLoop` is clock-agnostic: it owns the station, observer,
  controller, recipe runner, records, checkpoint and interlocks, and exposes
  ``control_cycle(t_s)``, ``supervision_tick(t_s)`` and ``command(cmd, args,
  t_s)``, all with plant time given by the caller. Tests and benchmarks drive it
  with an explicit clock (:class:`ExplicitClockDriver`), the daemon with the wall
  clock.
- :class:`Daemon` runs a ControlLoop under asyncio: the control cycle every Ts
  and the supervision task every ``supervision_period_s`` (both plant seconds,
  divided by the time scale S for the wall schedule) as
  :class:`~rtmd.daemon.schedule.PeriodicJob` s on the event loop's monotonic
  clock (coalesce, ``max_instances=1``, an explicit misfire grace), so a step
  of the wall clock moves neither; APScheduler 3.x (``AsyncIOScheduler``
  started inside the running loop) runs the one wall-clock job, the daily
  records housekeeping. Plus the Prometheus exporter, the operator socket,
  sd_notify and SIGTERM.

Each control cycle is a pipeline of small stages (:mod:`rtmd.daemon.pipeline`, ``docs/architecture.md``):
read (one station read) -> judge (the safety layer on that snapshot) -> observe (the failed sensors
masked) -> plan (the recipe's reference, then the controller) -> limit (clip, rate and power limit)
-> actuate (one validation, then the write) -> record (one SQLite transaction and the checkpoint).
Any exception in a cycle switches every heater off (zero duties, enable off), raises an alarm and
latches the loop in ``fault``; supervision goes on. The supervision tick reads the inputs, judges
them (every interlock of :class:`rtmd.safety.interlocks.Supervisor`, ``docs/safety.md``, on the
duties and enable in force over the last interval), and kicks the station's watchdog and systemd's
only while the control cycle is alive (its last success younger than 1.5 Ts). A trip drops the
enable and writes zero duties; otherwise the verdict's failed sensors are masked from the observer,
the recipe's soak band and the controller, and its excluded heaters get Umax = 0 (the MPC
redistributes their power over the neighbours; the tick writes a driven excluded heater to 0 at once).

Modes are a state machine (:mod:`rtmd.daemon.modes`): ``idle`` (no run, heaters off), ``auto``
(recipe + controller), ``paused`` (auto, the recipe frozen), ``manual`` (operator duties held; the
observer keeps running on the applied duties so the return to ``auto`` is bumpless), ``fault``
(tripped: latched, heaters off, cleared by ``reset`` once the cause has gone), and ``starting``,
``waiting_for_station``, ``stopping`` around them. Times are plant seconds unless named ``_wall``;
temperatures C; duties 0..1.
"""
from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import math
import signal
import sqlite3
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from rtmd import __version__
from rtmd.control.base import FIELD_COST_VARIANTS, ControlInputs, Controller, build_controller
from rtmd.control.corner_cost import CORNER_SUBSTEPS
from rtmd.core.snapshot import N_HEATERS, N_TEMPERATURES
from rtmd.daemon.applied_duties import AppliedDuties
from rtmd.daemon.checkpoint import (
    Checkpoint,
    CheckpointError,
    CheckpointWriteError,
    check_checkpoint_writable,
    read_checkpoint,
    resume_decision,
    set_aside_checkpoint,
    write_checkpoint,
)
from rtmd.daemon.config import DaemonConfig, safety_settings_for
from rtmd.daemon.control_socket import current_caller
from rtmd.daemon.exit_codes import (
    EXIT_CODES,
    EXIT_CONFIG_ERROR,
    EXIT_INTERNAL_ERROR,
    EXIT_LISTEN_FAILED,
    EXIT_RECORDS_UNWRITABLE,
    EXIT_STATION_UNREACHABLE,
)
from rtmd.daemon.metrics import SATURATED_DUTY, DaemonMetrics, saturated_fraction
from rtmd.daemon.modes import (
    CONTROL_MODES,
    RUN_MODES,
    FaultReason,
    Mode,
    Refusal,
    TransitionRefused,
    Trigger,
    lookup,
    next_mode,
)
from rtmd.daemon.notify import SystemdNotifier
from rtmd.daemon.pipeline.actuate import Actuation, Actuator
from rtmd.daemon.pipeline.judge import Judge, judgement, masks_from_alarms, supervision_input, usable
from rtmd.daemon.pipeline.limit import DutyLimits, limit_duties
from rtmd.daemon.pipeline.observe import Observation, observe, observer_readings
from rtmd.daemon.pipeline.plan import (
    DutySource,
    Plan,
    advance_recipe,
    control_inputs,
    duties_without_controller,
    settle,
    source_of,
)
from rtmd.daemon.pipeline.read import Reading, read_station
from rtmd.daemon.pipeline.record import CycleOutcome, cycle_log_fields, cycle_record, publish_cycle
from rtmd.daemon.records import CycleRecord, RecordedFieldMap, RecordsWriteError, RunRecorder, RunSummary
from rtmd.daemon.schedule import PeriodicJob
from rtmd.drivers.station import (
    InputSnapshot,
    StaleDataError,
    Station,
    StationConnectionError,
    StationError,
    StationExceptionReply,
    StationProtocolError,
    StationTimeout,
    StationValueError,
    open_station,
    read_duties_if_supported,
)
from rtmd.estimation.ambient import rest_check
from rtmd.estimation.estimate import ObserverEstimate
from rtmd.estimation.field import FieldEstimate, estimate_field, field_metrics, field_status_line
from rtmd.estimation.health import MISMATCH_ADVICE, ModelHealth
from rtmd.estimation.heater_power import HeaterPowerEstimator, checked_prior
from rtmd.estimation.observer import PerturbationObserver
from rtmd.limits import RecipeLimits, check_recipe_limits
from rtmd.model.field import FieldMap, field_map_for, field_map_path_for
from rtmd.model.rom import ReducedOrderModel, RomError, load_rom_or_reference
from rtmd.mold import CAVITY_FACES, Mold, load_mold
from rtmd.recipe import Recipe, RecipeRunner, load_recipe, shipped_recipes
from rtmd.safety.alarms import ALARM_SPECS, Alarm, AlarmBook, AlarmCode, AlarmEvent, Severity
from rtmd.safety.interlocks import SafetyVerdict, SupervisionInput, Supervisor
from rtmd.safety.settings import check_settings_for_mold

__all__ = [
    "Components",
    "build_components",
    "find_recipe",
    "check_configured_recipes",
    "ControlLoop",
    "ExplicitClockDriver",
    "Daemon",
    "check_time_scale",
    "freeze_startup_heap",
    "alarm_key",
    "ALIVE_FACTOR",
    "INTERLOCK_CODES",
    "ALARM_SEVERITIES",
    "BUS_ERROR_KINDS",
    "DAEMON_ALARM_CODES",
    "ALARM_RECORDS_UNWRITABLE",
    "ALARM_OUTPUTS_NOT_OFF",
    "RECORDS_WRITE_ERRORS",
    "EXIT_RECORDS_UNWRITABLE",
    "EXIT_INTERNAL_ERROR",
    "EXIT_CONFIG_ERROR",
    "EXIT_STATION_UNREACHABLE",
    "EXIT_LISTEN_FAILED",
    "EXIT_CODES",
    "StartupError",
    "ALARM_COMMAND_FAILED",
    "WAITING_FOR_STATION",
    "SUPERVISION_MISFIRE_GRACE_S",
    "HOUSEKEEPING_GRACE_WALL_S",
    "STOP_FINISH_WALL_S",
]

#: The control cycle is alive while its last success is younger than this many Ts.
ALIVE_FACTOR = 1.5
#: Alarm code of a control cycle that raised.
ALARM_CYCLE_FAILED = "control_cycle_failed"
#: Alarm code of a supervision tick whose evaluation raised (heaters off: nothing judges the plant).
ALARM_SUPERVISION_FAILED = "supervision_failed"
#: Alarm code of a checkpoint that says the previous run ended in a fault.
ALARM_PREVIOUS_FAULT = "previous_fault"
#: Alarm code of a records or checkpoint write that failed (disk full, I/O error): a cure that cannot
#: be recorded does not go on, heaters off, latched; one alarm, not one per Ts.
ALARM_RECORDS_UNWRITABLE = "records_unwritable"
#: Alarm code of a latched trip whose heaters-off the station does not read back (enable coil, duty
#: registers or heater currents still on): the daemon writes off again every tick and stops kicking the
#: station's watchdog, so the station's own watchdog drops the outputs.
ALARM_OUTPUTS_NOT_OFF = "outputs_not_off"
#: Alarm code of an operator command whose station write failed (the station refused it or did not
#: answer): the outputs are in doubt, so heaters off is attempted and the loop latched.
ALARM_COMMAND_FAILED = "operator_command_failed"
#: The daemon's own alarm codes (the safety layer's are :class:`~rtmd.safety.alarms.AlarmCode`).
DAEMON_ALARM_CODES = (ALARM_CYCLE_FAILED, ALARM_SUPERVISION_FAILED, ALARM_PREVIOUS_FAULT, ALARM_RECORDS_UNWRITABLE,
                      ALARM_OUTPUTS_NOT_OFF, ALARM_COMMAND_FAILED)
#: The errors of a failed records or checkpoint write (each names the file and the OS/SQLite error).
RECORDS_WRITE_ERRORS = (RecordsWriteError, CheckpointWriteError)
#: Mode of the loop while it waits at start for the station to answer (heaters off, nothing written).
WAITING_FOR_STATION = Mode.WAITING_FOR_STATION
#: Longest pause of the station wait's loop, wall s: systemd's WATCHDOG=1 (at its own interval) and
#: EXTEND_TIMEOUT_USEC are sent from it; a stop request or the end of a try ends a pause at once.
STATION_WAIT_POLL_WALL_S = 1.0
#: While waiting for the station, systemd's start timeout is extended by this much (EXTEND_TIMEOUT_USEC),
#: wall s, re-sent every :data:`STATION_WAIT_POLL_WALL_S` at most: a daemon that waits is not killed by
#: ``TimeoutStartSec=``, one that hangs while waiting is, this long after its last extension.
STATION_WAIT_EXTEND_WALL_S = 30.0
#: Severity of every alarm code, as ``rtmd_alarm_active{code,severity}`` exports it: the safety layer's
#: from its ALARM_SPECS, the daemon's own are trips (heaters off, latched until a reset).
ALARM_SEVERITIES: dict[str, str] = {**{c.value: str(ALARM_SPECS[c].severity) for c in AlarmCode},
                                    **{c: str(Severity.TRIP) for c in DAEMON_ALARM_CODES}}
#: Every code exported in ``rtmd_alarm_active{code,severity}`` (the trips also in ``rtmd_trip_active{code}``).
INTERLOCK_CODES = tuple(ALARM_SEVERITIES)
#: Seconds per hour (``bakeout_after_idle_h``).
SECONDS_PER_HOUR = 3600.0
#: Longest time ``shelve`` may hide a warning for, plant s (a shift: a shelved warning must come back).
SHELVE_MAX_S = 8 * 3600.0
#: Every kind exported as ``rtmd_bus_errors_total{kind}`` (the station error classes' names).
BUS_ERROR_KINDS = tuple(c.__name__ for c in (StationError, StationConnectionError, StationTimeout,
                                             StationProtocolError, StationExceptionReply, StaleDataError,
                                             StationValueError))
#: Range an operator's ambient may have, C (the mold definition's own bounds).
AMBIENT_MIN_C, AMBIENT_MAX_C = -40.0, 80.0
#: Tolerance of a cycle-grid comparison, in periods (float rounding of plant times).
GRID_EPS = 1e-6
#: Longest wall time any single station call may take before the daemon gives up on it, s.
STATION_CALL_GUARD_WALL_S = 10.0
#: Plant seconds an operator reset's own evaluation is placed after the last supervision tick
#: when both fall on the same instant (the supervisor needs strictly increasing time).
RESET_EVAL_STEP_S = 1e-3
#: Fraction of Ts a control cycle may run late (misfire grace) when not configured: a later cycle is
#: skipped and the next one, on the grid, accounts for the missed period.
DEFAULT_MISFIRE_FRACTION = 0.5
#: Misfire grace of the supervision tick: a late tick always runs (once, coalesced); a late safety
#: evaluation is better than none, and it judges the plant time it really runs at.
SUPERVISION_MISFIRE_GRACE_S = math.inf
#: APScheduler's misfire grace of the daily housekeeping, wall s (a clock step or a busy hour).
HOUSEKEEPING_GRACE_WALL_S = 3600
#: Wall time a cycle or tick in flight at stop may take to finish (its record kept) before it is
#: cancelled, s; the heaters are already off by then.
STOP_FINISH_WALL_S = 2 * STATION_CALL_GUARD_WALL_S

log = structlog.get_logger("rtmd.daemon")


def freeze_startup_heap() -> None:
    """Collect the start-up's garbage, then move every object left (modules, the mold, the ROM,
    the observer and the controller's matrices: about 80 000) out of the cyclic collector's reach
    (:func:`gc.freeze`) for the process's life. A full collection over them took 18 to 35 ms on
    the bench (``benchmarks/bench_daemon.py``), more than a control cycle; the collector's thresholds
    make one rare (none in 300 bench cycles, which ran 14 young collections of 0.1-0.2 ms), but one
    that falls in a cycle or a tick costs that much. After the freeze it scans only what the run
    allocated since. Called once by the daemon process (:meth:`Daemon.run`, before it listens and
    waits for the station), never by a library user (frozen objects are never collected)."""
    gc.collect()
    gc.freeze()


class StartupError(RuntimeError):
    """``rtmd run`` cannot start: one line naming the file or address and the cause, and its exit status.

    Attributes
    ----------
    exit_code : one of :data:`EXIT_CODES`.
    """

    def __init__(self, exit_code: int, message: str) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def _short(v: Any, limit: int = 60) -> str:
    """``repr(v)``, cut to ``limit`` characters (an operator's bad value quoted back in an error)."""
    try:
        text = repr(v)
    except ValueError:  # an integer too long to print
        return f"<{type(v).__name__}>"
    return text if len(text) <= limit else text[:limit] + "..."


def alarm_key(alarm: Alarm) -> str:
    """How an alarm is named in status, records and logs: ``code`` or ``code:source`` (``heater_open:U7``)."""
    return alarm.code.value if alarm.source is None else f"{alarm.code.value}:{alarm.source}"


# ---------------------------------------------------------------- assembly
@dataclass
class Components:
    """The validated pure parts of a daemon: mold, ROM, controller and observer factories."""

    mold: Mold
    rom: ReducedOrderModel
    controller_name: str
    build_controller: Callable[[], Controller]
    build_observer: Callable[[], PerturbationObserver]
    #: the cavity surface map over the ROM state (issue 17), None when the ROM has none
    field_map: FieldMap | None = None
    #: per heater real / rated power measured at commissioning (NaN: not measured), None without
    heater_power_prior: NDArray[np.float64] | None = None
    #: whether the controller weighs the cavity surface field (``controller.settings.field_cost`` resolved)
    field_cost: bool = False


def build_components(cfg: DaemonConfig) -> Components:
    """Load the mold and ROM of ``cfg`` and check they belong together; build nothing with I/O.

    Raises
    ------
    ValueError
        Naming the key: ``mold.path`` (bad definition), ``safety.*`` (settings that do not fit the
        mold: :func:`~rtmd.safety.settings.check_settings_for_mold`), ``service.autostart_recipe`` (a
        recipe that does not load or breaks the limits, :func:`check_configured_recipes`),
        ``model.rom_path`` (missing, corrupt, another mold's or another Ts's ROM), ``controller`` (the
        controller refuses the model).
    """
    try:
        mold = load_mold(cfg.mold.path)
    except (ValueError, OSError) as err:
        raise ValueError(f"mold.path: {err}") from None
    check_mold_fits_io_map(mold)  # the station's fixed channels: 20 heater outputs, 14 thermocouples
    check_settings_for_mold(cfg.safety, mold)  # safety.unfitted_channels, .min_healthy_control, .overtemp_limit_c
    check_configured_recipes(cfg, mold, directory=False)  # service.autostart_recipe within the limits
    rom_path = cfg.model.rom_artifact_path()
    try:
        rom = load_rom_or_reference(rom_path, mold=mold, Ts_s=cfg.model.Ts_s)
    except (RomError, OSError) as err:
        raise ValueError(f"model.rom_path: {err}") from None
    if rom.mold_fingerprint != mold.fingerprint():
        raise ValueError("model.rom_path: the ROM was identified for another mold definition than mold.path "
                         f"(ROM {rom.mold_fingerprint[:12]}..., mold {mold.fingerprint()[:12]}...)")
    aug = rom.augmented()
    try:
        fmap = field_map_for(rom, rom_path)
    except RomError as err:
        raise ValueError(f"model.rom_path: {err}") from None
    settings = cfg.controller.controller_settings()
    name = cfg.controller.variant
    if settings.field_cost is None:  # by default the surface is weighed wherever the ROM can see it
        settings = settings.model_copy(update={"field_cost": name in FIELD_COST_VARIANTS and fmap is not None})
    if settings.field_cost and settings.field_map_path is None and rom_path is not None \
            and field_map_path_for(rom_path).with_suffix(".npz").is_file():
        # the field cost weighs the map of the ROM it runs on: the one beside it
        settings = settings.model_copy(update={"field_map_path": str(field_map_path_for(rom_path))})

    def make_controller() -> Controller:
        return build_controller(name, mold, aug, settings)

    # every fitted thermocouple is a measurement (issue 16): the channels the configuration does not
    # name unfitted; a run's recipe may narrow them (ControlLoop), the valid mask drops failed ones
    measured = [i for i, ch in enumerate(mold.sensor_ids) if ch not in cfg.safety.unfitted_channels]
    bias_std = cfg.model.sensor_bias_std_c
    try:
        bias_prior = rom.sensor_offsets([mold.sensor_ids[i] for i in measured]) if bias_std is not None else None
    except ValueError as err:
        raise ValueError(f"model.rom_path: {err}") from None
    ambient = mold.ambient_c if cfg.model.ambient_c is None else cfg.model.ambient_c
    try:
        ratios = rom.heater_power_ratios(list(mold.heater_ids))
        power_prior = None if ratios is None else checked_prior(ratios, mold.n_heaters)
    except ValueError as err:
        raise ValueError(f"model.rom_path: {err}") from None

    def make_observer() -> PerturbationObserver:
        return PerturbationObserver(aug, measured=measured, ambient_c=ambient, bias_std_c=bias_std,
                                    bias_prior_c=bias_prior, bias_learning=cfg.model.sensor_bias_learning)

    try:
        make_controller()
        make_observer()
    except ValueError as err:
        raise ValueError(f"controller: {err}") from None
    return Components(mold=mold, rom=rom, controller_name=name, build_controller=make_controller,
                      build_observer=make_observer, field_map=fmap, heater_power_prior=power_prior,
                      field_cost=bool(settings.field_cost))


def check_mold_fits_io_map(mold: Mold) -> None:
    """Refuse a mold whose heaters and thermocouples do not match the station's I/O map.

    The station has :data:`~rtmd.core.snapshot.N_HEATERS` heater outputs and
    :data:`~rtmd.core.snapshot.N_TEMPERATURES` thermocouple channels (``io-map.md``, the fieldbus
    contract); the daemon drives every output and reads every channel, so the mold must name each.

    Raises
    ------
    ValueError
        ``mold.path: ...`` with the mold's counts and the I/O map's.
    """
    n_h, n_t = mold.n_heaters, mold.n_sensors
    if (n_h, n_t) != (N_HEATERS, N_TEMPERATURES):
        raise ValueError(f"mold.path: the mold {mold.name!r} has {n_h} heaters and {n_t} thermocouple channels; "
                         f"the station's I/O map has {N_HEATERS} heater outputs and {N_TEMPERATURES} thermocouple "
                         "channels, and the mold must define exactly those")


def find_recipe(cfg: DaemonConfig, name: str) -> Recipe:
    """The recipe ``rtmd ctl start NAME`` means: ``NAME.toml`` in ``recipes.directory``, else a file or a
    shipped recipe of that name (:func:`~rtmd.recipe.load_recipe`).

    Raises
    ------
    FileNotFoundError
        Naming the recipe and every place it was looked for.
    RecipeError
        If the file found is not a valid recipe (with its position or keys).
    """
    d = cfg.recipes.directory
    if d is not None and (d / f"{name}.toml").is_file():
        return load_recipe(d / f"{name}.toml")
    try:
        return load_recipe(name)
    except FileNotFoundError:
        looked = [f"a file {name!r} (from the daemon's folder {Path.cwd()})"]
        looked.append(f"{d / (name + '.toml')} (recipes.directory)" if d is not None
                      else "no recipes.directory configured")
        looked.append(f"the shipped recipes ({', '.join(shipped_recipes())})")
        raise FileNotFoundError(f"recipe {name!r} not found: looked for " + "; ".join(looked)) from None


def check_configured_recipes(cfg: DaemonConfig, mold: Mold, *, directory: bool = True) -> list[str]:
    """Load the configured recipes and check each against the limits (:mod:`rtmd.limits`); their names.

    ``service.autostart_recipe`` always; with ``directory`` also every ``*.toml`` of ``recipes.directory``.
    Each is checked from the mold's ambient temperature (a cold start: the first ramp's span is
    then the longest).

    Raises
    ------
    ValueError
        ``service.autostart_recipe: ...`` or ``recipes.directory: FILE: ...``, one line per problem,
        each naming the segment and field.
    """
    limits = RecipeLimits.of(mold, cfg.safety)
    problems: list[str] = []
    checked: list[str] = []

    def check(key: str, load: Callable[[], Recipe]) -> None:
        try:
            recipe = load()
            check_recipe_limits(recipe, limits, start_temp_c=mold.ambient_c)
        except (ValueError, OSError) as err:
            problems.append(f"{key}: {err}")
        else:
            checked.append(recipe.name)

    if cfg.service.autostart_recipe:
        name = cfg.service.autostart_recipe
        check("service.autostart_recipe", lambda: find_recipe(cfg, name))
    d = cfg.recipes.directory
    if directory and d is not None:
        if not d.is_dir():
            problems.append(f"recipes.directory: {d} is not a directory")
        else:
            for path in sorted(d.glob("*.toml")):
                check(f"recipes.directory: {path}", functools.partial(load_recipe, path))
    if problems:
        raise ValueError("\n".join(problems))
    return checked


def check_time_scale(cfg: DaemonConfig, time_scale: float) -> None:
    """Refuse a time scale that makes the supervision period, or the station watchdog, too short in wall time.

    Raises
    ------
    ValueError
        With the largest usable time scale.
    """
    if not (math.isfinite(time_scale) and time_scale > 0):
        raise ValueError(f"--time-scale must be a positive number, got {time_scale}")
    wall = cfg.service.supervision_period_s / time_scale
    if wall < cfg.service.min_supervision_wall_s:
        s_max = cfg.service.supervision_period_s / cfg.service.min_supervision_wall_s
        raise ValueError(
            f"time scale {time_scale:g} makes the supervision period {wall * 1e3:.1f} ms of wall time, shorter "
            f"than service.min_supervision_wall_s = {cfg.service.min_supervision_wall_s * 1e3:.0f} ms; the largest "
            f"usable time scale with service.supervision_period_s = {cfg.service.supervision_period_s:g} s is "
            f"{s_max:g}")
    wd_wall = cfg.station.watchdog_timeout_s / time_scale
    if wd_wall < cfg.service.min_watchdog_wall_s:
        s_max = cfg.station.watchdog_timeout_s / cfg.service.min_watchdog_wall_s
        raise ValueError(
            f"time scale {time_scale:g} makes the station watchdog ({cfg.station.watchdog_timeout_s:g} s) "
            f"{wd_wall * 1e3:.0f} ms of wall time, shorter than service.min_watchdog_wall_s = "
            f"{cfg.service.min_watchdog_wall_s:g} s; raise station.watchdog_timeout_s or use a time scale of at "
            f"most {s_max:g}")


# ---------------------------------------------------------------- the loop
class ControlLoop:
    """The control loop with plant time supplied by the caller (see the module docstring).

    Parameters
    ----------
    cfg : the validated configuration (paths resolved).
    station : the I/O station (not connected yet).
    components : from :func:`build_components`.
    notifier : systemd notifier (default: from the environment).
    metrics : metrics (default: a fresh registry).
    wall_clock : UNIX time source (tests may replace it): records, checkpoints, the resume window's age
        and the last-success metric only; nothing is scheduled or timed from it.
    monotonic_clock : monotonic time source, s: the interval of systemd's WATCHDOG=1 (a step of the
        wall clock must not hold it back).
    plant_clock : plant time now, s, when the caller's clock runs on while a cycle computes (the
        daemon's wall clock at a time scale); None (explicit clock): the time given to each call.
        Duty writes are stamped with it, so the safety layer knows when duties really changed.
    time_scale : plant seconds per wall second of the run (1 on a real mold); the safety layer turns
        its wall-time latency allowances into plant time with it (``safety.time_scale``).
    checkpoints : write the checkpoint (``checkpoint.path``) every cycle and after each command and
        trip, so a restart resumes the run (the daemon always does). False: no checkpoint is built or
        written, so nothing can be resumed: for a bench run that is never resumed (serialising the
        observer's covariance every cycle is then wasted work).
    """

    def __init__(self, cfg: DaemonConfig, station: Station, components: Components, *,
                 notifier: SystemdNotifier | None = None, metrics: DaemonMetrics | None = None,
                 wall_clock: Callable[[], float] = time.time,
                 monotonic_clock: Callable[[], float] = time.monotonic,
                 plant_clock: Callable[[], float] | None = None, time_scale: float = 1.0,
                 checkpoints: bool = True) -> None:
        self.cfg = cfg
        self.station = station
        self.c = components
        mold = components.mold
        self.mold = mold
        self.mold_fingerprint = mold.fingerprint()
        self.Ts_s = float(cfg.model.Ts_s)
        settings = cfg.controller.controller_settings()
        self.horizon = settings.horizon
        self.rated_w = np.asarray(mold.rated_power_w, dtype=float)
        self.n_heaters, self.n_sensors = mold.n_heaters, mold.n_sensors
        #: the limit stage's limits: the one rate limit (controller.duty_rate_limit) and the power limit
        self.limits = DutyLimits(rate_limit=float(cfg.controller.duty_rate_limit),
                                 power_limit_w=float(settings.power_limit_w if settings.power_limit_w is not None
                                                     else self.rated_w.sum()),
                                 rated_w=self.rated_w)
        self.checkpoints = checkpoints
        self.sensor_ids = list(mold.sensor_ids)
        self.control_idx = np.asarray(mold.control_indices, dtype=int)
        self.controller = components.build_controller()
        self.observer = components.build_observer()
        #: channels the observer measures (every fitted one) and those fitted now (config, narrowed by a run's recipe)
        self.meas_idx = np.asarray(self.observer.measured, dtype=int)
        self.fitted_cfg = np.array([ch not in cfg.safety.unfitted_channels for ch in self.sensor_ids])
        self.fitted_now = self.fitted_cfg.copy()
        #: where the ambient came from (see rtmd.estimation.ambient) and any warning about it
        self.ambient_source = "config" if cfg.model.ambient_c is not None else "mold"
        self.ambient_note = ""
        self._cp_ambient: float | None = None
        self.health = ModelHealth(window=cfg.model.health_window, alpha=cfg.model.health_alpha,
                                  nis_allowance=cfg.model.health_nis_allowance)
        self.model_alarms = AlarmBook()  # the model_mismatch warning (not the safety layer's: never a trip)
        self.notifier = notifier or SystemdNotifier()
        roles = [t.role for t in mold.thermocouples.channels]
        virtual = [self.sensor_ids[i] for i in mold.auxiliary_indices] \
            if components.controller_name in ("extended", "symmetric") else []
        self.metrics = metrics or DaemonMetrics(
            sensor_ids=self.sensor_ids, sensor_roles=roles, heater_ids=mold.heater_ids, virtual_ids=virtual,
            alarm_severities=ALARM_SEVERITIES, bus_error_kinds=BUS_ERROR_KINDS, control_period_s=self.Ts_s,
            supervision_period_s=cfg.service.supervision_period_s)
        self.aux_idx = np.asarray(mold.auxiliary_indices, dtype=int)
        self.safety_settings = safety_settings_for(cfg.safety, cfg.service.supervision_period_s,
                                                   time_scale=time_scale)
        #: the judge stage: the supervisor at strictly increasing plant times, and its verdict in force
        self.judge = Judge(Supervisor(self.safety_settings, mold))
        #: per heater upper duty bound from the safety layer (0: excluded open heater)
        self.umax = np.ones(self.n_heaters)
        #: each heater's real / rated power (None: not learnt and no commissioned ratios); plan and
        #: observe use it. A commissioned ROM's inputs are rated-power-equivalent duties: its measured
        #: ratios start the estimate (and stay, with the learning off by config)
        prior = components.heater_power_prior
        self.heater_power: HeaterPowerEstimator | None = (
            HeaterPowerEstimator(self.supervisor.rated_a, prior=prior, learning=cfg.model.heater_power_from_currents)
            if cfg.model.heater_power_from_currents or prior is not None else None)
        #: plant time of the last write that reached the station (the currents lag it), s
        self._last_write_t: float | None = None
        #: per channel: failed according to the safety layer (masked from observer, soak and controller)
        self.failed = np.zeros(self.n_sensors, dtype=bool)
        self._last_read_ok_t: float | None = None  # plant time of the last successful read
        #: the actuate stage: the station's outputs (duties and enable written last, the applied record)
        self.actuator = Actuator(station, self.n_heaters, self._guarded)
        self.recorder = RunRecorder(cfg.records.path)
        self.wall = wall_clock
        self.monotonic = monotonic_clock
        self.plant_clock = plant_clock
        # loop state
        self._mode = Mode.STARTING
        #: why the loop latched in a fault (None: not latched)
        self.fault: FaultReason | None = None
        self.alarms: dict[str, str] = {}
        #: acknowledged active alarms: key -> plant time of the ``ack``, s (dropped when the alarm clears)
        self.acknowledged: dict[str, float] = {}
        #: shelved warnings: key -> plant time the shelving ends, s (not active in metrics meanwhile)
        self.shelved: dict[str, float] = {}
        self.runner: RecipeRunner | None = None
        self.recipe: Recipe | None = None
        self.cycle_no = 0
        self.manual_duties: NDArray[np.float64] | None = None
        self._obs_t: float | None = None           # plant time the observer's state is at
        self._last_cp: Checkpoint | None = None    # the checkpoint written last
        #: the controller's inputs of the last step, and its preparation of the next (_start_prepare)
        self._last_inputs: ControlInputs | None = None
        self._preparing: asyncio.Future[tuple[bool, str | None]] | None = None
        self.last_snapshot: InputSnapshot | None = None
        self.last_estimate: Any = None
        #: the cavity surface map (None: the ROM has none) and this cycle's field estimate
        self.field_map: FieldMap | None = components.field_map
        #: the controller and whether its cost weighs the cavity surface (the resolved setting)
        self.controller_name, self.field_cost = components.controller_name, components.field_cost
        self.last_field: FieldEstimate | None = None
        self.last_reference_c: float | None = None
        self.last_result: Any = None
        self.last_cycle_ok_t: float | None = None
        self.started_t: float | None = None
        self.ready = False
        self._next_sample_t: float | None = None
        self._last_wd_mono = -math.inf  # monotonic time of the last WATCHDOG=1
        self._last_extend_mono = -math.inf  # monotonic time of the last EXTEND_TIMEOUT_USEC (station wait)
        self.resume_reason = ""
        #: plant time of the resumed checkpoint's last cycle (the grid the next cycles continue), or None
        self.resumed_cycle_t_s: float | None = None
        self.closed = False
        self.last_summary: RunSummary | None = None
        #: while latched: the station read back every output off at the last supervision tick (enable
        #: coil, duty registers, heater currents); only then is its watchdog kicked
        self.off_read_back = False
        #: plant time of the trip's heaters-off write (the read-back is judged after it; currents lag it)
        self._off_written_t: float | None = None
        self._wd_mismatch_seen = 0  # the supervisor's failed-re-arm count already exported
        #: every distinct records/checkpoint write failure since startup (file and OS/SQLite error)
        self.records_errors: list[str] = []
        #: the station answered at start (connect, watchdog armed, heaters off, first read)
        self.station_up = False
        #: while waiting for the station at start: address, tries, last error, wall s waited (else None)
        self.station_wait: dict[str, Any] | None = None
        self._first_snapshot: InputSnapshot | None = None
        self._cp_loaded = False
        self._startup_cp: Checkpoint | None = None

    # ---- life cycle ----------------------------------------------------------
    @property
    def station_address(self) -> str:
        """The station as logs and errors name it: backend and address (``modbus 10.0.0.5:502``)."""
        addr = getattr(self.station, "address", None)
        return f"{self.cfg.station.backend} {addr}" if addr else self.cfg.station.backend

    @property
    def supervisor(self) -> Supervisor:
        """The safety layer (:class:`~rtmd.safety.interlocks.Supervisor`) the judge stage evaluates."""
        return self.judge.supervisor

    @supervisor.setter
    def supervisor(self, sup: Supervisor) -> None:
        self.judge.supervisor = sup

    @property
    def verdict(self) -> SafetyVerdict | None:
        """The safety layer's verdict in force (None before the first evaluation or after one that failed)."""
        return self.judge.verdict

    @property
    def u_prev(self) -> NDArray[np.float64]:
        """(n_heaters,) duties written last, 0..1 (in force on the station)."""
        return self.actuator.duties

    @property
    def applied(self) -> AppliedDuties | None:
        """The duties really applied since the observer's last period (None before startup)."""
        return self.actuator.applied

    @property
    def fault_reason(self) -> str | None:
        """:attr:`fault` as one line (``key: message; ...``), or None when not latched."""
        return None if self.fault is None else str(self.fault)

    async def startup(self, t_s: float) -> None:
        """Wait for the station (connect, arm the watchdog, heaters off, first read: READY=1), then
        resume or idle.

        :meth:`wait_for_station` is awaited first unless the caller did (the daemon does, with the
        operator socket and the metrics already up).
        """
        if not self.station_up:
            await self.wait_for_station()
        snap = self._first_snapshot
        assert snap is not None
        self.started_t = t_s
        self._seen(snap, t_s)
        self.notifier.ready(f"rtmd {__version__}: first read ok")
        self.ready = True
        self.actuator.applied = AppliedDuties(t_s, np.zeros(self.n_heaters))
        self._obs_t = t_s
        self._resume_or_idle(t_s, snap)
        if self.mode in RUN_MODES:
            # a resumed run continues with the checkpoint's duties, once the safety layer judged the first read
            await self._supervise(t_s, snap)
            if self.mode in RUN_MODES:
                await self._write(t_s, self._limited(Plan(self.u_prev, DutySource.HOLD)))
        self.last_cycle_ok_t = t_s
        log.info("daemon_started", mode=self.mode, reason=self.resume_reason, t_s=t_s, controller=self.controller_name,
                 field_cost=self.field_cost)

    async def _first_contact(self) -> InputSnapshot:
        """Connect, arm the station's watchdog, heaters off, one read: the station answers."""
        await self.station.connect()  # not guarded: the backends bound it (CAN waits for first frames)
        await self._guarded(self.station.arm_watchdog, self.cfg.station.watchdog_timeout_s)
        await self.actuator.off_io()
        return await self._guarded(self.station.read_inputs)

    async def wait_for_station(self, *, stop: asyncio.Event | None = None) -> bool:
        """Bring the station up, trying again with a capped exponential backoff until it answers.

        One try is :meth:`_first_contact` (connect, arm the watchdog, heaters off, first read); a
        failed try is logged (``station_wait``: address, try, error, next try in) and the next one
        follows after ``service.station_wait_initial_wall_s``, doubling up to
        ``service.station_wait_max_wall_s`` (wall s). Meanwhile the mode is
        :data:`WAITING_FOR_STATION` (``status`` gives the address and the last error; the
        ``rtmd_waiting_for_station`` gauge is 1), nothing but those tries goes to the station, and
        systemd's watchdog gets WATCHDOG=1 at its interval (READY=1 only comes with the first read).

        Returns True once the station answered, False if ``stop`` was set first.

        Raises
        ------
        StartupError
            :data:`EXIT_STATION_UNREACHABLE`, naming the address, the tries and the last error, once
            ``service.station_wait_give_up_wall_s`` has passed without an answer.
        """
        svc = self.cfg.service
        addr = self.station_address
        give_up = svc.station_wait_give_up_wall_s
        delay = svc.station_wait_initial_wall_s
        t0, since_wall = self.monotonic(), self.wall()
        self._fire(Trigger.WAIT_FOR_STATION)
        self.metrics.waiting_for_station.set(1)
        attempt = 0
        try:
            while True:
                attempt += 1
                contact = asyncio.ensure_future(self._first_contact())
                if not await self._wait_kicking(contact, stop, None):
                    contact.cancel()
                    with contextlib.suppress(BaseException):
                        await contact
                    return False
                err = contact.exception()
                if err is None:
                    self._first_snapshot = contact.result()
                    break
                if not isinstance(err, (StationError, OSError)):
                    raise err
                with contextlib.suppress(Exception):
                    await self.station.close()  # a half-made link is remade whole on the next try
                waited = self.monotonic() - t0
                error = f"{type(err).__name__}: {err}"
                self.station_wait = {"address": addr, "attempts": attempt, "last_error": error,
                                     "waited_wall_s": waited, "since_wall": since_wall,
                                     "give_up_wall_s": give_up}
                if give_up is not None and waited >= give_up:
                    log.error("station_unreachable", address=addr, attempts=attempt, waited_wall_s=round(waited, 3),
                              error=error)
                    raise StartupError(EXIT_STATION_UNREACHABLE,
                                       f"station {addr}: no answer after {attempt} tries over {waited:.1f} s "
                                       f"(service.station_wait_give_up_wall_s = {give_up:g}): {error}")
                pause = delay if give_up is None else min(delay, give_up - waited)
                log.warning("station_wait", address=addr, attempt=attempt, error=error,
                            retry_in_wall_s=round(pause, 3), waited_wall_s=round(waited, 3))
                self.notifier.status(f"waiting for the station {addr} (try {attempt}): {error}")
                if not await self._wait_kicking(None, stop, pause):
                    return False
                delay = min(2.0 * delay, svc.station_wait_max_wall_s)
        finally:
            self.metrics.waiting_for_station.set(0)
        if attempt > 1:
            log.info("station_answered", address=addr, attempts=attempt,
                     waited_wall_s=round(self.monotonic() - t0, 3))
        self.station_wait = None
        self.station_up = True
        self._fire(Trigger.STATION_ANSWERED)
        return True

    async def _wait_kicking(self, task: asyncio.Future[Any] | None, stop: asyncio.Event | None,
                            timeout_s: float | None) -> bool:
        """Wait for ``task`` to finish (or ``timeout_s`` wall s to pass) while sending systemd's
        WATCHDOG=1 at its interval and extending its start timeout; False as soon as ``stop`` is set."""
        end = None if timeout_s is None else self.monotonic() + timeout_s
        stopper = asyncio.ensure_future(stop.wait()) if stop is not None else None
        try:
            while True:
                now = self.monotonic()
                interval = self.notifier.watchdog_interval_s
                if interval is not None and now - self._last_wd_mono >= interval:
                    self.notifier.watchdog()
                    self._last_wd_mono = now
                if now - self._last_extend_mono >= STATION_WAIT_POLL_WALL_S:
                    self.notifier.extend_timeout(STATION_WAIT_EXTEND_WALL_S)
                    self._last_extend_mono = now
                if stop is not None and stop.is_set():
                    return False
                if (task is not None and task.done()) or (end is not None and now >= end):
                    return True
                chunk = min(interval, STATION_WAIT_POLL_WALL_S) if interval is not None else STATION_WAIT_POLL_WALL_S
                if end is not None:
                    chunk = min(chunk, end - now)
                waiters = [w for w in (task, stopper) if w is not None]
                if waiters:
                    await asyncio.wait(waiters, timeout=chunk, return_when=asyncio.FIRST_COMPLETED)
                else:
                    await asyncio.sleep(chunk)
        finally:
            if stopper is not None:
                stopper.cancel()

    def load_checkpoint(self) -> Checkpoint | None:
        """The checkpoint to start from, read once; one that is not a checkpoint is set aside.

        A file that is unreadable or of the wrong shape (``[]``, ``"hello"``, a string ``t_s``, a
        missing key) is logged (``checkpoint_rejected``, with the file and the reason), renamed to
        ``<name>.rejected-<UTC time>`` (kept for inspection, so the next start is not blocked by
        it) and the loop starts idle; :attr:`resume_reason` says so.
        """
        if self._cp_loaded:
            return self._startup_cp
        self._cp_loaded = True
        path = self.cfg.checkpoint.path
        try:
            self._startup_cp = read_checkpoint(path)
        except CheckpointError as err:
            self._startup_cp = None
            self._reject_checkpoint(str(err))
        return self._startup_cp

    def _reject_checkpoint(self, why: str) -> None:
        """Set the checkpoint file aside (renamed) and say why in the log and :attr:`resume_reason`."""
        path = self.cfg.checkpoint.path
        try:
            moved = set_aside_checkpoint(path, self.wall())
            where = f"set aside as {moved}"
        except OSError as err:
            moved, where = None, f"could not be set aside ({err.strerror or err})"
        log.error("checkpoint_rejected", path=str(path), error=why, set_aside=None if moved is None else str(moved))
        self.resume_reason = f"checkpoint rejected: {why}; {where}: starting idle, heaters off"

    def _resume_or_idle(self, t_s: float, snap: InputSnapshot) -> None:
        cp = self.load_checkpoint()
        amb = (cp.observer_state or {}).get("ambient_c") if cp is not None else None
        self._cp_ambient = float(amb) if isinstance(amb, (int, float)) and math.isfinite(amb) else None
        decision = resume_decision(cp, now_wall=self.wall(), resume_within_wall_s=self.cfg.service.resume_within_wall_s,
                                   mold_fingerprint=self.mold_fingerprint, controller=self.c.controller_name)
        if not self.resume_reason:
            self.resume_reason = decision.reason
        if decision.resume and cp is not None:
            try:
                self._restore(cp, t_s)
                self._fire(Trigger.STARTED, Mode(cp.mode))
                return
            except (ValueError, KeyError, TypeError, OSError, sqlite3.Error) as err:
                self._reject_checkpoint(f"checkpoint {self.cfg.checkpoint.path} could not be restored "
                                        f"({type(err).__name__}: {err})")
                self.runner, self.recipe = None, None
                self.observer = self.c.build_observer()
                self.controller = self.c.build_controller()
                self.actuator.applied = AppliedDuties(t_s, np.zeros(self.n_heaters))
                self._obs_t, self.resumed_cycle_t_s = t_s, None
        if cp is not None and cp.faulted:
            self.alarms[ALARM_PREVIOUS_FAULT] = cp.fault_reason or "fault"
        if cp is not None:
            try:
                self._restore_safety(cp)  # a trip latched before the restart stays latched
            except (ValueError, KeyError, TypeError) as err:
                self.supervisor = Supervisor(self.safety_settings, self.mold)
                self._reject_checkpoint(f"checkpoint {self.cfg.checkpoint.path}: its safety alarms cannot be "
                                        f"restored ({type(err).__name__}: {err})")
        self._fire(Trigger.STARTED, Mode.IDLE)
        self._init_observer(snap, np.zeros(self.n_heaters))

    def _restore(self, cp: Checkpoint, t_s: float) -> None:
        """Resume ``cp`` at plant time ``t_s``: recipe, observer, controller, run, and the duties applied
        over the downtime (the checkpoint's until the heaters went off, then none) for the observer."""
        assert cp.recipe is not None and cp.recipe_state is not None and cp.run_id is not None
        recipe = Recipe.from_dict(cp.recipe_definition, source="checkpoint") \
            if cp.recipe_definition is not None else self._load_recipe(cp.recipe)
        runner = RecipeRunner(recipe)
        runner.set_state(cp.recipe_state)
        if cp.observer_state is None:
            raise ValueError("checkpoint has no observer state")
        self.observer.set_state(cp.observer_state)
        if self.cfg.model.ambient_c is not None:
            self.observer.set_ambient(self.cfg.model.ambient_c)
        else:
            self.ambient_source = "checkpoint"
        obs_t = float(cp.t_s if cp.extra.get("observer_t_s") is None else cp.extra["observer_t_s"])
        applied = AppliedDuties.from_dict(cp.extra["applied_duties"]) if cp.extra.get("applied_duties") \
            else AppliedDuties(obs_t, cp.duties)
        # a clean stop switched the heaters off and said when; after a kill the station held the
        # last duties until its own watchdog dropped them
        t_off = float(cp.extra.get("heaters_off_t_s", cp.t_s + self.cfg.station.watchdog_timeout_s))
        applied.set(min(t_off, t_s), np.zeros(self.n_heaters))
        if cp.controller_state is not None:
            self.controller.set_state(cp.controller_state)
        if self.heater_power is not None and cp.extra.get("heater_power") is not None:
            self.heater_power.set_state(cp.extra["heater_power"])
        self.recorder.resume_run(cp.run_id)
        self._record_field_map()
        self.recipe, self.runner = recipe, runner
        self._set_fitted(recipe)
        self.cycle_no = self.recorder.next_cycle_number()
        self.actuator.duties = np.asarray(cp.duties, dtype=float)
        self.manual_duties = None if cp.manual_duties is None else np.asarray(cp.manual_duties, dtype=float)
        Mode(cp.mode)  # the checkpoint's mode is one of the machine's (ValueError: not restored)
        self._next_sample_t = None
        self.actuator.applied, self._obs_t, self.resumed_cycle_t_s = applied, obs_t, obs_t
        self._restore_safety(cp)
        self.recorder.add_event(cp.t_s, "resumed", {"reason": self.resume_reason})

    def _restore_safety(self, cp: Checkpoint) -> None:
        """Carry the safety layer's active alarms over a restart (a latched trip stays latched, a failed
        sensor masked, an open heater excluded); its history restarts empty (the windows refill)."""
        alarms = cp.extra.get("safety_alarms") if cp.mold_fingerprint in (None, self.mold_fingerprint) else None
        if not alarms:
            return
        state = self.supervisor.get_state()
        state["alarms"] = alarms
        self.supervisor.set_state(state)
        self._masks_from_alarms()

    async def shutdown(self, reason: str, *, before_close: Callable[[], Awaitable[Any]] | None = None) -> None:
        """Heaters off, records flushed, STOPPING=1, station closed (idempotent).

        The heaters-off write takes the I/O lock, and from then on no duty write of a cycle still in
        flight reaches the station (:meth:`_write` checks ``closed``). ``before_close`` is awaited
        after the heaters-off and before the records and the station are closed (the daemon lets
        a cycle in flight finish there, so its record is kept).

        Every step after the heaters-off runs in its own guard: one that fails (a full disk under
        the records, a station gone) is logged with what failed and where, and the others still
        run. A records or checkpoint write that failed sets :attr:`records_lost` (the daemon then
        exits with :data:`EXIT_RECORDS_UNWRITABLE`).
        """
        if self.closed:
            return
        self.closed = True
        self.notifier.stopping(reason)
        self._fire(Trigger.STOP)
        try:
            await self.actuator.off(self._now(self._now_hint()))
        except StationError as err:
            log.error("heaters_off_failed_at_shutdown", error=str(err))
        t_off = self._now(self._now_hint())
        if before_close is not None:
            try:
                await before_close()
            except Exception as err:
                log.error("shutdown_step_failed", step="finish cycle in flight", error=f"{type(err).__name__}: {err}")
        await self._prepared()  # no worker thread of the controller's left running past the close
        self._shutdown_step("checkpoint heaters-off time", lambda: self._mark_heaters_off_in_checkpoint(t_off))
        if self.recorder.run_id is not None:
            run = self.recorder.run_id

            def stop_run() -> None:
                self.recorder.add_event(self._now_hint(), "stopped", {"reason": reason})
                self.recorder.mark_stopped(reason)

            self._shutdown_step(f"mark run {run} stopped", stop_run)
        self._shutdown_step("close records", self.recorder.close)
        try:
            await self.station.close()
        except Exception as err:
            log.error("shutdown_step_failed", step="close station", error=f"{type(err).__name__}: {err}")
        if self.records_lost:
            log.error("daemon_stopped", reason=reason, records_lost=True,
                      error="records or checkpoint writes failed during the run or at the stop (heaters off): "
                            + "; ".join(self.records_errors))
        else:
            log.info("daemon_stopped", reason=reason)

    @property
    def records_lost(self) -> bool:
        """Whether a records or checkpoint write failed since startup (see :attr:`records_errors`)."""
        return bool(self.records_errors)

    def _shutdown_step(self, step: str, fn: Callable[[], Any]) -> None:
        """Run one step of the stop; log a failure naming the step (a records failure is remembered)."""
        try:
            fn()
        except RECORDS_WRITE_ERRORS as err:
            self._note_records_error(err)
            log.error("shutdown_step_failed", step=step, error=str(err))
        except Exception as err:
            log.error("shutdown_step_failed", step=step, error=f"{type(err).__name__}: {err}")

    def _note_records_error(self, err: BaseException) -> None:
        msg = str(err)
        if msg not in self.records_errors:
            self.records_errors.append(msg)

    def _now_hint(self) -> float:
        """The latest plant time the loop was given (last cycle or supervision evaluation), s."""
        t = self.last_cycle_ok_t if self.last_cycle_ok_t is not None else 0.0
        last_eval = self.judge.last_t_s
        return max(t, last_eval) if math.isfinite(last_eval) else t

    def _mark_heaters_off_in_checkpoint(self, t_off_s: float) -> None:
        """At a clean stop: the last checkpoint again, saying when the heaters went off, plant s (for a
        resume's observer: the checkpoint's duties were applied until then, nothing after)."""
        cp = self._last_cp
        if cp is None or Mode(cp.mode) not in RUN_MODES:
            return
        self._write_checkpoint(cp.t_s, replace(cp, extra={**cp.extra, "heaters_off_t_s": t_off_s}))

    def next_resumed_cycle_t(self, t_s: float) -> float | None:
        """Plant time of the first cycle after a resume at ``t_s``: the next point of the checkpoint's
        cycle grid at least one Ts after its last cycle (None if nothing was resumed)."""
        grid = self.resumed_cycle_t_s
        if grid is None:
            return None
        k = max(1, math.ceil((t_s - grid) / self.Ts_s - GRID_EPS))
        return grid + k * self.Ts_s

    # ---- helpers -------------------------------------------------------------
    def _seen(self, snap: InputSnapshot, t_s: float) -> None:
        self.last_snapshot = snap
        self._last_read_ok_t = t_s if self._last_read_ok_t is None else max(self._last_read_ok_t, t_s)

    def _usable(self, snap: InputSnapshot) -> NDArray[np.bool_]:
        """(n_sensors,) readings the loop may use: the station says OK and the safety layer has not failed them."""
        return usable(snap, self.failed)

    def _init_observer(self, snap: InputSnapshot, u: NDArray[np.float64]) -> None:
        """Start the observer from a read: the ambient first (rtmd.estimation.ambient), then the state,
        at rest (offsets, not heat, explain the spread) when the fitted readings say the mold is."""
        z, ok = self._observer_readings(snap.temperatures_c, snap.valid_mask())
        known = self.observer.ambient_c if self.ambient_source == "operator" else self.cfg.model.ambient_c
        rest = rest_check(z, ok, ambient_c=known)
        self.ambient_note = ""
        if known is not None:
            amb = known
        elif rest.at_rest:
            amb, self.ambient_source = rest.estimate_c, "rest_estimate"
        elif self._cp_ambient is not None:
            amb, self.ambient_source = self._cp_ambient, "checkpoint"
            self.ambient_note = f"mold not at rest ({rest.reason}): ambient {amb:.2f} C from the last checkpoint"
        else:
            amb, self.ambient_source = self.mold.ambient_c, "mold"
            self.ambient_note = (f"mold not at rest ({rest.reason}) and no checkpoint: ambient {amb:.2f} C from "
                                 "the mold definition; set [model] ambient_c or 'rtmd ctl ambient C'")
        if self.ambient_note:
            log.warning("ambient_unknown", note=self.ambient_note)
        self.observer.set_ambient(amb)
        self.health.reset()
        self.last_estimate = self.observer.initialize(z, u, ok, at_rest=rest.at_rest and not np.any(u))
        log.info("observer_initialized", ambient_c=round(amb, 2), ambient_source=self.ambient_source,
                 at_rest=rest.at_rest, spread_c=None if not math.isfinite(rest.spread_c) else round(rest.spread_c, 2))

    def _set_fitted(self, recipe: Recipe | None) -> None:
        """Channels fitted now: the configuration's, narrowed by the run's recipe (its fitted_sensors)."""
        fitted = list(recipe.indicators.fitted_sensors) if recipe is not None and recipe.indicators else None
        self.fitted_now = self.fitted_cfg.copy() if fitted is None else \
            self.fitted_cfg & np.array([ch in fitted for ch in self.sensor_ids])

    def _observer_readings(self, readings: NDArray[np.float64], usable: NDArray[np.bool_]
                           ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The observer's readings and mask: fitted channels only (unfitted ones read garbage), usable ones."""
        return observer_readings(readings, usable, self.fitted_now, self.meas_idx)

    def _observe_health(self, t_s: float, est: Any) -> None:
        """Model health of this update: metrics, and the model_mismatch warning (never a trip)."""
        h = self.health.update(est)
        present: dict[tuple[AlarmCode, str | None], str] = {}
        if h.mismatch:
            present[(AlarmCode.MODEL_MISMATCH, None)] = (
                f"innovations over the last {self.health.window} cycles: NIS {h.nis_ratio:.2f}x its chi-square "
                f"threshold (allowed {self.health.nis_allowance:g}x), whiteness {h.whiteness_ratio:.2f}x; "
                f"{MISMATCH_ADVICE}")
        events = self.model_alarms.update(t_s, present, [AlarmCode.MODEL_MISMATCH])
        if events:
            self._log_alarm_events(events)
            self._publish_alarms()
        self.metrics.set_observer(self.observer.ambient_c, self._bias_by_channel(), h.nis, h.nis_ratio,
                                  h.whiteness_ratio)

    def _bias_by_channel(self) -> dict[str, float]:
        """The observer's offset estimate per measured channel, C."""
        if not self.observer.initialized:
            return {}
        return {self.sensor_ids[i]: float(b) for i, b in zip(self.meas_idx, self.observer.bias_c, strict=True)}

    def _load_recipe(self, name: str) -> Recipe:
        return find_recipe(self.cfg, name)

    def _applied_periods(self, t_s: float) -> NDArray[np.float64]:
        """(n, 20) mean duties applied over each control period since the observer's state, n >= 1.

        n is the number of whole periods since then (1 on the grid; more after skipped cycles or a
        resumed downtime), each a time-weighted mean over manual writes, trips and the downtime.
        """
        assert self.applied is not None and self._obs_t is not None
        n = max(1, round((t_s - self._obs_t) / self.Ts_s))
        return self.applied.period_means(t_s, n)

    async def _close_interval(self, t_s: float, *, heaters_off: bool) -> None:
        """Before a command changes the duties: one read and the safety layer's evaluation at ``t_s``, so its
        interval closes on the duties in force until now (it never takes the new duties for ones that were
        on already when it judges the heater currents).

        ``heaters_off``: the command switches every heater off: needed only while some duty is on, and best
        effort (a station that cannot be read must still get its heaters switched off). Otherwise a read
        that fails raises (the command's station error).
        """
        t_s = self._now(t_s)
        if not self.judge.due(t_s) or (heaters_off and not np.any(self.u_prev > 0)):
            return
        try:
            snap = await self._guarded(self.station.read_inputs)
        except StationError as err:
            if not heaters_off:
                raise
            log.warning("read_before_heaters_off_failed", error=str(err), t_s=t_s)
            return
        self._seen(snap, t_s)
        await self._supervise(t_s, snap)

    async def _heaters_off(self, t_s: float) -> Actuation:
        """Write zero duties and drop the enable (under the I/O lock); the duty metrics follow.

        Raises
        ------
        StationError
            If a write failed.
        """
        act = await self.actuator.off(self._now(t_s))
        self._note_written(act)
        return act

    def _note_written(self, act: Actuation) -> None:
        """After a write that reached the station: the safety layer allows for the duties in force
        before it while the currents lag it; the duty metrics follow."""
        assert act.duties_before is not None and act.enabled_before is not None
        self.supervisor.note_write(act.t_s, act.duties_before, act.enabled_before)
        self._last_write_t = act.t_s
        self.metrics.set_duties(act.duties, self.rated_w)

    async def _guarded(self, call: Callable[..., Any], *args: Any) -> Any:
        """Await one station call, never longer than STATION_CALL_GUARD_WALL_S of wall time.

        The backends have their own timeouts; this guard only makes sure that a call that never
        completes cannot hold the I/O lock (and with it every heaters-off) or a supervision tick forever.
        """
        try:
            return await asyncio.wait_for(call(*args), STATION_CALL_GUARD_WALL_S)
        except TimeoutError:
            raise StationTimeout(f"{getattr(call, '__name__', 'station call')} did not complete within "
                                 f"{STATION_CALL_GUARD_WALL_S:g} s of wall time", where="daemon guard") from None

    def _now(self, t_s: float) -> float:
        """Plant time now: the plant clock if the loop has one (never before ``t_s``), else ``t_s``."""
        return t_s if self.plant_clock is None else max(t_s, self.plant_clock())

    def _limited(self, plan: Plan) -> NDArray[np.float64]:
        """The limit stage on ``plan`` with the duties in force and the safety layer's Umax."""
        return limit_duties(plan.duties, plan.source, u_prev=self.u_prev, umax=self.umax, limits=self.limits)

    async def _write(self, t_s: float, u: NDArray[np.float64]) -> Actuation:
        """The actuate stage: write ``u`` (limited already) at plant time now, enable last.

        Nothing is written once the daemon stopped (its heaters-off stands); zeros are written when a
        trip came in while the cycle computed. No read and no safety evaluation happen here: the
        cycle's judge stage (or a command's :meth:`_close_interval`) did that before.
        """
        snap = self.last_snapshot
        act = await self.actuator.write(self._now(t_s), u, stopped=lambda: self.closed,
                                        held_off=lambda: self.mode is Mode.TRIPPED,
                                        enable_reads=None if snap is None else snap.enabled)
        if act.written:
            self._note_written(act)
        return act

    async def _trip(self, t_s: float, reasons: dict[str, str], *, own: bool = True) -> None:
        """Latch a fault: mode first (so no write can follow), heaters off, then the bookkeeping.

        ``reasons``: alarm key -> message. ``own``: they are the daemon's alarms (kept in
        ``self.alarms``); otherwise they are the safety layer's trips, kept by the supervisor.
        """
        new = {k: v for k, v in reasons.items() if k not in self.alarms} if own else {}
        first = self.mode is not Mode.TRIPPED
        self._fire(Trigger.TRIP)
        self.manual_duties = None
        if first:  # the read-back is judged from the next tick on, the currents' lag from now
            self.off_read_back, self._off_written_t = False, t_s
        if first or new or not self.actuator.off_confirmed:  # latched and confirmed off: no rewrite per tick
            try:
                await self._heaters_off(t_s)
            except StationError as err:
                log.error("heaters_off_failed", error=str(err))
        if own:
            self.alarms.update(reasons)
        if first:
            self.fault = FaultReason.of(reasons)
            log.error("fault_latched", reason=str(self.fault), keys=list(self.fault.keys), t_s=t_s)
        if self.recorder.run_id is not None:
            for code, msg in new.items():
                self.recorder.add_event(t_s, "alarm", {"kind": "raised", "code": code, "message": msg})
        self._publish_alarms()
        if first or new:
            try:
                self._write_checkpoint(t_s)
            except CheckpointWriteError as err:
                self._latch_records_alarm(t_s, err)

    def _latch_records_alarm(self, t_s: float, err: BaseException) -> None:
        """Latch :data:`ALARM_RECORDS_UNWRITABLE` for a records/checkpoint write that failed while the
        loop is already latched in a fault (heaters off): once, with the file and the error."""
        self._note_records_error(err)
        if ALARM_RECORDS_UNWRITABLE in self.alarms:
            log.debug("records_still_unwritable", error=str(err), t_s=t_s)
            return
        self.alarms[ALARM_RECORDS_UNWRITABLE] = str(err)
        log.error("alarm_raised", key=ALARM_RECORDS_UNWRITABLE, code=ALARM_RECORDS_UNWRITABLE, message=str(err),
                  t_s=t_s)
        if self.recorder.run_id is not None:
            self.recorder.add_event(t_s, "alarm", {"kind": "raised", "code": ALARM_RECORDS_UNWRITABLE,
                                                   "message": str(err)})
        self._publish_alarms()

    def _publish_alarms(self) -> None:
        """Alarm and trip gauges and the active-alarm count, from both alarm sources.

        A shelved warning (``shelve``) is not active here while its shelving lasts.
        """
        sup = [a for a in self.supervisor.alarms + self.model_alarms.active if alarm_key(a) not in self.shelved]
        self.metrics.set_alarms({a.code.value for a in sup} | set(self.alarms))
        self.metrics.alarms.set(len(sup) + len(self.alarms))

    def alarm_severities(self) -> dict[str, str]:
        """Severity of every active alarm: key -> ``warning``, ``alarm`` or ``trip`` (the daemon's own
        alarms all latch heaters off: ``trip``)."""
        out = dict.fromkeys(self.alarms, "trip")
        out.update({alarm_key(a): a.severity.name.lower() for a in self.supervisor.alarms + self.model_alarms.active})
        return out

    def _alarm_event(self, t_s: float, kind: str, key: str, **detail: Any) -> None:
        """Log an operator's alarm action and record it in the run's events (when a run is open)."""
        log.info(f"alarm_{kind}", key=key, code=key.split(":")[0], t_s=t_s, wall=self.wall(), **detail)
        if self.recorder.run_id is not None:
            self.recorder.add_event(t_s, "alarm", {"kind": kind, "code": key, **detail})

    def _expire_shelves(self, t_s: float) -> None:
        """Unshelve the warnings whose time ended (recorded); forget acks and shelves of cleared alarms."""
        active = set(self.alarm_severities())
        changed = False
        for key, until in list(self.shelved.items()):
            if key not in active:
                del self.shelved[key]
                changed = True
            elif t_s >= until:
                del self.shelved[key]
                changed = True
                self._alarm_event(t_s, "unshelved", key, shelved_until_s=until)
        for key in [k for k in self.acknowledged if k not in active]:
            del self.acknowledged[key]
        if changed:
            self._publish_alarms()

    def _masks_from_alarms(self) -> None:
        """Failed channels and excluded heaters from the supervisor's active alarms (after a reset or restore)."""
        self.failed, self.umax = masks_from_alarms(self.supervisor.alarms, self.sensor_ids, self.mold.heater_ids)

    def alarm_messages(self) -> dict[str, str]:
        """Every active alarm, the daemon's and the safety layer's: key (``code[:source]``) -> message."""
        out = dict(self.alarms)
        out.update({alarm_key(a): f"{a.severity}: {a.message}" for a in self.supervisor.alarms})
        out.update({alarm_key(a): f"{a.severity}: {a.message}" for a in self.model_alarms.active})
        return out

    @property
    def mode(self) -> Mode:
        """The loop's mode (:class:`~rtmd.daemon.modes.Mode`; changed only by :meth:`_fire`)."""
        return self._mode

    def _refusal_detail(self, trigger: Trigger) -> str:
        """The context a refusal of ``trigger`` names: the fault, the run, or the station waited for."""
        if self._mode is Mode.TRIPPED:
            return str(self.fault_reason)
        if self._mode is Mode.WAITING_FOR_STATION:
            w = self.station_wait or {}
            return (f"{self.station_address} to answer"
                    + (f" (last error: {w['last_error']})" if w.get("last_error") else ""))
        return f"recipe {self.recipe.name}" if self.recipe is not None else "no recipe"

    def _allowed(self, trigger: Trigger) -> None:
        """Refuse ``trigger`` now (TransitionRefused, the table's reason) if the mode does not allow it."""
        entry = lookup(self._mode, trigger)
        if isinstance(entry, Refusal):
            raise TransitionRefused(self._mode, trigger, entry.text(self._mode, trigger, self._refusal_detail(trigger)))

    def _fire(self, trigger: Trigger, to: Mode | None = None) -> Mode:
        """Take the transition of ``trigger`` (the state machine's table); the state metric follows."""
        new = next_mode(self._mode, trigger, to, detail=self._refusal_detail(trigger))
        if new is not self._mode:
            log.debug("mode_changed", old=self._mode.value, new=new.value, trigger=trigger.value)
            self._mode = new
            self.metrics.state.state(new.value)
        return new

    def alive(self, t_s: float) -> bool:
        """Whether the control cycle's last success is younger than 1.5 Ts (plant s)."""
        return self.last_cycle_ok_t is not None and t_s - self.last_cycle_ok_t < ALIVE_FACTOR * self.Ts_s

    # ---- supervision ---------------------------------------------------------
    async def supervision_tick(self, t_s: float) -> None:
        """The supervision unit: read, judge, act on the verdict, sample for the indicators, kick the watchdogs.

        It reuses the cycle's judge and actuate stages: the verdict's newly excluded heaters go to 0 at
        once (not at the next cycle). Kick rule: outside a fault, when this tick read the station and
        the control cycle is alive (a tick whose read failed does not kick: blind, the daemon leaves
        the station's watchdog to run from the last good read; systemd's is still told the loop is
        alive);
        while a trip is latched, only when this tick read every output back off
        (:meth:`_confirm_off_latched`), so a station that refuses the heaters-off or turns its
        outputs back on is left to its own watchdog.
        """
        snap, stale = await self._tick_read(t_s)
        # a failed read is a bus loss for the safety layer once reads have failed for bus_loss_timeout_s
        # (the client already retried; the station's own watchdog covers the gap); a read the driver
        # refused as stale (frozen heartbeat) is judged station_stale at once
        lost = snap is None and (self._last_read_ok_t is None
                                 or t_s - self._last_read_ok_t >= self.cfg.station.bus_loss_timeout_s)
        if snap is not None or lost or stale is not None:
            await self._supervise(t_s, snap, stale=stale)
            if self.mode in RUN_MODES and np.any(self.u_prev > self.umax):
                # an excluded heater goes to 0 now (the verdict's Umax), the others hold their duties
                await self._write(t_s, self._limited(Plan(self.u_prev, DutySource.HOLD)))
        self._expire_shelves(t_s)
        if snap is not None:
            self.metrics.set_readings(snap.temperatures_c, ~self._usable(snap))
            self._sample(t_s, snap)
            self._sample_heater_power(t_s, snap)
            self._export_watchdog_rearms()
        if self.mode is Mode.TRIPPED:
            kick = alive = await self._confirm_off_latched(t_s, snap)
        else:
            # never kicked blind: a tick that could not read the station leaves its watchdog running
            # from the last good read (a station that corrupts its replies may still apply the kick);
            # systemd's is kept while the loop is alive, a bus fault is no hang a restart would cure
            alive = self.alive(t_s)
            kick = snap is not None and alive
        if kick:
            await self._kick(t_s)
        if alive:
            self._ping_systemd()

    def _sample_heater_power(self, t_s: float, snap: InputSnapshot) -> None:
        """One sample of each heater's power ratio when this tick's current window saw constant outputs:
        no write inside it, the enable written on and read on, the contactor closed, no fault latched;
        the heaters the safety layer excludes are left out."""
        est = self.heater_power
        if est is None or self.mode is Mode.TRIPPED or self._last_write_t is None:
            return
        if t_s - self._last_write_t < self.supervisor.current_window_s:
            return
        if not (self.actuator.enabled and snap.enabled and snap.contactor_closed):
            return
        est.observe(snap.currents_a, self.actuator.duties, self.umax > 0)
        self.metrics.set_heater_power(est.ratios)

    async def _tick_read(self, t_s: float) -> tuple[InputSnapshot | None, str | None]:
        """The tick's read: the snapshot (None: the read failed) and a stale refusal's reason."""
        try:
            snap: InputSnapshot = await self._guarded(self.station.read_inputs)
        except StationError as err:
            self._count_bus_error(err)
            log.warning("supervision_read_failed", error=str(err), t_s=t_s)
            return None, str(err) if isinstance(err, StaleDataError) else None
        self._seen(snap, t_s)
        return snap, None

    async def _kick(self, t_s: float) -> None:
        """Kick the station's watchdog."""
        try:
            await self._guarded(self.station.kick_watchdog)
        except StationError as err:
            self._count_bus_error(err)

    def _ping_systemd(self) -> None:
        """systemd's watchdog (WATCHDOG=1), at its interval."""
        now = self.monotonic()
        interval = self.notifier.watchdog_interval_s
        if interval is not None and now - self._last_wd_mono >= interval:
            self.notifier.watchdog()
            self._last_wd_mono = now

    def _count_bus_error(self, err: StationError) -> None:
        self.metrics.bus_errors.labels(kind=type(err).__name__).inc()

    def _export_watchdog_rearms(self) -> None:
        """Count each station-watchdog re-arm that did not read back (``rtmd_watchdog_rearm_failures_total``)."""
        failed = max(0, self.supervisor.watchdog_mismatch_reads - 1)
        if failed > self._wd_mismatch_seen:
            self.metrics.watchdog_rearm_failures.inc(failed - self._wd_mismatch_seen)
        self._wd_mismatch_seen = failed

    def outputs_on(self, t_s: float, snap: InputSnapshot | None,
                   duties: NDArray[np.float64] | None) -> list[str]:
        """What the station reads back on (empty: every output confirmed off) at plant time ``t_s``.

        ``snap``: the tick's inputs (None: nothing could be read, so nothing is confirmed);
        ``duties``: the duty registers read back (None: the backend cannot read them, CAN). A heater
        current counts as on once the currents' lag (:attr:`SafetySettings.current_window_s`) after
        the last heaters-off write has passed; before that it only withholds the confirmation.
        """
        if snap is None:
            return ["inputs unreadable"]
        on: list[str] = []
        if snap.enabled:
            on.append("enable coil reads 1")
        if snap.contactor_closed:
            on.append("contactor feedback reads closed")
        if duties is not None:
            hot = np.flatnonzero(np.asarray(duties) > 0)
            if hot.size:
                on.append("duty registers " + ", ".join(
                    f"{self.mold.heater_ids[j]}={duties[j]:.2f}" for j in hot[:8]) + (" ..." if hot.size > 8 else ""))
        amps = np.asarray(snap.currents_a, dtype=float)
        rated_a = self.rated_w / self.safety_settings.supply_voltage_v
        live = np.flatnonzero(~(amps < self.safety_settings.current_near_zero_fraction * rated_a))
        if live.size:
            on.append("heater currents " + ", ".join(
                f"{self.mold.heater_ids[j]}={amps[j]:.2f} A" for j in live[:8]) + (" ..." if live.size > 8 else ""))
        return on

    async def _confirm_off_latched(self, t_s: float, snap: InputSnapshot | None) -> bool:
        """While latched: read the outputs back; if any reads on, write off again and raise
        :data:`ALARM_OUTPUTS_NOT_OFF` once. Returns whether the watchdog may be kicked (all off)."""
        duties: NDArray[np.float64] | None = None
        read_error: str | None = None
        if self._off_written_t is not None and self._off_written_t >= t_s:
            # the trip of this very tick wrote off after ``snap`` was read (and the station's inputs
            # refresh every 100 ms): not confirmed yet, no kick; the next tick judges the read-back
            self.off_read_back = False
            self.metrics.outputs_off_confirmed.set(0.0)
            return False
        if snap is not None:
            try:
                duties = await self._guarded(read_duties_if_supported, self.station)
            except StationError as err:
                read_error = f"duty registers unreadable ({err})"
        on = self.outputs_on(t_s, snap, duties)
        if read_error is not None:
            on.append(read_error)
        self.off_read_back = not on
        self.metrics.outputs_off_confirmed.set(1.0 if self.off_read_back else 0.0)
        if self.off_read_back:
            return True
        settle = self.safety_settings.current_window_s
        lagging = self._off_written_t is not None and t_s - self._off_written_t < settle
        if lagging and all(item.startswith("heater currents") for item in on):
            return False  # enable and duties read off, the currents' mean still covers the last PWM cycle
        if snap is not None:
            what = "; ".join(on)
            if ALARM_OUTPUTS_NOT_OFF not in self.alarms:
                self.alarms[ALARM_OUTPUTS_NOT_OFF] = f"heaters-off not confirmed by the station: {what}"
                log.error("alarm_raised", key=ALARM_OUTPUTS_NOT_OFF, code=ALARM_OUTPUTS_NOT_OFF,
                          message=self.alarms[ALARM_OUTPUTS_NOT_OFF], t_s=t_s)
                if self.recorder.run_id is not None:
                    self.recorder.add_event(t_s, "alarm", {"kind": "raised", "code": ALARM_OUTPUTS_NOT_OFF,
                                                           "message": self.alarms[ALARM_OUTPUTS_NOT_OFF]})
                self._publish_alarms()
            else:
                log.debug("outputs_still_not_off", what=what, t_s=t_s)
        await self._rewrite_off(t_s)
        return False

    async def _rewrite_off(self, t_s: float) -> None:
        """Duties 0, then enable 0 (each attempted even if the other fails); failures logged, not raised."""
        def failed(what: str, err: StationError) -> None:
            self._count_bus_error(err)
            log.debug("heaters_off_rewrite_failed", output=what, error=str(err), t_s=t_s)

        await self.actuator.rewrite_off(t_s, failed)

    def supervision_input(self, t_s: float, snap: InputSnapshot | None, *, stale: str | None = None
                          ) -> SupervisionInput:
        """What the supervisor judges at ``t_s``: the snapshot, the duties and enable written last (in force
        over the interval ending now), the observer's virtual-node estimates and the recipe's reference."""
        est = None if self.last_estimate is None else \
            np.asarray(self.last_estimate.temperatures_c, dtype=float)[self.aux_idx]
        return supervision_input(t_s, snap, duties=self.u_prev, enabled=self.actuator.enabled, estimates_c=est,
                                 runner=self.runner, controlling=self.mode in CONTROL_MODES, stale=stale)

    async def _supervise(self, t_s: float, snap: InputSnapshot | None, *,
                         stale: str | None = None) -> SafetyVerdict | None:
        """The judge stage: evaluate the safety layer once and act on its verdict; an evaluation that raises
        is a trip.

        Returns the verdict (the one in force when ``t_s`` is not after the last evaluation: the
        supervision tick at the same instant judged already), None if the evaluation failed.
        """
        if not self.judge.due(t_s):
            return self.judge.verdict
        try:
            verdict = self.judge.evaluate(self.supervision_input(t_s, snap, stale=stale))
        except Exception as err:
            self.metrics.cycle_failures.inc()
            log.error("supervision_failed", error=f"{type(err).__name__}: {err}", t_s=t_s)
            await self._trip(t_s, {ALARM_SUPERVISION_FAILED: f"{type(err).__name__}: {err}"})
            return None
        await self._apply_verdict(t_s, verdict)
        return verdict

    async def _apply_verdict(self, t_s: float, verdict: SafetyVerdict) -> None:
        """Log and record the verdict's events; trip, or take its sensor masks and heater bounds.

        Writes nothing itself but a trip's heaters-off: the stage after the judge (the cycle's plan and
        limit, the supervision tick's exclusion) applies the new bounds.
        """
        j = judgement(t_s, verdict, self.n_sensors, self.n_heaters)
        self._log_alarm_events(verdict.events)
        self.failed = j.failed
        if j.tripped:
            await self._trip(t_s, {alarm_key(a): a.message for a in verdict.trips}, own=False)
            return
        self.umax = j.umax
        if verdict.events:
            self._publish_alarms()

    def _log_alarm_events(self, events: tuple[AlarmEvent, ...] | list[AlarmEvent]) -> None:
        for ev in events:
            d = ev.to_dict()
            (log.warning if ev.kind == "raised" else log.info)(f"alarm_{ev.kind}", key=alarm_key(ev.alarm), **d)
            if self.recorder.run_id is not None:
                self.recorder.add_event(ev.t_s, "alarm", d)

    def _sample(self, t_s: float, snap: InputSnapshot) -> None:
        if self.recorder.run_id is None or self.runner is None:
            return
        period = self.cfg.records.sample_period_s
        if self._next_sample_t is None:
            self._next_sample_t = math.ceil(t_s / period) * period
        if t_s + 1e-9 >= self._next_sample_t:
            ref = self.runner.reference_at(t_s) if t_s >= self.runner.state.t_s else self.runner.state.reference_c
            self.recorder.add_sample(t_s, snap.temperatures_c, ref)
            self._next_sample_t = (math.floor(t_s / period + 1e-9) + 1) * period

    # ---- control cycle -------------------------------------------------------
    async def control_cycle(self, t_s: float) -> None:
        """One control cycle at plant time ``t_s``; any exception ends with heaters off and an alarm."""
        wall0 = time.perf_counter()
        try:
            await self._cycle(t_s, wall0)
        except Exception as err:
            if isinstance(err, RECORDS_WRITE_ERRORS):
                # a cure that cannot be recorded does not go on: its own latched alarm, heaters off
                self._note_records_error(err)
                if ALARM_RECORDS_UNWRITABLE in self.alarms and self.mode is Mode.TRIPPED:
                    # the same failure again while latched: one alarm and one log line, not one per Ts
                    log.debug("records_still_unwritable", error=str(err), t_s=t_s)
                    await self._trip(t_s, {ALARM_RECORDS_UNWRITABLE: str(err)})
                    return
                self.metrics.cycle_failures.inc()
                log.error("control_cycle_failed", code=ALARM_RECORDS_UNWRITABLE, error=str(err), t_s=t_s)
                await self._trip(t_s, {ALARM_RECORDS_UNWRITABLE: str(err)})
                return
            self.metrics.cycle_failures.inc()
            if isinstance(err, StationError):
                self._count_bus_error(err)
            log.error("control_cycle_failed", error=f"{type(err).__name__}: {err}", t_s=t_s)
            if isinstance(err, StaleDataError):
                # a frozen heartbeat is the safety layer's station_stale, whichever read saw it first
                t_eval = max(t_s, self.judge.last_t_s + RESET_EVAL_STEP_S)
                verdict = await self._supervise(t_eval, None, stale=str(err))
                if verdict is not None and any(a.code is AlarmCode.STATION_STALE for a in verdict.trips):
                    self._record_failed_cycle(t_s, wall0)
                    return
            await self._trip(t_s, {ALARM_CYCLE_FAILED: f"{type(err).__name__}: {err}"})
            self._record_failed_cycle(t_s, wall0)

    async def _cycle(self, t_s: float, wall0: float) -> None:
        """The control cycle's stages (:mod:`rtmd.daemon.pipeline`), each handing the next a frozen value."""
        reading = await read_station(lambda: self._guarded(self.station.read_inputs), t_s,
                                     on_error=self._count_bus_error)           # read: one station read
        self._seen(reading.snapshot, t_s)
        source_at_start = source_of(self.mode)
        await self._supervise(t_s, reading.snapshot)                           # judge: this snapshot, first
        obs = await self._observe(reading)                                     # observe: masked by the verdict
        # the posterior's covariance as the update left it (the surface is estimated after the write)
        cov = None if self.field_map is None else self.observer.covariance
        try:
            plan = settle(await self._plan(t_s, obs), source_at_start, self.mode,  # plan: recipe, controller
                          self.manual_duties, self.u_prev)
            duties = self._limited(plan)                                       # limit: clip, rate, power
            act = await (self._heaters_off(t_s) if self.mode is Mode.TRIPPED  # actuate: validate once, write
                         else self._write(t_s, duties))
        except BaseException:
            self._monitor_estimate(t_s, obs.estimate, cov)
            raise
        self._start_prepare(t_s, plan)                                         # the next step's QP, meanwhile
        checkpoint = self._start_checkpoint(t_s, plan)                         # the state now, written meanwhile
        try:
            self._monitor_estimate(t_s, obs.estimate, cov)                     # model health, cavity surface
            await self._record(reading, obs, plan, act, wall0, checkpoint)     # record: records, log, checkpoint
        except BaseException:
            if checkpoint is not None:  # the write under way ends (and its error is seen) before the cycle fails
                await asyncio.gather(checkpoint, return_exceptions=True)
            raise

    async def _observe(self, reading: Reading) -> Observation:
        """The observe stage: the observer over the periods since its state, on the usable readings."""
        t_s, snap = reading.t_s, reading.snapshot
        u_periods = self._applied_periods(t_s)
        if self.heater_power is not None:  # the heat the heaters gave, in rated-power-equivalent duties
            u_periods = u_periods * self.heater_power.ratios
        if len(u_periods) > 1:
            log.info("observer_propagated", periods=len(u_periods) - 1, since_t_s=self._obs_t, t_s=t_s)
        # the numerics run in a worker thread so the supervision keeps its period meanwhile
        obs = await asyncio.to_thread(observe, self.observer, t_s, snap.temperatures_c, self._usable(snap),
                                      u_periods=u_periods, fitted=self.fitted_now, measured=self.meas_idx)
        assert self.applied is not None
        self.applied.restart(t_s)
        self._obs_t = t_s
        self.resumed_cycle_t_s = None
        self.last_estimate = obs.estimate
        return obs

    def _monitor_estimate(self, t_s: float, estimate: ObserverEstimate,
                          covariance: NDArray[np.float64] | None) -> None:
        """What the cycle's estimate is watched for, none of which feeds its duties: model health (a
        warning, never a trip) and the cavity surface (gauges, the record's surface), from the
        update's estimate and ``covariance``. Run once the duties are written (or the cycle failed
        after its update), so the control latency does not carry them."""
        self._observe_health(t_s, estimate)
        if covariance is not None:
            self._observe_field(estimate, covariance)

    def _record_field_map(self) -> None:
        """The open run's field nodes and the mold's thermocouples, so its records plot the surface
        without the model files (``rtmd records plot RUN --field T_S``); nothing without a field map."""
        fmap = self.field_map
        if fmap is None:
            return
        try:
            self.recorder.set_field_map(RecordedFieldMap(
                faces=CAVITY_FACES, points_mm=fmap.points_mm, face=fmap.face, shape=fmap.shape,
                area_m2=fmap.area_m2,
                thermocouples=tuple((t.id, t.x_mm, t.y_mm, t.face) for t in self.mold.thermocouples.channels)))
        except RecordsWriteError as err:
            # never the reason a run does not start or resume: the cycle's own write reports a storage
            # that fails (records alarm); without this row only the surface plot of the run is lost
            log.warning("field_map_not_recorded", error=str(err))

    def _observe_field(self, estimate: ObserverEstimate, covariance: NDArray[np.float64]) -> None:
        """The estimated cavity surface of this cycle (issue 17): gauges and status; never fails the cycle."""
        fmap = self.field_map
        if fmap is None:
            return
        try:
            self.last_field = estimate_field(fmap, estimate, covariance)
        except ValueError as err:  # a map that does not fit the observer's state: said once, then off
            log.warning("field_estimate_off", error=str(err))
            self.field_map, self.last_field = None, None
        self.metrics.set_surface(None if self.last_field is None else field_metrics(self.last_field))

    async def _plan(self, t_s: float, obs: Observation) -> Plan:
        """The plan stage: the recipe advanced on the usable readings, then the mode's duties (the
        controller's in auto, solved in a worker thread)."""
        state = None
        if self.runner is not None and self.mode in RUN_MODES:
            # soak: the control sensors; holdback: every healthy thermocouple (all zones arrive together)
            state = advance_recipe(self.runner, t_s, obs.readings_c, obs.usable, self.control_idx)
            self.last_reference_c = state.reference_c
        plan = duties_without_controller(self.mode, state, self.manual_duties, self.umax)
        if plan is not None:
            return plan
        assert self.runner is not None
        ref = self.runner.reference_trajectory(t_s, self.horizon, self.Ts_s)
        fine = None
        if self.controller.wants_intersample_reference and state is not None and not state.held_back:
            # the reference between the instants too, for the MPC's corner cost (rtmd/control/corner_cost.py);
            # not while a holdback ramp waits: its projected end then recedes every cycle, and no corner
            # of it is where the recipe will turn
            fine = np.concatenate([[state.reference_c], self.runner.reference_trajectory(
                t_s, self.horizon * CORNER_SUBSTEPS, self.Ts_s / CORNER_SUBSTEPS)])
        hp = self.heater_power if self.controller.model_based else None
        # a model-based controller plans rated-power-equivalent duties v = rho d (its ROM's inputs)
        # within rho umax; the PID works in plain duties
        u_prev, umax = (self.u_prev, self.umax) if hp is None else (hp.to_rated(self.u_prev), hp.to_rated(self.umax))
        inputs = control_inputs(obs.estimate, obs.readings_c, obs.usable, ref, u_prev, umax,
                                intersample_reference_c=fine)
        await self._prepared()  # the last cycle's preparation of this step, if it still runs
        result = await asyncio.to_thread(self.controller.step, inputs)
        self._last_inputs = inputs
        self.last_result = result
        self.metrics.solve.observe(result.solve_time_s)
        if result.fallback:
            self.metrics.fallbacks.inc()
        duties = np.asarray(result.duties, dtype=float)
        if hp is not None:
            duties = hp.from_rated(duties, self.umax)
        return Plan(duties, DutySource.CONTROLLER, state, result)

    def _recipe_finished(self, plan: Plan) -> bool:
        """This cycle ends the run: its recipe ended with the heaters off (the run's end is recorded
        after the cycle's row, and the checkpoint is then the idle one)."""
        return plan.recipe_ended_off and self.mode in CONTROL_MODES and self.runner is not None

    def _start_prepare(self, t_s: float, plan: Plan) -> None:
        """Start readying the next cycle's step in a worker thread (:meth:`Controller.prepare`): the
        recipe's reference projected from the next instant, with this cycle's estimate and bounds. At a
        ramp's end the MPC then finds the QP of the new ramp pattern and corner built before that
        cycle's read (each about 4 ms, otherwise built between its read and its write). Only the
        controller's own cache changes, and the next step awaits it; a projection or preparation that
        fails is logged and left to that step, which meets the same inputs and says what is wrong."""
        inputs, runner = self._last_inputs, self.runner
        if plan.source is not DutySource.CONTROLLER or plan.result is None or inputs is None or runner is None:
            return
        t_next, horizon, Ts, wants_fine = t_s + self.Ts_s, self.horizon, self.Ts_s, \
            inputs.intersample_reference_c is not None

        controller = self.controller

        def work() -> tuple[bool, str | None]:
            try:
                ref = runner.reference_trajectory(t_next, horizon, Ts)
                fine = None if not wants_fine else np.concatenate([
                    inputs.reference_c[:1],
                    runner.reference_trajectory(t_next, horizon * CORNER_SUBSTEPS, Ts / CORNER_SUBSTEPS)])
                return controller.prepare(replace(inputs, reference_c=ref, intersample_reference_c=fine)), None
            except Exception as err:  # the step that follows meets the same inputs and names the problem
                return False, f"{type(err).__name__}: {err}"

        self._preparing = asyncio.ensure_future(asyncio.to_thread(work))

    async def _prepared(self) -> None:
        """Wait for the preparation :meth:`_start_prepare` began (nothing if none runs); its failure is
        logged, never raised: the step it prepared does the same work and reports it."""
        job, self._preparing = self._preparing, None
        if job is None:
            return
        built, error = await job
        if error is not None:
            log.debug("controller_prepare_failed", error=error)
        elif built:
            log.debug("controller_prepared")

    def _start_checkpoint(self, t_s: float, plan: Plan) -> asyncio.Future[None] | None:
        """Start writing the checkpoint of the state after this cycle's actuation, in a worker thread,
        so that its encoding and fsyncs overlap the monitoring and the records row (:meth:`_persist`
        awaits it); None when the checkpoint is written later (a finished run) or never.

        The checkpoint holds the number of the records row this cycle is about to write (a resume
        numbers its cycles from the records, so a row that then fails to write costs nothing)."""
        if not self.checkpoints or self._recipe_finished(plan):
            return None
        cycle = self.cycle_no if self.recorder.run_id is not None else self.cycle_no - 1
        cp = self._checkpoint(t_s, cycle=cycle)
        return asyncio.ensure_future(asyncio.to_thread(self._write_checkpoint, t_s, cp))

    async def _record(self, reading: Reading, obs: Observation, plan: Plan, act: Actuation, wall0: float,
                      checkpoint: asyncio.Future[None] | None) -> None:
        """The record stage: metrics, the records row with the recipe's events, the log line, the run's end
        when the recipe finished, the checkpoint (``checkpoint``: its write, already started by
        :meth:`_start_checkpoint`; None when it is written here, after a finished run, or never)."""
        t_s = reading.t_s
        cycle_time = time.perf_counter() - wall0
        self.last_cycle_ok_t = t_s
        finished = self._recipe_finished(plan)
        publish_cycle(self.metrics, obs, cycle_time, self.last_reference_c, self.wall())
        recording = self.recorder.run_id is not None
        out = CycleOutcome(cycle=self.cycle_no, mode=self.mode.value, reading=reading, observation=obs, plan=plan,
                           actuation=act, cycle_time_s=cycle_time,
                           alarms=sorted(self.alarm_messages()) if recording else (),
                           wall=self.wall() if recording else math.nan, field=self.last_field)
        row = None
        if recording:
            for e in () if plan.recipe_state is None else plan.recipe_state.events:
                self.recorder.add_event(e.t_s, e.name, {"segment_index": e.segment_index})
            row = cycle_record(out)
        if finished:  # the run's end is recorded after its last cycle, and the checkpoint is the idle one
            await self._persist(row, t_s, checkpoint=False)
            self._finish_run(t_s, "finished", "recipe finished")
            await self._persist(None, t_s)
        else:
            await self._persist(row, t_s, checkpoint=False, started=checkpoint)
        log.info("control_cycle", **cycle_log_fields(out, len(self.control_idx)))

    async def _persist(self, row: CycleRecord | None, t_s: float, *, checkpoint: bool = True,
                       started: asyncio.Future[None] | None = None) -> None:
        """The cycle's records row (one SQLite transaction) and the checkpoint, written at once in two
        worker threads: each waits for its own fsyncs, and neither needs the other (a resume numbers
        its cycles from the records). ``started``: a checkpoint write already under way, awaited here
        as the checkpoint's job.

        Raises
        ------
        RecordsWriteError, CheckpointWriteError
            The records write's error first, else the checkpoint's (both writes were attempted).
        """
        jobs: list[Awaitable[Any]] = []
        if row is not None:
            self.cycle_no += 1
            jobs.append(asyncio.to_thread(self.recorder.record_cycle, row))
        if started is not None:
            jobs.append(started)
        elif checkpoint and self.checkpoints:
            jobs.append(asyncio.to_thread(self._write_checkpoint, t_s, self._checkpoint(t_s)))
        results = await asyncio.gather(*jobs, return_exceptions=True)
        if row is not None and isinstance(results[0], BaseException):
            self.cycle_no -= 1  # the row was not written: its number is the next one's
        for res in results:
            if isinstance(res, BaseException):
                raise res

    def _record_failed_cycle(self, t_s: float, wall0: float) -> None:
        if self.recorder.run_id is None:
            return
        snap = self.last_snapshot
        n = self.n_sensors
        try:
            self.recorder.record_cycle(CycleRecord(
                cycle=self.cycle_no, t_s=t_s, mode=Mode.TRIPPED.value, segment_index=None, segment_name=None,
                reference_c=None, readings_c=(np.full(n, np.nan) if snap is None else snap.temperatures_c).tolist(),
                status=[0] * n if snap is None else [int(s) for s in snap.status], estimates_c=None,
                duties=self.u_prev.tolist(), solver_status=None, solve_time_s=None,
                cycle_time_s=time.perf_counter() - wall0, alarms=sorted(self.alarm_messages()), wall=self.wall()))
            self.cycle_no += 1
        except RecordsWriteError as err:
            self._latch_records_alarm(t_s, err)
        except Exception as err:
            log.error("record_failed", error=str(err))

    def _finish_run(self, t_s: float, status: str, reason: str) -> None:
        window = self.runner.indicator_window() if self.runner is not None else None
        if self.recorder.run_id is not None:
            self.recorder.add_event(t_s, "run_end", {"status": status, "reason": reason})
            self.last_summary = self.recorder.finish_run(status, reason=reason, window=window)
            log.info("run_summary", status=status, **self.last_summary.as_dict())
        self.runner, self.recipe = None, None
        self.manual_duties = None
        self._set_fitted(None)
        self._fire(Trigger.RUN_FINISHED)

    def _checkpoint(self, t_s: float, *, cycle: int | None = None) -> Checkpoint:
        """The loop's state now (built in the loop's thread; written by :meth:`_write_checkpoint`);
        ``cycle``: the last cycle's number (default: the last records row written)."""
        return Checkpoint(
            run_id=self.recorder.run_id, cycle=self.cycle_no - 1 if cycle is None else cycle, t_s=t_s,
            mode=self.mode.value,
            duties=self.u_prev.tolist(), faulted=self.mode is Mode.TRIPPED, fault_reason=self.fault_reason,
            recipe=None if self.recipe is None else self.recipe.name,
            recipe_state=None if self.runner is None else self.runner.get_state(),
            recipe_definition=None if self.recipe is None else self.recipe.model_dump(mode="json"),
            observer_state=self.observer.get_state(arrays=True) if self.observer.initialized else None,
            controller_state=self.controller.get_state(),
            manual_duties=None if self.manual_duties is None else self.manual_duties.tolist(),
            mold_fingerprint=self.mold_fingerprint, controller=self.c.controller_name, wall=self.wall(),
            extra={"safety_alarms": [a.to_dict() for a in self.supervisor.alarms], "observer_t_s": self._obs_t,
                   "applied_duties": None if self.applied is None else self.applied.to_dict(),
                   "heater_power": None if self.heater_power is None else self.heater_power.get_state()})

    def _write_checkpoint(self, t_s: float, cp: Checkpoint | None = None) -> None:
        """Write ``cp`` (default: the loop's state now) as the checkpoint.

        Raises
        ------
        CheckpointWriteError
            Naming the file and the OS error (remembered in :attr:`records_errors`); the callers
            turn it into :data:`ALARM_RECORDS_UNWRITABLE`.
        """
        if not self.checkpoints:
            return
        cp = cp if cp is not None else self._checkpoint(t_s)
        try:
            write_checkpoint(self.cfg.checkpoint.path, cp)
        except CheckpointWriteError as err:
            self._note_records_error(err)
            log.error("checkpoint_failed", path=str(err.path), error=str(err), t_s=t_s)
            raise
        self._last_cp = cp

    # ---- operator commands -------------------------------------------------------
    async def command(self, cmd: str, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        """Execute an operator command at plant time ``t_s``; raise ValueError/RuntimeError to refuse.

        While the loop waits for the station only ``status`` is served (the others are refused
        with the address and the last error: nothing is written before the station answers). A
        station write of a command that fails (the station refuses it, or does not answer) latches
        :data:`ALARM_COMMAND_FAILED` with heaters off attempted, and the command is refused with
        the station's error.
        """
        handler = getattr(self, f"_cmd_{cmd}", None)
        if handler is None:
            raise ValueError(f"unknown command {cmd!r}")
        self._allowed(Trigger(cmd))  # refused with the state machine's reason before anything happens
        try:
            result = await handler(args, t_s)
        except RECORDS_WRITE_ERRORS as err:
            # the command's records write failed (a run's start or end): heaters off, latched alarm
            await self._trip(t_s, {ALARM_RECORDS_UNWRITABLE: str(err)})
            raise RuntimeError(f"{cmd}: {err}; heaters off ({ALARM_RECORDS_UNWRITABLE})") from None
        except StationError as err:
            if isinstance(err, StationValueError):  # refused before anything was written
                raise
            error = f"{type(err).__name__}: {err}"
            log.error("operator_command_station_failed", cmd=cmd, address=self.station_address, error=error, t_s=t_s)
            await self._trip(t_s, {ALARM_COMMAND_FAILED: f"{cmd}: {error}"})
            raise RuntimeError(f"{cmd}: the station {self.station_address} failed the command's write ({error}); "
                               f"the loop is latched in fault ({ALARM_COMMAND_FAILED}), heaters off attempted; "
                               "'reset' once the station answers") from None
        if cmd != "status":
            caller = current_caller()  # SO_PEERCRED of the socket's peer (None: called in-process)
            who = caller.fields() if caller is not None else {}
            log.info("operator_command", cmd=cmd, args=args, t_s=t_s, mode=self.mode.value, **who)
            if self.recorder.run_id is not None:
                self.recorder.add_event(t_s, "operator", {"cmd": cmd, **args, **who})
            try:
                self._write_checkpoint(t_s)
            except CheckpointWriteError as err:
                await self._trip(t_s, {ALARM_RECORDS_UNWRITABLE: str(err)})
        return result

    async def _cmd_status(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        return self.status(t_s)

    def status(self, t_s: float) -> dict[str, Any]:
        """State, segment, reference, readings, duties, alarms (JSON-ready)."""
        snap = self.last_snapshot
        st = self.runner.state if self.runner is not None else None
        return {
            "mode": self.mode.value, "t_s": t_s, "alive": self.alive(t_s), "fault_reason": self.fault_reason,
            "recipe": None if self.recipe is None else self.recipe.name,
            "segment": None if st is None else st.segment_name,
            "segment_index": None if st is None else st.segment_index,
            "waiting_for_operator": bool(st and st.waiting_for_operator), "paused": bool(st and st.paused),
            "held_back": bool(st and st.held_back), "bakeout_duty": None if st is None else st.bakeout_duty,
            "reference_c": None if st is None else st.reference_c,
            "readings_c": dict(zip(self.sensor_ids, [] if snap is None else snap.temperatures_c.tolist(),
                                   strict=False)),
            "estimates_c": None if self.last_estimate is None else
            dict(zip(self.sensor_ids, self.last_estimate.temperatures_c.tolist(), strict=False)),
            "duties": dict(zip(self.mold.heater_ids, self.u_prev.tolist(), strict=False)),
            "power_w": float(self.u_prev @ self.rated_w),
            "saturated": saturated_fraction(self.u_prev),
            "saturated_heaters": [h for h, d in zip(self.mold.heater_ids, self.u_prev, strict=False)
                                  if d >= SATURATED_DUTY],
            "alarms": self.alarm_messages(), "run_id": self.recorder.run_id, "cycle": self.cycle_no,
            "alarm_severities": self.alarm_severities(),
            "cavity_surface": None if self.last_field is None else {
                **field_metrics(self.last_field), "line": field_status_line(self.last_field)},
            "acknowledged_alarms": dict(self.acknowledged), "shelved_alarms": dict(self.shelved),
            "masked_sensors": [self.sensor_ids[i] for i in np.flatnonzero(self.failed)],
            "excluded_heaters": [self.mold.heater_ids[j] for j in np.flatnonzero(self.umax == 0)],
            "safety_alarms": [a.to_dict() for a in self.supervisor.alarms],
            "resume_reason": self.resume_reason,
            "station": {"address": self.station_address, "answered": self.station_up,
                        "waiting": self.station_wait is not None or self.mode is Mode.WAITING_FOR_STATION,
                        **({k: v for k, v in self.station_wait.items() if k != "address"}
                           if self.station_wait else {})},
            **self.observer_status(),
        }

    def observer_status(self) -> dict[str, Any]:
        """Ambient (C, and where it came from), offsets per sensor (C), the channels used and model health."""
        est = self.last_estimate
        used = [] if est is None or est.measured is None else \
            [self.sensor_ids[i] for i, v in zip(est.measured, est.valid, strict=True) if v]
        init = self.observer.initialized
        return {
            "ambient_c": self.observer.ambient_c, "ambient_source": self.ambient_source,
            "ambient_note": self.ambient_note,
            "sensor_bias_c": self._bias_by_channel(),
            "sensor_bias_std_c": {} if not init else
            {self.sensor_ids[i]: float(s) for i, s in zip(self.meas_idx, self.observer.bias_std_c, strict=True)},
            "observer_channels": used,
            "model_health": None if self.health.last is None else self.health.last.as_dict(),
            "heater_power_ratio": None if self.heater_power is None else
            {h: float(r) for h, r in zip(self.mold.heater_ids, self.heater_power.ratios, strict=True)},
        }

    def _matching_alarms(self, cmd: str, code: Any) -> list[str]:
        """The active alarm keys ``code`` names: a key (``heater_open:U7``) or a code (all its sources)."""
        if not isinstance(code, str) or not code:
            raise ValueError(f"{cmd} needs \"code\": an active alarm's code or key, got {_short(code)}")
        active = sorted(self.alarm_severities())
        keys = [k for k in active if k == code or k.split(":")[0] == code]
        if not keys:
            raise ValueError(f"{cmd}: no active alarm {code!r} (active: {', '.join(active) or 'none'})")
        return keys

    async def _cmd_ack(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        """Acknowledge the active alarm(s) ``code`` names: recorded, shown in status; not a reset."""
        keys = self._matching_alarms("ack", args.get("code"))
        for k in keys:
            if k not in self.acknowledged:
                self.acknowledged[k] = t_s
                self._alarm_event(t_s, "acknowledged", k)
        return {"acknowledged": keys, "t_s": t_s}

    async def _cmd_shelve(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        """Shelve the active warning(s) ``code`` names for ``for_s`` plant s (0 < for_s <= SHELVE_MAX_S).

        Only warnings: an alarm or a trip is refused. While shelved a warning is not active in the
        metrics (nor the alerts built on them); status still lists it, marked; it comes back when the
        time ends (recorded), and a shelving ends at once if the warning clears.
        """
        keys = self._matching_alarms("shelve", args.get("code"))
        dur = args.get("for_s")
        if isinstance(dur, bool) or not isinstance(dur, (int, float)) or not 0 < dur <= SHELVE_MAX_S:
            raise ValueError(f"shelve needs \"for_s\": plant seconds in (0, {SHELVE_MAX_S:g}], got {_short(dur)}")
        sev = self.alarm_severities()
        refused = [f"{k} ({sev[k]})" for k in keys if sev[k] != "warning"]
        if refused:
            raise ValueError(f"shelve: only warnings can be shelved, not {', '.join(refused)}")
        until = t_s + float(dur)
        for k in keys:
            self.shelved[k] = until
            self._alarm_event(t_s, "shelved", k, for_s=float(dur), until_s=until)
        self._publish_alarms()
        return {"shelved": keys, "until_t_s": until}

    async def _cmd_start(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        if self.runner is not None:
            raise RuntimeError(f"a run is active (recipe {self.recipe.name if self.recipe else '?'}); abort it first")
        name = args.get("recipe")
        if not isinstance(name, str) or not name:
            raise ValueError("start needs a recipe name or file")
        return self.start_recipe(self._load_recipe(name), t_s)

    def start_recipe(self, recipe: Recipe, t_s: float) -> dict[str, Any]:
        """Open a run and start ``recipe`` at ``t_s`` from the mean valid control reading (auto mode).

        Refused (:class:`~rtmd.limits.RecipeLimitError`, naming each segment and field) when the
        recipe breaks the limits: a target above ``safety.overtemp_limit_c - safety.recipe_margin_c``,
        a ramp faster than the mold's ``limits.max_ramp_rate_c_per_min`` (from this start temperature).
        """
        self._allowed(Trigger.START)
        snap = self.last_snapshot
        if snap is None:
            raise RuntimeError("no reading of the station yet")
        valid = self._usable(snap)[self.control_idx]
        if not valid.any():
            raise RuntimeError("no valid control thermocouple: cannot start a recipe")
        start_c = float(np.mean(snap.temperatures_c[self.control_idx][valid]))
        recipe = self._as_configured(recipe)
        check_recipe_limits(recipe, RecipeLimits.of(self.mold, self.safety_settings), start_temp_c=start_c)
        runner = RecipeRunner(recipe)
        st = runner.start(t_s, start_c)
        fitted = list(recipe.indicators.fitted_sensors) if recipe.indicators else None
        self._set_fitted(recipe)
        obs = self.observer_status()
        run_id = self.recorder.start_run(
            controller=self.c.controller_name, sensor_ids=self.sensor_ids, heater_ids=self.mold.heater_ids,
            rated_w=self.rated_w.tolist(), Ts_s=self.Ts_s, recipe=recipe.name, fitted_sensors=fitted,
            mold_fingerprint=self.mold_fingerprint, meta={"start_temp_c": start_c, "t0_s": t_s,
                                                            "version": __version__,
                                                            "ambient_c": obs["ambient_c"],
                                                            "ambient_source": obs["ambient_source"],
                                                            "sensor_bias_c": obs["sensor_bias_c"]})
        self._record_field_map()
        for e in st.events:
            self.recorder.add_event(e.t_s, e.name, {"segment_index": e.segment_index})
        self.recipe, self.runner = recipe, runner
        self.cycle_no = 0
        self._next_sample_t = None
        self.controller.reset()
        self._fire(Trigger.START)
        log.info("run_started", run_id=run_id, recipe=recipe.name, start_temp_c=start_c, t_s=t_s)
        return {"run_id": run_id, "recipe": recipe.name, "start_temp_c": start_c}

    def idle_s(self) -> float | None:
        """Wall seconds since the records' last run ended, or None when no run ever ended."""
        end = self.recorder.last_run_end_wall()
        return None if end is None else max(0.0, self.wall() - end)

    def _as_configured(self, recipe: Recipe) -> Recipe:
        """``recipe`` with ``[service]``'s holdback band (if it sets none) and, after a long idle
        (``bakeout_after_idle_h``; records with no ended run count as one), a bake-out before it."""
        sv = self.cfg.service
        if sv.holdback_band_c is not None and recipe.holdback_band_c is None:
            recipe = recipe.with_holdback(sv.holdback_band_c)
        if sv.bakeout_after_idle_h is not None and not any(s.kind == "bakeout" for s in recipe.segments):
            idle = self.idle_s()
            if idle is None or idle >= sv.bakeout_after_idle_h * SECONDS_PER_HOUR:
                log.info("bakeout_added", recipe=recipe.name, idle_h=None if idle is None else idle / SECONDS_PER_HOUR,
                         duty=sv.bakeout_duty, duration_s=sv.bakeout_duration_s)
                recipe = recipe.with_bakeout(sv.bakeout_duty, sv.bakeout_duration_s)
        return recipe

    async def _cmd_ambient(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        """Operator's ambient, C: the observer's operating point moves to it (temperatures kept)."""
        v = args.get("ambient_c")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (AMBIENT_MIN_C <= float(v) <= AMBIENT_MAX_C):
            raise ValueError(f"ambient needs ambient_c, a temperature in {AMBIENT_MIN_C:g}..{AMBIENT_MAX_C:g} C, "
                             f"got {v!r}")
        old = self.observer.ambient_c
        self.observer.set_ambient(float(v))
        self.ambient_source, self.ambient_note = "operator", ""
        self.metrics.ambient.set(float(v))
        return {"ambient_c": float(v), "previous_ambient_c": old}

    async def _cmd_release(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        if self.runner is None:
            raise RuntimeError("no run active")
        self.runner.release(max(t_s, self.runner.state.t_s))
        return {"released_at_s": t_s}

    async def _cmd_pause(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        if self.runner is None:
            raise RuntimeError("no run active")
        self.runner.pause(max(t_s, self.runner.state.t_s))
        self._fire(Trigger.PAUSE)
        return {"paused": True}

    async def _cmd_resume(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        if self.runner is None:
            raise RuntimeError("no run active")
        self.runner.resume(max(t_s, self.runner.state.t_s))
        self._fire(Trigger.RESUME)
        return {"paused": False}

    async def _cmd_abort(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        await self._close_interval(t_s, heaters_off=True)
        await self._heaters_off(t_s)
        run = self.recorder.run_id
        if self.runner is not None or run is not None:
            self._finish_run(t_s, "aborted", str(args.get("reason", "operator abort")))
        self._fire(Trigger.ABORT)
        return {"aborted_run": run}

    def _manual_duties(self, raw: Any) -> NDArray[np.float64]:
        """The ``duties`` of a manual command: one real number in 0..1 per heater of the mold; ValueError
        naming the heater (the operator's input, checked before the mode changes)."""
        n = self.n_heaters
        if not isinstance(raw, list) or len(raw) != n:
            got = f"a list of {len(raw)}" if isinstance(raw, list) else f"{type(raw).__name__} {_short(raw)}"
            raise ValueError(f"manual needs \"duties\": a list of {n} duties 0..1, got {got}")
        out = np.empty(n)
        for i, (h, v) in enumerate(zip(self.mold.heater_ids, raw, strict=True)):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"manual: duty of {h} is not a number: {_short(v)}")
            try:
                out[i] = float(v)
            except OverflowError:
                try:
                    digits = f"{len(str(abs(v)))}"
                except ValueError:  # longer than Python prints an integer
                    digits = f"about {int(abs(v).bit_length() * math.log10(2)) + 1}"
                raise ValueError(f"manual: duty of {h} is an integer of {digits} digits, "
                                 "not a duty 0..1") from None
            if not (math.isfinite(out[i]) and 0.0 <= out[i] <= 1.0):
                raise StationValueError(f"duty must be finite and within 0..1: {h}={v!r}", where="duties")
        return out

    async def _cmd_manual(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        u = self._manual_duties(args.get("duties"))
        self.manual_duties = u
        self._fire(Trigger.MANUAL)
        await self._close_interval(t_s, heaters_off=False)
        await self._write(t_s, self._limited(Plan(u, DutySource.MANUAL)))
        return {"mode": "manual", "duties": u.tolist()}

    async def _cmd_auto(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        self.manual_duties = None
        if self.runner is None:
            await self._close_interval(t_s, heaters_off=True)
            await self._heaters_off(t_s)
            self._fire(Trigger.AUTO, Mode.IDLE)
        else:  # duties stay as they are until the next cycle: bumpless
            self._fire(Trigger.AUTO, Mode.PAUSED if self.runner.state.paused else Mode.AUTO)
        return {"mode": self.mode.value}

    async def _cmd_reset(self, args: dict[str, Any], t_s: float) -> dict[str, Any]:
        """Operator reset: station watchdog reset if tripped, one read + evaluation, then Supervisor.reset.

        Refused (RuntimeError with one reason per trip whose cause is still present, nothing changed)
        while the cause of a trip is present. Accepted: every latched alarm whose cause has gone is
        cleared (failed sensors trusted again, excluded heaters re-included); a faulted run is closed
        and the loop goes idle, heaters off.
        """
        if self.mode is not Mode.TRIPPED and not self.alarms and not any(a.latching for a in self.supervisor.alarms):
            return {"mode": self.mode.value, "cleared": []}
        try:
            snap = await self._guarded(self.station.read_inputs)
            self._seen(snap, t_s)
            if snap.watchdog_tripped:
                await self.station.reset_watchdog()
                snap = await self._guarded(self.station.read_inputs)
                self._seen(snap, t_s)
        except StationError as err:
            raise RuntimeError(f"reset refused: cannot read the station ({err})") from None
        t_eval = max(t_s, self.judge.last_t_s + RESET_EVAL_STEP_S)
        verdict = await self._supervise(t_eval, snap)
        if verdict is None:
            raise RuntimeError("reset refused: the safety evaluation failed "
                               f"({self.alarms.get(ALARM_SUPERVISION_FAILED)})")
        res = self.supervisor.reset(t_eval)
        if not res.accepted:
            raise RuntimeError("reset refused: " + "; ".join(res.reasons))
        self._log_alarm_events(res.events)
        cleared = sorted(self.alarms) + [alarm_key(e.alarm) for e in res.events]
        self.alarms.clear()
        self.fault = None
        self._masks_from_alarms()
        if self.mode is Mode.TRIPPED and (self.runner is not None or self.recorder.run_id is not None):
            self._finish_run(t_s, "fault", "fault reset by the operator")
        self._fire(Trigger.RESET)
        self._publish_alarms()
        return {"mode": self.mode.value, "cleared": cleared}


# ---------------------------------------------------------------- explicit clock
class ExplicitClockDriver:
    """Drives a :class:`ControlLoop` and a simulated :class:`~rtmd.drivers.sim.StationModel` in lock step.

    Station time is the plant time: each step advances the model by the supervision period, runs the
    supervision tick, and every Ts a control cycle. Used by tests, benchmarks and faster-than-real-time
    runs that need exact reproducibility.

    Parameters
    ----------
    loop : the control loop (its station must be a SimStation over ``model``).
    model : the station model.
    """

    def __init__(self, loop: ControlLoop, model: Any) -> None:
        self.loop = loop
        self.model = model
        self.sup = loop.cfg.service.supervision_period_s
        self._next_cycle_t: float | None = None

    @property
    def t_s(self) -> float:
        """Plant (station) time now, s."""
        return float(self.model.time_s)

    async def start(self) -> None:
        """Run the loop's startup at the station's time, then the first cycle: now, or on a resumed
        run at the next point of the checkpoint's cycle grid."""
        await self.loop.startup(self.t_s)
        resumed = self.loop.next_resumed_cycle_t(self.t_s)
        if resumed is not None:
            self._next_cycle_t = resumed
            return
        await self.loop.control_cycle(self.t_s)
        self._next_cycle_t = self.t_s + self.loop.Ts_s

    async def run_until(self, t_end_s: float, *, on_tick: Callable[[float], Any] | None = None) -> None:
        """Advance to plant time ``t_end_s``: supervision every period, a cycle every Ts."""
        assert self._next_cycle_t is not None, "call start() first"
        while self.t_s + 1e-9 < t_end_s:
            self.model.advance(self.sup)
            t = self.t_s
            await self.loop.supervision_tick(t)
            if t + 1e-9 >= self._next_cycle_t:
                await self.loop.control_cycle(t)
                self._next_cycle_t += self.loop.Ts_s
            if on_tick is not None:
                res = on_tick(t)
                if asyncio.iscoroutine(res):
                    await res


# ---------------------------------------------------------------- the daemon
class Daemon:
    """``rtmd run``: a ControlLoop on the event loop's monotonic clock, with socket, metrics, notify.

    The control cycle and the supervision tick are :class:`~rtmd.daemon.schedule.PeriodicJob` s on
    ``loop.time()`` (monotonic): deadlines ``start + k * period`` (Ts and the supervision period
    divided by the time scale), coalesced, never overlapping; a control cycle later than the misfire
    grace is skipped (the next one accounts for the missed period), a late supervision tick always
    runs once. APScheduler 3 (``AsyncIOScheduler``) runs only the wall-clock job, the daily records
    housekeeping, where a step of the wall clock merely shifts it (``docs/operation.md``, "Schedule").

    Parameters
    ----------
    cfg : validated configuration.
    time_scale : plant seconds per wall second (benches); refused when too fast for the supervision.
    station : an already built station (tests); default ``open_station(cfg.station.backend, ...)``.
    components : default :func:`build_components` of ``cfg``.
    notifier : systemd notifier (default: from the environment).
    wall_clock : UNIX time source of the records, checkpoints and the resume age (tests inject a
        stepping one); the schedule never reads it.
    """

    def __init__(self, cfg: DaemonConfig, *, time_scale: float | None = None, station: Station | None = None,
                 components: Components | None = None, notifier: SystemdNotifier | None = None,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.cfg = cfg
        self.time_scale = float(time_scale if time_scale is not None else cfg.service.time_scale)
        check_time_scale(cfg, self.time_scale)
        self.components = components or build_components(cfg)
        if station is None:
            options = dict(cfg.station.options)
            options.setdefault("watchdog_timeout_s", cfg.station.watchdog_timeout_s)
            options.setdefault("time_scale", self.time_scale)
            # the driver refuses a frozen heartbeat at the safety layer's documented time (its
            # heartbeat_timeout_s, at least two ticks), unless the file sets the driver's own limit:
            # a read it refuses is station_stale at once (issue 14 item 4)
            options.setdefault("stale_after_s", safety_settings_for(
                cfg.safety, cfg.service.supervision_period_s, time_scale=self.time_scale).heartbeat_timeout_s)
            try:
                station = open_station(cfg.station.backend, **options)
            except TypeError as err:
                raise ValueError(f"station.options: {err}") from None
        self.wall = wall_clock
        try:
            self.loop = ControlLoop(cfg, station, self.components, notifier=notifier, plant_clock=self.plant_time,
                                    wall_clock=wall_clock, time_scale=self.time_scale)
        except (sqlite3.Error, OSError) as err:  # the records database is the loop's only I/O at creation
            why = getattr(err, "strerror", None) or str(err)
            raise StartupError(EXIT_RECORDS_UNWRITABLE, f"records {cfg.records.path}: cannot open for writing: "
                                                        f"{type(err).__name__}: {why}") from None
        self.loop.metrics.set_time_scale(self.time_scale)
        self._t0_plant = 0.0
        self._m0 = time.monotonic()
        self._stop = asyncio.Event()
        self.stop_reason = ""
        self.jobs: dict[str, PeriodicJob] = {}
        self.scheduler: Any = None
        self.server: Any = None
        self.opcua: Any = None  # rtmd.daemon.opcua.OpcuaServer when opcua.enabled
        self.metrics_port: int | None = None

    def plant_time(self) -> float:
        """Plant seconds since the daemon's origin (continues a resumed checkpoint's time); monotonic."""
        return self._t0_plant + (time.monotonic() - self._m0) * self.time_scale

    def request_stop(self, reason: str) -> None:
        """Ask the daemon to stop (heaters off, records flushed, exit 0)."""
        self.stop_reason = reason
        self._stop.set()

    async def _job(self, fn: Callable[[float], Any]) -> None:
        if self.loop.closed:
            return
        await fn(self.plant_time())

    def _on_missed(self, job: str, n: int) -> None:
        self.loop.metrics.missed_deadlines.labels(job=job).inc(n)

    def control_grace_wall_s(self) -> float:
        """How late a control cycle may still run, wall s: ``service.misfire_grace_wall_s`` or half a period."""
        g = self.cfg.service.misfire_grace_wall_s
        return float(g) if g is not None else DEFAULT_MISFIRE_FRACTION * self.loop.Ts_s / self.time_scale

    def first_cycle_delay_wall_s(self) -> float:
        """Wall seconds from now to the first control cycle: 0, or on a resumed run the time to the
        next point of the checkpoint's cycle grid (so the observer propagates whole periods)."""
        now = self.plant_time()
        t_next = self.loop.next_resumed_cycle_t(now)
        return 0.0 if t_next is None else max(0.0, t_next - now) / self.time_scale

    def build_jobs(self) -> dict[str, PeriodicJob]:
        """The two plant-rate jobs (not started): ``control_cycle`` and ``supervision``."""
        ts_wall = self.loop.Ts_s / self.time_scale
        sup_wall = self.cfg.service.supervision_period_s / self.time_scale
        return {
            "control_cycle": PeriodicJob("control_cycle", lambda: self._job(self.loop.control_cycle),
                                         period_s=ts_wall, misfire_grace_s=self.control_grace_wall_s(),
                                         on_missed=self._on_missed),
            "supervision": PeriodicJob("supervision", lambda: self._job(self.loop.supervision_tick),
                                       period_s=sup_wall, misfire_grace_s=SUPERVISION_MISFIRE_GRACE_S,
                                       on_missed=self._on_missed),
        }

    async def _housekeeping(self) -> None:
        """The daily wall-clock job: the records database's WAL folded back and its statistics refreshed."""
        if self.loop.closed:
            return
        try:
            res = await asyncio.to_thread(self.loop.recorder.housekeeping)
            log.info("records_housekeeping", **res)
        except Exception as err:
            log.error("records_housekeeping_failed", error=f"{type(err).__name__}: {err}")

    def _start_wall_clock_jobs(self, aio: asyncio.AbstractEventLoop, scheduler_cls: Any) -> None:
        from apscheduler.triggers.cron import CronTrigger

        self.scheduler = scheduler_cls(event_loop=aio)
        self.scheduler.add_job(self._housekeeping, CronTrigger(hour=self.cfg.records.housekeeping_hour, minute=0),
                               id="records_housekeeping", coalesce=True, max_instances=1,
                               misfire_grace_time=HOUSEKEEPING_GRACE_WALL_S)
        self.scheduler.start()

    async def _listen(self, server_cls: Any) -> None:
        """Start the metrics exporter, the operator socket and the OPC UA server if enabled (before the
        station is waited for).

        Raises
        ------
        StartupError
            :data:`EXIT_LISTEN_FAILED`, naming the address or the socket file and the OS error.
        """
        if self.cfg.metrics.enabled:
            m = self.cfg.metrics
            try:
                self.metrics_port = self.loop.metrics.serve(m.address, m.port)
            except OSError as err:
                raise StartupError(EXIT_LISTEN_FAILED, f"metrics {m.address}:{m.port}: cannot listen: "
                                                       f"{err.strerror or err}") from None
        op = self.cfg.operator
        server = server_cls(op.socket_path, lambda cmd, args: self.loop.command(cmd, args, self.plant_time()),
                            mode=op.mode, max_connections=op.max_connections, idle_timeout_s=op.idle_timeout_wall_s,
                            max_request_bytes=op.max_request_bytes)
        try:
            await server.start()
        except OSError as err:
            raise StartupError(EXIT_LISTEN_FAILED, f"operator socket {op.socket_path}: cannot listen: "
                                                   f"{err.strerror}" if err.strerror else str(err)) from None
        self.server = server
        if self.cfg.opcua.enabled:  # asyncua is imported only then (the rtmd[opcua] extra)
            from rtmd.daemon.opcua import start_opcua
            self.opcua = await start_opcua(self.cfg.opcua, self.loop, self.plant_time)

    async def _schedule(self, aio: asyncio.AbstractEventLoop, scheduler_cls: Any) -> None:
        """Autostart, the plant-rate jobs and the wall-clock job; then wait for the stop."""
        if self.cfg.service.autostart_recipe and self.loop.mode is Mode.IDLE and self.loop.runner is None \
                and not self.loop.alarms:
            try:
                recipe = self.loop._load_recipe(self.cfg.service.autostart_recipe)
            except (OSError, ValueError) as err:
                raise ValueError(f"service.autostart_recipe: {err}") from None
            self.loop.start_recipe(recipe, self.plant_time())
        # the wall-clock scheduler first: its import and start take tens of ms on a loaded host, and
        # taken after ``now`` they would make the first cycle late against the grid it anchors
        self._start_wall_clock_jobs(aio, scheduler_cls)
        self.jobs = self.build_jobs()
        now = aio.time()
        first_cycle = now + self.first_cycle_delay_wall_s()
        self.jobs["control_cycle"].start(first_cycle)
        self.jobs["supervision"].start(now + self.jobs["supervision"].period_s)
        log.info("scheduler_started", clock="monotonic", Ts_wall_s=self.jobs["control_cycle"].period_s,
                 supervision_wall_s=self.jobs["supervision"].period_s, first_cycle_in_wall_s=first_cycle - now,
                 control_grace_wall_s=self.jobs["control_cycle"].misfire_grace_s, time_scale=self.time_scale,
                 metrics_port=self.metrics_port, socket=str(self.cfg.operator.socket_path))
        await self._stop.wait()

    async def _finish_jobs(self) -> None:
        """Let a cycle or tick in flight finish (its record is kept), then stop the jobs."""
        for job in self.jobs.values():
            await job.stop(finish_wall_s=STOP_FINISH_WALL_S)

    async def run(self) -> int:
        """Run until SIGTERM/SIGINT or :meth:`request_stop`; return the exit status: 0, or
        :data:`EXIT_RECORDS_UNWRITABLE` when a records or checkpoint write failed during the run or
        at the stop (logged with the file and the error; heaters off all the same).

        Start-up: the checkpoint is read (one of the wrong shape is set aside, the loop starts
        idle), its folder checked writable, the metrics and the operator socket started, and then
        the station waited for (:meth:`ControlLoop.wait_for_station`; ``status`` answers meanwhile);
        only then READY=1 and the schedule. A stop request during the wait ends it (exit 0).

        Raises
        ------
        StartupError
            When the daemon cannot start: its exit status and one line naming the file or address.
        """
        from apscheduler.schedulers.asyncio import AsyncIOScheduler

        from rtmd.daemon.control_socket import ControlServer

        aio = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                aio.add_signal_handler(sig, self.request_stop, signal.Signals(sig).name)
            except (NotImplementedError, RuntimeError):
                pass
        cp = self.loop.load_checkpoint()
        if cp is not None and cp.mode in RUN_MODES:
            # plant time continues from the checkpoint across the downtime (the only use of the wall
            # clock here: the downtime is not on any monotonic clock of this process)
            self._t0_plant = cp.t_s + max(0.0, self.wall() - cp.wall) * self.time_scale
        self._m0 = time.monotonic()
        try:
            try:
                check_checkpoint_writable(self.cfg.checkpoint.path)
            except CheckpointWriteError as err:
                raise StartupError(EXIT_RECORDS_UNWRITABLE, str(err)) from None
            # the start-up's heap frozen before the first await: what its collection sets free and
            # queues on the loop runs during the start, not between the schedule's anchor and its first cycle
            freeze_startup_heap()
            await self._listen(ControlServer)
            if await self.loop.wait_for_station(stop=self._stop):
                await self.loop.startup(self.plant_time())
                await self._schedule(aio, AsyncIOScheduler)
        finally:
            for job in self.jobs.values():
                job.halt()  # no new cycle or tick from here on
            if self.scheduler is not None and self.scheduler.running:
                self.scheduler.shutdown(wait=False)
            if self.opcua is not None:
                await self.opcua.stop()  # never raises; bounded
            if self.server is not None:
                await self.server.stop()
            await self.loop.shutdown(self.stop_reason or "stopped", before_close=self._finish_jobs)
            self.loop.metrics.stop()
        return EXIT_RECORDS_UNWRITABLE if self.loop.records_lost else 0
