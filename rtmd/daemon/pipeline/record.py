"""Record: what one control cycle leaves behind: its records row, its log line and its metrics.

:class:`CycleOutcome` gathers the hand-offs of the stages; :func:`cycle_record` is the row of the
run's records (:class:`~rtmd.daemon.records.CycleRecord`), :func:`cycle_log_fields` the fields of
the ``control_cycle`` log line, :func:`publish_cycle` the per-cycle metrics.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rtmd.daemon.metrics import DaemonMetrics, saturated_fraction
from rtmd.daemon.pipeline.actuate import Actuation
from rtmd.daemon.pipeline.observe import Observation
from rtmd.daemon.pipeline.plan import Plan
from rtmd.daemon.pipeline.read import Reading
from rtmd.daemon.records import CycleRecord
from rtmd.estimation.field import FieldEstimate

__all__ = ["CycleOutcome", "cycle_log_fields", "cycle_record", "publish_cycle"]

#: Decimals of the recorded cavity surface (temperatures and their std), C: 1 mK, far below its error.
FIELD_RECORD_DECIMALS = 3
#: Decimals of the ``control_cycle`` log line: time s, reference C, readings C, duties, milliseconds.
_LOG_DECIMALS = {"t_s": 3, "reference_c": 2, "readings_c": 1, "duty": 4, "ms": 3}


@dataclass(frozen=True)
class CycleOutcome:
    """One control cycle, stage by stage.

    Attributes
    ----------
    cycle : the run's cycle number.
    mode : the mode after the write (:class:`~rtmd.daemon.modes.Mode` value).
    reading, observation, plan, actuation : the stages' hand-offs.
    cycle_time_s : wall time from the read to the end of the write, s.
    alarms : the active alarm keys and messages, sorted.
    wall : UNIX time of the record, s (NaN: not recorded).
    field : the estimated cavity surface of this cycle (None without a field map).
    """

    cycle: int
    mode: str
    reading: Reading
    observation: Observation
    plan: Plan
    actuation: Actuation
    cycle_time_s: float
    alarms: Sequence[str]
    wall: float
    field: FieldEstimate | None = None


def cycle_record(o: CycleOutcome) -> CycleRecord:
    """The cycle's row of the run's records."""
    st, res, snap = o.plan.recipe_state, o.plan.result, o.reading.snapshot
    return CycleRecord(
        cycle=o.cycle, t_s=o.reading.t_s, mode=o.mode,
        segment_index=None if st is None else st.segment_index,
        segment_name=None if st is None else st.segment_name,
        reference_c=None if st is None else st.reference_c,
        readings_c=o.observation.readings_c.tolist(), status=[int(s) for s in snap.status],
        estimates_c=o.observation.estimate.temperatures_c.tolist(), duties=o.actuation.duties.tolist(),
        solver_status=None if res is None else res.status, solve_time_s=None if res is None else res.solve_time_s,
        cycle_time_s=o.cycle_time_s, alarms=list(o.alarms), degree_of_cure=snap.extra.get("degree_of_cure"),
        wall=o.wall, field_c=None if o.field is None else _rounded(o.field.temperatures_c),
        field_std_c=None if o.field is None or o.field.std_c is None else _rounded(o.field.std_c))


def _rounded(values_c: Any) -> list[float]:
    """A surface field for the records, to :data:`FIELD_RECORD_DECIMALS` (its JSON stays ~3.5 kB a cycle)."""
    return [float(v) for v in np.round(np.asarray(values_c, dtype=float), FIELD_RECORD_DECIMALS)]


def cycle_log_fields(o: CycleOutcome, n_control: int) -> dict[str, Any]:
    """The fields of the cycle's ``control_cycle`` log line (the first ``n_control`` readings: the control sensors)."""
    st, res, d = o.plan.recipe_state, o.plan.result, _LOG_DECIMALS
    obs, u = o.observation, o.actuation.duties
    return {
        "t_s": round(o.reading.t_s, d["t_s"]), "mode": o.mode,
        "segment": None if st is None else st.segment_name,
        "reference_c": None if st is None else round(st.reference_c, d["reference_c"]),
        "readings_c": [None if not v else round(float(r), d["readings_c"])
                       for r, v in zip(obs.readings_c[:n_control], obs.usable[:n_control], strict=True)],
        "duty_mean": round(float(np.mean(u)), d["duty"]),
        "saturated": round(saturated_fraction(u), d["duty"]),
        "solver": None if res is None else res.status,
        "solve_ms": None if res is None else round(res.solve_time_s * 1e3, d["ms"]),
        "cycle_ms": round(o.cycle_time_s * 1e3, d["ms"]),
    }


def publish_cycle(metrics: DaemonMetrics, obs: Observation, cycle_time_s: float, reference_c: float | None,
                  wall: float) -> None:
    """The per-cycle metrics: cycle time (s) and count, last success (UNIX s), readings (masked), estimates,
    reference (C)."""
    metrics.cycle.observe(cycle_time_s)
    metrics.cycles.inc()
    metrics.last_success.set(wall)
    metrics.set_readings(obs.readings_c, ~obs.usable)
    metrics.set_estimates(obs.estimate.temperatures_c)
    if reference_c is not None:
        metrics.reference.set(reference_c)
