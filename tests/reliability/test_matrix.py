"""The fault matrix as slow tests: each case runs the station and the daemon as processes over Modbus TCP.

About 15-40 s of wall time per case at the matrix's time scale (the whole matrix well within
20 minutes on 2 cores). A failure message carries the measured outcome and where the logs are.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from rtmd.reliability.cases import CASES, FaultCase
from rtmd.reliability.runner import MatrixSettings, run_case

pytestmark = pytest.mark.slow


#: Cases that fail for a known, documented reason (docs/reliability.md, "Findings"): APScheduler 3
#: computes its interval triggers from the wall clock, so a wall-clock step stops (back) or
#: misfires (forward) the control and supervision jobs. Not strict: the forward jump sometimes
#: lands between two jobs and passes.
KNOWN_FAILING = {
    "clock_jump_forward": "the schedule follows the wall clock (APScheduler 3 interval triggers)",
    "clock_jump_back": "the schedule follows the wall clock (APScheduler 3 interval triggers)",
}


def _params() -> list:
    return [pytest.param(c, id=c.name, marks=pytest.mark.xfail(reason=KNOWN_FAILING[c.name], strict=False))
            if c.name in KNOWN_FAILING else pytest.param(c, id=c.name) for c in CASES]


@pytest.mark.parametrize("case", _params())
def test_fault_case(case: FaultCase, tmp_path: Path) -> None:
    r = run_case(case, MatrixSettings(workdir=tmp_path))
    assert r.passed, f"{case.name}: {r.failures}; measured {r}"
    assert r.records_ok
