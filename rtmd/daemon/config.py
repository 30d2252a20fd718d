"""The daemon's configuration: one TOML file validated by pydantic, with environment overrides.

Every section is a strict model (unknown keys are rejected); an environment
variable ``RTMD_<SECTION>__<KEY>`` (``__`` between nested keys, case
insensitive) overrides the file, its value parsed as a TOML value when it is
one (``RTMD_CONTROLLER__HORIZON=8``, ``RTMD_METRICS__ENABLED=false``) and
taken as a string otherwise (``RTMD_STATION__BACKEND=modbus``). An error lists
every bad key as its dotted path and the reason (:class:`ConfigError`).

Times are plant seconds unless a key says ``_wall_s``; temperatures C; duties 0..1; powers W.
Relative input paths (mold, ROM, recipes) are relative to the configuration
file's folder; relative output paths (records, checkpoint, socket) to
``service.state_directory``.
"""
from __future__ import annotations

import copy
import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator
from pydantic_core import ErrorDetails

from rtmd.core.validation import ROOT, describe_error, error_reason, format_validation_error, key_path
from rtmd.drivers.station import BACKENDS, check_host, validate_backend_options
from rtmd.recipe import BAKEOUT_DUTY_MAX
from rtmd.safety.settings import SafetySettings

__all__ = [
    "ConfigError",
    "StationConfig",
    "MoldConfig",
    "ModelConfig",
    "ShippedRom",
    "ControllerConfig",
    "safety_settings_for",
    "ServiceConfig",
    "MetricsConfig",
    "RecordsConfig",
    "CheckpointConfig",
    "OperatorConfig",
    "RecipesConfig",
    "LoggingConfig",
    "OpcuaConfig",
    "DaemonConfig",
    "load_config",
    "parse_config",
    "ENV_PREFIX",
    "CAN_LIVENESS_SUPERVISION_PERIODS",
]

#: Prefix of the environment overrides.
ENV_PREFIX = "RTMD_"
#: Separator of nested keys in an override's name.
ENV_NESTING = "__"
#: Paper control period, plant s (shared/spec/scenarios.md).
PAPER_TS_S = 200.0
#: Highest TCP port number.
MAX_PORT = 65535
#: A derived heartbeat timeout spans this many supervision ticks when the tick is long.
HEARTBEAT_TICKS_WHEN_DERIVED = 2
#: Default ``station.options.liveness_s`` of the CAN backend, in supervision periods: the daemon kicks once a
#: supervision tick while its control cycle is alive, so the CAN heartbeat task sends 0x710 only until one
#: tick (plus half a tick of jitter) after the last kick and the station's watchdog trips on a loss of control
#: as on Modbus (drivers/can.py).
CAN_LIVENESS_SUPERVISION_PERIODS = 1.5


#: A key that TOML writes bare (anything else is quoted in messages, so an odd key stays visible).
#: A whole-file validator's message naming a full key path ("safety.tick_s: ...").
_ROOT_KEY = re.compile(r"^([a-z]\w*(?:\.\w+)+): (.*)$", re.S)


class ConfigError(ValueError):
    """The configuration is invalid; the message names each key path and the reason."""


#: Keyword arguments of a station backend that the daemon sets itself, and the key that sets them.
DAEMON_STATION_OPTIONS = {
    "watchdog_timeout_s": "set by station.watchdog_timeout_s (the daemon passes it to the backend); remove it here",
    "time_scale": "set by service.time_scale or --time-scale (the daemon passes it to the backend); remove it here",
}


def _registered(value: str, what: str, names: Iterable[str]) -> str:
    """``value`` if it is one of a registry's ``names``; else ValueError naming ``what`` and the choices."""
    known = list(names)
    if value not in known:
        raise ValueError(f"unknown {what} {value!r}; expected one of {', '.join(known)}")
    return value


