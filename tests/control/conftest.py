"""Fixtures for controller tests: a synthetic lumped-network ROM of the reference mold."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.experiment.synthetic import synthetic_rom
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold


@pytest.fixture(scope="session")
def rom(mold: Mold) -> AugmentedModel:
    """Synthetic stable ROM with the reference mold's 20 heaters and 14 outputs."""
    return synthetic_rom(mold)


@pytest.fixture()
def rng() -> np.random.Generator:
    """A seeded generator (tests draw independent numbers from it)."""
    return np.random.default_rng(12345)


def synthetic_estimate(model: AugmentedModel, *, mean_k: float, std_k: float, seed: int) -> tuple[object, np.ndarray]:
    """An observer posterior of random ROM states (rises ``mean_k`` +- ``std_k`` K, no perturbation)
    and the readings it explains (C, ambient 23): a state for controller tests."""
    from rtmd.estimation.observer import ObserverEstimate

    n_y = model.n_outputs
    x = np.random.default_rng(seed).normal(mean_k, std_k, model.n_states)
    x[model.n_states - model.n_perturbations:] = 0.0
    est = ObserverEstimate(x_m=x, dx_m=np.zeros_like(x), y_rise_k=model.C_m @ x, ambient_c=23.0,
                           perturbation=np.zeros(model.n_perturbations), innovation_c=np.zeros(n_y),
                           valid=np.ones(n_y, bool))
    return est, model.C_m @ x + 23.0
