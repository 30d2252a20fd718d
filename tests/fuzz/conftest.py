"""Shared settings of the fuzz tests: reproducible (derandomized, no example database), bounded.

Every fuzz test is ``@fuzz(n)``: ``n`` examples drawn from a seed derived from the test itself
(``derandomize=True``), no database (CI sees the same examples on every run), a per-example
deadline so a hang fails as a hang. ``RTMD_FUZZ_SCALE`` multiplies every ``n`` for a deeper
local or nightly run (``RTMD_FUZZ_SCALE=50 pytest tests/fuzz``); the default keeps the whole
suite well under a minute on a loaded two-core machine.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from datetime import timedelta
from typing import Any

from hypothesis import HealthCheck, settings

__all__ = ["fuzz", "FUZZ_SCALE", "EXAMPLE_DEADLINE", "assert_clear"]

#: Multiplier of every test's example count (environment ``RTMD_FUZZ_SCALE``, default 1).
FUZZ_SCALE = max(1, int(os.environ.get("RTMD_FUZZ_SCALE", "1")))
#: Longest one example may take before hypothesis reports it (a hang, not a slow machine).
EXAMPLE_DEADLINE = timedelta(seconds=5)


def fuzz(max_examples: int, **overrides: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Hypothesis settings of a fuzz test: derandomized, no database, ``max_examples`` x scale."""
    return settings(derandomize=True, database=None, max_examples=max_examples * FUZZ_SCALE,
                    deadline=EXAMPLE_DEADLINE, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large, HealthCheck.filter_too_much],
                    **overrides)


def assert_clear(err: BaseException, *names: str) -> None:
    """The error message is non-empty and, when ``names`` are given, names at least one of them."""
    msg = str(err)
    assert msg.strip(), f"{type(err).__name__} with an empty message"
    if names:
        assert any(n in msg for n in names), f"message {msg!r} names none of {names}"
