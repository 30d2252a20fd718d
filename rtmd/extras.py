"""Optional dependencies: imported where a command needs them, with a clear error naming the extra.

The daemon's own install (``pip install rtmd``) has no GPL or plotting dependency; the simulator's
factorization and the progress bars come with ``rtmd[sim]`` (cvxopt, rich), the figures with
``rtmd[plots]`` (matplotlib). ``rtmd run``, ``check-config`` and ``ctl`` import none of them.
"""
from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["MissingExtraError", "EXTRA_OF", "require_extra"]

#: The extra that installs each optional top-level package (pyproject.toml [project.optional-dependencies]).
EXTRA_OF = {"cvxopt": "sim", "rich": "sim", "matplotlib": "plots"}


class MissingExtraError(ValueError):
    """A feature needs an optional package that is not installed (a user error: install the extra)."""


def require_extra(module: str, feature: str) -> ModuleType:
    """Import ``module`` (e.g. ``"rich.progress"``) for ``feature``; say which extra to install if missing.

    Raises
    ------
    MissingExtraError
        The module's package is not installed: the message names the feature and ``pip install 'rtmd[EXTRA]'``.
    """
    top = module.split(".")[0]
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if top not in EXTRA_OF:
            raise
        raise MissingExtraError(f"{feature} needs {top}, which is not installed: pip install 'rtmd[{EXTRA_OF[top]}]' "
                                f"({exc})") from None
