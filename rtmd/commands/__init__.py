"""Subcommands of the rtmd CLI, one module each (discovered by rtmd.cli)."""
from __future__ import annotations

__all__ = ["EXIT_USER_ERROR"]

#: Exit status for a user error (bad input, refused model, bad config).
EXIT_USER_ERROR = 2
