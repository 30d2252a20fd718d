"""Judge: the safety layer's verdict on the cycle's snapshot, before the observer or the controller use it.

:func:`supervision_input` builds what the :class:`~rtmd.safety.interlocks.Supervisor` judges (the
snapshot and the duties in force over the interval ending now); :class:`Judge` evaluates it at
strictly increasing plant times (a second evaluation at the same instant returns the verdict in
force); :func:`judgement` turns a verdict into the masks the later stages use: the sensors the
safety layer failed and the per-heater duty bound Umax (0: an excluded open heater).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rtmd.drivers.station import InputSnapshot
from rtmd.recipe import RecipeRunner
from rtmd.safety.alarms import Alarm, AlarmCode
from rtmd.safety.interlocks import SENSOR_FAULT_CODES, SafetyVerdict, SupervisionInput, Supervisor

__all__ = ["Judge", "Judgement", "judgement", "masks_from_alarms", "supervision_input", "usable"]


@dataclass(frozen=True)
class Judgement:
    """What the safety layer lets the rest of the cycle use.

    Attributes
    ----------
    t_s : plant time of the verdict, s.
    verdict : the supervisor's verdict (None: its evaluation failed, which is a trip).
    failed : (n_channels,) channels the safety layer failed (masked from observer, soak and controller).
    umax : (n_heaters,) per-heater upper duty bound, 0..1 (0: excluded open heater).
    tripped : heaters off: the verdict trips (or the evaluation failed).
    """

    t_s: float
    verdict: SafetyVerdict | None
    failed: NDArray[np.bool_]
    umax: NDArray[np.float64]
    tripped: bool


def judgement(t_s: float, verdict: SafetyVerdict | None, n_channels: int, n_heaters: int) -> Judgement:
    """The masks of ``verdict`` (None: the evaluation failed: nothing failed, no bound, tripped)."""
    failed = np.zeros(n_channels, dtype=bool)
    if verdict is None:
        return Judgement(t_s=t_s, verdict=None, failed=failed, umax=np.ones(n_heaters), tripped=True)
    failed[list(verdict.failed_sensors)] = True
    return Judgement(t_s=t_s, verdict=verdict, failed=failed, umax=np.asarray(verdict.umax, dtype=float),
                     tripped=bool(verdict.heaters_off))


def usable(snapshot: InputSnapshot, failed: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(n_channels,) readings the cycle may use: the station says OK and the safety layer has not failed them."""
    return np.asarray(snapshot.valid_mask(), dtype=bool) & ~failed


def masks_from_alarms(alarms: Sequence[Alarm], sensor_ids: Sequence[str], heater_ids: Sequence[str]
                      ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Failed channels and per-heater Umax from the supervisor's active alarms (after a reset or a restore)."""
    failed = np.zeros(len(sensor_ids), dtype=bool)
    umax = np.ones(len(heater_ids))
    for a in alarms:
        if a.source is None:
            continue
        if a.code in SENSOR_FAULT_CODES and a.source in sensor_ids:
            failed[list(sensor_ids).index(a.source)] = True
        elif a.code is AlarmCode.HEATER_OPEN and a.source in heater_ids:
            umax[list(heater_ids).index(a.source)] = 0.0
    return failed, umax


def supervision_input(t_s: float, snapshot: InputSnapshot | None, *, duties: NDArray[np.float64], enabled: bool,
                      estimates_c: NDArray[np.float64] | None, runner: RecipeRunner | None, controlling: bool,
                      stale: str | None = None) -> SupervisionInput:
    """What the supervisor judges at ``t_s``.

    Parameters
    ----------
    snapshot : the station's inputs (None: the read failed).
    duties, enabled : the duties (0..1) and the enable written last: in force over the interval ending now.
    estimates_c : the observer's virtual-node estimates, C (the auxiliary channels), or None.
    runner : the run's recipe, if any; its reference (C) is judged only while ``controlling`` (auto,
        paused) and not in a bake-out (a fixed low duty: no deviation to judge).
    stale : the driver's reason for refusing the read as stale (``station_stale`` at once).
    """
    ref, in_ramp = None, False
    if runner is not None and controlling and not runner.state.finished:
        st = runner.state
        ref = runner.reference_at(t_s) if t_s >= st.t_s else st.reference_c
        in_ramp = st.segment_kind == "ramp"
        if st.segment_kind == "bakeout":
            ref = None
    return SupervisionInput(t_s=t_s, snapshot=snapshot, duties=np.array(duties, dtype=float), enabled=enabled,
                            estimates_c=estimates_c, reference_c=ref, in_ramp=in_ramp, station_stale=stale)


class Judge:
    """The supervisor, evaluated at strictly increasing plant times.

    Parameters
    ----------
    supervisor : the safety layer (:class:`~rtmd.safety.interlocks.Supervisor`).
    """

    def __init__(self, supervisor: Supervisor) -> None:
        self.supervisor = supervisor
        #: plant time of the last evaluation, s (-inf before the first)
        self.last_t_s = -math.inf
        #: the verdict in force (None before the first evaluation, or after one that failed)
        self.verdict: SafetyVerdict | None = None

    def due(self, t_s: float) -> bool:
        """Whether ``t_s`` is after the last evaluation (the supervisor needs strictly increasing time)."""
        return t_s > self.last_t_s

    def evaluate(self, inp: SupervisionInput) -> SafetyVerdict:
        """Evaluate every interlock on ``inp`` (its time after the last evaluation: :meth:`due`).

        The time counts as evaluated even when the evaluation raises (a trip's own heaters-off must
        not evaluate, and fail, again).

        Raises
        ------
        Exception
            Whatever the supervisor raises; the verdict in force is then None.
        """
        self.last_t_s = inp.t_s
        try:
            self.verdict = self.supervisor.evaluate(inp)
        except Exception:
            self.verdict = None
            raise
        return self.verdict
