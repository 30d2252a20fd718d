"""The floor of a whole ramp on the plant (rtmd.experiment.ramp_floor): each schedule is best at its
own objective, the superposition it was optimised on holds on the plant run, and bad ramps are refused."""
from __future__ import annotations

import json

import numpy as np
import pytest

from rtmd.experiment.floor import run_floor, write_floor_json
from rtmd.experiment.ramp_floor import RampCase, ramp_floor_markdown, ramp_floors

#: A short ramp on the coarse plant (2 C/min, 3 control periods), so the pulse runs stay quick.
CASE = RampCase("test ramp 100 -> 120 C", 100.0, 120.0, 2.0)


@pytest.fixture(scope="module")
def floors():
    return {f.objective: f for f in ramp_floors(CASE, resolution="coarse")}


@pytest.mark.slow
def test_each_schedule_is_best_at_what_it_minimises(floors) -> None:
    s, p, c = floors["surface"].figures, floors["points"].figures, floors["control"].figures
    # on the plant run (not only on the model it was optimised on)
    assert s.surface_rms_c < p.surface_rms_c < c.surface_rms_c
    assert p.points_rms_c < s.points_rms_c
    assert c.control_rms_c < p.control_rms_c and c.control_rms_c < s.control_rms_c
    # the surface mean follows the recipe when the surface is the objective
    assert s.mean_error_rms_c < 0.2
    for f in floors.values():
        assert f.figures.superposition_error_c < 0.5  # the linear model the schedule was chosen on
        U = np.asarray(f.duties)
        assert U.shape == (f.n_preview + f.n_ramp + f.n_hold, 20)
        assert np.all((U >= 0.0) & (U <= 1.0))
        assert f.n_ramp == 3  # 20 C at 2 C/min over 200 s periods


@pytest.mark.slow
def test_the_floor_page_and_json_carry_the_whole_ramps(floors, tmp_path) -> None:
    md = ramp_floor_markdown(list(floors.values()))
    assert "### test ramp 100 -> 120 C" in md and md.count("| the ") == 3
    holds = run_floor((120.0,), resolution="coarse", ramp_c_per_min=None)
    path = tmp_path / "floor.json"
    write_floor_json(holds, path, whole_ramps=list(floors.values()))
    doc = json.loads(path.read_text())
    assert len(doc["holds"]) == 1 and len(doc["whole_ramps"]) == 3
    assert doc["whole_ramps"][0]["figures"]["surface_rms_c"] == floors["surface"].figures.surface_rms_c
    write_floor_json(holds, path)  # without whole ramps: the list of holds, as before
    assert isinstance(json.loads(path.read_text()), list)


def test_a_ramp_that_does_not_rise_or_a_period_off_the_samples_is_refused() -> None:
    with pytest.raises(ValueError, match="must rise"):
        ramp_floors(RampCase("down", 120.0, 100.0, 2.0), resolution="coarse")
    with pytest.raises(ValueError, match="not a multiple"):
        ramp_floors(CASE, resolution="coarse", Ts_s=205.0)
    with pytest.raises(ValueError, match="objective"):
        ramp_floors(CASE, ("corners",), resolution="coarse")  # type: ignore[arg-type]
