"""The I/O station interface: one protocol, many backends (modbus, can, sim).

This is the boundary of ``shared/spec/io-map.md`` in engineering units:
temperatures in C with a per-channel status, load currents in A, duties 0..1.
Raw counts, special values and scaling live only inside the backends.
Backends register by name (:func:`register_backend`) and are imported lazily
by :func:`open_station`, the way python-can chooses a bus interface. Each
backend class carries the pydantic model of the options a configuration file
may give it (``OPTIONS``, a :class:`BackendOptions`); :func:`validate_backend_options`
checks a file's options against it, naming every unknown or mistyped key.
"""
from __future__ import annotations

import importlib
import ipaddress
import re
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic_core import InitErrorDetails, PydanticCustomError

from rtmd.core.snapshot import N_HEATERS, N_TEMPERATURES, TEMP_MAX_C, TEMP_MIN_C, ChannelStatus, InputSnapshot

__all__ = [
    "N_TEMPERATURES", "N_HEATERS", "TEMP_MIN_C", "TEMP_MAX_C",
    "ChannelStatus", "InputSnapshot",
    "StationError", "StationTimeout", "StationConnectionError", "StationProtocolError",
    "StationExceptionReply", "StaleDataError", "StationValueError",
    "Station", "register_backend", "open_station", "BACKENDS", "read_duties_if_supported",
    "BackendOptions", "backend_class", "backend_options_model", "validate_backend_options", "check_host",
]


class StationError(Exception):
    """Base class of every error a station backend raises; ``where`` names the address or frame."""

    def __init__(self, message: str, *, where: str | None = None) -> None:
        super().__init__(f"{message} ({where})" if where else message)
        self.where = where


class StationConnectionError(StationError):
    """The station cannot be reached (refused, closed, no route)."""


class StationTimeout(StationError):
    """A request got no answer within the timeout (after the configured retries)."""


class StationProtocolError(StationError):
    """A garbled or short answer: wrong length, wrong function code, undecodable frame."""


class StationExceptionReply(StationError):
    """The station answered with a Modbus exception (code 2 illegal address, 3 illegal value, ...)."""

    def __init__(self, message: str, *, code: int, where: str | None = None) -> None:
        super().__init__(f"{message}: exception code {code}", where=where)
        self.code = code


class StaleDataError(StationError):
    """The station's heartbeat stopped changing or frames are too old: its data cannot be trusted."""


class StationValueError(StationError, ValueError):
    """The caller asked to write a value the contract does not allow (nothing was written)."""


@runtime_checkable
class Station(Protocol):
    """What the daemon needs from an I/O station. All methods are coroutines.

    ``write_duties`` writes all 20 duties in one request; ``set_enable`` drives
    the master heater enable (the contactor); ``arm_watchdog`` writes the
    communication watchdog timeout (seconds of station time), ``kick_watchdog``
    restarts it, ``reset_watchdog`` clears a trip. ``read_inputs`` returns one
    consistent :class:`InputSnapshot`. Errors are :class:`StationError` subclasses.

    A backend that can read its duty outputs back also has ``read_duties() -> (20,) duties 0..1``
    (Modbus: HR 0..19; the simulated station); the daemon uses it to confirm a heaters-off while a
    trip is latched (:func:`read_duties_if_supported`).
    """

    async def connect(self) -> None: ...
    async def close(self) -> None: ...
    async def read_inputs(self) -> InputSnapshot: ...
    async def write_duties(self, duties: NDArray[np.float64]) -> None: ...
    async def set_enable(self, enabled: bool) -> None: ...
    async def arm_watchdog(self, timeout_s: float) -> None: ...
    async def kick_watchdog(self) -> None: ...
    async def reset_watchdog(self) -> None: ...


#: name -> "module:Class" of each registered backend (imported on first use).
BACKENDS: dict[str, str] = {
    "modbus": "rtmd.drivers.modbus:ModbusStation",
    "can": "rtmd.drivers.can:CanStation",
    "sim": "rtmd.drivers.sim:SimStation",
}


def register_backend(name: str, target: str) -> None:
    """Register a backend as ``"module:Class"`` under ``name``."""
    if ":" not in target:
        raise ValueError(f"backend target must be 'module:Class', got {target!r}")
    BACKENDS[name] = target


def backend_class(backend: str) -> Any:
    """The class registered as ``backend`` (its module imported on first use)."""
    try:
        target = BACKENDS[backend]
    except KeyError:
        raise ValueError(f"unknown station backend {backend!r}; known: {sorted(BACKENDS)}") from None
    module_name, cls_name = target.split(":")
    return getattr(importlib.import_module(module_name), cls_name)


