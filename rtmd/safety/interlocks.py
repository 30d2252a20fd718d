"""The safety supervisor: every interlock, evaluated every supervision tick, pure.

:class:`Supervisor` is built once from the settings and the mold, then
:meth:`Supervisor.evaluate` is called every supervision tick (e.g. 1 s of plant
time) with a :class:`SupervisionInput` and returns a :class:`SafetyVerdict`.
It keeps only the history it needs (ring buffers sized from the windows), never
touches time, sockets or files, and does not depend on the controller: it
judges the inputs the station reports against what the daemon says it
commanded.

Interlocks (``docs/safety.md`` has the table, defaults and reasoning):

- over-temperature on any reading or virtual-node estimate (trip);
- sensors: open, short, out of range, stale (status or range), frozen or
  stuck while the heaters near them work, implausible jump (alarm, masked);
  fewer than ``min_healthy_control`` healthy control sensors: safe stop (trip);
- heaters: open circuit from the load current (alarm, excluded), current with
  duty 0 or the enable off (trip);
- loop break and thermal runaway over a window derived from the mold's
  dynamics (:mod:`rtmd.safety.runaway`) (trip);
- process: deviation from the reference and spread of the control sensors
  (warning, then alarm);
- plant inputs: e-stop, contactor feedback mismatch, station watchdog tripped,
  heartbeat stopped, bus loss (trip).

Trips latch until :meth:`Supervisor.reset`, which is refused while a trip's
cause is still present.

Units: temperatures C, times s (plant seconds), duties 0..1, currents A, power W.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rtmd.core.snapshot import ChannelStatus, InputSnapshot
from rtmd.mold import Mold
from rtmd.safety.alarms import ALARM_SPECS, Alarm, AlarmBook, AlarmCode, AlarmEvent, AlarmKey, Severity
from rtmd.safety.runaway import (
    RunawayWindow,
    StepResponse,
    ThermalDynamics,
    derive_runaway_window,
    mold_thermal_dynamics,
    step_response_lumped,
)
from rtmd.safety.settings import SafetySettings, check_settings_for_mold

__all__ = ["SupervisionInput", "SafetyVerdict", "ResetResult", "Supervisor", "neighbour_heaters"]

MM = 1e-3
#: Heartbeat counter modulus (contract: wraps at 65535).
HEARTBEAT_MODULUS = 65536
#: Two snapshots further apart than this many ticks leave a gap in the observation (reads that
#: failed or took long, ticks that did not run): the station-staleness check credits such a gap as
#: one tick only, since the daemon saw no answer with a frozen heartbeat over it.
OBSERVATION_GAP_TICKS = 1.5
#: Extra slots in the history ring buffers beyond the longest window.
HISTORY_MARGIN_TICKS = 8
#: Numerical tolerance on duties (a duty below this is "zero").
ZERO_DUTY = 1e-9

_STATUS_CODE = {
    ChannelStatus.OPEN: AlarmCode.SENSOR_OPEN,
    ChannelStatus.SHORT: AlarmCode.SENSOR_SHORT,
    ChannelStatus.OUT_OF_RANGE: AlarmCode.SENSOR_OUT_OF_RANGE,
    ChannelStatus.STALE: AlarmCode.SENSOR_STALE,
}
#: Alarm codes that mark a sensor channel failed (masked).
SENSOR_FAULT_CODES = (AlarmCode.SENSOR_OPEN, AlarmCode.SENSOR_SHORT, AlarmCode.SENSOR_OUT_OF_RANGE,
                      AlarmCode.SENSOR_STALE, AlarmCode.SENSOR_STUCK, AlarmCode.SENSOR_JUMP)
_SNAPSHOT_CODES = (
    AlarmCode.OVERTEMP, AlarmCode.OVERTEMP_ESTIMATE, *SENSOR_FAULT_CODES, AlarmCode.SENSORS_INSUFFICIENT,
    AlarmCode.HEATER_OPEN, AlarmCode.HEATER_STUCK_ON, AlarmCode.LOOP_BREAK, AlarmCode.RUNAWAY,
    AlarmCode.DEVIATION_WARNING, AlarmCode.DEVIATION_ALARM, AlarmCode.SPREAD_WARNING, AlarmCode.SPREAD_ALARM,
    AlarmCode.ESTOP, AlarmCode.CONTACTOR_MISMATCH, AlarmCode.WATCHDOG_TRIPPED, AlarmCode.STATION_STALE,
    AlarmCode.WATCHDOG_REARM_FAILED, AlarmCode.WATCHDOG_NOT_ARMED,
)


@dataclass(frozen=True)
class SupervisionInput:
    """What the supervisor sees at one tick.

    Attributes
    ----------
    t_s : plant (station) time, s; strictly increasing from tick to tick.
    snapshot : the station's inputs, or None when the bus read failed (bus loss).
    duties : (n_heaters,) duties 0..1 the daemon believes were in force over the interval
        ending at ``t_s`` (what it last wrote).
    enabled : master heater enable the daemon believes was in force over that interval.
    estimates_c : optional virtual-node temperature estimates from the observer, C: one per
        auxiliary channel, or one per channel (all outputs), or any length; NaN = none.
    reference_c : current process reference, C (None: no process running).
    in_ramp : whether the reference is ramping (True) or holding (False).
    station_stale : with no snapshot, the driver's reason for refusing the read as stale (a
        heartbeat that stopped changing over its freshness limit): judged ``station_stale`` at once,
        not as a bus loss after ``station.bus_loss_timeout_s`` (None: the read failed otherwise).
    """

    t_s: float
    snapshot: InputSnapshot | None
    duties: NDArray[np.float64]
    enabled: bool
    estimates_c: NDArray[np.float64] | None = None
    reference_c: float | None = None
    in_ramp: bool = False
    station_stale: str | None = None


@dataclass(frozen=True)
class SafetyVerdict:
    """What the daemon must do after one tick.

    Attributes
    ----------
    t_s : plant time of the tick, s.
    heaters_off : a trip is active: drop the master enable and write zero duties.
    safe_stop : too few healthy control sensors to control (implies ``heaters_off``).
    masked_sensors : failed control channels (0-based channel indices) to mask from the observer.
    failed_sensors : every failed channel, control or auxiliary (0-based).
    excluded_heaters : heaters (0-based) whose Umax must be 0 (open circuit).
    healthy_control : number of healthy control sensors.
    alarms : every active alarm, most severe first.
    events : alarms raised or cleared at this tick.
    """

    t_s: float
    heaters_off: bool
    safe_stop: bool
    masked_sensors: tuple[int, ...]
    failed_sensors: tuple[int, ...]
    excluded_heaters: tuple[int, ...]
    healthy_control: int
    alarms: tuple[Alarm, ...]
    events: tuple[AlarmEvent, ...]
    n_heaters: int = 20

    @property
    def umax(self) -> NDArray[np.float64]:
        """(n_heaters,) upper duty bound per heater: 0 if off or excluded, else 1."""
        u = np.zeros(self.n_heaters) if self.heaters_off else np.ones(self.n_heaters)
        u[list(self.excluded_heaters)] = 0.0
        return u

    @property
    def trips(self) -> tuple[Alarm, ...]:
        """The active trips."""
        return tuple(a for a in self.alarms if a.severity is Severity.TRIP)

    def has(self, code: AlarmCode, source: str | None = None) -> bool:
        """Whether an alarm with this code (and source) is active."""
        return any(a.code is code and (source is None or a.source == source) for a in self.alarms)


@dataclass(frozen=True)
class ResetResult:
    """Outcome of an operator reset: accepted, or refused with one reason per blocking trip."""

    accepted: bool
    reasons: tuple[str, ...]
    events: tuple[AlarmEvent, ...] = ()


def neighbour_heaters(mold: Mold, radius_mm: float) -> NDArray[np.bool_]:
    """(n_channels, n_heaters) True where a heater lies within ``radius_mm`` of a sensor tip.

    Cartridges: distance from the tip to the bore segment, only in the sensor's
    own block (the cavity gap insulates the other); belts (both blocks):
    distance to their face. A sensor with no heater within the radius gets its
    nearest one.
    """
    cav, depth, st = mold.cavity, mold.thermocouples.depth_mm, mold.steel
    chans = mold.thermocouples.channels
    d = np.empty((len(chans), len(mold.heaters)))
    for i, tc in enumerate(chans):
        z = cav.z_mm[1] + depth if tc.face == "upper" else cav.z_mm[0] - depth
        for j, h in enumerate(mold.heaters):
            if h.kind == "cartridge":
                assert h.x_mm is not None and h.z_mm is not None and h.y_mm is not None
                dy = max(h.y_mm[0] - tc.y_mm, 0.0, tc.y_mm - h.y_mm[1])
                same_block = (h.z_mm > 0) == (z > 0)
                d[i, j] = (math.sqrt((tc.x_mm - h.x_mm) ** 2 + dy ** 2 + (z - h.z_mm) ** 2)
                           if same_block else math.inf)
            else:
                d[i, j] = {"x-": tc.x_mm - st.x_mm[0], "x+": st.x_mm[1] - tc.x_mm,
                           "y-": tc.y_mm - st.y_mm[0], "y+": st.y_mm[1] - tc.y_mm}[h.face or "x-"]
    near = d <= radius_mm
    near[np.arange(len(chans)), np.argmin(d, axis=1)] = True
    return near


def _finite_mean(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Column means over the finite entries (NaN where a column has none)."""
    ok = np.isfinite(a)
    n = ok.sum(axis=0)
    total = np.where(ok, a, 0.0).sum(axis=0)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def _median(a: NDArray[np.float64]) -> float:
    """The median of a non-empty 1-D array without NaN, as ``np.median`` gives it (the middle value,
    or the mean of the two middle values), without its general-case overhead (it dominated the
    safety evaluation's cost on the few values of a tick)."""
    v = np.sort(a)
    m = v.size // 2
    return float(v[m]) if v.size % 2 else float((v[m - 1] + v[m]) / 2)


