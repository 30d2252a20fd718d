"""The daemon's own minimal interlocks, independent of the MPC (used until/besides rtmd.safety).

Pure: given one input snapshot (or a failed read) and the plant time, say which
trip conditions are present. Trips latch in the service; this module only
detects. Conditions:

- ``overtemp``: any valid thermocouple above ``over_temperature_c``;
- ``sensors_insufficient``: fewer valid control thermocouples than ``min_valid_control_sensors``;
- ``bus_loss``: no successful read for ``bus_loss_timeout_s`` plant seconds;
- ``estop``: the station reports the emergency stop pressed;
- ``station_watchdog``: the station's watchdog tripped (it dropped the outputs itself).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drivers.station import InputSnapshot

__all__ = ["BuiltinInterlocks", "InterlockVerdict", "INTERLOCK_CODES"]

#: Every code :class:`BuiltinInterlocks` can report.
INTERLOCK_CODES = ("overtemp", "sensors_insufficient", "bus_loss", "estop", "station_watchdog")


@dataclass(frozen=True)
class InterlockVerdict:
    """The trip conditions present now: code -> human-readable reason."""

    trips: dict[str, str]

    @property
    def tripped(self) -> bool:
        """Whether any trip condition is present."""
        return bool(self.trips)


class BuiltinInterlocks:
    """Over-temperature, sensor count, bus loss, e-stop and station-watchdog detection.

    Parameters
    ----------
    control_indices : channel indices of the control thermocouples.
    over_temperature_c : trip limit on any valid reading, C.
    min_valid_control_sensors : fewest valid control thermocouples allowed while heating.
    bus_loss_timeout_s : longest time without a successful read, plant s.
    sensor_ids : channel names for the messages.
    """

    def __init__(self, *, control_indices: list[int], over_temperature_c: float, min_valid_control_sensors: int,
                 bus_loss_timeout_s: float, sensor_ids: list[str]) -> None:
        self.control = np.asarray(control_indices, dtype=int)
        self.over_temperature_c = float(over_temperature_c)
        self.min_valid = int(min_valid_control_sensors)
        self.bus_loss_timeout_s = float(bus_loss_timeout_s)
        self.sensor_ids = list(sensor_ids)
        self._last_ok_t: float | None = None

    def seen_ok(self, t_s: float) -> None:
        """Note a successful read at plant time ``t_s`` (any reader: cycle or supervision)."""
        self._last_ok_t = t_s if self._last_ok_t is None else max(self._last_ok_t, t_s)

    def evaluate(self, t_s: float, snap: InputSnapshot | None, *, heating: bool) -> InterlockVerdict:
        """Trip conditions at plant time ``t_s``; ``snap`` None means the read failed.

        ``heating``: whether the loop intends heaters on (the sensor-count check applies only then).
        """
        trips: dict[str, str] = {}
        if snap is not None:
            self.seen_ok(t_s)
        if self._last_ok_t is not None and t_s - self._last_ok_t >= self.bus_loss_timeout_s:
            trips["bus_loss"] = (f"no successful read of the station for {t_s - self._last_ok_t:.1f} s "
                                 f"(limit {self.bus_loss_timeout_s:.1f} s)")
        if snap is None:
            return InterlockVerdict(trips)
        valid: NDArray[np.bool_] = snap.valid_mask()
        temps = snap.temperatures_c
        hot = np.flatnonzero(valid & (np.nan_to_num(temps, nan=-np.inf) > self.over_temperature_c))
        if hot.size:
            trips["overtemp"] = ", ".join(f"{self.sensor_ids[i]} = {temps[i]:.1f} C" for i in hot) + \
                f" above the limit {self.over_temperature_c:.1f} C"
        n_ok = int(valid[self.control].sum())
        if heating and n_ok < self.min_valid:
            trips["sensors_insufficient"] = f"{n_ok} valid control thermocouples, at least {self.min_valid} needed"
        if snap.estop_pressed:
            trips["estop"] = "emergency stop pressed"
        if snap.watchdog_tripped:
            trips["station_watchdog"] = "the station's communication watchdog tripped (outputs dropped)"
        return InterlockVerdict(trips)
