"""No false alarms on normal runs of this mold: S1- and S2-like, ramps at saturation, the injection.

The plant (coarse resolution) runs closed loop under a proportional controller
that follows 2 C/min ramps with its duty clipped at 1 (it saturates on the
ramp to 180 C, where full power gives only ~2.2 C/min); the supervisor sees the
emulated station at 1 s ticks. The short profiles keep each test in seconds;
the full S1 and S2 are marked slow.
"""
from __future__ import annotations

import pytest

from rtmd.mold import reference_mold
from rtmd.safety.interlocks import Supervisor
from rtmd.safety.settings import SafetySettings

from .bench import S1, Profile, StationBench

#: S1-like, shortened holds: ramp to 120, hold to 4000 s, ramp to 180 (saturating), hold to 6600 s.
S1_SHORT = Profile(((4000.0, 120.0), (6600.0, 180.0)), 23.0, 6600.0)
#: S2-like, shortened: ramp to 120, injection 3400..4000 s at 90 C, ramp to 185, hold to 6600 s.
S2_SHORT = Profile(((4000.0, 120.0), (6600.0, 185.0)), 23.0, 6600.0)
#: Heater power factor that makes the ramp to 180 C saturate (full power ~1.9 C/min there).
SATURATING_POWER_SCALE = 0.9
S2_UNFITTED = tuple(f"T{i}" for i in range(7, 15))


def _run(profile: Profile, *, molding: bool, injection_s: float | None = None, power_scale: float = 1.0):
    if molding:
        bench = StationBench(profile=profile, cavity="dry_preform", injection_s=injection_s, fitted=tuple(range(6)))
        sv = Supervisor(SafetySettings(unfitted_channels=S2_UNFITTED), reference_mold())
    else:
        bench = StationBench(profile=profile, power_scale=power_scale)
        sv = Supervisor(SafetySettings(), reference_mold())
    verdicts = bench.run(sv, profile.end_s)
    return bench, verdicts


def _assert_quiet(bench, verdicts):
    raised = [(e.t_s, e.alarm.code.value, e.alarm.source, e.alarm.message) for v in verdicts for e in v.events]
    assert raised == [], f"false alarms on a normal run: {raised[:5]}"
    assert not any(v.heaters_off for v in verdicts)


def test_s1_like_run_has_no_alarm_including_saturated_ramp():
    # heaters at 90 % of rated (supply 5 % low): the 2 C/min ramp to 180 C runs at full duty
    bench, verdicts = _run(S1_SHORT, molding=False, power_scale=SATURATING_POWER_SCALE)
    _assert_quiet(bench, verdicts)
    # the run really saturated (minutes at full duty) and really reached the hold
    assert bench.saturated_ticks > 300
    assert bench.plant.readings()[:6].mean() == pytest.approx(180.0, abs=3.0)


@pytest.mark.slow
def test_full_s1_has_no_alarm():
    _assert_quiet(*_run(S1, molding=False))
