"""Prometheus metrics of the daemon, in their own registry, served on 127.0.0.1 by default.

Names follow the Prometheus conventions (base units in the name: ``_celsius``,
``_seconds``, ``_ratio`` 0..1, ``_watts``; counters end in ``_total``;
timestamps ``_timestamp_seconds``); ``promtool check metrics`` accepts them.
"""
from __future__ import annotations

import math
import threading
from collections.abc import Collection, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from prometheus_client import CollectorRegistry, Counter, Enum, Gauge, Histogram, Info, generate_latest
from prometheus_client.exposition import start_http_server

from rtmd import __version__
from rtmd.estimation.field import METRIC_COLD_X_MM, METRIC_COLD_Y_MM, METRIC_RANGE, METRIC_SPREAD
from rtmd.safety.alarms import Severity

__all__ = ["DaemonMetrics", "CONTROL_STATES", "SOLVE_BUCKETS_S", "CYCLE_BUCKETS_S", "SCHEDULED_JOBS",
           "SATURATED_DUTY", "saturated_fraction", "ALARM_SEVERITY_NAMES", "TRIP_SEVERITY"]

#: The states the daemon reports in ``rtmd_control_state``.
CONTROL_STATES = ("starting", "waiting_for_station", "idle", "auto", "manual", "paused", "fault", "stopping")
#: The daemon's periodic jobs (``rtmd_schedule_missed_deadlines_total{job}``).
SCHEDULED_JOBS = ("control_cycle", "supervision")
#: Histogram buckets of the solve time, s (OSQP solves take 0.1..50 ms).
SOLVE_BUCKETS_S = (1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5, 1.0)
#: Histogram buckets of the whole control cycle's wall time, s (Modbus round trips included).
CYCLE_BUCKETS_S = (1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)
#: A duty at or above this is full duty (the heater is saturated), 0..1; the same threshold as the
#: fault matrix's saturation measurement (``rtmd.reliability.cases.SATURATED_DUTY``).
SATURATED_DUTY = 0.99
#: The values of the ``severity`` label of ``rtmd_alarm_active``: the safety layer's severities, lower case.
ALARM_SEVERITY_NAMES = tuple(str(s) for s in Severity)
#: The severity whose alarms switch every heater off and latch (exported in ``rtmd_trip_active`` too).
TRIP_SEVERITY = str(Severity.TRIP)


def saturated_fraction(duties: NDArray[np.float64] | Sequence[float]) -> float:
    """Fraction (0..1) of the heaters at full duty (>= :data:`SATURATED_DUTY`); 0 for no heaters.

    All heaters at full duty means the controller asks for all the power there is: the mold cannot
    follow a faster reference, and a deviation alarm follows if it lasts.
    """
    u = np.asarray(duties, dtype=float)
    return float(np.mean(u >= SATURATED_DUTY)) if u.size else 0.0


