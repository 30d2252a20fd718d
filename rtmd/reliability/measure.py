"""Pure measurements of one fault case: heaters-off time, alarms, degraded control, records, verdict.

The runner gathers raw observations (the station's output changes, the daemon's log lines,
the records database's cycle numbers); these functions turn them into the figures of the
report. Times are plant (station) seconds.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from rtmd.reliability.cases import SATURATED_DUTY, Expectation

__all__ = [
    "first_alarm_wall", "heaters_off_delay", "energised_at", "alarms_from_log", "records_gaps", "saturation_fraction",
    "largest_lag_c", "first_fault_reason", "last_error_line", "CaseResult", "judge",
]


def energised_at(changes: Sequence[tuple[float, bool]], t_s: float) -> bool:
    """Whether the heaters were energised at station time ``t_s`` given the change list (oldest first)."""
    state = False
    for t, e in changes:
        if t > t_s:
            break
        state = bool(e)
    return state


def heaters_off_delay(changes: Sequence[tuple[float, bool]], t_fault_s: float, t_end_s: float) -> float | None:
    """Plant s from the fault until the heaters went off for good (until ``t_end_s``); None if on at the end.

    Off "for good" is the last change to off with no change back to on before ``t_end_s``; the
    heaters off already at the fault gives 0.
    """
    if energised_at(changes, t_end_s):
        return None
    last_off = None
    for t, e in changes:
        if t > t_end_s:
            break
        if not e:
            last_off = t
    if last_off is None or last_off <= t_fault_s:
        return 0.0
    return last_off - t_fault_s


def alarms_from_log(lines: Iterable[str], *, after_t_s: float = -math.inf) -> list[str]:
    """Alarm keys raised in the daemon's JSON log lines at plant time >= ``after_t_s`` (daemon time), in order.

    Reads ``alarm_raised`` events (``key``) and the daemon's own ``fault_latched`` reasons
    (``"key: message; key: message"``).
    """
    out: list[str] = []
    for line in lines:
        if not line.startswith("{"):
            continue
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        t = ev.get("t_s")
        if isinstance(t, (int, float)) and t < after_t_s:
            continue
        name = ev.get("event")
        keys: list[str] = []
        if name == "alarm_raised" and isinstance(ev.get("key"), str):
            keys = [ev["key"]]
        elif name == "fault_latched" and isinstance(ev.get("keys"), list):
            keys = [k for k in ev["keys"] if isinstance(k, str)]
        for k in keys:
            if k and k not in out:
                out.append(k)
    return out


def first_alarm_wall(lines: Iterable[str], prefixes: Sequence[str]) -> float | None:
    """UNIX wall time (s) of the first log line raising an alarm whose key starts with one of ``prefixes``.

    Reads the ``timestamp`` (ISO 8601, UTC) of ``alarm_raised`` and ``fault_latched`` lines.
    """
    for line in lines:
        if not line.startswith("{"):
            continue
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        keys = alarms_from_log([line])
        if keys and any(k.startswith(p) for k in keys for p in prefixes) and isinstance(ev.get("timestamp"), str):
            stamp = ev["timestamp"].replace("Z", "+00:00")
            return _dt.datetime.fromisoformat(stamp).timestamp()
    return None


def first_fault_reason(lines: Iterable[str]) -> str:
    """The reason of the daemon's first ``fault_latched`` log line ("" if none): what the operator is told."""
    for line in lines:
        if line.startswith("{") and '"fault_latched"' in line:
            try:
                ev = json.loads(line)
            except json.JSONDecodeError:
                continue
            if ev.get("event") == "fault_latched" and isinstance(ev.get("reason"), str):
                return ev["reason"]
    return ""


def last_error_line(text: str) -> str:
    """The last line of a Python traceback at the end of a process's output ("" if it ended without one)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not any(ln.startswith("Traceback (most recent call last)") for ln in lines):
        return ""
    return lines[-1].strip()


def records_gaps(cycles: Sequence[int]) -> list[int]:
    """Cycle numbers missing from a run's records (numbering starts at the first recorded cycle)."""
    if not len(cycles):
        return []
    have = {int(c) for c in cycles}
    lo, hi = min(have), max(have)
    return [c for c in range(lo, hi + 1) if c not in have]


def saturation_fraction(duties: ArrayLike, *, threshold: float = SATURATED_DUTY) -> float | None:
    """Fraction of the recorded duties (cycles x heaters, 0..1) at full duty (>= ``threshold``); None if none."""
    u = np.asarray(duties, dtype=float)
    if u.size == 0:
        return None
    return float(np.mean(u >= threshold))


