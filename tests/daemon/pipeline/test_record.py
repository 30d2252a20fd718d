"""Record stage: a cycle's records row and log line from the stages' hand-offs."""
from __future__ import annotations

import numpy as np

from rtmd.control.base import ControlResult
from rtmd.core.snapshot import N_HEATERS, N_TEMPERATURES, ChannelStatus
from rtmd.daemon.pipeline.actuate import Actuation
from rtmd.daemon.pipeline.observe import Observation
from rtmd.daemon.pipeline.plan import DutySource, Plan
from rtmd.daemon.pipeline.read import Reading
from rtmd.daemon.pipeline.record import CycleOutcome, cycle_log_fields, cycle_record
from rtmd.estimation.estimate import ObserverEstimate

from .conftest import snapshot


def _outcome() -> CycleOutcome:
    snap = snapshot(status={3: ChannelStatus.OPEN})
    est = ObserverEstimate(x_m=np.zeros(2), dx_m=np.zeros(2), y_rise_k=np.full(N_TEMPERATURES, 5.0), ambient_c=20.0,
                           perturbation=np.zeros(1), innovation_c=np.zeros(6), valid=np.ones(6, bool))
    usable = np.ones(N_TEMPERATURES, bool)
    usable[3] = False
    duties = np.linspace(0.0, 0.95, N_HEATERS)
    res = ControlResult(duties=duties, status="solved", iterations=7, solve_time_s=0.0021, predicted_c=None,
                        cost=1.0, fallback=False)
    return CycleOutcome(cycle=4, mode="auto", reading=Reading(200.0, snap),
                        observation=Observation(200.0, est, snap.temperatures_c, usable, 1),
                        plan=Plan(duties, DutySource.CONTROLLER, None, res),
                        actuation=Actuation(200.0, duties, True, True), cycle_time_s=0.0123456,
                        alarms=("sensor_open:T4",), wall=1.7e9)


def test_the_record_row_carries_every_stage() -> None:
    rec = cycle_record(_outcome())
    assert (rec.cycle, rec.t_s, rec.mode, rec.wall) == (4, 200.0, "auto", 1.7e9)
    assert rec.readings_c[0] == 20.0 and rec.status[3] == int(ChannelStatus.OPEN)
    assert rec.estimates_c is not None and rec.estimates_c[0] == 25.0  # ambient 20 C + 5 K rise
    assert rec.duties[-1] == 0.95 and rec.solver_status == "solved" and rec.solve_time_s == 0.0021
    assert list(rec.alarms) == ["sensor_open:T4"] and rec.segment_name is None


def test_the_log_line_masks_unusable_readings_and_rounds() -> None:
    f = cycle_log_fields(_outcome(), n_control=6)
    assert f["readings_c"] == [20.0, 21.0, 22.0, None, 24.0, 25.0]
    assert f["cycle_ms"] == 12.346 and f["solve_ms"] == 2.1
    assert f["duty_mean"] == round(0.95 / 2, 4) and f["mode"] == "auto"