class DaemonMetrics:
    """The daemon's metrics on a private :class:`CollectorRegistry`.

    Parameters
    ----------
    sensor_ids, sensor_roles : thermocouple channel ids and their role (``control``/``auxiliary``).
    heater_ids : heater ids (U1..U20).
    virtual_ids : channels the observer estimates as virtual nodes (T7..T14).
    alarm_severities : alarm code -> its severity (``warning``, ``alarm`` or ``trip``): every code is
        exported at 0 from the start in ``rtmd_alarm_active{code,severity}``, the trips also in
        ``rtmd_trip_active{code}`` (1 only while the heaters are off for that code).
    bus_error_kinds : every kind of ``rtmd_bus_errors_total{kind}``, exported at 0 from the start.
    control_period_s, supervision_period_s : Ts and the supervision period, plant s (NaN: not given).
    time_scale : plant seconds per wall second (1 in production; :meth:`set_time_scale`).

    Notes
    -----
    Every labelled series a dashboard or an alert rule looks at exists from the first scrape (at
    0, or NaN for a reading not taken yet), so ``rate()``/``increase()`` see the first event and a
    rule never has to tell an absent series from a clear one.
    """

    def __init__(self, *, sensor_ids: Sequence[str], sensor_roles: Sequence[str], heater_ids: Sequence[str],
                 virtual_ids: Sequence[str] = (), alarm_severities: Mapping[str, str] | None = None,
                 bus_error_kinds: Sequence[str] = (), control_period_s: float = math.nan,
                 supervision_period_s: float = math.nan, time_scale: float = 1.0) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.sensor_ids, self.sensor_roles = list(sensor_ids), list(sensor_roles)
        self.heater_ids, self.virtual_ids = list(heater_ids), list(virtual_ids)
        self.temperature = Gauge("rtmd_temperature_celsius", "Thermocouple reading (NaN when not OK)",
                                 ["channel", "role"], registry=r)
        self.reference = Gauge("rtmd_reference_celsius", "Recipe reference temperature now", registry=r)
        self.virtual_node = Gauge("rtmd_virtual_node_celsius", "Observer estimate at a virtual node",
                                  ["channel"], registry=r)
        self.duty = Gauge("rtmd_heater_duty_ratio", "Heater duty written (0..1)", ["heater"], registry=r)
        self.heater_power_ratio = Gauge("rtmd_heater_power_ratio",
                                        "Heater's real power over its rating, estimated from its load current "
                                        "(1 until sampled; rtmd.estimation.heater_power)", ["heater"], registry=r)
        self.power = Gauge("rtmd_heater_power_watts", "Total heater power commanded (duty x rated)", registry=r)
        self.saturated = Gauge("rtmd_heaters_saturated_ratio",
                               f"Fraction of the heaters at full duty (>= {SATURATED_DUTY:g}) in the duties "
                               "written last",
                               registry=r)
        self.solve = Histogram("rtmd_solve_duration_seconds", "Controller solve wall time",
                               buckets=SOLVE_BUCKETS_S, registry=r)
        self.cycle = Histogram("rtmd_cycle_duration_seconds", "Control cycle wall time (read to record)",
                               buckets=CYCLE_BUCKETS_S, registry=r)
        self.cycles = Counter("rtmd_cycles", "Control cycles completed", registry=r)
        self.cycle_failures = Counter("rtmd_cycle_failures", "Control cycles that ended in heaters off",
                                      registry=r)
        self.fallbacks = Counter("rtmd_solver_fallbacks", "Cycles where the solver failed and a fallback was used",
                                 registry=r)
        self.bus_errors = Counter("rtmd_bus_errors", "Station I/O errors by kind", ["kind"], registry=r)
        self.missed_deadlines = Counter("rtmd_schedule_missed_deadlines",
                                        "Deadlines of a periodic job that did not run (coalesced or too late)",
                                        ["job"], registry=r)
        self.watchdog_rearm_failures = Counter(
            "rtmd_watchdog_rearm_failures", "Station watchdog re-arms whose timeout did not read back (HR 30)",
            registry=r)
        self.outputs_off_confirmed = Gauge(
            "rtmd_outputs_off_confirmed",
            "While a trip is latched: 1 when the station read every output back off at the last tick, else 0",
            registry=r)
        self.alarm_severities = dict(alarm_severities or {})
        unknown = {c: v for c, v in self.alarm_severities.items() if v not in ALARM_SEVERITY_NAMES}
        if unknown:
            raise ValueError(f"alarm severities must be one of {list(ALARM_SEVERITY_NAMES)}, got {unknown}")
        self.trip_active = Gauge("rtmd_trip_active",
                                 "Trip latched (1): every heater is off until an operator reset; clear (0)",
                                 ["code"], registry=r)
        self.alarm_active = Gauge("rtmd_alarm_active",
                                  "Alarm of this code active (1) or clear (0), labelled with its severity "
                                  "(warning and alarm: control goes on; trip: heaters off)",
                                  ["code", "severity"], registry=r)
        self.alarms = Gauge("rtmd_alarms_active", "Number of active alarms", registry=r)
        self.masked = Gauge("rtmd_sensor_masked", "Channel masked from the observer (1)", ["channel"], registry=r)
        self.last_success = Gauge("rtmd_last_successful_cycle_timestamp_seconds",
                                  "UNIX time of the last successful control cycle", registry=r)
        self.state = Enum("rtmd_control_state", "State of the control loop", states=list(CONTROL_STATES),
                          registry=r)
        self.waiting_for_station = Gauge("rtmd_waiting_for_station",
                                         "1 while the daemon waits at start for the station to answer "
                                         "(heaters off, nothing written), else 0", registry=r)
        self.control_period = Gauge("rtmd_control_period_seconds", "Control period Ts, plant s", registry=r)
        self.supervision_period = Gauge("rtmd_supervision_period_seconds", "Supervision period, plant s",
                                        registry=r)
        self.time_scale = Gauge("rtmd_time_scale", "Plant seconds per wall second (1 in production)", registry=r)
        self.surface_spread = Gauge(METRIC_SPREAD, "Estimated cavity surface: area-weighted RMS spread around "
                                    "its mean, C (NaN without a field map)", registry=r)
        self.surface_range = Gauge(METRIC_RANGE, "Estimated cavity surface: max - min, C (NaN without a field map)",
                                   registry=r)
        self.surface_cold_x = Gauge(METRIC_COLD_X_MM, "Estimated cavity surface: x of its coldest node, mm",
                                    registry=r)
        self.surface_cold_y = Gauge(METRIC_COLD_Y_MM, "Estimated cavity surface: y of its coldest node, mm",
                                    registry=r)
        for g in (self.surface_spread, self.surface_range, self.surface_cold_x, self.surface_cold_y):
            g.set(float("nan"))
        self.ambient = Gauge("rtmd_ambient_celsius", "Ambient the observer's operating point is relative to, C",
                             registry=r)
        self.sensor_bias = Gauge("rtmd_sensor_bias_celsius",
                                 "Observer's estimate of a thermocouple's calibration offset (reading - true), C",
                                 ["sensor"], registry=r)
        self.observer_nis = Gauge("rtmd_observer_nis",
                                  "Normalized innovation squared of the last observer update (chi-square, dof = "
                                  "readings used)", registry=r)
        self.observer_nis_ratio = Gauge("rtmd_observer_nis_window_ratio",
                                        "Windowed NIS sum over its chi-square threshold (> 1: model mismatch)",
                                        registry=r)
        self.observer_whiteness = Gauge("rtmd_observer_residual_whiteness_ratio",
                                        "Windowed Ljung-Box statistic of the innovations over its chi-square "
                                        "threshold (> 1: correlated residuals, model mismatch)", registry=r)
        self.build = Info("rtmd_build", "Build information", registry=r)
        self.build.info({"version": __version__})
        # the labelled children the per-tick and per-cycle updates set, looked up once
        self._temperature = [self.temperature.labels(channel=ch, role=role)
                             for ch, role in zip(self.sensor_ids, self.sensor_roles, strict=True)]
        self._masked = [self.masked.labels(channel=ch) for ch in self.sensor_ids]
        self._duty = [self.duty.labels(heater=h) for h in self.heater_ids]
        self._power_ratio = [self.heater_power_ratio.labels(heater=h) for h in self.heater_ids]
        for g in self._power_ratio:
            g.set(1.0)
        self._virtual = [(self.sensor_ids.index(ch), self.virtual_node.labels(channel=ch)) for ch in self.virtual_ids]
        for g in self._temperature:
            g.set(float("nan"))
        for g in self._masked + self._duty:
            g.set(0)
        for _, g in self._virtual:
            g.set(float("nan"))
        for job in SCHEDULED_JOBS:
            self.missed_deadlines.labels(job=job)
        for kind in bus_error_kinds:
            self.bus_errors.labels(kind=kind)
        self.set_alarms(())
        for g in (self.ambient, self.observer_nis, self.observer_nis_ratio, self.observer_whiteness):
            g.set(float("nan"))
        self.control_period.set(float(control_period_s))
        self.supervision_period.set(float(supervision_period_s))
        self.set_time_scale(time_scale)
        self.alarms.set(0)
        self.saturated.set(0)
        self.waiting_for_station.set(0)
        self.state.state("starting")
        self._server: object | None = None
        self._thread: threading.Thread | None = None

    # ---- updates ---------------------------------------------------------
    def set_time_scale(self, time_scale: float) -> None:
        """Plant seconds per wall second the daemon runs at."""
        self.time_scale.set(float(time_scale))

    def set_readings(self, readings_c: NDArray[np.float64], masked: NDArray[np.bool_]) -> None:
        """Readings (C, NaN when not OK) and the masked channels."""
        for g, v in zip(self._temperature, np.asarray(readings_c, dtype=float).tolist(), strict=False):
            g.set(v)
        for g, m in zip(self._masked, np.asarray(masked, dtype=bool).tolist(), strict=False):
            g.set(1 if m else 0)

    def set_estimates(self, estimates_c: NDArray[np.float64] | None) -> None:
        """Observer estimates at every output (C), of which the virtual nodes are exported."""
        if estimates_c is None:
            return
        for i, g in self._virtual:
            g.set(float(estimates_c[i]))

    def set_observer(self, ambient_c: float, bias_c: dict[str, float], nis: float, nis_ratio: float,
                     whiteness_ratio: float) -> None:
        """Ambient (C), the offsets per sensor (C) and the model-health figures (NaN: not yet)."""
        self.ambient.set(float(ambient_c))
        for ch, b in bias_c.items():
            self.sensor_bias.labels(sensor=ch).set(float(b))
        self.observer_nis.set(float(nis))
        self.observer_nis_ratio.set(float(nis_ratio))
        self.observer_whiteness.set(float(whiteness_ratio))

    def set_surface(self, values: dict[str, float] | None) -> None:
        """The estimated cavity surface's gauges (:func:`rtmd.estimation.field.field_metrics`); None: NaN."""
        gauges = {METRIC_SPREAD: self.surface_spread, METRIC_RANGE: self.surface_range,
                  METRIC_COLD_X_MM: self.surface_cold_x, METRIC_COLD_Y_MM: self.surface_cold_y}
        for name, g in gauges.items():
            g.set(float("nan") if values is None else float(values[name]))

    def set_duties(self, duties: NDArray[np.float64], rated_w: NDArray[np.float64]) -> None:
        """Duties written (0..1), the total power they command (W) and the fraction at full duty."""
        for g, d in zip(self._duty, np.asarray(duties, dtype=float).tolist(), strict=False):
            g.set(d)
        self.power.set(float(np.dot(duties, rated_w)))
        self.saturated.set(saturated_fraction(duties))

    def set_heater_power(self, ratios: NDArray[np.float64]) -> None:
        """Each heater's estimated real / rated power (1: the rating)."""
        for g, v in zip(self._power_ratio, np.asarray(ratios, dtype=float).tolist(), strict=False):
            g.set(v)

    def set_alarms(self, active: Collection[str]) -> None:
        """The codes of every active alarm (both alarm sources); every known code not in it is clear.

        ``rtmd_alarm_active{code,severity}`` is 1 for each active code, ``rtmd_trip_active{code}`` only
        for the active trips. This runs inside the fault path, so it never raises: a code without a
        known severity (none today, the daemon's table covers both sources) is exported as a trip,
        the side that pages someone, and kept from then on.
        """
        for code in set(active) - set(self.alarm_severities):
            self.alarm_severities[code] = TRIP_SEVERITY
        for code, severity in self.alarm_severities.items():
            on = 1 if code in active else 0
            self.alarm_active.labels(code=code, severity=severity).set(on)
            if severity == TRIP_SEVERITY:
                self.trip_active.labels(code=code).set(on)

    # ---- exposition -------------------------------------------------------
    def exposition(self) -> bytes:
        """The text exposition of the registry (what a scrape returns)."""
        return generate_latest(self.registry)

    def serve(self, address: str, port: int) -> int:
        """Start the HTTP exporter on ``address:port`` (0: a free port); return the bound port."""
        server, thread = start_http_server(port, addr=address, registry=self.registry)
        self._server, self._thread = server, thread
        return int(server.server_address[1])

    def stop(self) -> None:
        """Stop the HTTP exporter if it runs."""
        if self._server is not None:
            self._server.shutdown()  # type: ignore[attr-defined]
            self._server.server_close()  # type: ignore[attr-defined]
            self._server = None
