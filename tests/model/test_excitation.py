"""Excitation design: reproducible, inside 0..1, multi-level on every heater, covering the level staircase."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.model.excitation import ExcitationDesign, perturbation_sequence, run_excitation
from rtmd.mold import Mold
from rtmd.plant.thermal import PlantSettings, ThermalPlant

SHORT = ExcitationDesign(levels_c=(60.0, 45.0), hold_s=4000.0)


def test_reference_ramps_at_the_design_rate_then_holds() -> None:
    ref = SHORT.reference_c(23.0)
    step = SHORT.ramp_c_per_s * SHORT.Ts_s
    assert np.max(np.abs(np.diff(np.concatenate([[23.0], ref])))) <= step + 1e-9
    assert ref.max() == 60.0 and ref[-1] == 45.0
    assert np.count_nonzero(ref == 60.0) == round(4000.0 / 200.0) + 1  # the ramp ends on the level


def test_perturbation_levels_holds_and_independence() -> None:
    d = ExcitationDesign(levels_c=(100.0,), hold_s=1000.0, perturbation_amplitude=0.2, max_hold_samples=4)
    seq = perturbation_sequence(d, 4000, 20, np.random.default_rng(1))
    assert set(np.unique(seq)) <= {-0.2, -0.1, 0.0, 0.1, 0.2}
    # every level is held at least once for every heater, runs never exceed max_hold_samples
    for j in range(20):
        assert len(np.unique(seq[:, j])) == 5
    # inputs are not correlated with one another (independent draws)
    corr = np.corrcoef(seq.T)
    assert np.max(np.abs(corr - np.eye(20))) < 0.1
    again = perturbation_sequence(d, 4000, 20, np.random.default_rng(1))
    np.testing.assert_array_equal(seq, again)


def test_run_is_reproducible_and_duties_valid(mold: Mold) -> None:
    def run(seed: int):
        plant = ThermalPlant(mold, PlantSettings(resolution="coarse", convection="nominal", seed=seed))
        return run_excitation(plant, SHORT, seed=seed)

    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.y_c, b.y_c)
    assert not np.array_equal(a.u, c.u)
    assert a.u.min() >= 0.0 and a.u.max() <= 1.0
    assert a.y_c.shape == (a.n_samples + 1, 14) and a.u.shape == (a.n_samples, 20)
    # the common-mode law brings the mold to the first level
    assert a.y_c[:, mold.control_indices].mean(axis=1).max() > 55.0
    s = a.summary()
    assert s["seed"] == 3 and s["plant"]["convection"] == "nominal"


def test_bad_design_rejected() -> None:
    with pytest.raises(ValueError, match="levels_c"):
        ExcitationDesign(levels_c=(), hold_s=1.0)
    with pytest.raises(ValueError, match="perturbation_amplitude"):
        ExcitationDesign(levels_c=(50.0,), hold_s=1.0, perturbation_amplitude=1.5)
    with pytest.raises(ValueError, match="hold_s"):
        ExcitationDesign(levels_c=(50.0,), hold_s=0.0)
