"""Open-loop runs of the plant: a duty schedule in, sampled readings and true temperatures out."""
from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rtmd.core.atomic import atomic_open
from rtmd.plant.thermal import ThermalPlant

__all__ = ["DutySchedule", "OpenLoopResult", "run_open_loop", "load_duty_schedule"]

#: Sampling period of recorded runs, s (the paper's indicators use 10 s samples).
DEFAULT_SAMPLE_S = 10.0


@dataclass(frozen=True)
class DutySchedule:
    """Piecewise-constant duties: row k of ``duties`` holds from ``times_s[k]`` on."""

    times_s: NDArray[np.float64]
    duties: NDArray[np.float64]

    def at(self, t_s: float) -> NDArray[np.float64]:
        """Duties (0..1) in force at time ``t_s``."""
        k = int(np.searchsorted(self.times_s, t_s, side="right") - 1)
        return self.duties[max(k, 0)]

    @classmethod
    def constant(cls, duty: float, n_heaters: int) -> DutySchedule:
        """The same duty on every heater for all time."""
        return cls(np.array([0.0]), np.full((1, n_heaters), float(duty)))


def load_duty_schedule(path: str | Path, n_heaters: int) -> DutySchedule:
    """Read a CSV with header ``time_s,U1..Un`` (duties 0..1); errors name the row and column."""
    p = Path(path)
    with p.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{p}: empty duty file")
    header = [h.strip() for h in rows[0]]
    expected = ["time_s"] + [f"U{i + 1}" for i in range(n_heaters)]
    if header != expected:
        raise ValueError(f"{p}: header must be {','.join(expected)}")
    times, duties = [], []
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) != len(expected):
            raise ValueError(f"{p}:{lineno}: expected {len(expected)} columns, got {len(row)}")
        try:
            vals = [float(v) for v in row]
        except ValueError:
            raise ValueError(f"{p}:{lineno}: not a number in {row}") from None
        for name, v in zip(expected, vals, strict=False):
            if not math.isfinite(v) or (name != "time_s" and not 0.0 <= v <= 1.0):
                raise ValueError(f"{p}:{lineno}: {name}={v} (duties must be within 0..1)")
        times.append(vals[0])
        duties.append(vals[1:])
    t = np.asarray(times)
    if t.size == 0 or np.any(np.diff(t) <= 0) or t[0] < 0:
        raise ValueError(f"{p}: times must start >= 0 and strictly increase")
    return DutySchedule(t, np.asarray(duties))


@dataclass(frozen=True)
class OpenLoopResult:
    """Sampled run: times (s), readings and true tip temperatures (C, N x 14), power (W, N x 20)."""

    times_s: NDArray[np.float64]
    readings_c: NDArray[np.float64]
    true_c: NDArray[np.float64]
    power_w: NDArray[np.float64]
    sensor_ids: tuple[str, ...]
    heater_ids: tuple[str, ...]

    def write_csv(self, path: str | Path) -> None:
        """Write time, the readings, the true temperatures and the powers to a CSV file."""
        with atomic_open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time_s"] + list(self.sensor_ids) + [f"{s}_true" for s in self.sensor_ids]
                       + [f"{h}_w" for h in self.heater_ids])
            for k in range(self.times_s.size):
                w.writerow([f"{self.times_s[k]:.1f}"] + [f"{v:.2f}" for v in self.readings_c[k]]
                           + [f"{v:.3f}" for v in self.true_c[k]] + [f"{v:.1f}" for v in self.power_w[k]])


def run_open_loop(plant: ThermalPlant, schedule: DutySchedule, duration_s: float, *,
                  sample_s: float = DEFAULT_SAMPLE_S,
                  progress: Callable[[float], None] | None = None) -> OpenLoopResult:
    """Run ``plant`` for ``duration_s`` seconds under ``schedule``, sampling every ``sample_s``."""
    if not (duration_s > 0 and sample_s > 0):
        raise ValueError("duration and sample period must be > 0 s")
    n = int(math.floor(duration_s / sample_s + 1e-9))
    times, reads, trues, powers = [plant.time_s], [plant.readings()], [plant.true_sensor_temperatures()], []
    powers.append(plant.heater_power_w(plant.validate_duties(schedule.at(plant.time_s))))
    t0 = plant.time_s
    for _ in range(1, n + 1):
        u = schedule.at(plant.time_s)
        plant.step(u, sample_s)
        times.append(plant.time_s)
        reads.append(plant.readings())
        trues.append(plant.true_sensor_temperatures())
        powers.append(plant.last_power_w.copy())
        if progress is not None:
            progress(plant.time_s - t0)
    m = plant.mold
    return OpenLoopResult(np.asarray(times), np.asarray(reads), np.asarray(trues), np.asarray(powers),
                          tuple(m.sensor_ids), tuple(m.heater_ids))
