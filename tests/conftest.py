"""Shared fixtures: the reference mold and small plants."""
from __future__ import annotations

import os

# one BLAS thread: the suite runs on 2 shared cores, where threaded BLAS makes small solves 20x slower
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest

from rtmd.mold import Mold, reference_mold


@pytest.fixture(scope="session")
def mold() -> Mold:
    """The shipped reference mold definition."""
    return reference_mold()
