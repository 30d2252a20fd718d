"""Fixtures of the command tests: the daemon's built components (tests/daemon/conftest.py) for the
tests that run ``rtmd ctl`` against a live control loop."""
from __future__ import annotations

from tests.daemon.conftest import components as components

__all__ = ["components"]
