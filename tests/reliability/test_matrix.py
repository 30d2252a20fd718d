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


#: Cases that fail for a known, documented reason (docs/reliability.md, "Findings"), as
#: name -> reason; marked xfail (not strict). None now: the two wall-clock jump cases pass since the
#: control cycle and the supervision run on the event loop's monotonic clock (rtmd/daemon/schedule.py).
KNOWN_FAILING: dict[str, str] = {}


def _params() -> list:
    return [pytest.param(c, id=c.name, marks=pytest.mark.xfail(reason=KNOWN_FAILING[c.name], strict=False))
            if c.name in KNOWN_FAILING else pytest.param(c, id=c.name) for c in CASES]


@pytest.mark.parametrize("case", _params())
def test_fault_case(case: FaultCase, tmp_path: Path) -> None:
    r = run_case(case, MatrixSettings(workdir=tmp_path))
    assert r.passed, f"{case.name}: {r.failures}; measured {r}"
    assert r.records_ok