class _Ring:
    """Fixed-capacity history of per-tick rows, oldest first on read.

    Each row is stored twice, at slot ``i`` and ``i + capacity`` of arrays twice the capacity, so
    the rows oldest first are always one contiguous slice: a read is a read-only view, not a
    gather (a copy of every column over the longest window at every tick). The first half is the
    ring itself, which is what the checkpoint holds.
    """

    def __init__(self, capacity: int, widths: dict[str, int]) -> None:
        self.capacity = capacity
        self.t = np.full(2 * capacity, np.nan)
        self.cols = {k: np.full((2 * capacity, w), np.nan) for k, w in widths.items()}
        self.n = 0
        self.head = 0

    def push(self, t: float, **rows: ArrayLike) -> None:
        i, j = self.head, self.head + self.capacity
        self.t[i] = self.t[j] = t
        for k, v in rows.items():
            col = self.cols[k]
            col[i] = v
            col[j] = col[i]
        self.head = (i + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)

    def get_state(self) -> dict[str, Any]:
        cap = self.capacity
        return {"t": self.t[:cap].copy(), "cols": {k: v[:cap].copy() for k, v in self.cols.items()},
                "n": self.n, "head": self.head}

    def set_state(self, s: dict[str, Any]) -> None:
        cap = self.capacity
        if s["t"].shape != (cap,) or set(s["cols"]) != set(self.cols) or any(
                np.shape(v) != (cap, self.cols[k].shape[1]) for k, v in s["cols"].items()):
            raise ValueError("supervisor history in the checkpoint has another size or layout")
        t = np.asarray(s["t"], dtype=float)
        self.t = np.concatenate([t, t])
        self.cols = {k: np.concatenate([np.asarray(v, dtype=float)] * 2) for k, v in s["cols"].items()}
        self.n, self.head = int(s["n"]), int(s["head"])

    def ordered(self) -> _View:
        """All rows, oldest first (columns as read-only views)."""
        hi = self.head + self.capacity   # the slot after the newest row, in the second copy
        lo = hi - self.n
        return _View(_read_only(self.t[lo:hi]), lo, hi, self.cols)


