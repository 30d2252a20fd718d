"""Every limit and window of the safety layer, with validated ranges and documented defaults.

Each default is justified from the reference mold's dynamics in ``docs/safety.md``
(heat capacity about 247 kJ/K, 10.6 kW installed, full-power heating about
2.4 C/min, losses 0.6 kW at 100 C and 1.7 kW at 180 C, sensor noise 0.1 C,
sensor lag 5 s). Units: temperatures C, times s (plant/station seconds), duties
and fractions 0..1, currents as a fraction of a heater's rated current, voltage V.

Windows that the mold's dynamics fix (loop break / runaway) default to ``None``
and are derived by :func:`rtmd.safety.runaway.derive_runaway_window`. Two windows
depend on the supervision tick and the time scale as well as on plant time
(:attr:`SafetySettings.frozen_span_s`, :attr:`SafetySettings.current_window_s`):
a frozen sensor needs a minimum number of identical readings, and the heater
currents lag the commanded duties by a wall-time delay as well as by PWM cycles.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rtmd.core.validation import format_validation_error

if TYPE_CHECKING:
    from rtmd.mold import Mold

__all__ = ["SafetySettings", "SafetySettingsError", "load_safety_settings", "check_settings_for_mold"]


class SafetySettingsError(ValueError):
    """Safety settings out of range or inconsistent; the message names the field."""


class SafetySettings(BaseModel):
    """Limits and windows of every interlock (see ``docs/safety.md`` for each default's reasoning).

    Attributes
    ----------
    tick_s : supervision tick, s (plant time); sizes the history buffers.
    overtemp_limit_c : hard limit on any reading or virtual-node estimate, C (latching trip).
    overtemp_reset_margin_c : a reset is refused until every reading is this far below the limit, C.
    recipe_margin_c : every recipe target must lie at least this far below ``overtemp_limit_c``, C
        (:mod:`rtmd.limits`): a normal run's control sensors depart from the reference by up to
        6.6 C (``docs/safety.md``), so a hold 10 C below the limit never trips on its own overshoot.
    sensor_min_c, sensor_max_c : valid measuring range, C (contract: -50..400).
    unfitted_channels : channel ids not fitted in this run (never alarmed, never counted); auxiliary
        channels only: a control channel feeds the observer and the controller, so every safety check
        must see it (:func:`check_settings_for_mold` refuses one).
    min_healthy_control : control continues while at least this many control sensors are healthy
        (at most the mold's number of control sensors).
    frozen_window_s : a reading bit-identical for this long while its heaters work is stuck, s
        (plant time; the window used is :attr:`frozen_span_s`, at least ``frozen_min_ticks`` ticks).
    frozen_min_ticks : the frozen window spans at least this many supervision ticks (61 readings
        at 60): a live 0.1 C-quantised channel with 0.1 C noise repeats 6 readings by chance.
    stuck_max_change_c : a reading changing less than this over the runaway window while its
        heaters work and the other control sensors rise as expected is stuck, C.
    stuck_min_duty : the heaters near a sensor "work" when their mean duty is at least this.
    neighbour_radius_mm : heaters within this distance of a sensor tip are "near" it, mm.
    jump_limit_c : a reading moving more than this (plus the mold's fastest plausible rate over
        the elapsed time) from the last accepted value is an implausible jump, C.
    heartbeat_timeout_s : the station's heartbeat not advancing for this long is stale data, s.
    pwm_cycle_s : the station's PWM cycle, s (contract: 2 s); currents are means over one cycle.
    current_lag_pwm_cycles : the currents may lag the commanded duties by this many PWM cycles
        (the station reports the last completed cycle: a change shows fully within two).
    current_lag_wall_s : and by this much wall time besides (the write's round trip, the station's
        scan, a busy simulator), s of wall time; ``time_scale`` turns it into plant time.
    time_scale : plant seconds per wall second of the run supervised (1 on a real mold; a bench's
        time scale, as ``service.time_scale``).
    supply_voltage_v : heater supply voltage, V (contract: 230 V).
    open_min_duty : open-circuit check applies while the duty is above this (contract: 20 %).
    current_near_zero_fraction : a current below this fraction of the rated current is "near 0".
    loop_break_min_power_fraction : loop-break check applies while the commanded power over the
        window is at least this fraction of the installed power.
    loop_break_rise_fraction : loop break when the median control-sensor rise is below this
        fraction of the rise the commanded energy should give.
    runaway_window_s : loop-break / runaway window, s (None: derived from the mold's dynamics).
    runaway_margin : runaway when the median rise exceeds this multiple of the loss-free rise
        the commanded energy can give, plus ``runaway_band_c``.
    runaway_band_c : allowance for redistribution and noise, C (None: derived from the dynamics).
    rise_average_s : rises are measured between means over this long at each end of the window, s.
    detect_factor : the derived window makes the expected rise this many times the transient offset.
    deviation_band_hold_c, deviation_band_ramp_c : deviation of any control sensor from the
        reference above which the deviation timer runs, in a hold and in a ramp, C.
    deviation_warning_s, deviation_alarm_s : time above the band before a warning, an alarm, s.
    spread_band_c : spread (max - min) of the healthy control sensors above which the timer runs, C.
    spread_warning_s, spread_alarm_s : time above the spread band before a warning, an alarm, s.
    contactor_settle_s : contactor feedback may differ from the enable for this long, s.
    watchdog_rearm_max_failures : the station's watchdog timeout (HR 30) read back other than the driver
        armed it is re-armed on that read; this many re-arms in a row that do not read back trip
        ``watchdog_not_armed`` (heaters off: the station's last line of defence is gone). Each one that
        does not stick raises ``watchdog_rearm_failed`` at once.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    tick_s: float = Field(default=1.0, ge=0.1, le=60.0)
    overtemp_limit_c: float = Field(default=220.0, ge=50.0, le=400.0)
    overtemp_reset_margin_c: float = Field(default=10.0, ge=0.0, le=100.0)
    recipe_margin_c: float = Field(default=10.0, ge=0.0, le=100.0)
    sensor_min_c: float = Field(default=-50.0, ge=-50.0, le=100.0)
    sensor_max_c: float = Field(default=400.0, ge=100.0, le=400.0)
    unfitted_channels: tuple[str, ...] = ()
    min_healthy_control: int = Field(default=4, ge=1, le=64)
    frozen_window_s: float = Field(default=60.0, ge=10.0, le=3600.0)
    frozen_min_ticks: int = Field(default=60, ge=2, le=3600)
    stuck_max_change_c: float = Field(default=0.3, ge=0.05, le=10.0)
    stuck_min_duty: float = Field(default=0.2, ge=0.01, le=1.0)
    neighbour_radius_mm: float = Field(default=120.0, ge=10.0, le=2000.0)
    jump_limit_c: float = Field(default=3.0, ge=0.5, le=100.0)
    heartbeat_timeout_s: float = Field(default=3.0, ge=1.0, le=60.0)
    pwm_cycle_s: float = Field(default=2.0, ge=0.1, le=60.0)
    current_lag_pwm_cycles: int = Field(default=2, ge=1, le=20)
    current_lag_wall_s: float = Field(default=0.5, ge=0.0, le=10.0)
    time_scale: float = Field(default=1.0, gt=0.0, le=10000.0)
    supply_voltage_v: float = Field(default=230.0, ge=12.0, le=690.0)
    open_min_duty: float = Field(default=0.2, ge=0.05, le=1.0)
    current_near_zero_fraction: float = Field(default=0.1, ge=0.01, le=0.5)
    loop_break_min_power_fraction: float = Field(default=0.5, ge=0.1, le=1.0)
    loop_break_rise_fraction: float = Field(default=0.3, ge=0.05, le=0.9)
    runaway_window_s: float | None = Field(default=None, ge=60.0, le=7200.0)
    runaway_margin: float = Field(default=2.0, ge=1.0, le=10.0)
    runaway_band_c: float | None = Field(default=None, ge=0.2, le=20.0)
    rise_average_s: float = Field(default=10.0, ge=1.0, le=120.0)
    detect_factor: float = Field(default=4.0, ge=1.0, le=20.0)
    deviation_band_hold_c: float = Field(default=3.0, ge=0.5, le=50.0)
    deviation_band_ramp_c: float = Field(default=10.0, ge=0.5, le=100.0)
    deviation_warning_s: float = Field(default=300.0, ge=0.0, le=7200.0)
    deviation_alarm_s: float = Field(default=900.0, ge=0.0, le=14400.0)
    spread_band_c: float = Field(default=6.0, ge=0.5, le=50.0)
    spread_warning_s: float = Field(default=300.0, ge=0.0, le=7200.0)
    spread_alarm_s: float = Field(default=900.0, ge=0.0, le=14400.0)
    contactor_settle_s: float = Field(default=2.0, ge=0.1, le=30.0)
    watchdog_rearm_max_failures: int = Field(default=3, ge=1, le=100)

    @model_validator(mode="after")
    def _check(self) -> SafetySettings:
        if not self.sensor_min_c < self.sensor_max_c:
            raise ValueError(f"sensor_min_c {self.sensor_min_c} must be below sensor_max_c {self.sensor_max_c}")
        if not self.overtemp_limit_c < self.sensor_max_c:
            raise ValueError(
                f"overtemp_limit_c {self.overtemp_limit_c} must be below sensor_max_c {self.sensor_max_c}"
            )
        if self.deviation_alarm_s < self.deviation_warning_s:
            raise ValueError("deviation_alarm_s must not be shorter than deviation_warning_s")
        if self.spread_alarm_s < self.spread_warning_s:
            raise ValueError("spread_alarm_s must not be shorter than spread_warning_s")
        if self.deviation_band_ramp_c < self.deviation_band_hold_c:
            raise ValueError("deviation_band_ramp_c must not be narrower than deviation_band_hold_c")
        if self.frozen_window_s < 2 * self.tick_s:
            raise ValueError("frozen_window_s must span at least two supervision ticks")
        if self.heartbeat_timeout_s < self.tick_s:
            raise ValueError("heartbeat_timeout_s must be at least one supervision tick")
        if self.current_near_zero_fraction >= self.open_min_duty:
            raise ValueError("current_near_zero_fraction must be below open_min_duty "
                             "(a working heater at the minimum duty must not look open)")
        if len(set(self.unfitted_channels)) != len(self.unfitted_channels):
            raise ValueError("unfitted_channels has duplicates")
        return self

    @property
    def frozen_span_s(self) -> float:
        """The frozen-sensor window, plant s: ``frozen_window_s`` or ``frozen_min_ticks`` ticks, the longer.

        A truly frozen reading is reported this long (plus at most one tick) after it froze, while
        its heaters work; the false-alarm argument for the tick count is in ``docs/safety.md``.
        """
        return max(self.frozen_window_s, self.frozen_min_ticks * self.tick_s)

    @property
    def current_window_s(self) -> float:
        """How far back the heater-current checks look at the commanded duties, plant s.

        ``current_lag_pwm_cycles`` PWM cycles (plant time) plus ``current_lag_wall_s`` of wall time
        at ``time_scale``: at S = 100 a 20 ms write latency is already one 2 s PWM cycle.
        """
        return self.current_lag_pwm_cycles * self.pwm_cycle_s + self.current_lag_wall_s * self.time_scale


def load_safety_settings(data: dict[str, Any] | None = None) -> SafetySettings:
    """Validate a mapping (e.g. the ``[safety]`` table of a config file) into settings.

    Raises
    ------
    SafetySettingsError
        Naming every field that is out of range, unknown or inconsistent.
    """
    try:
        return SafetySettings.model_validate(data or {})
    except ValidationError as err:
        raise SafetySettingsError(format_validation_error(err, "invalid safety settings:", prefix="safety.")) from None


def check_settings_for_mold(settings: SafetySettings, mold: Mold) -> None:
    """Refuse settings that do not fit the mold: checks that need the mold definition.

    - ``unfitted_channels``: every id is a channel of the mold, and none is a control channel (a
      control channel feeds the observer and the controller: an unfitted one would skip every
      over-temperature and plausibility check while its readings still drive the heaters);
    - ``min_healthy_control``: at most the mold's number of control sensors;
    - ``overtemp_limit_c``: at or below the mold's ``limits.max_temperature_c``.

    Raises
    ------
    SafetySettingsError
        One line per problem, each naming the key (``safety.unfitted_channels``), the channel(s)
        and the numbers involved.
    """
    ids = list(mold.sensor_ids)
    control = [ids[i] for i in mold.control_indices]
    problems = []
    unknown = [c for c in settings.unfitted_channels if c not in ids]
    if unknown:
        problems.append(f"safety.unfitted_channels: unknown channel(s) {', '.join(unknown)}; "
                        f"mold {mold.name} has {', '.join(ids)}")
    fed = [c for c in settings.unfitted_channels if c in control]
    if fed:
        aux = [ids[i] for i in mold.auxiliary_indices]
        what = "is a control channel" if len(fed) == 1 else "are control channels"
        problems.append(
            f"safety.unfitted_channels: {', '.join(fed)} {what} of mold {mold.name} (control: {', '.join(control)}): "
            "a control channel feeds the observer and the controller, so it cannot be unfitted; only auxiliary "
            f"channels can ({', '.join(aux) or 'none'})")
    if settings.min_healthy_control > len(control):
        problems.append(f"safety.min_healthy_control: {settings.min_healthy_control} exceeds the {len(control)} "
                        f"control sensors of mold {mold.name} ({', '.join(control)})")
    if settings.overtemp_limit_c > mold.limits.max_temperature_c:
        problems.append(f"safety.overtemp_limit_c: {settings.overtemp_limit_c:g} C is above the maximum temperature "
                        f"of mold {mold.name} (limits.max_temperature_c = {mold.limits.max_temperature_c:g} C)")
    if problems:
        raise SafetySettingsError("\n".join(problems))
