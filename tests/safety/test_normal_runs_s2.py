"""No false alarms on S2-like molding runs (dry preform, injection at 90 C, ramp to 185 C); see test_normal_runs."""
from __future__ import annotations

import pytest

from .bench import S2
from .test_normal_runs import S2_SHORT, _assert_quiet, _run


def test_s2_like_run_with_injection_has_no_alarm():
    bench, verdicts = _run(S2_SHORT, molding=True, injection_s=3400.0)
    _assert_quiet(bench, verdicts)
    assert bench.plant.cavity_fill_fraction() == pytest.approx(1.0)


@pytest.mark.slow
def test_full_s2_has_no_alarm():
    _assert_quiet(*_run(S2, molding=True, injection_s=6000.0))
