"""Pydantic validation errors as the messages rtmd prints: the one formatter of every input file.

A file's errors become a title line (``invalid configuration FILE:``) and one line per error,
``  key.path: reason``, the key path as the file writes it (a key TOML would not write bare is
quoted, so a stray space or an empty key stays visible) and the reason without pydantic's
``Value error, `` prefix. A caller with its own key layout (a recipe's segment list) passes its own
:data:`Describe`, built from :func:`key_path` and :func:`error_reason`.
"""
from __future__ import annotations

import re
from collections.abc import Callable, Sequence

from pydantic import ValidationError
from pydantic_core import ErrorDetails

__all__ = ["BARE_KEY", "ROOT", "Describe", "describe_error", "error_reason", "format_validation_error", "key_path",
           "key_text"]

#: A key TOML writes bare; any other key is quoted in messages so it stays visible.
BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
#: Where an error without a key path (a check across several keys) is reported.
ROOT = "<root>"
#: pydantic's prefix of the message of a ValueError raised by a validator.
_VALUE_ERROR_PREFIX = "Value error, "

#: (key path, reason) of one pydantic error.
Describe = Callable[[ErrorDetails], tuple[str, str]]


def key_text(part: str | int) -> str:
    """One component of a key path as a message shows it: quoted unless a TOML bare key or a list index."""
    text = str(part)
    return text if isinstance(part, int) or BARE_KEY.fullmatch(text) else repr(text)


def key_path(loc: Sequence[str | int]) -> str:
    """A pydantic error location as a dotted key path (``heaters.3.rated_power_w``); "" for none."""
    return ".".join(key_text(p) for p in loc)


def error_reason(error: ErrorDetails) -> str:
    """The reason of one pydantic error, without the ``Value error, `` prefix of a validator's ValueError."""
    return error["msg"].removeprefix(_VALUE_ERROR_PREFIX)


def describe_error(error: ErrorDetails) -> tuple[str, str]:
    """(key path or :data:`ROOT`, reason) of one pydantic error."""
    return key_path(error["loc"]) or ROOT, error_reason(error)


def format_validation_error(err: ValidationError, title: str, *, prefix: str = "",
                            describe: Describe = describe_error) -> str:
    """``title`` then one line ``  PREFIX<key path>: reason`` per error of ``err`` (``  reason`` when
    ``describe`` gives no key path)."""
    lines = [title]
    for error in err.errors():
        where, reason = describe(error)
        lines.append(f"  {prefix}{where}: {reason}" if where else f"  {reason}")
    return "\n".join(lines)
