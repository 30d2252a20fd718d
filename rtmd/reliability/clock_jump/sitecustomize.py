"""Wall-clock jump for one process (the reliability matrix's clock-jump cases).

Put this folder on ``PYTHONPATH`` and set ``RTMD_RELIABILITY_CLOCK_JUMP_FILE`` to a path: once
that file exists, ``time.time()``, ``datetime.datetime.now()`` and ``utcnow()`` in the process
run ahead (or behind, negative) by the number of seconds the file holds, as after a step of the
system clock; ``time.monotonic()`` is untouched, as on a real system. The file is looked at
every :data:`CHECK_PERIOD_S` of monotonic time. Without the variable this module does nothing.
"""
from __future__ import annotations

import datetime as _datetime
import os
import time as _time

__all__ = ["CHECK_PERIOD_S", "wall_offset_s"]

#: Monotonic seconds between two looks at the jump file.
CHECK_PERIOD_S = 0.05
_PATH = os.environ.get("RTMD_RELIABILITY_CLOCK_JUMP_FILE")
_state = {"next": 0.0, "offset": 0.0}
_real_time = _time.time
_RealDatetime = _datetime.datetime


def wall_offset_s() -> float:
    """The current jump of the wall clock, s (0 until the file appears)."""
    now = _time.monotonic()
    if now >= _state["next"]:
        _state["next"] = now + CHECK_PERIOD_S
        try:
            with open(_PATH, encoding="ascii") as f:  # type: ignore[arg-type]
                _state["offset"] = float(f.read().strip() or 0.0)
        except (OSError, ValueError):
            pass
    return _state["offset"]


if _PATH:
    def _time_with_jump() -> float:
        return _real_time() + wall_offset_s()

    class _JumpDatetime(_RealDatetime):
        # instances of this class (not the base class), or isinstance(x, datetime.datetime) fails
        # in every module that imported the name after this one replaced it (APScheduler)
        @classmethod
        def now(cls, tz=None):
            return cls.fromtimestamp(_time_with_jump(), tz)

        @classmethod
        def utcnow(cls):
            return cls.fromtimestamp(_time_with_jump(), _datetime.UTC).replace(tzinfo=None)

    _time.time = _time_with_jump
    _datetime.datetime = _JumpDatetime  # type: ignore[misc]