def open_station(backend: str, **options: Any) -> Station:
    """Instantiate the backend registered as ``backend`` with keyword ``options`` (not connected)."""
    cls: Callable[..., Station] = backend_class(backend)
    return cls(**options)


async def read_duties_if_supported(station: Station) -> NDArray[np.float64] | None:
    """The station's duty registers read back (0..1), or None when its backend cannot read them (CAN)."""
    reader = getattr(station, "read_duties", None)
    if reader is None:
        return None
    out: NDArray[np.float64] = np.asarray(await reader(), dtype=float)
    return out


class BackendOptions(BaseModel):
    """Base of a backend's configurable options (``station.options`` of the daemon's file).

    Strict types (a quoted number is not a port), no infinities or NaN, unknown keys refused. A
    backend declares the subclass as its class attribute ``OPTIONS``; keyword arguments that only
    code can give (a clock, an open bus, a station model) and those the daemon sets itself (the
    watchdog timeout, the time scale) are not options.
    """

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


def backend_options_model(backend: str) -> type[BackendOptions]:
    """The options model the backend registered as ``backend`` declares (its ``OPTIONS``)."""
    cls = backend_class(backend)
    model: type[BackendOptions] | None = getattr(cls, "OPTIONS", None)
    if model is None:
        raise ValueError(f"station backend {backend!r} ({BACKENDS[backend]}) declares no OPTIONS model")
    return model


def validate_backend_options(backend: str, options: Mapping[str, Any], *,
                             reserved: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Check ``options`` against the backend's :class:`BackendOptions` model; return them as given.

    ``reserved``: keys the caller sets itself, each with the reason shown when a file gives it.

    Raises
    ------
    pydantic.ValidationError
        One error per bad key, located at the key: an unknown one says ``unknown option for backend
        NAME; known: host, port, ...`` (or the ``reserved`` reason), a mistyped or out-of-range one
        the reason. Callers format it with their own key prefix (``station.options.hots``).
    """
    model = backend_options_model(backend)
    try:
        model.model_validate(dict(options))
    except ValidationError as err:
        known = ", ".join(model.model_fields)
        details: list[InitErrorDetails] = []
        for e in err.errors():
            key = str(e["loc"][0]) if e["loc"] else ""
            if e["type"] == "extra_forbidden" and reserved and key in reserved:
                kind = PydanticCustomError("reserved_option", "{reason}", {"reason": reserved[key]})
                details.append(InitErrorDetails(type=kind, loc=e["loc"], input=e["input"]))
            elif e["type"] == "extra_forbidden":
                kind = PydanticCustomError("unknown_option", "unknown option for backend {backend}; known: {known}",
                                           {"backend": backend, "known": known})
                details.append(InitErrorDetails(type=kind, loc=e["loc"], input=e["input"]))
            else:
                details.append(InitErrorDetails(type=PydanticCustomError(e["type"], "{msg}", {"msg": e["msg"]}),
                                                loc=e["loc"], input=e["input"]))
        raise ValidationError.from_exception_data(model.__name__, details) from None
    return dict(options)


#: One label of a host name (RFC 1123): letters, digits and inner hyphens, 1..63 characters.
_HOST_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")
#: Longest host name, characters (RFC 1035).
MAX_HOST_NAME = 253


def check_host(text: str) -> str:
    """``text`` if it is an IP address (v4 or v6) or a host name (RFC 1123), else ValueError saying why."""
    try:
        ipaddress.ip_address(text)
        return text
    except ValueError:
        pass
    name = text[:-1] if text.endswith(".") else text
    if not name or len(name) > MAX_HOST_NAME or not all(_HOST_LABEL.fullmatch(p) for p in name.split(".")):
        raise ValueError(f"{text!r} is neither an IP address nor a host name (letters, digits, inner hyphens "
                         "and dots; 0.0.0.0 or :: for every interface)")
    if name.split(".")[-1].isdigit():
        raise ValueError(f"{text!r} is not a valid IP address (and a host name cannot end in a number)")
    return text


def validate_duties(duties: Any) -> NDArray[np.float64]:
    """Check 20 finite duties in 0..1 before any write; raise StationValueError naming the heater."""
    u = np.asarray(duties, dtype=float)
    if u.shape != (N_HEATERS,):
        raise StationValueError(f"expected {N_HEATERS} duties, got shape {u.shape}", where="duties")
    bad = np.flatnonzero(~np.isfinite(u) | (u < 0) | (u > 1))
    if bad.size:
        raise StationValueError(
            "duty must be finite and within 0..1: " + ", ".join(f"U{i + 1}={u[i]!r}" for i in bad),
            where="duties",
        )
    return u