def _read_only(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` (a view into a history) made read-only: a check cannot change the history it reads."""
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class _View:
    """Rows ``lo:hi`` of a history's columns, oldest first, and their times."""

    t: NDArray[np.float64]
    lo: int
    hi: int
    cols: dict[str, NDArray[np.float64]]

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return _read_only(self.cols[name][self.lo:self.hi])


def _since(view: _View, t0: float) -> tuple[NDArray[np.float64], _View] | None:
    """Rows of a history view with time >= t0, or None if it does not reach back to t0."""
    t = view.t
    if t.size == 0 or t[0] > t0 + 1e-9:
        return None
    k = int(np.searchsorted(t, t0 - 1e-9))
    return t[k:], _View(t[k:], view.lo + k, view.hi, view.cols)


@dataclass
class _Timers:
    """Continuous-condition timers and per-channel references (part of the checkpoint)."""

    heartbeat: int | None = None
    heartbeat_changed_s: float = -math.inf
    heartbeat_unchanged_answered_s: float = 0.0
    last_snapshot_s: float = -math.inf
    mismatch_since_s: float | None = None
    watchdog_mismatch_reads: int = 0
    deviation_since_s: float | None = None
    spread_since_s: float | None = None
    last_t_s: float = -math.inf
    accepted_c: NDArray[np.float64] = field(default_factory=lambda: np.array([]))
    accepted_t_s: NDArray[np.float64] = field(default_factory=lambda: np.array([]))


class Supervisor:
    """All interlocks of the mold, evaluated each supervision tick.

    Parameters
    ----------
    settings : limits and windows (:class:`SafetySettings`).
    mold : the mold definition (channels, heaters, rated powers, steel).
    dynamics : lumped thermal dynamics (default: :func:`mold_thermal_dynamics` of ``mold``).
    step_response : the step response the runaway window is derived from (default: the
        lumped model's; pass :func:`~rtmd.safety.runaway.step_response_from_model` of the ROM
        to derive it from the identified model).

    Raises
    ------
    ValueError
        If the settings do not fit the mold (:func:`~rtmd.safety.settings.check_settings_for_mold`:
        an unknown or a control channel unfitted, more healthy control sensors required than the
        mold has).
    """

    def __init__(self, settings: SafetySettings, mold: Mold, *, dynamics: ThermalDynamics | None = None,
                 step_response: StepResponse | None = None) -> None:
        self.settings = s = settings
        self.mold = mold
        self.dynamics = dyn = dynamics or mold_thermal_dynamics(mold)
        self.sensor_ids = mold.sensor_ids
        self.heater_ids = mold.heater_ids
        self.n_ch, self.n_h = len(self.sensor_ids), len(self.heater_ids)
        check_settings_for_mold(s, mold)  # no control channel unfitted, enough control sensors
        self.control = np.zeros(self.n_ch, dtype=bool)
        self.control[mold.control_indices] = True
        # every reading that feeds the observer and the controller passes every check below: a
        # control channel is always fitted (refused above; and never skipped, whatever the settings)
        self.fitted = np.array([c not in s.unfitted_channels for c in self.sensor_ids]) | self.control
        self.aux_indices = mold.auxiliary_indices
        self.rated_w = np.asarray(mold.rated_power_w, dtype=float)
        self.rated_a = self.rated_w / s.supply_voltage_v
        self.near = neighbour_heaters(mold, s.neighbour_radius_mm)
        step = step_response or step_response_lumped(dyn)
        self.window: RunawayWindow = derive_runaway_window(
            step, dyn, min_power_fraction=s.loop_break_min_power_fraction,
            max_temperature_c=s.overtemp_limit_c, detect_factor=s.detect_factor)
        self.window_s = float(s.runaway_window_s or self.window.window_s)
        self.runaway_band_c = float(s.runaway_band_c or self.window.offset_c)
        #: fastest plausible rise of a reading, C/s (the sensors may outrun the mean by runaway_margin)
        self.max_rate_c_per_s = s.runaway_margin * dyn.installed_power_w / dyn.heat_capacity_j_k
        self.current_window_s = s.current_window_s
        self.frozen_span_s = s.frozen_span_s
        longest = max(self.window_s + s.rise_average_s, self.frozen_span_s, self.current_window_s)
        cap = int(math.ceil(longest / s.tick_s)) + HISTORY_MARGIN_TICKS
        self._hist = _Ring(cap, {"temp": self.n_ch, "duty": self.n_h, "power": 1, "tmean": 1, "on": 1})
        #: the outputs in force until the daemon's last write: (plant s of the write, duties 0..1, enable)
        self._before_write: tuple[float, NDArray[np.float64], bool] | None = None
        self._book = AlarmBook()
        self._tm = _Timers(accepted_c=np.full(self.n_ch, np.nan), accepted_t_s=np.full(self.n_ch, np.nan))
        self._last_snapshot: InputSnapshot | None = None
        self._last_input: SupervisionInput | None = None

    # ------------------------------------------------------------------ helpers
    def _check_input(self, inp: SupervisionInput) -> tuple[float, NDArray[np.float64]]:
        t = float(inp.t_s)
        if not math.isfinite(t):
            raise ValueError(f"SupervisionInput.t_s must be finite, got {inp.t_s!r}")
        if t <= self._tm.last_t_s:
            raise ValueError(f"SupervisionInput.t_s {t} does not advance past the last tick {self._tm.last_t_s}")
        u = np.asarray(inp.duties, dtype=float)
        if u.shape != (self.n_h,):
            raise ValueError(f"SupervisionInput.duties must have {self.n_h} values, got shape {u.shape}")
        bad = np.flatnonzero(~np.isfinite(u) | (u < 0) | (u > 1))
        if bad.size:
            raise ValueError("SupervisionInput.duties outside 0..1: "
                             + ", ".join(f"{self.heater_ids[i]}={u[i]!r}" for i in bad))
        snap = inp.snapshot
        if snap is not None:
            if np.shape(snap.temperatures_c) != (self.n_ch,) or len(snap.status) != self.n_ch:
                raise ValueError(f"snapshot must carry {self.n_ch} temperatures and statuses")
            if np.shape(snap.currents_a) != (self.n_h,):
                raise ValueError(f"snapshot must carry {self.n_h} currents")
        return t, u

    @property
    def watchdog_mismatch_reads(self) -> int:
        """Reads in a row whose watchdog timeout (HR 30) differed from the one the driver armed."""
        return self._tm.watchdog_mismatch_reads

    def _check_watchdog_armed(self, snap: InputSnapshot, present: dict[AlarmKey, str]) -> None:
        """The station's watchdog timeout read back against the one armed (issue 14, item 5).

        The first read that differs is a station restart (its default); the driver re-arms on it.
        Every further read that still differs is a re-arm that did not stick: ``watchdog_rearm_failed``
        at once, ``watchdog_not_armed`` (trip) after ``watchdog_rearm_max_failures`` in a row.
        """
        tm, s = self._tm, self.settings
        got, want = snap.watchdog_timeout_s, snap.watchdog_expected_s
        if got is None or want is None or math.isclose(got, want):
            tm.watchdog_mismatch_reads = 0
            return
        tm.watchdog_mismatch_reads += 1
        failed = tm.watchdog_mismatch_reads - 1
        if failed < 1:
            return
        msg = (f"station watchdog timeout reads back {got:g} s after {failed} re-arm(s) to {want:g} s in a row")
        present[(AlarmCode.WATCHDOG_REARM_FAILED, None)] = msg
        if failed >= s.watchdog_rearm_max_failures:
            present[(AlarmCode.WATCHDOG_NOT_ARMED, None)] = (
                f"{msg} (limit {s.watchdog_rearm_max_failures}): the station's watchdog cannot be relied on")

    def _sensor_name(self, i: int | np.integer[Any]) -> str:
        role = "control" if self.control[i] else "auxiliary"
        return f"{self.sensor_ids[i]} ({role})"

    def note_write(self, t_s: float, duties_before: ArrayLike, enabled_before: bool) -> None:
        """The daemon wrote new outputs at plant time ``t_s`` (s); ``duties_before`` (0..1) and
        ``enabled_before`` were in force until then.

        A control cycle reads the station once and is judged on that read, before it computes and
        writes: the write's instant is no tick's. The heater-current checks of the ticks whose
        current window (``current_window_s``) still reaches back past ``t_s`` also allow for the
        outputs in force before it, as they do for every duty the history holds in the window: the
        station's currents are a PWM cycle's average and lag the write.
        """
        self._before_write = (float(t_s), np.array(duties_before, dtype=float).reshape(self.n_h),
                              bool(enabled_before))

    # ------------------------------------------------------------------ evaluate
    def evaluate(self, inp: SupervisionInput) -> SafetyVerdict:
        """Evaluate every interlock for one tick and return the verdict.

        Raises
        ------
        ValueError
            If the time does not advance or the duties/snapshot have the wrong shape or
            values (nothing is recorded then).
        """
        t, u = self._check_input(inp)
        s, tm, book = self.settings, self._tm, self._book
        present: dict[AlarmKey, str] = {}
        snap = inp.snapshot
        on = bool(inp.enabled)
        excluded = np.zeros(self.n_h, dtype=bool)
        excluded[[self.heater_ids.index(h) for h in book.sources(AlarmCode.HEATER_OPEN)]] = True
        power = float(np.sum(u * self.rated_w * ~excluded)) if on else 0.0
        if snap is None:
            if inp.station_stale is not None:
                present[(AlarmCode.STATION_STALE, None)] = f"station data stale: {inp.station_stale}"
            else:
                present[(AlarmCode.BUS_LOSS, None)] = "bus loss: no answer from the I/O station"
            self._hist.push(t, temp=np.full(self.n_ch, np.nan), duty=u, power=[power], tmean=[np.nan], on=[on])
            events = book.update(t, present, [AlarmCode.BUS_LOSS, AlarmCode.STATION_STALE])
            tm.last_t_s = t
            self._last_input = inp
            return self._verdict(t, events)
        evaluated = [AlarmCode.BUS_LOSS, *_SNAPSHOT_CODES]

        # ---- plant inputs ------------------------------------------------
        if snap.estop_pressed:
            present[(AlarmCode.ESTOP, None)] = "emergency stop pressed"
        if snap.watchdog_tripped:
            present[(AlarmCode.WATCHDOG_TRIPPED, None)] = "station watchdog tripped (outputs forced off)"
        # Station staleness: the heartbeat unchanged over heartbeat_timeout_s of answers. A gap in
        # the observation counts as one tick: a station that stalled (no answers, no refresh) and
        # answers first from its old image when it resumes is not judged stale on that one answer,
        # while one that answers from a frozen image keeps accumulating (also between gaps).
        hb = int(snap.heartbeat) % HEARTBEAT_MODULUS
        since_last = t - tm.last_snapshot_s
        tm.last_snapshot_s = t
        if tm.heartbeat is None or hb != tm.heartbeat:
            tm.heartbeat, tm.heartbeat_changed_s, tm.heartbeat_unchanged_answered_s = hb, t, 0.0
        else:
            tm.heartbeat_unchanged_answered_s += (
                since_last if since_last <= OBSERVATION_GAP_TICKS * s.tick_s else s.tick_s)
        stale = tm.heartbeat_unchanged_answered_s >= s.heartbeat_timeout_s - 1e-9
        if stale:
            present[(AlarmCode.STATION_STALE, None)] = (
                f"station heartbeat stuck at {hb} for {t - tm.heartbeat_changed_s:.0f} s "
                f"({tm.heartbeat_unchanged_answered_s:.0f} s of answers)")
        self._check_watchdog_armed(snap, present)
        if bool(snap.contactor_closed) != on:
            tm.mismatch_since_s = t if tm.mismatch_since_s is None else tm.mismatch_since_s
            if t - tm.mismatch_since_s >= s.contactor_settle_s:
                present[(AlarmCode.CONTACTOR_MISMATCH, None)] = (
                    f"contactor {'closed' if snap.contactor_closed else 'open'} while the enable is "
                    f"{'on' if on else 'off'} for {t - tm.mismatch_since_s:.0f} s")
        else:
            tm.mismatch_since_s = None

        # ---- sensors: status and range ------------------------------------
        temps = np.asarray(snap.temperatures_c, dtype=float)
        status = np.array([int(st) for st in snap.status])
        valid = (status == ChannelStatus.OK) & np.isfinite(temps) & self.fitted & (not stale)
        in_range = (temps >= s.sensor_min_c) & (temps <= s.sensor_max_c)
        for i in np.flatnonzero(self.fitted & ((status != ChannelStatus.OK) | (valid & ~in_range))):
            st = ChannelStatus(status[i])
            if st in _STATUS_CODE:
                present[(_STATUS_CODE[st], self.sensor_ids[i])] = f"{self._sensor_name(i)}: {st.name.lower()}"
            elif valid[i] and not in_range[i]:
                present[(AlarmCode.SENSOR_OUT_OF_RANGE, self.sensor_ids[i])] = (
                    f"{self._sensor_name(i)}: {temps[i]:.1f} C outside {s.sensor_min_c:g}..{s.sensor_max_c:g} C")
        valid &= in_range

        # ---- over-temperature (any valid reading, masked or not; and estimates) ----
        for i in np.flatnonzero(valid):
            key = (AlarmCode.OVERTEMP, self.sensor_ids[i])
            limit = s.overtemp_limit_c - (s.overtemp_reset_margin_c if book.is_active(*key) else 0.0)
            if temps[i] >= limit:
                present[key] = f"{self.sensor_ids[i]} at {temps[i]:.1f} C >= limit {s.overtemp_limit_c:g} C"
        if inp.estimates_c is not None:
            est = np.asarray(inp.estimates_c, dtype=float).ravel()
            if est.size == len(self.aux_indices):
                names = [self.sensor_ids[i] for i in self.aux_indices]
            elif est.size == self.n_ch:
                names = list(self.sensor_ids)
            else:
                names = [f"estimate {k}" for k in range(est.size)]
            for k in np.flatnonzero(np.isfinite(est)):
                key = (AlarmCode.OVERTEMP_ESTIMATE, names[k])
                limit = s.overtemp_limit_c - (s.overtemp_reset_margin_c if book.is_active(*key) else 0.0)
                if est[k] >= limit:
                    present[key] = (f"virtual node {names[k]} estimated at {est[k]:.1f} C >= limit "
                                    f"{s.overtemp_limit_c:g} C")

        # ---- implausible jump against the last accepted value ----------------
        acc, acc_t = tm.accepted_c, tm.accepted_t_s
        fresh = valid & np.isfinite(acc)
        lim = s.jump_limit_c + self.max_rate_c_per_s * (t - np.where(fresh, acc_t, t))
        jump = fresh & (np.abs(temps - np.where(fresh, acc, 0.0)) > lim)
        for i in np.flatnonzero(jump):
            present[(AlarmCode.SENSOR_JUMP, self.sensor_ids[i])] = (
                f"{self._sensor_name(i)}: implausible jump from {acc[i]:.1f} C to {temps[i]:.1f} C "
                f"in {t - acc_t[i]:.0f} s")
        accept = valid & ~jump
        acc[accept], acc_t[accept] = temps[accept], t

        # ---- heater currents over the PWM cycle the station reports ----------
        rec_temp = np.where(valid & ~jump, temps, np.nan)
        view = self._hist.ordered()
        hist = _since(view, t - self.current_window_s)
        if hist is not None and not stale:
            _, h = hist
            duty_w = np.vstack([h["duty"], u])
            on_w = np.concatenate([h["on"][:, 0], [on]]).astype(bool)
            bw = self._before_write
            if bw is not None and t - self.current_window_s < bw[0] <= t:  # outputs of before the write
                duty_w = np.vstack([duty_w, bw[1]])
                on_w = np.append(on_w, bw[2])
            closed = bool(snap.contactor_closed)
            cur = np.asarray(snap.currents_a, dtype=float)
            near_zero = s.current_near_zero_fraction * self.rated_a
            if on and closed and on_w.all():
                open_ = (duty_w.min(axis=0) > s.open_min_duty) & (cur < near_zero) & ~excluded
                for j in np.flatnonzero(open_):
                    present[(AlarmCode.HEATER_OPEN, self.heater_ids[j])] = (
                        f"{self.heater_ids[j]} open circuit: {cur[j]:.2f} A at duty "
                        f"{100 * duty_w[:, j].min():.0f} % (rated {self.rated_a[j]:.2f} A); excluded")
            commanded = (duty_w * on_w[:, None]).max(axis=0)
            stuck = (commanded <= ZERO_DUTY) & (cur > near_zero)
            for j in np.flatnonzero(stuck):
                why = "enable off" if not on else "duty 0"
                present[(AlarmCode.HEATER_STUCK_ON, self.heater_ids[j])] = (
                    f"{self.heater_ids[j]} draws {cur[j]:.2f} A with {why} (stuck relay or short)")

        # ---- failed sensors so far (latched alarms + this tick's conditions) ----
        failed = np.zeros(self.n_ch, dtype=bool)
        for code in SENSOR_FAULT_CODES:
            if ALARM_SPECS[code].latching:
                for src in book.sources(code):
                    failed[self.sensor_ids.index(src)] = True
        for code, where in present:
            if code in SENSOR_FAULT_CODES and where is not None:
                failed[self.sensor_ids.index(where)] = True
        healthy = self.control & self.fitted & ~failed & valid
        tmean = _median(rec_temp[healthy]) if healthy.any() else np.nan
        self._hist.push(t, temp=rec_temp, duty=u, power=[power], tmean=[tmean], on=[on])

        # ---- frozen and stuck sensors; loop break and runaway -----------------
        if not stale:
            self._dynamic_checks(t, self._hist.ordered(), present, healthy)
        for code, where in present:
            if code in SENSOR_FAULT_CODES and where is not None:
                failed[self.sensor_ids.index(where)] = True
        healthy = self.control & self.fitted & ~failed & valid
        n_healthy = int(healthy.sum())
        if n_healthy < s.min_healthy_control:
            present[(AlarmCode.SENSORS_INSUFFICIENT, None)] = (
                f"only {n_healthy} healthy control sensors (need {s.min_healthy_control}): safe stop")

        # ---- process alarms ---------------------------------------------------
        self._process_checks(t, inp, temps, healthy, present)

        events = book.update(t, present, evaluated)
        tm.last_t_s = t
        self._last_snapshot = snap
        self._last_input = inp
        return self._verdict(t, events)

    def _dynamic_checks(self, t: float, view: _View,
                        present: dict[AlarmKey, str], healthy: NDArray[np.bool_]) -> None:
        s, dyn = self.settings, self.dynamics
        # frozen: bit-identical over the frozen span (>= frozen_min_ticks ticks) while the heaters near it work
        fz = _since(view, t - self.frozen_span_s)
        if fz is not None:
            _, h = fz
            temp, duty, on = h["temp"], h["duty"], h["on"][:, 0]
            working = (self.near.astype(float) @ (duty * on[:, None]).mean(axis=0)
                       / self.near.sum(axis=1)) >= s.stuck_min_duty
            identical = np.all(temp == temp[-1], axis=0) & np.all(np.isfinite(temp), axis=0)
            for i in np.flatnonzero(identical & working & self.fitted):
                present[(AlarmCode.SENSOR_STUCK, self.sensor_ids[i])] = (
                    f"{self._sensor_name(i)}: frozen at {temp[-1, i]:.1f} C for {self.frozen_span_s:g} s "
                    f"while its heaters work")
        win = _since(view, t - self.window_s)
        if win is None:
            return
        tt, h = win
        dt = np.diff(tt)
        if dt.size == 0:
            return
        power, tmean = h["power"][1:, 0], h["tmean"][:, 0]
        e_in = float(np.sum(power * dt))
        known = np.isfinite(tmean)
        if known.all():
            tm_fill = tmean
        else:   # ticks without a healthy mean take the window's median (the ambient if it has none)
            tm_fill = np.where(known, tmean, _median(tmean[known]) if known.any() else dyn.ambient_c)
        e_loss = float(np.sum(dyn.loss_w(tm_fill[1:]) * dt))
        span = tt[-1] - tt[0]
        expected = (e_in - e_loss) / dyn.heat_capacity_j_k
        upper = e_in / dyn.heat_capacity_j_k
        power_fraction = e_in / (span * dyn.installed_power_w)
        temp = h["temp"]
        head = tt <= tt[0] + s.rise_average_s
        tail = tt >= tt[-1] - s.rise_average_s
        rise = _finite_mean(temp[tail]) - _finite_mean(temp[head])
        group = healthy & np.isfinite(rise)
        if not group.any():
            return
        med = _median(rise[group])
        if power_fraction >= s.loop_break_min_power_fraction and expected > 0:
            if med < s.loop_break_rise_fraction * expected:
                present[(AlarmCode.LOOP_BREAK, None)] = (
                    f"loop break: control sensors rose {med:.1f} C in {span:.0f} s at "
                    f"{100 * power_fraction:.0f} % power; the energy balance expects {expected:.1f} C")
            else:
                duty = (h["duty"] * h["on"]).mean(axis=0)
                working = (self.near.astype(float) @ duty / self.near.sum(axis=1)) >= s.stuck_min_duty
                flat = np.isfinite(rise) & (np.abs(rise) < s.stuck_max_change_c) & working & self.fitted
                for i in np.flatnonzero(flat):
                    present[(AlarmCode.SENSOR_STUCK, self.sensor_ids[i])] = (
                        f"{self._sensor_name(i)}: changed {rise[i]:+.2f} C in {span:.0f} s while its heaters "
                        f"work and the others rose {med:.1f} C")
        if med > s.runaway_margin * upper + self.runaway_band_c:
            present[(AlarmCode.RUNAWAY, None)] = (
                f"thermal runaway: control sensors rose {med:.1f} C in {span:.0f} s; the commanded "
                f"{e_in / 3.6e6:.2f} kWh can give at most {upper:.1f} C")

    def _process_checks(self, t: float, inp: SupervisionInput, temps: NDArray[np.float64],
                        healthy: NDArray[np.bool_], present: dict[AlarmKey, str]) -> None:
        s, tm = self.settings, self._tm
        if inp.reference_c is not None and healthy.any() and math.isfinite(inp.reference_c):
            dev = np.abs(temps[healthy] - inp.reference_c)
            k = int(np.argmax(dev))
            band = s.deviation_band_ramp_c if inp.in_ramp else s.deviation_band_hold_c
            if dev[k] > band:
                tm.deviation_since_s = t if tm.deviation_since_s is None else tm.deviation_since_s
                held = t - tm.deviation_since_s
                ch = self.sensor_ids[int(np.flatnonzero(healthy)[k])]
                msg = (f"{ch} deviates {dev[k]:.1f} C from the reference {inp.reference_c:.1f} C "
                       f"(band {band:g} C) for {held:.0f} s")
                if held >= s.deviation_warning_s:
                    present[(AlarmCode.DEVIATION_WARNING, None)] = msg
                if held >= s.deviation_alarm_s:
                    present[(AlarmCode.DEVIATION_ALARM, None)] = msg
            else:
                tm.deviation_since_s = None
        else:
            tm.deviation_since_s = None
        if int(healthy.sum()) >= 2:
            vals = temps[healthy]
            spread = float(vals.max() - vals.min())
            if spread > s.spread_band_c:
                tm.spread_since_s = t if tm.spread_since_s is None else tm.spread_since_s
                held = t - tm.spread_since_s
                ids = np.flatnonzero(healthy)
                msg = (f"control sensors spread {spread:.1f} C ({self.sensor_ids[ids[np.argmin(vals)]]} to "
                       f"{self.sensor_ids[ids[np.argmax(vals)]]}, band {s.spread_band_c:g} C) for {held:.0f} s")
                if held >= s.spread_warning_s:
                    present[(AlarmCode.SPREAD_WARNING, None)] = msg
                if held >= s.spread_alarm_s:
                    present[(AlarmCode.SPREAD_ALARM, None)] = msg
            else:
                tm.spread_since_s = None
        else:
            tm.spread_since_s = None

    def _verdict(self, t: float, events: list[AlarmEvent]) -> SafetyVerdict:
        book = self._book
        failed = np.zeros(self.n_ch, dtype=bool)
        for code in SENSOR_FAULT_CODES:
            for src in book.sources(code):
                failed[self.sensor_ids.index(src)] = True
        failed &= self.fitted
        healthy = self.control & self.fitted & ~failed
        excluded = sorted(self.heater_ids.index(h) for h in book.sources(AlarmCode.HEATER_OPEN))
        return SafetyVerdict(
            t_s=t, heaters_off=book.tripped(), safe_stop=book.is_active(AlarmCode.SENSORS_INSUFFICIENT),
            masked_sensors=tuple(int(i) for i in np.flatnonzero(failed & self.control)),
            failed_sensors=tuple(int(i) for i in np.flatnonzero(failed)),
            excluded_heaters=tuple(excluded), healthy_control=int(healthy.sum()),
            alarms=tuple(book.active), events=tuple(events), n_heaters=self.n_h,
        )

    # ------------------------------------------------------------------ operator
    @property
    def alarms(self) -> list[Alarm]:
        """The active alarms, most severe first."""
        return self._book.active

    def reset_blockers(self) -> list[str]:
        """Why a reset would be refused now: one reason per trip whose cause is still present."""
        return [f"{a.code.value}{f' ({a.source})' if a.source else ''}: cause still present: {a.message}"
                for a in self._book.reset_blockers()]

    def reset(self, t_s: float) -> ResetResult:
        """Operator reset (``rtmd ctl reset``): clear latched alarms whose cause has gone.

        Refused, with one reason per blocking trip and nothing changed, while any
        trip's cause is present at the last evaluation. When accepted, every
        latched alarm whose cause is gone is cleared (sensors are trusted again,
        excluded heaters re-included and re-checked), and the jump references
        restart from the next readings.
        """
        reasons = self.reset_blockers()
        if reasons:
            return ResetResult(False, tuple(reasons))
        events = self._book.clear_latched(float(t_s))
        self._tm.accepted_c[:] = np.nan
        self._tm.accepted_t_s[:] = np.nan
        return ResetResult(True, (), tuple(events))

    # ------------------------------------------------------------------ checkpoint
    def get_state(self) -> dict[str, Any]:
        """Everything :meth:`set_state` needs to resume (alarms, timers, history), as plain data and arrays."""
        tm = self._tm
        return {
            "alarms": self._book.get_state(),
            "history": self._hist.get_state(),
            "timers": {"heartbeat": tm.heartbeat, "heartbeat_changed_s": tm.heartbeat_changed_s,
                       "heartbeat_unchanged_answered_s": tm.heartbeat_unchanged_answered_s,
                       "last_snapshot_s": tm.last_snapshot_s,
                       "mismatch_since_s": tm.mismatch_since_s, "deviation_since_s": tm.deviation_since_s,
                       "spread_since_s": tm.spread_since_s, "last_t_s": tm.last_t_s,
                       "accepted_c": tm.accepted_c.copy(), "accepted_t_s": tm.accepted_t_s.copy()},
            "window_s": self.window_s,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`get_state` (same settings and mold).

        Raises
        ------
        ValueError
            If the checkpoint was written with another window or history layout.
        """
        if not math.isclose(float(state["window_s"]), self.window_s):
            raise ValueError(f"checkpoint runaway window {state['window_s']} s differs from {self.window_s} s")
        self._hist.set_state(state["history"])
        self._book.set_state(state["alarms"])
        tmd = state["timers"]
        self._tm = _Timers(
            heartbeat=None if tmd["heartbeat"] is None else int(tmd["heartbeat"]),
            heartbeat_changed_s=float(tmd["heartbeat_changed_s"]),
            heartbeat_unchanged_answered_s=float(tmd.get("heartbeat_unchanged_answered_s", 0.0)),
            last_snapshot_s=float(tmd.get("last_snapshot_s", -math.inf)),
            mismatch_since_s=None if tmd["mismatch_since_s"] is None else float(tmd["mismatch_since_s"]),
            deviation_since_s=None if tmd["deviation_since_s"] is None else float(tmd["deviation_since_s"]),
            spread_since_s=None if tmd["spread_since_s"] is None else float(tmd["spread_since_s"]),
            last_t_s=float(tmd["last_t_s"]),
            accepted_c=np.asarray(tmd["accepted_c"], dtype=float).copy(),
            accepted_t_s=np.asarray(tmd["accepted_t_s"], dtype=float).copy(),
        )
