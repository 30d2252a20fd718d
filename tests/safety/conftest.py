"""Fixtures for the safety tests: a warm closed-loop run to start each fault from."""
from __future__ import annotations

import copy
from dataclasses import dataclass

import pytest

from rtmd.mold import Mold, reference_mold
from rtmd.safety.interlocks import Supervisor
from rtmd.safety.settings import SafetySettings

from .bench import S1, StationBench

#: Plant seconds of S1 run before a fault is injected: mid-ramp, longer than the runaway window.
WARM_S = 1000.0


@dataclass
class Warm:
    """State of a bench and its supervisor after WARM_S of a normal S1 run."""

    plant_state: dict
    bench_attrs: dict
    supervisor_state: dict

    def restore(self, settings: SafetySettings | None = None) -> tuple[StationBench, Supervisor]:
        """A fresh bench and supervisor continuing the warm run."""
        bench = StationBench(profile=S1)
        bench.plant.set_state(copy.deepcopy(self.plant_state))
        for k, v in copy.deepcopy(self.bench_attrs).items():
            setattr(bench, k, v)
        sv = Supervisor(settings or SafetySettings(), reference_mold())
        sv.set_state(copy.deepcopy(self.supervisor_state))
        return bench, sv


@pytest.fixture(scope="session")
def mold() -> Mold:
    """The shipped reference mold (the safety tests do not depend on a top-level conftest)."""
    return reference_mold()


@pytest.fixture(scope="session")
def warm() -> Warm:
    """A normal S1 run at the coarse resolution, 1 s ticks, stopped mid-ramp at WARM_S."""
    bench = StationBench(profile=S1)
    sv = Supervisor(SafetySettings(), reference_mold())
    verdicts = bench.run(sv, WARM_S)
    assert not any(v.alarms for v in verdicts), "the warm-up run must be alarm-free"
    attrs = {k: getattr(bench, k) for k in ("t", "duties", "enabled", "_heartbeat", "_power_log", "last_readings")}
    return Warm(bench.plant.get_state(), attrs, sv.get_state())