class _Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class StationConfig(_Section):
    """The I/O station: backend name and its keyword options (passed to ``open_station``).

    ``watchdog_timeout_s``: the communication watchdog the daemon arms on the
    station, station (plant) seconds; it must outlast a few supervision periods.
    ``bus_loss_timeout_s``: how long reads may fail before the daemon declares
    the bus lost and latches heaters off, plant s.
    On the CAN backend ``options.liveness_s`` defaults to
    ``CAN_LIVENESS_SUPERVISION_PERIODS`` x ``service.supervision_period_s``.
    """

    backend: str = "sim"
    options: dict[str, Any] = Field(default_factory=dict, validate_default=True)
    watchdog_timeout_s: float = Field(default=10.0, gt=0, le=3600)
    bus_loss_timeout_s: float = Field(default=5.0, gt=0, le=3600)

    @field_validator("backend")
    @classmethod
    def _registered_backend(cls, v: str) -> str:
        """One of the backends registered now (``rtmd.drivers.station.BACKENDS``, ``register_backend``)."""
        return _registered(v, "station backend", sorted(BACKENDS))

    @field_validator("options")
    @classmethod
    def _backend_options(cls, v: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        """Each key checked by the backend's own options model (``rtmd.drivers.station.BackendOptions``)."""
        backend = info.data.get("backend")
        if backend is None:  # the backend itself is invalid: reported on its own
            return v
        return validate_backend_options(backend, v, reserved=DAEMON_STATION_OPTIONS)


class MoldConfig(_Section):
    """The mold definition file (empty: the shipped reference mold)."""

    path: Path | None = None


#: The shipped ROMs ``[model] rom`` may name (``rtmd.model.rom.BUILTIN_ROMS``).
ShippedRom = Literal["paper", "linearised"]


class ModelConfig(_Section):
    """The reduced-order model artifact (empty: the shipped reference ROM) and the control period."""

    rom_path: Path | None = None
    #: The shipped ROM used when ``rom_path`` is empty: "linearised" (the default: the mold's convection
    #: laws linearised at 150 C; docs/rom.md) or "paper" (constant h = 15 W/(m2 K), the paper's
    #: identification).
    rom: ShippedRom = "linearised"
    Ts_s: float = Field(default=PAPER_TS_S, gt=0, le=3600)
    #: Shop ambient the observer's operating point is relative to, C (None: estimated at a cold start
    #: from a mold at rest, else the checkpoint's, else the mold definition's).
    ambient_c: float | None = Field(default=None, ge=-40, le=80)
    #: Prior standard deviation of each thermocouple's calibration offset, C (None: no offset states).
    sensor_bias_std_c: float | None = Field(default=0.5, gt=0, le=5)
    #: The offsets are corrected by every update (True) or set only at rest and by commissioning and
    #: considered in the gains (False: Schmidt-Kalman; rtmd.estimation.observer).
    sensor_bias_learning: bool = False
    #: Each heater's real power against its rating is estimated from its load current, and the
    #: controller and the observer work in rated-power-equivalent duties (rtmd.estimation.heater_power).
    heater_power_from_currents: bool = True
    def rom_artifact_path(self) -> Path | None:
        """The ROM file the daemon and ``rtmd commission`` use (without suffix): ``rom_path``, else the
        shipped ROM ``rom`` names (None: the paper's ROM, ``rtmd.model.rom.reference_rom``)."""
        if self.rom_path is not None:
            return self.rom_path
        if self.rom == "paper":
            return None
        from rtmd.model.rom import builtin_rom_path

        return builtin_rom_path(self.rom)

    #: Model-health window, control periods, and the false-alarm probability of its chi-square tests.
    health_window: int = Field(default=36, ge=12, le=10000)
    health_alpha: float = Field(default=1e-3, gt=0, lt=0.5)
    #: Factor on the strict NIS threshold before model_mismatch is raised (rtmd.estimation.health).
    health_nis_allowance: float = Field(default=2.0, ge=1, le=100)


class ControllerConfig(_Section):
    """Controller variant, the daemon's duty rate limit and the controller's own settings.

    ``duty_rate_limit``: largest duty change per control cycle any heater may
    see from the controller (0..1 per Ts; the daemon's limit stage holds it, and
    the controller plans with it as its ``rate_limit``); it also bounds the
    manual -> auto transfer. It is the only rate limit: ``settings.rate_limit``
    is refused (it was a second one). ``settings``: the keys of
    :class:`rtmd.control.base.ControllerSettings` (paper: horizon 6, q_weight 1,
    r_weight 0.01), validated with their path (``controller.settings.horizon``).
    """

    variant: str = "symmetric"
    duty_rate_limit: float = Field(default=1.0, gt=0, le=1)
    settings: dict[str, Any] = Field(default_factory=dict)

    @field_validator("variant")
    @classmethod
    def _known_controller(cls, v: str) -> str:
        """One of the controllers :func:`rtmd.control.base.build_controller` builds (``CONTROLLER_NAMES``)."""
        from rtmd.control.base import CONTROLLER_NAMES

        return _registered(v, "controller", CONTROLLER_NAMES)

    @field_validator("settings")
    @classmethod
    def _check_settings(cls, v: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        """Every key validated by ControllerSettings; its errors keep their path (``controller.settings.horizon``)."""
        _controller_settings(v, info.data.get("duty_rate_limit", 1.0))
        return v

    def controller_settings(self) -> Any:
        """The validated :class:`~rtmd.control.base.ControllerSettings` (rate limit filled in)."""
        return _controller_settings(self.settings, self.duty_rate_limit)


def _controller_settings(settings: Mapping[str, Any], duty_rate_limit: float) -> Any:
    """ControllerSettings of ``settings``; ``rate_limit`` from ``duty_rate_limit`` unless given.

    Raises pydantic's ValidationError, each error at its key (the config names it ``controller.settings.KEY``).
    """
    from rtmd.control.base import ControllerSettings

    data = dict(settings)
    if "rate_limit" in data:
        raise ValueError("rate_limit is not a controller setting any more: the rate limit is set once, as "
                         f"controller.duty_rate_limit (duty per cycle; here {data['rate_limit']!r}); move it there")
    if duty_rate_limit < 1.0:
        data["rate_limit"] = duty_rate_limit
    return ControllerSettings.model_validate(data)


class ServiceConfig(_Section):
    """Scheduling: supervision period (plant s), the wall-clock floor it may not go below, time scale.

    ``resume_within_wall_s``: a checkpoint younger than this (wall s) resumes the run bumplessly.
    ``min_supervision_wall_s``: the shortest supervision period (wall s) the daemon can keep.
    ``min_watchdog_wall_s``: the shortest station watchdog (wall s) that survives a stall of the
    daemon's event loop (a solve, an fsync); ``station.watchdog_timeout_s / time_scale`` must reach it.
    ``misfire_grace_wall_s``: how late a control cycle may still run, wall s (default: half of Ts
    in wall time); a later one is skipped and the next, on the grid, accounts for the missed period.
    The supervision tick always runs when late (once, coalesced). Both run on the monotonic clock.
    ``state_directory``: where relative records, checkpoint and socket paths live (relative to the
    working directory; systemd: ``StateDirectory=``).
    ``autostart_recipe``: start this recipe at once when no run is resumed (benches).
    ``holdback_band_c``: ramp holdback band, C, given to every recipe the daemon starts that sets no
    band of its own (:mod:`rtmd.recipe`, guaranteed ramp); empty: recipes as written.
    ``bakeout_after_idle_h``: a recipe started more than this long (h) after the records' last run
    ended, or on records with no run, is preceded by a bake-out (every heater at ``bakeout_duty``,
    0..1, for ``bakeout_duration_s`` plant s); empty: never. A recipe with a ``bakeout`` of its own
    gets none added.
    ``allow_root``: let ``rtmd run`` start as root (refused by default; ``--allow-root`` does the same).
    ``station_wait_initial_wall_s``, ``station_wait_max_wall_s``: while the station does not answer at
    start, the daemon tries again after the first interval, doubling it up to the cap (wall s); heaters
    stay off meanwhile, nothing is written. ``station_wait_give_up_wall_s``: stop trying after this long
    (wall s) and exit (:data:`rtmd.daemon.service.EXIT_STATION_UNREACHABLE`); empty: wait forever.
    """

    supervision_period_s: float = Field(default=1.0, gt=0, le=60)
    state_directory: Path = Path(".")
    min_supervision_wall_s: float = Field(default=0.02, gt=0)
    min_watchdog_wall_s: float = Field(default=1.0, gt=0)
    time_scale: float = Field(default=1.0, gt=0)
    resume_within_wall_s: float = Field(default=600.0, ge=0)
    misfire_grace_wall_s: float | None = Field(default=None, gt=0)
    autostart_recipe: str | None = None
    holdback_band_c: float | None = Field(default=None, gt=0, le=50.0)
    bakeout_after_idle_h: float | None = Field(default=None, gt=0)
    bakeout_duty: float = Field(default=0.1, gt=0, le=BAKEOUT_DUTY_MAX)
    bakeout_duration_s: float = Field(default=3600.0, gt=0)
    allow_root: bool = False
    station_wait_initial_wall_s: float = Field(default=1.0, gt=0, le=3600)
    station_wait_max_wall_s: float = Field(default=30.0, gt=0, le=3600)
    station_wait_give_up_wall_s: float | None = Field(default=None, gt=0)


class MetricsConfig(_Section):
    """Prometheus exporter: ``enabled``, bind ``address`` (an IP address or host name; loopback by default)
    and ``port`` (0: any free)."""

    enabled: bool = True
    address: str = "127.0.0.1"
    port: int = Field(default=9810, ge=0, le=MAX_PORT)

    @field_validator("address")
    @classmethod
    def _address(cls, v: str) -> str:
        return check_host(v)


class RecordsConfig(_Section):
    """Run records database (SQLite, WAL) and the period of the indicator samples, plant s.

    The paper's indicators use readings sampled every 10 s (shared/spec/scenarios.md).
    ``housekeeping_hour``: local wall-clock hour of the daily housekeeping (WAL folded back into the
    database and truncated, ``PRAGMA optimize``); the one job APScheduler runs.
    """

    path: Path = Path("rtmd-records.sqlite")
    sample_period_s: float = Field(default=10.0, gt=0)
    housekeeping_hour: int = Field(default=3, ge=0, le=23)


class CheckpointConfig(_Section):
    """Checkpoint file written atomically each cycle."""

    path: Path = Path("rtmd-checkpoint.json")


#: Most operator connections the config allows at once (each is a file descriptor of the daemon).
MAX_OPERATOR_CONNECTIONS = 256
#: Longest operator request line the config allows, bytes.
MAX_OPERATOR_REQUEST_BYTES = 1024 * 1024
#: Shortest operator request line limit the config allows, bytes (a manual command with 20 duties).
MIN_OPERATOR_REQUEST_BYTES = 1024


class OperatorConfig(_Section):
    """Operator socket: a Unix socket path; its file mode is the access control (octal string).

    ``max_connections``: operator connections served at once (one more is refused with a one-line
    answer and closed at once). ``idle_timeout_wall_s``: a connection without a request for this long
    (wall s), or that does not read its answer, is closed. ``max_request_bytes``: longest request line.
    """

    socket_path: Path = Path("rtmd.sock")
    socket_mode: str = Field(default="0660", pattern=r"^0?[0-7]{3}$")
    max_connections: int = Field(default=16, ge=1, le=MAX_OPERATOR_CONNECTIONS)
    idle_timeout_wall_s: float = Field(default=30.0, gt=0, le=3600)
    max_request_bytes: int = Field(default=64 * 1024, ge=MIN_OPERATOR_REQUEST_BYTES, le=MAX_OPERATOR_REQUEST_BYTES)

    @field_validator("socket_mode")
    @classmethod
    def _private_mode(cls, v: str) -> str:
        if int(v, 8) & 0o007:
            raise ValueError(f"{v} lets every local user command the heaters; use 0660 or stricter "
                             "(the service's user and group only)")
        return v

    @property
    def mode(self) -> int:
        """The socket file mode as an integer."""
        return int(self.socket_mode, 8)


class RecipesConfig(_Section):
    """Where ``rtmd ctl start NAME`` finds recipes (empty: only the shipped ones)."""

    directory: Path | None = None


class LoggingConfig(_Section):
    """Log level of the JSON logs on stdout."""

    level: Literal["debug", "info", "warning", "error"] = "info"


class OpcuaConfig(_Section):
    """OPC UA server (``rtmd[opcua]`` extra; ``docs/opcua.md``): off by default, loopback when enabled.

    ``endpoint``: ``opc.tcp://HOST:PORT`` to listen on. ``certificate``, ``private_key``: the
    server's PEM certificate and key (``rtmd opcua make-cert DIR``); security policy Basic256Sha256,
    SignAndEncrypt only. ``users_file``: ``NAME:ROLE:scrypt-hash`` lines (``rtmd opcua add-user``);
    roles ``operator``/``engineer`` may call methods, ``viewer`` reads. ``anonymous_read``: also let
    clients without a user browse, read and subscribe (never call). ``update_period_wall_s``: how
    often the variables are refreshed from the loop's status, wall s. Relative paths are relative
    to the configuration file's folder.
    """

    enabled: bool = False
    endpoint: str = Field(default="opc.tcp://127.0.0.1:4840",
                          pattern=r"^opc\.tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):[0-9]{1,5}/?$")
    application_uri: str = Field(default="urn:rtmd:opcua-server", min_length=1)
    certificate: Path | None = None
    private_key: Path | None = None
    users_file: Path | None = None
    anonymous_read: bool = False
    update_period_wall_s: float = Field(default=1.0, ge=0.05, le=60)

    @field_validator("endpoint")
    @classmethod
    def _port(cls, v: str) -> str:
        port = int(v.rstrip("/").rsplit(":", 1)[1])
        if not 0 < port <= MAX_PORT:
            raise ValueError(f"port {port} is not 1..{MAX_PORT}")
        return v

    def check_complete(self) -> None:
        """When enabled: asyncua importable, certificate and key given, some way to log in.

        Raises ValueError naming the key (``opcua.certificate: ...``) and, for a missing asyncua, the extra.
        """
        if not self.enabled:
            return
        import importlib.util

        if importlib.util.find_spec("asyncua") is None:
            raise ValueError("opcua.enabled: the OPC UA server needs asyncua, which is not installed; "
                             "install the extra: pip install 'rtmd[opcua]' (or set opcua.enabled = false)")
        missing = [k for k in ("certificate", "private_key") if getattr(self, k) is None]
        if missing:
            raise ValueError(f"opcua.{missing[0]}: required when opcua.enabled (security policy Basic256Sha256 "
                             "needs a certificate and its key; make them with: rtmd opcua make-cert DIR)")
        if self.users_file is None and not self.anonymous_read:
            raise ValueError("opcua.users_file: required when opcua.enabled and opcua.anonymous_read is false "
                             "(no client could log in); make one with: rtmd opcua add-user FILE NAME --role operator")


class DaemonConfig(_Section):
    """The whole configuration file."""

    station: StationConfig = Field(default_factory=StationConfig)
    mold: MoldConfig = MoldConfig()
    model: ModelConfig = ModelConfig()
    controller: ControllerConfig = ControllerConfig()
    safety: SafetySettings = SafetySettings()
    service: ServiceConfig = ServiceConfig()
    metrics: MetricsConfig = MetricsConfig()
    records: RecordsConfig = RecordsConfig()
    checkpoint: CheckpointConfig = CheckpointConfig()
    operator: OperatorConfig = OperatorConfig()
    recipes: RecipesConfig = RecipesConfig()
    logging: LoggingConfig = LoggingConfig()
    opcua: OpcuaConfig = OpcuaConfig()

    @model_validator(mode="after")
    def _cross_checks(self) -> DaemonConfig:
        if self.station.watchdog_timeout_s <= 2 * self.service.supervision_period_s:
            raise ValueError(
                f"station.watchdog_timeout_s ({self.station.watchdog_timeout_s} s) must exceed twice "
                f"service.supervision_period_s ({self.service.supervision_period_s} s), or the station "
                "trips between two kicks")
        if self.service.station_wait_initial_wall_s > self.service.station_wait_max_wall_s:
            raise ValueError(f"service.station_wait_initial_wall_s: {self.service.station_wait_initial_wall_s:g} s "
                             f"exceeds service.station_wait_max_wall_s ({self.service.station_wait_max_wall_s:g} s)")
        if self.service.supervision_period_s > self.model.Ts_s:
            raise ValueError("service.supervision_period_s must not exceed model.Ts_s")
        safety_settings_for(self.safety, self.service.supervision_period_s)
        self.opcua.check_complete()
        if self.station.backend == "can" and "liveness_s" not in self.station.options:
            # the CAN heartbeat must stop with the daemon's kicks (issue: a hung cycle kept the heaters on)
            options = {**self.station.options,
                       "liveness_s": CAN_LIVENESS_SUPERVISION_PERIODS * self.service.supervision_period_s}
            return self.model_copy(update={"station": self.station.model_copy(update={"options": options})})
        return self

    def resolve_paths(self, base: Path) -> DaemonConfig:
        """A copy with relative input paths (mold, ROM, recipes) made relative to ``base`` (the config
        file's folder) and relative output paths (records, checkpoint, socket) to ``service.state_directory``."""
        def fix(p: Path | None, root: Path) -> Path | None:
            return None if p is None else (p if p.is_absolute() else root / p)

        state = self.service.state_directory
        return self.model_copy(update={
            "mold": self.mold.model_copy(update={"path": fix(self.mold.path, base)}),
            "model": self.model.model_copy(update={"rom_path": fix(self.model.rom_path, base)}),
            "recipes": self.recipes.model_copy(update={"directory": fix(self.recipes.directory, base)}),
            "opcua": self.opcua.model_copy(update={k: fix(getattr(self.opcua, k), base)
                                                   for k in ("certificate", "private_key", "users_file")}),
            "records": self.records.model_copy(update={"path": fix(self.records.path, state)}),
            "checkpoint": self.checkpoint.model_copy(update={"path": fix(self.checkpoint.path, state)}),
            "operator": self.operator.model_copy(update={"socket_path": fix(self.operator.socket_path, state)}),
        })


def safety_settings_for(safety: SafetySettings, supervision_period_s: float, *,
                        time_scale: float = 1.0) -> SafetySettings:
    """The ``[safety]`` settings as the supervisor runs them: its tick is the supervision period.

    ``time_scale`` (plant s per wall s of the run) becomes ``safety.time_scale`` unless the file
    sets that key itself, so wall-time latency allowances scale with a bench's time scale.

    ``tick_s`` follows ``service.supervision_period_s`` (plant s); a ``heartbeat_timeout_s`` left at
    its default is raised to two ticks when the tick is longer than the default allows (a heartbeat
    can only be judged stale between two reads). Everything is validated again with that tick.

    Raises
    ------
    ValueError
        ``safety.<field>: reason`` when the settings do not fit the supervision period (an explicit
        ``safety.tick_s`` other than the period, or a window shorter than the ticks it needs).
    """
    if "tick_s" in safety.model_fields_set and not math.isclose(safety.tick_s, supervision_period_s):
        raise ValueError(f"safety.tick_s: {safety.tick_s:g} s must equal service.supervision_period_s "
                         f"({supervision_period_s:g} s) or be left out (it follows the supervision period)")
    data = safety.model_dump()
    data["tick_s"] = float(supervision_period_s)
    if "time_scale" not in safety.model_fields_set:
        data["time_scale"] = float(time_scale)
    if "heartbeat_timeout_s" not in safety.model_fields_set:
        data["heartbeat_timeout_s"] = max(safety.heartbeat_timeout_s,
                                          HEARTBEAT_TICKS_WHEN_DERIVED * float(supervision_period_s))
    try:
        return SafetySettings.model_validate(data)
    except ValidationError as err:
        e = err.errors()[0]
        msg = error_reason(e)
        first = msg.split(" ", 1)[0]
        loc = key_path(e["loc"]) or (first if first in SafetySettings.model_fields else ROOT)
        raise ValueError(f"safety.{loc}: {msg} "
                         f"(with the supervision tick service.supervision_period_s = {supervision_period_s:g} s)"
                         ) from None


def _parse_env_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _apply_env(data: dict[str, Any], env: Mapping[str, str]) -> list[str]:
    """Merge ``RTMD_*`` overrides into ``data`` (mutated); return the dotted keys overridden."""
    applied = []
    for name, raw in sorted(env.items()):
        if not name.upper().startswith(ENV_PREFIX) or ENV_NESTING not in name:
            continue
        parts = [p.lower() for p in name[len(ENV_PREFIX):].split(ENV_NESTING)]
        if any(not p for p in parts):
            raise ConfigError(f"environment override {name}: empty key component")
        node = data
        for p in parts[:-1]:
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ConfigError(f"environment override {name}: {'.'.join(parts[:-1])} is not a table")
            node = child
        node[parts[-1]] = _parse_env_value(raw)
        applied.append(".".join(parts))
    return applied


def _describe(error: ErrorDetails) -> tuple[str, str]:
    """Key path and reason; an unknown key says so, a check across keys names the key it blames."""
    loc, msg = describe_error(error)
    if error["type"] == "extra_forbidden":
        msg = "unknown key"
    if loc == ROOT and (rooted := _ROOT_KEY.match(msg)):
        loc, msg = rooted.group(1), rooted.group(2)
    return loc, msg


def _format(err: ValidationError, source: str) -> str:
    return format_validation_error(err, f"invalid configuration {source}:", describe=_describe)


def parse_config(data: dict[str, Any], *, source: str = "<dict>", env: Mapping[str, str] | None = None,
                 base: Path | None = None) -> DaemonConfig:
    """Validate parsed TOML ``data`` after the environment overrides of ``env`` (default: none).

    Raises
    ------
    ConfigError
        Naming each bad key path and the reason.
    """
    merged = copy.deepcopy(data)
    if env is not None:
        _apply_env(merged, env)
    try:
        cfg = DaemonConfig.model_validate(merged)
    except ValidationError as err:
        raise ConfigError(_format(err, source)) from None
    return cfg.resolve_paths(base) if base is not None else cfg


def load_config(path: str | Path, *, env: Mapping[str, str] | None = None) -> DaemonConfig:
    """Read, override from the environment (default ``os.environ``) and validate a config file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read configuration {path}: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"invalid configuration {path}: not UTF-8 text (byte {err.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"invalid configuration {path}: TOML syntax: {err}") from None
    return parse_config(data, source=str(path), env=os.environ if env is None else env,
                        base=path.resolve().parent)
