"""``--plant key=value`` overrides: how a real mold differs from the nominal one its ROM was made on.

Keys (each maps to a field of :class:`rtmd.plant.thermal.PlantSettings`):

- ``k=33``: steel conductivity, W/(m K);
- ``ambient=15``: ambient temperature, C (the mold starts at it);
- ``offsets=0.3,-0.2``: calibration offsets of T1, T2, ... (the rest 0), C;
- ``power=-10%`` or ``power=0.9``: factor on every heater's rated power;
  ``power=U12:-10%,U17:0.9``: factors on named heaters (the rest as given by a
  plain ``power``, else rated);
- ``failed=U3`` (or ``failed=U3,U12``): heaters open circuit from the start;
- ``convection=nominal``: constant h instead of the variable laws;
- ``hscale=+20%`` or ``hscale=1.2``: factor on the convection coefficient of every outer face;
- ``seed=3``: seed of the sensor noise.

The controllers and the ROM are never told: they stay configured for the nominal mold.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from rtmd.mold import Mold
from rtmd.plant.thermal import PlantSettings

__all__ = ["PlantOverrides", "parse_plant_overrides", "OVERRIDE_KEYS"]

#: Accepted keys and what they set.
OVERRIDE_KEYS: dict[str, str] = {
    "k": "steel conductivity W/(m K)",
    "ambient": "ambient temperature C",
    "offsets": "thermocouple calibration offsets C (T1, T2, ...)",
    "power": "heater power factor (0.9) or change (-10%), or per heater (U12:-10%,U17:0.9)",
    "failed": "heaters failed open (U3,U12)",
    "convection": "variable or nominal",
    "hscale": "convection coefficient factor (1.2) or change (+20%)",
    "seed": "sensor noise seed",
}
#: Percent in a "power=-10%" override.
PERCENT = 100.0


@dataclass(frozen=True)
class PlantOverrides:
    """Changes to the nominal plant (None / empty: the mold's own value).

    Attributes
    ----------
    steel_conductivity_w_mk : W/(m K).
    ambient_c : C.
    sensor_offsets_c : offsets of T1.. (shorter than 14: the rest 0), C.
    heater_power_scale : factor on every rated power.
    heater_power_factors : (heater id, factor) pairs, on top of ``heater_power_scale``.
    convection_scale : factor on the convection coefficient h.
    failed_heaters : heater ids open circuit.
    convection : "variable" or "nominal".
    seed : sensor-noise seed (None: the bench's).
    """

    steel_conductivity_w_mk: float | None = None
    ambient_c: float | None = None
    sensor_offsets_c: tuple[float, ...] = ()
    heater_power_scale: float = 1.0
    heater_power_factors: tuple[tuple[str, float], ...] = ()
    failed_heaters: tuple[str, ...] = ()
    convection: str | None = None
    convection_scale: float = 1.0
    seed: int | None = None

    @property
    def nominal(self) -> bool:
        """Whether nothing is overridden."""
        return self == PlantOverrides()

    def label(self) -> str:
        """Short text naming the overrides ("nominal" when none)."""
        parts = []
        if self.steel_conductivity_w_mk is not None:
            parts.append(f"k={self.steel_conductivity_w_mk:g}")
        if self.ambient_c is not None:
            parts.append(f"ambient={self.ambient_c:g}")
        if self.sensor_offsets_c:
            parts.append("offsets=" + ",".join(f"{o:+g}" for o in self.sensor_offsets_c))
        if self.heater_power_scale != 1.0:
            parts.append(f"power={(self.heater_power_scale - 1.0) * PERCENT:+g}%")
        if self.heater_power_factors:
            parts.append("power=" + ",".join(f"{h}:{(f - 1.0) * PERCENT:+g}%" for h, f in self.heater_power_factors))
        if self.convection_scale != 1.0:
            parts.append(f"hscale={(self.convection_scale - 1.0) * PERCENT:+g}%")
        if self.failed_heaters:
            parts.append("failed=" + ",".join(self.failed_heaters))
        if self.convection is not None:
            parts.append(f"convection={self.convection}")
        if self.seed is not None:
            parts.append(f"seed={self.seed}")
        return " ".join(parts) or "nominal"

    def apply(self, settings: PlantSettings, mold: Mold) -> PlantSettings:
        """``settings`` with these overrides (checked against ``mold``'s heaters and sensors)."""
        n_sensors = len(mold.sensor_ids)
        if len(self.sensor_offsets_c) > n_sensors:
            raise ValueError(f"--plant offsets: {len(self.sensor_offsets_c)} values for {n_sensors} thermocouples")
        unknown = [h for h in self.failed_heaters if h not in mold.heater_ids]
        if unknown:
            raise ValueError(f"--plant failed: unknown heater(s) {unknown}; the mold has {list(mold.heater_ids)}")
        unknown = [h for h, _ in self.heater_power_factors if h not in mold.heater_ids]
        if unknown:
            raise ValueError(f"--plant power: unknown heater(s) {unknown}; the mold has {list(mold.heater_ids)}")
        changes: dict[str, Any] = {}
        if self.steel_conductivity_w_mk is not None:
            changes["steel_conductivity_w_mk"] = self.steel_conductivity_w_mk
        if self.ambient_c is not None:
            changes["ambient_c"] = self.ambient_c
        if self.sensor_offsets_c:
            pad = (0.0,) * (n_sensors - len(self.sensor_offsets_c))
            changes["sensor_offsets_c"] = tuple(self.sensor_offsets_c) + pad
        if self.heater_power_factors:
            scale = [self.heater_power_scale] * len(mold.heater_ids)
            for h, f in self.heater_power_factors:
                scale[list(mold.heater_ids).index(h)] *= f
            changes["heater_power_scale"] = tuple(scale)
        elif self.heater_power_scale != 1.0:
            changes["heater_power_scale"] = self.heater_power_scale
        if self.convection_scale != 1.0:
            changes["convection_scale"] = self.convection_scale
        if self.failed_heaters:
            changes["failed_heaters"] = tuple(self.failed_heaters)
        if self.convection is not None:
            changes["convection"] = self.convection
        if self.seed is not None:
            changes["seed"] = self.seed
        return replace(settings, **changes)


def _number(key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"--plant {key}={text}: not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"--plant {key}={text}: must be finite")
    return v


def _factor(key: str, text: str, *, allow_zero: bool) -> float:
    """A factor given as ``0.9`` or as a change ``-10%``; >= 0 (> 0 unless ``allow_zero``)."""
    scale = 1.0 + _number(key, text[:-1]) / PERCENT if text.endswith("%") else _number(key, text)
    if scale < 0 or (scale == 0 and not allow_zero):
        raise ValueError(f"--plant {key}={text}: the factor must be {'>=' if allow_zero else '>'} 0")
    return scale


def parse_plant_overrides(items: Sequence[str]) -> PlantOverrides:
    """Parse ``["k=33", "ambient=15", ...]`` into :class:`PlantOverrides`.

    Raises
    ------
    ValueError
        Naming the item: no ``=``, unknown key, a value out of range or not a number.
    """
    o = PlantOverrides()
    for item in items:
        key, sep, value = item.partition("=")
        key, value = key.strip().lower(), value.strip()
        if not sep or not value:
            raise ValueError(f"--plant {item!r}: expected key=value with key one of {list(OVERRIDE_KEYS)}")
        if key == "k":
            k = _number(key, value)
            if k <= 0:
                raise ValueError(f"--plant k={value}: conductivity must be > 0 W/(m K)")
            o = replace(o, steel_conductivity_w_mk=k)
        elif key == "ambient":
            o = replace(o, ambient_c=_number(key, value))
        elif key == "offsets":
            o = replace(o, sensor_offsets_c=tuple(_number(key, v) for v in value.split(",")))
        elif key == "power":
            if ":" in value:
                factors = []
                for part in value.split(","):
                    hid, colon, f = part.partition(":")
                    if not colon or not hid.strip():
                        raise ValueError(f"--plant power={value}: expected HEATER:FACTOR items, got {part!r}")
                    factors.append((hid.strip().upper(), _factor(key, f.strip(), allow_zero=True)))
                o = replace(o, heater_power_factors=tuple(factors))
            else:
                o = replace(o, heater_power_scale=_factor(key, value, allow_zero=True))
        elif key == "failed":
            o = replace(o, failed_heaters=tuple(h.strip().upper() for h in value.split(",") if h.strip()))
        elif key == "convection":
            if value not in ("variable", "nominal"):
                raise ValueError(f"--plant convection={value}: expected variable or nominal")
            o = replace(o, convection=value)
        elif key == "hscale":
            o = replace(o, convection_scale=_factor(key, value, allow_zero=False))
        elif key == "seed":
            try:
                o = replace(o, seed=int(value))
            except ValueError:
                raise ValueError(f"--plant seed={value}: not an integer") from None
        else:
            raise ValueError(f"--plant {item!r}: unknown key {key!r}; expected one of {list(OVERRIDE_KEYS)}")
    return o
