"""The model_mismatch warning in closed loop (issue 16, item 6): quiet on the nominal plant, raised on a
perturbed one run with the nominal ROM. Each test is a whole S1/S2 run through the daemon's loop."""
from __future__ import annotations

import pytest

from rtmd.experiment.harness import BenchSettings, run_closed_loop
from rtmd.experiment.overrides import parse_plant_overrides
from rtmd.safety.alarms import AlarmCode

#: "Within a few hours of plant time" (issue 16): the window is 2 h, so at most one more.
MAX_RAISE_AFTER_START_S = 3 * 3600.0
#: The perturbed plant: softer steel, heaters 10 % under rated, offsets on three control sensors.
PERTURBED = ("k=33", "power=-10%", "offsets=0.4,0,-0.35,0,0.3,0")


def _mismatch_times(result) -> list[float]:
    return [float(a["t_s"]) for a in result.alarms if a.get("code") == AlarmCode.MODEL_MISMATCH.value]


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["S1", "S2"])
def test_quiet_on_the_nominal_plant(scenario: str) -> None:
    r = run_closed_loop(scenario, "symmetric", bench=BenchSettings())
    assert _mismatch_times(r) == []


@pytest.mark.slow
def test_raised_within_hours_on_a_perturbed_plant() -> None:
    """Heaters 10 % under rated are a model the ROM does not explain once the daemon is not told of
    them: with the heater power from the currents turned off, the warning comes within hours."""
    r = run_closed_loop("S1", "symmetric", overrides=parse_plant_overrides(list(PERTURBED)), bench=BenchSettings(),
                        model_config={"heater_power_from_currents": False})
    times = _mismatch_times(r)
    assert times, "model_mismatch was not raised on the perturbed plant"
    t0 = float(r.samples.t_s[0])
    assert times[0] - t0 <= MAX_RAISE_AFTER_START_S
    # a warning, never a trip: the run finished (run_closed_loop raises on a latched fault)
    assert r.daemon_summary is not None


@pytest.mark.slow
def test_quiet_on_that_plant_once_the_heaters_power_is_learnt_from_their_currents() -> None:
    """The same plant with the default configuration: the currents show the weak heaters, the
    observer is given the heat they really give, and the ROM explains the mold again."""
    r = run_closed_loop("S1", "symmetric", overrides=parse_plant_overrides(list(PERTURBED)), bench=BenchSettings())
    assert _mismatch_times(r) == []
