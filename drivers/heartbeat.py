"""Freshness of the station's data from its heartbeat counter (io-map: "a value that stops changing means stale data").

Shared by every backend: the counter increments once per station second, so
a value unchanged for longer than ``stale_after_s`` station seconds (a few
periods) means the station, or the path to it, is frozen. A counter that goes
backwards by more than the wrap allows means the station restarted (power
cycle, defaults restored).
"""
from __future__ import annotations

from dataclasses import dataclass

from rtmd.drivers.codec import HEARTBEAT_MODULUS, heartbeat_delta
from rtmd.drivers.station import StaleDataError

__all__ = ["DEFAULT_STALE_AFTER_S", "HeartbeatMonitor", "HeartbeatVerdict"]

#: Station seconds without a heartbeat change before the data is stale (3 increments).
DEFAULT_STALE_AFTER_S = 3.0


@dataclass(frozen=True)
class HeartbeatVerdict:
    """What one heartbeat observation says: ``restarted`` if the counter jumped back beyond plausibility."""

    changed: bool
    restarted: bool


class HeartbeatMonitor:
    """Tracks the heartbeat counter against the reader's clock.

    Parameters
    ----------
    stale_after_s : station seconds without change that mean stale data.
    time_scale : station seconds per second of the reader's clock (a bench
        running S times faster than real time).
    """

    def __init__(self, *, stale_after_s: float = DEFAULT_STALE_AFTER_S, time_scale: float = 1.0) -> None:
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s must be > 0, got {stale_after_s}")
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        self.stale_after_s = float(stale_after_s)
        self.time_scale = float(time_scale)
        self.last_value: int | None = None
        self.last_change_at: float | None = None

    def reset(self) -> None:
        """Forget the history (after a reconnect)."""
        self.last_value = None
        self.last_change_at = None

    def observe(self, value: int, now: float) -> HeartbeatVerdict:
        """Record a reading taken at ``now`` (reader's clock, s); raise StaleDataError if frozen.

        A restart is a backwards jump: the forward distance from the last value
        is more than the station can have counted since the last change.
        """
        value = int(value)
        if self.last_value is None or self.last_change_at is None:
            self.last_value, self.last_change_at = value, now
            return HeartbeatVerdict(changed=True, restarted=False)
        if value == self.last_value:
            frozen_s = (now - self.last_change_at) * self.time_scale
            if frozen_s > self.stale_after_s:
                raise StaleDataError(
                    f"heartbeat stuck at {value} for {frozen_s:.1f} station s (limit {self.stale_after_s:g} s)",
                    where="heartbeat",
                )
            return HeartbeatVerdict(changed=False, restarted=False)
        elapsed_station_s = (now - self.last_change_at) * self.time_scale
        forward = heartbeat_delta(value, self.last_value)
        # plausible forward motion: at most the elapsed seconds plus slack for clock skew
        restarted = forward > elapsed_station_s + self.stale_after_s + 1 and forward > HEARTBEAT_MODULUS // 2
        self.last_value, self.last_change_at = value, now
        return HeartbeatVerdict(changed=True, restarted=restarted)
