"""The CAN path of the fault matrix: the daemon and the station's CAN node in one process on a virtual bus.

The fast tests check the generated configuration against the daemon's own rules; the slow ones run
each case (10-45 s of wall time at the CAN time scale of 10).
"""
from __future__ import annotations

from pathlib import Path

import pytest

from rtmd.daemon.config import load_config
from rtmd.daemon.service import check_time_scale
from rtmd.drivers.can import CAN_WATCHDOG_S
from rtmd.reliability.can_matrix import (
    CAN_CASES,
    CAN_LIVENESS_S,
    CAN_TIME_SCALE,
    can_case_by_name,
    can_daemon_config,
    run_can_case,
)

#: CAN cases that fail for a known, documented reason (docs/reliability.md), name -> reason (xfail, not strict).
KNOWN_FAILING: dict[str, str] = {}


def test_config_is_accepted_at_the_can_time_scale_and_refused_above_it(tmp_path: Path) -> None:
    cfg = load_config(can_daemon_config(tmp_path, "chan", {"liveness_s": CAN_LIVENESS_S}))
    assert cfg.station.backend == "can" and cfg.station.watchdog_timeout_s == CAN_WATCHDOG_S
    assert cfg.station.options["liveness_s"] == CAN_LIVENESS_S and cfg.station.options["interface"] == "virtual"
    check_time_scale(cfg, CAN_TIME_SCALE)  # the daemon's own floor: the 10 s watchdog is >= 1 s of wall time
    with pytest.raises(ValueError, match="watchdog"):
        check_time_scale(cfg, 2 * CAN_TIME_SCALE)


def test_case_names_are_unique_and_distinct_from_the_modbus_matrix() -> None:
    from rtmd.reliability.cases import CASES

    names = [c.name for c in CAN_CASES]
    assert len(set(names)) == len(names) and not set(names) & {c.name for c in CASES}
    assert all(can_case_by_name(n).name == n for n in names)
    with pytest.raises(ValueError, match="known: can_tc_open"):
        can_case_by_name("nope")


#: Cases whose fault ends python-can's receive thread with the bus's error (the bus shut down under
#: it: that is the fault, and the driver names it, tests/drivers/test_can.py); pytest warns of it.
RECEIVE_ENDS = frozenset({"can_bus_down"})


def _params() -> list:
    def marks(name: str) -> list:
        out = [pytest.mark.xfail(reason=KNOWN_FAILING[name], strict=False)] if name in KNOWN_FAILING else []
        if name in RECEIVE_ENDS:
            out.append(pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning"))
        return out
    return [pytest.param(c, id=c.name, marks=marks(c.name)) for c in CAN_CASES]


@pytest.mark.slow
@pytest.mark.parametrize("case", _params())
def test_can_fault_case(case, tmp_path: Path) -> None:
    r = run_can_case(case, workdir=tmp_path)
    assert r.passed, f"{case.name}: {r.failures}; measured {r}"