def largest_lag_c(reference_c: ArrayLike, control_readings_c: ArrayLike) -> float | None:
    """Largest lag of the mean control reading behind the reference over the recorded cycles, C.

    reference_c : (n,) reference per cycle, C (NaN: none). control_readings_c : (n, k) control readings,
    C (NaN: masked). Positive: the mold is colder than the reference. None without a usable cycle.
    """
    ref = np.asarray(reference_c, dtype=float)
    y = np.asarray(control_readings_c, dtype=float)
    if ref.size == 0:
        return None
    with np.errstate(invalid="ignore"):
        counts = np.sum(np.isfinite(y), axis=1)
        mean = np.where(counts > 0, np.nansum(y, axis=1) / np.maximum(counts, 1), np.nan)
    lag = ref - mean
    lag = lag[np.isfinite(lag)]
    return float(np.max(lag)) if lag.size else None


@dataclass
class CaseResult:
    """The measured outcome of one case.

    heaters_off_s : plant s from the fault until heaters off (None: still on at the end).
    alarm_s : plant s from the fault until the first expected alarm was raised (None: none).
    alarms : alarm keys raised after the fault.
    degraded : control continued (daemon in auto at the end and heaters energised).
    records_ok : every run's cycle numbers without a gap and the database intact.
    records_note : what was checked (cycles per run, gaps).
    daemon_rc : the daemon's exit status when it exited (refusal cases, SIGTERM), else None.
    ever_enabled : the heaters were energised at any time (refusal cases).
    off_at_end : heaters off at the end of the observation.
    note : anything else measured (errors, the daemon's last mode).
    detail : a case's own measured fact in words (the alarm's message, the exit at the stop), "" if none.
    saturation : fraction of the heater duties recorded after the fault at full duty (None: not measured).
    max_lag_c : largest lag of the mean control reading behind the reference after the fault, C
        (None: not measured).
    passed, failures : the verdict and the reasons it failed.
    wall_s : wall time of the case, s.
    """

    name: str
    heaters_off_s: float | None = None
    alarm_s: float | None = None
    alarms: list[str] = field(default_factory=list)
    degraded: bool = False
    records_ok: bool = True
    records_note: str = ""
    daemon_rc: int | None = None
    ever_enabled: bool = False
    off_at_end: bool = False
    note: str = ""
    detail: str = ""
    saturation: float | None = None
    max_lag_c: float | None = None
    passed: bool = False
    failures: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def judge(expect: Expectation, r: CaseResult) -> CaseResult:
    """Set ``r.passed`` and ``r.failures`` from ``expect`` (records must always be intact)."""
    fails: list[str] = []
    if expect.daemon_refuses:
        if r.daemon_rc in (None, 0):
            fails.append(f"daemon did not refuse to start (rc {r.daemon_rc})")
        if r.ever_enabled:
            fails.append("heaters were enabled")
    else:
        if expect.heaters_off_within_s is None:
            if r.heaters_off_s is not None:
                fails.append(f"heaters went off {r.heaters_off_s:.1f} s after the fault")
        elif r.heaters_off_s is None:
            fails.append("heaters still on at the end")
        elif r.heaters_off_s > expect.heaters_off_within_s:
            fails.append(f"heaters off after {r.heaters_off_s:.1f} s > {expect.heaters_off_within_s:g} s")
        if expect.off_after_alarm_s is not None and r.alarm_s is not None and r.heaters_off_s is not None \
                and r.heaters_off_s - r.alarm_s > expect.off_after_alarm_s:
            fails.append(f"heaters off {r.heaters_off_s - r.alarm_s:.1f} s after the trip > "
                         f"{expect.off_after_alarm_s:g} s")
        if expect.alarms and not any(a.startswith(p) for a in r.alarms for p in expect.alarms):
            fails.append(f"no alarm among {list(expect.alarms)}")
        false = [a for a in r.alarms if any(a.split(":")[0] == p for p in expect.no_alarms)]
        if false:
            fails.append(f"unexpected trips {false}")
        if expect.degraded and not r.degraded:
            fails.append("control did not continue")
        if expect.off_at_end and not r.off_at_end:
            fails.append("heaters on again at the end")
        if expect.min_saturation is not None and (r.saturation is None or r.saturation < expect.min_saturation):
            got = "not measured" if r.saturation is None else f"{r.saturation:.0%}"
            fails.append(f"duties at full duty after the fault {got} < {expect.min_saturation:.0%}")
    if not r.records_ok:
        fails.append(f"records: {r.records_note}")
    r.failures = fails
    r.passed = not fails
    return r
