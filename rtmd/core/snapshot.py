"""The station's input snapshot in engineering units: the data of the fieldbus contract.

``shared/spec/io-map.md`` fixes 14 thermocouple channels and 20 heater outputs, a per-channel
status and the measuring range; every backend (:mod:`rtmd.drivers`) returns an
:class:`InputSnapshot`, and the safety layer judges one without knowing which bus it came from.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["N_TEMPERATURES", "N_HEATERS", "TEMP_MIN_C", "TEMP_MAX_C", "ChannelStatus", "InputSnapshot"]

#: Thermocouple channels T1..T14 and heater outputs U1..U20 of the contract.
N_TEMPERATURES = 14
N_HEATERS = 20
#: Valid measuring range of a thermocouple channel; outside it is a sensor fault (contract).
TEMP_MIN_C = -50.0
TEMP_MAX_C = 400.0


class ChannelStatus(enum.IntEnum):
    """Status of one thermocouple channel as the station reports it."""

    OK = 0
    OPEN = 1          # 0x7FFF: open circuit or not fitted
    SHORT = 2         # 0x8000: short or under range
    OUT_OF_RANGE = 3  # any other value outside -50..400 C
    STALE = 4         # the value is older than the backend's freshness limit (CAN)


@dataclass(frozen=True)
class InputSnapshot:
    """A consistent snapshot of the station's inputs, in engineering units.

    Attributes
    ----------
    temperatures_c : (14,) C; NaN where status is not OK.
    status : (14,) ChannelStatus per channel.
    fault_mask : the station's thermocouple fault bitmask (bit k = channel k+1).
    currents_a : (20,) mean load current over the last PWM cycle, A.
    heartbeat : the station's heartbeat counter (wraps at 65535).
    watchdog_tripped : the station's watchdog latch.
    contactor_closed : contactor feedback.
    estop_pressed : emergency-stop input (pressed = True).
    enabled : master heater enable as last read back (None if the backend cannot read it).
    watchdog_timeout_s : the communication watchdog timeout the station reads back (Modbus HR 30),
        station s; None if the backend cannot read it (CAN: fixed 10 s).
    watchdog_expected_s : the timeout the driver armed and expects to read back, station s (None: as
        above). The two differ after a station restart (its default) or when a write of HR 30 does
        not stick; the driver re-arms on every such read.
    received_at : monotonic time (s, the reader's clock) the snapshot was taken.
    """

    temperatures_c: NDArray[np.float64]
    status: tuple[ChannelStatus, ...]
    fault_mask: int
    currents_a: NDArray[np.float64]
    heartbeat: int
    watchdog_tripped: bool
    contactor_closed: bool
    estop_pressed: bool
    enabled: bool | None = None
    watchdog_timeout_s: float | None = None
    watchdog_expected_s: float | None = None
    received_at: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def valid_mask(self) -> NDArray[np.bool_]:
        """(14,) True where the channel is OK and its value finite."""
        return np.array([s == ChannelStatus.OK for s in self.status]) & np.isfinite(self.temperatures_c)
