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


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_fault_case(case: FaultCase, tmp_path: Path) -> None:
    r = run_case(case, MatrixSettings(workdir=tmp_path))
    assert r.passed, f"{case.name}: {r.failures}; measured {r}"
    assert r.records_ok
