"""Data sets from the daemon's run records, for ``rtmd identify --from-records``.

A run's cycle records (:class:`rtmd.daemon.records.RecordsReader`) carry, every
Ts, the readings at the cycle's start and the duties the cycle wrote (in force
until the next cycle). They become :class:`~rtmd.commissioning.data.Segment` s:
a new segment starts at a gap in the cycle grid (a missed or resumed cycle:
consecutive cycles not one Ts apart) or at a cycle without a reading of every
channel used. The channels used are those read at every cycle of every run.

Levels (each channel's reading at zero rise): when the first cycle of the first
run finds the mold at rest (the used channels within :data:`REST_SPREAD_C` of
each other, the mold at room temperature), its readings are the levels and
that segment starts at rest; otherwise the levels are the given ambient (or
the mold file's) with no offsets, and the report says so.

Units: C, s, duty 0..1.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rtmd.commissioning.data import Segment
from rtmd.daemon.records import RecordsReader
from rtmd.mold import Mold

__all__ = ["RecordsDataSet", "segments_from_records", "REST_SPREAD_C", "GRID_TOLERANCE"]

#: Readings within this spread (max - min over the used channels) at the first cycle: the mold is at rest, C.
REST_SPREAD_C = 1.5
#: Consecutive cycles further apart than (1 +- this) Ts break the grid.
GRID_TOLERANCE = 0.05
#: Highest reading of a mold "at room temperature" at rest, C (above: it is warm, not at rest).
REST_MAX_C = 40.0


@dataclass(frozen=True)
class RecordsDataSet:
    """Segments from recorded runs, the channels used and the levels with how they were found."""

    segments: list[Segment]
    fitted: NDArray[np.bool_]
    levels_c: NDArray[np.float64]
    levels_source: str
    runs: tuple[int, ...]


def segments_from_records(path: str | Path, run_ids: Sequence[int], mold: Mold, *, Ts_s: float,
                          ambient_c: float | None = None) -> RecordsDataSet:
    """Read runs ``run_ids`` (``-1``: the latest) of the records database ``path`` (module docstring).

    Raises
    ------
    ValueError
        Unknown run, another mold's run, another Ts, no channel read throughout, or no usable cycles.
    """
    reader = RecordsReader(path)
    try:
        infos = [reader.run(int(r)) for r in run_ids]
        ids = list(mold.sensor_ids)
        per_run = []
        for info in infos:
            if info.sensor_ids != ids or info.heater_ids != list(mold.heater_ids):
                raise ValueError(f"records {path}: run {info.id} has sensors {info.sensor_ids} and heaters "
                                 f"{info.heater_ids}, the mold has {ids} and {list(mold.heater_ids)}")
            if abs(float(info.Ts_s) - Ts_s) > 1e-9:
                raise ValueError(f"records {path}: run {info.id} has Ts = {info.Ts_s} s, the ROM {Ts_s} s")
            c = reader.cycles(info.id)
            if c["t_s"].size < 2:
                raise ValueError(f"records {path}: run {info.id} has {c['t_s'].size} cycles")
            per_run.append(c)
    finally:
        reader.close()
    fitted = np.all(np.vstack([np.isfinite(c["readings_c"]) for c in per_run]), axis=0)
    if not fitted.any():
        raise ValueError(f"records {path}: no thermocouple was read at every cycle of runs {list(run_ids)}")
    segments: list[Segment] = []
    for c in per_run:
        t, y, u = c["t_s"], c["readings_c"], c["duties"]
        breaks = np.flatnonzero(np.abs(np.diff(t) - Ts_s) > GRID_TOLERANCE * Ts_s) + 1
        bounds = [0, *breaks.tolist(), t.size]
        for a, b in pairwise(bounds):
            if b - a >= 2:
                segments.append(Segment(t_s=t[a:b], readings_c=y[a:b], duties=u[a:b - 1]))
    if not segments:
        raise ValueError(f"records {path}: runs {list(run_ids)} have no two consecutive cycles one Ts apart")
    first = segments[0].readings_c[0]
    spread = float(np.ptp(first[fitted]))
    if spread <= REST_SPREAD_C and float(np.max(first[fitted])) <= REST_MAX_C:
        levels = np.where(fitted, first, np.nan)
        s0 = segments[0]
        segments[0] = Segment(t_s=s0.t_s, readings_c=s0.readings_c, duties=s0.duties, phase=s0.phase, at_rest=True)
        source = f"first cycle of run {infos[0].id} (at rest: spread {spread:.2f} C)"
    else:
        amb = float(mold.ambient_c if ambient_c is None else ambient_c)
        levels = np.where(fitted, amb, np.nan)
        source = (f"ambient {amb:g} C, no offsets (the first cycle is not at rest: spread {spread:.2f} C, "
                  f"hottest {float(np.max(first[fitted])):.1f} C)")
    return RecordsDataSet(segments=segments, fitted=fitted, levels_c=levels, levels_source=source,
                          runs=tuple(i.id for i in infos))
