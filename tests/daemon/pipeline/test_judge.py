"""Judge stage: the supervisor on the cycle's snapshot, its verdict turned into the later stages' masks."""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from rtmd.core.snapshot import N_HEATERS, N_TEMPERATURES, ChannelStatus
from rtmd.daemon.config import DaemonConfig, safety_settings_for
from rtmd.daemon.pipeline.judge import Judge, judgement, masks_from_alarms, supervision_input, usable
from rtmd.mold import load_mold
from rtmd.safety.alarms import Alarm, AlarmCode, Severity
from rtmd.safety.interlocks import SafetyVerdict, Supervisor

from .conftest import snapshot


def _verdict(**kw: Any) -> SafetyVerdict:
    base: dict[str, Any] = dict(t_s=1.0, heaters_off=False, safe_stop=False, masked_sensors=(), failed_sensors=(),
                                excluded_heaters=(), healthy_control=6, alarms=(), events=())
    return SafetyVerdict(**{**base, **kw})


def test_a_verdict_becomes_failed_sensors_and_heater_bounds() -> None:
    j = judgement(3.0, _verdict(failed_sensors=(1, 8), excluded_heaters=(6,)), N_TEMPERATURES, N_HEATERS)
    assert not j.tripped and list(np.flatnonzero(j.failed)) == [1, 8]
    assert list(np.flatnonzero(j.umax == 0)) == [6] and j.umax.sum() == N_HEATERS - 1
    assert judgement(3.0, _verdict(heaters_off=True), N_TEMPERATURES, N_HEATERS).tripped
    failed_eval = judgement(3.0, None, N_TEMPERATURES, N_HEATERS)
    assert failed_eval.tripped and failed_eval.verdict is None


def test_usable_is_the_station_status_and_the_verdict_together() -> None:
    snap = snapshot(status={2: ChannelStatus.OPEN})
    failed = np.zeros(N_TEMPERATURES, dtype=bool)
    failed[4] = True
    ok = usable(snap, failed)
    assert list(np.flatnonzero(~ok)) == [2, 4]


def test_masks_from_the_alarms_of_a_restore() -> None:
    sensors, heaters = ["T1", "T2", "T3"], ["U1", "U2"]
    alarms = [Alarm(AlarmCode.SENSOR_OPEN, Severity.ALARM, "T2", "open", 0.0),
              Alarm(AlarmCode.HEATER_OPEN, Severity.ALARM, "U2", "open", 0.0),
              Alarm(AlarmCode.BUS_LOSS, Severity.TRIP, None, "gone", 0.0)]
    failed, umax = masks_from_alarms(alarms, sensors, heaters)
    assert list(failed) == [False, True, False] and list(umax) == [1.0, 0.0]


class _Failing:
    def evaluate(self, inp: Any) -> SafetyVerdict:
        raise RuntimeError("broken interlock")


def test_the_judge_evaluates_at_strictly_increasing_times_even_when_an_evaluation_raises() -> None:
    cfg = DaemonConfig()
    mold = load_mold(cfg.mold.path)
    judge = Judge(Supervisor(safety_settings_for(cfg.safety, 1.0), mold))
    assert judge.due(0.0) and judge.last_t_s == -math.inf
    inp = supervision_input(10.0, snapshot(), duties=np.zeros(N_HEATERS), enabled=False, estimates_c=None,
                            runner=None, controlling=False)
    v = judge.evaluate(inp)
    assert judge.verdict is v and not judge.due(10.0) and judge.due(10.5)
    judge.supervisor = _Failing()  # type: ignore[assignment]
    with pytest.raises(RuntimeError, match="broken"):
        judge.evaluate(supervision_input(11.0, snapshot(), duties=np.zeros(N_HEATERS), enabled=False,
                                         estimates_c=None, runner=None, controlling=False))
    assert judge.verdict is None and not judge.due(11.0)  # a trip's heaters-off must not evaluate again


def test_the_reference_is_judged_only_while_the_controller_has_the_heaters() -> None:
    from rtmd.recipe import Recipe, RecipeRunner

    runner = RecipeRunner(Recipe.from_toml('name = "r"\n[[segments]]\nkind = "ramp"\nname = "up"\ntarget_c = 80.0\n'
                                           'rate_c_per_min = 6.0\n[[segments]]\nkind = "end"\n', source="t"))
    runner.start(0.0, 20.0)
    runner.advance(0.0, np.full(6, 20.0))
    auto = supervision_input(60.0, None, duties=np.zeros(N_HEATERS), enabled=False, estimates_c=None,
                             runner=runner, controlling=True)
    assert auto.reference_c == pytest.approx(26.0) and auto.in_ramp and auto.snapshot is None
    manual = supervision_input(60.0, None, duties=np.zeros(N_HEATERS), enabled=False, estimates_c=None,
                               runner=runner, controlling=False, stale="heartbeat stuck")
    assert manual.reference_c is None and manual.station_stale == "heartbeat stuck"
