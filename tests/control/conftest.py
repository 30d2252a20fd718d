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
