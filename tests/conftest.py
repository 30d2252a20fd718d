"""Shared fixtures: the reference mold and small plants."""
from __future__ import annotations

import gc
import os
from collections.abc import Iterator

# one BLAS thread: the suite runs on 2 shared cores, where threaded BLAS makes small solves 20x slower
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest

from rtmd.mold import Mold, reference_mold


@pytest.fixture(autouse=True)
def _unfrozen_heap() -> Iterator[None]:
    """A test that runs ``Daemon.run`` freezes the heap, as the daemon process does once
    (``freeze_startup_heap``); the test process thaws it after the test, so that the objects of
    the later tests stay collectable."""
    yield
    if gc.get_freeze_count():
        gc.unfreeze()


@pytest.fixture(scope="session")
def mold() -> Mold:
    """The shipped reference mold definition."""
    return reference_mold()
