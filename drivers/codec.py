"""Counts <-> engineering units of the station's process image (``shared/spec/io-map.md``).

The only place that knows the contract's scaling and special values:

* thermocouples: signed 16-bit, 0.1 C per count; 0x7FFF (32767) open circuit or
  not fitted, 0x8000 (-32768) short or under range; anything else outside
  -50..400 C is a sensor fault too;
* duties: unsigned 16-bit, 0.01 % per count (0..10000 = duty 0..1);
* load currents: unsigned 16-bit, 0.01 A per count;
* fault bitmask: bit k = channel k+1;
* heartbeat: increments every station second, wraps at 65535.

:class:`InputImage` is the raw input image (counts) exactly as the station
publishes it; :func:`decode_image` turns it into the engineering-unit
:class:`~rtmd.drivers.station.InputSnapshot` every backend returns. Both the clients
and the simulated station use these functions, so the tests check them against
numbers derived from the datasheet by hand, not against each other.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rtmd.drivers.station import (
    N_HEATERS,
    N_TEMPERATURES,
    TEMP_MAX_C,
    TEMP_MIN_C,
    ChannelStatus,
    InputSnapshot,
    StationValueError,
)

__all__ = [
    "TEMP_COUNTS_PER_C", "TEMP_OPEN_COUNT", "TEMP_SHORT_COUNT", "INT16_MIN", "INT16_MAX", "UINT16_MAX",
    "DUTY_FULL_COUNTS", "CURRENT_COUNTS_PER_A", "HEARTBEAT_MODULUS",
    "WATCHDOG_KICK_CODE", "WATCHDOG_RESET_CODE", "CAN_WATCHDOG_RESET_BYTE",
    "int16_to_register", "register_to_int16",
    "status_codes", "temperature_status", "decode_temperatures", "encode_temperatures",
    "duties_to_counts", "counts_to_duties", "currents_to_counts", "counts_to_currents",
    "mask_to_bits", "bits_to_mask", "heartbeat_delta",
    "InputImage", "decode_image",
]

#: Thermocouple scaling: counts per C (0.1 C per count).
TEMP_COUNTS_PER_C = 10
#: Special value: open circuit or channel not fitted (0x7FFF).
TEMP_OPEN_COUNT = 0x7FFF
#: Special value: short circuit or under range (0x8000 as int16).
TEMP_SHORT_COUNT = -0x8000
INT16_MIN, INT16_MAX = -0x8000, 0x7FFF
UINT16_MAX = 0xFFFF
#: Duty register value of a fully-on heater (0.01 % per count).
DUTY_FULL_COUNTS = 10000
#: Load current scaling: counts per A (0.01 A per count).
CURRENT_COUNTS_PER_A = 100
#: The heartbeat counter wraps at 65535 -> 0.
HEARTBEAT_MODULUS = 0x10000
#: Holding register 31 value that restarts the watchdog.
WATCHDOG_KICK_CODE = 0x5A5A
#: Holding register 32 value that clears a watchdog trip.
WATCHDOG_RESET_CODE = 0xA5A5
#: CAN 0x206 byte 1 value that clears a watchdog trip.
CAN_WATCHDOG_RESET_BYTE = 0xA5


def int16_to_register(value: ArrayLike) -> NDArray[np.int64]:
    """Signed 16-bit values (-32768..32767) as Modbus register words (0..65535)."""
    v = np.asarray(value, dtype=np.int64)
    if np.any((v < INT16_MIN) | (v > INT16_MAX)):
        raise StationValueError(f"value outside int16: {v[(v < INT16_MIN) | (v > INT16_MAX)].tolist()}")
    return v & UINT16_MAX


def register_to_int16(word: ArrayLike) -> NDArray[np.int64]:
    """Modbus register words (0..65535) as signed 16-bit values."""
    w = np.asarray(word, dtype=np.int64)
    if np.any((w < 0) | (w > UINT16_MAX)):
        raise StationValueError(f"register word outside 0..65535: {w[(w < 0) | (w > UINT16_MAX)].tolist()}")
    return np.where(w > INT16_MAX, w - HEARTBEAT_MODULUS, w)


#: ChannelStatus by the small integer code of :func:`status_codes`.
_STATUS_BY_CODE = (ChannelStatus.OK, ChannelStatus.OPEN, ChannelStatus.SHORT, ChannelStatus.OUT_OF_RANGE)


def status_codes(counts: ArrayLike) -> NDArray[np.int64]:
    """Per-channel status as integers (0 OK, 1 open, 2 short, 3 out of range) from int16 counts."""
    c = np.asarray(counts, dtype=np.int64)
    out_of_range = (c < TEMP_MIN_C * TEMP_COUNTS_PER_C) | (c > TEMP_MAX_C * TEMP_COUNTS_PER_C)
    return np.where(c == TEMP_OPEN_COUNT, 1, np.where(c == TEMP_SHORT_COUNT, 2, np.where(out_of_range, 3, 0)))


def temperature_status(counts: ArrayLike) -> tuple[ChannelStatus, ...]:
    """Status of each thermocouple channel from its int16 counts (contract special values)."""
    return tuple(_STATUS_BY_CODE[i] for i in status_codes(counts).ravel().tolist())


def decode_temperatures(counts: ArrayLike) -> tuple[NDArray[np.float64], tuple[ChannelStatus, ...]]:
    """int16 counts -> (temperatures in C, NaN where not OK; per-channel status)."""
    c = np.asarray(counts, dtype=np.int64)
    status = temperature_status(c)
    ok = np.array([s == ChannelStatus.OK for s in status], dtype=bool)
    temps = np.where(ok, c / TEMP_COUNTS_PER_C, np.nan)
    return temps.astype(float), status


def encode_temperatures(temps_c: ArrayLike) -> NDArray[np.int64]:
    """Station side: temperatures (C) -> int16 counts as the station reports them.

    NaN (no reading) reports open circuit; below -50 C is under range (0x8000);
    above the int16 range saturates one count below the open-circuit code so a
    hot channel is never mistaken for an open one (the controller sees it as
    out of range).
    """
    t = np.asarray(temps_c, dtype=float)
    nan = np.isnan(t)
    counts = np.clip(np.rint(np.where(nan, 0.0, t) * TEMP_COUNTS_PER_C), INT16_MIN + 1, INT16_MAX - 1)
    counts = np.where(t < TEMP_MIN_C, TEMP_SHORT_COUNT, counts)
    return np.where(nan, TEMP_OPEN_COUNT, counts).astype(np.int64)


def duties_to_counts(duties: ArrayLike) -> NDArray[np.int64]:
    """Duties 0..1 -> duty registers 0..10000 (0.01 % per count, rounded to nearest)."""
    u = np.asarray(duties, dtype=float)
    if np.any(~np.isfinite(u) | (u < 0) | (u > 1)):
        raise StationValueError("duties must be finite and within 0..1", where="duties")
    return np.rint(u * DUTY_FULL_COUNTS).astype(np.int64)


def counts_to_duties(counts: ArrayLike) -> NDArray[np.float64]:
    """Duty registers (0.01 % per count) -> duties 0..1 (values above 10000 are refused)."""
    c = np.asarray(counts, dtype=np.int64)
    if np.any((c < 0) | (c > DUTY_FULL_COUNTS)):
        raise StationValueError(f"duty counts outside 0..{DUTY_FULL_COUNTS}: {c.tolist()}", where="duties")
    return c / DUTY_FULL_COUNTS


def currents_to_counts(currents_a: ArrayLike) -> NDArray[np.int64]:
    """Station side: load currents (A) -> uint16 counts (0.01 A), saturating at 0 and 655.35 A."""
    i = np.asarray(currents_a, dtype=float)
    return np.clip(np.rint(i * CURRENT_COUNTS_PER_A), 0, UINT16_MAX).astype(np.int64)


def counts_to_currents(counts: ArrayLike) -> NDArray[np.float64]:
    """uint16 counts -> load currents, A (0.01 A per count)."""
    return np.asarray(counts, dtype=np.int64) / CURRENT_COUNTS_PER_A


def bits_to_mask(bits: Sequence[bool]) -> int:
    """Booleans per channel (channel 1 first) -> bitmask, bit k = channel k+1."""
    return int(sum(1 << k for k, b in enumerate(bits) if b))


def mask_to_bits(mask: int, n: int = N_TEMPERATURES) -> NDArray[np.bool_]:
    """Bitmask -> (n,) booleans, element k = bit k (channel k+1)."""
    return (int(mask) >> np.arange(n)) & 1 == 1


def heartbeat_delta(new: int, old: int) -> int:
    """Forward steps of the heartbeat counter from ``old`` to ``new`` across the 65535 -> 0 wrap."""
    return (int(new) - int(old)) % HEARTBEAT_MODULUS


@dataclass(frozen=True)
class InputImage:
    """The station's raw input image, exactly the values on the bus.

    Attributes
    ----------
    temperature_counts : (14,) int16 counts, 0.1 C (special values included).
    fault_mask : thermocouple fault bitmask, uint16.
    current_counts : (20,) uint16 counts, 0.01 A.
    heartbeat : heartbeat counter, 0..65535.
    watchdog_tripped : watchdog latch.
    contactor_closed : contactor feedback.
    estop_pressed : emergency stop pressed.
    enabled : master heater enable (coil 0; None when the bus does not carry it).
    """

    temperature_counts: tuple[int, ...]
    fault_mask: int
    current_counts: tuple[int, ...]
    heartbeat: int
    watchdog_tripped: bool
    contactor_closed: bool
    estop_pressed: bool
    enabled: bool | None = None

    def __post_init__(self) -> None:
        if len(self.temperature_counts) != N_TEMPERATURES:
            raise StationValueError(f"expected {N_TEMPERATURES} temperature counts, got {len(self.temperature_counts)}")
        if len(self.current_counts) != N_HEATERS:
            raise StationValueError(f"expected {N_HEATERS} current counts, got {len(self.current_counts)}")
        if min(self.temperature_counts) < INT16_MIN or max(self.temperature_counts) > INT16_MAX:
            raise StationValueError("temperature counts must be int16", where="temperature_counts")
        if min(self.current_counts) < 0 or max(self.current_counts) > UINT16_MAX:
            raise StationValueError("current counts must be uint16", where="current_counts")
        for name in ("fault_mask", "heartbeat"):
            if not 0 <= int(getattr(self, name)) <= UINT16_MAX:
                raise StationValueError(f"{name} must be uint16, got {getattr(self, name)}", where=name)

    def with_(self, **changes: Any) -> InputImage:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)


def decode_image(image: InputImage, *, received_at: float = 0.0,
                 extra: dict[str, Any] | None = None, watchdog_timeout_s: float | None = None,
                 watchdog_expected_s: float | None = None) -> InputSnapshot:
    """Raw image -> :class:`InputSnapshot` in engineering units (C, A).

    A channel is flagged by its own value (special values, range) or by the
    station's fault bitmask; a channel whose bit is set but whose value looks
    valid is reported OUT_OF_RANGE (the station knows something the value hides).
    """
    temps, status = decode_temperatures(image.temperature_counts)
    bits = mask_to_bits(image.fault_mask)
    status = tuple(ChannelStatus.OUT_OF_RANGE if (s == ChannelStatus.OK and bits[k]) else s
                   for k, s in enumerate(status))
    temps = np.where([s == ChannelStatus.OK for s in status], temps, np.nan)
    return InputSnapshot(
        temperatures_c=temps,
        status=status,
        fault_mask=int(image.fault_mask),
        currents_a=counts_to_currents(image.current_counts),
        heartbeat=int(image.heartbeat),
        watchdog_tripped=bool(image.watchdog_tripped),
        contactor_closed=bool(image.contactor_closed),
        estop_pressed=bool(image.estop_pressed),
        enabled=image.enabled,
        watchdog_timeout_s=watchdog_timeout_s,
        watchdog_expected_s=watchdog_expected_s,
        received_at=float(received_at),
        extra=dict(extra or {}),
    )

