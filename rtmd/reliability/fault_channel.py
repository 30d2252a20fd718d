"""The fault-injection channel of the simulated station: JSON lines over a Unix socket.

The reliability runner talks to the station process (``rtmd station --control-socket PATH``)
through this channel: it injects one fault through the :class:`rtmd.drivers.sim.StationModel`
fault API and reads the station's own view of its outputs. Each request is one JSON object
on one line, each answer one line::

    {"cmd": "state"}
    {"cmd": "fault", "method": "set_sensor_fault", "args": {"channel": 1, "kind": "open"}}
    {"cmd": "fault", "method": "set_ambient", "args": {"ambient_c": 28.0}}      # benign disturbances
    {"cmd": "fault", "method": "set_noise", "args": {"sigma_c": 0.3}}          # of the soak
    {"cmd": "fault", "method": "set_heater_power_scale", "args": {"scale": 0.6}}  # weak heaters
    -> {"ok": true, "result": {...}}   or   {"ok": false, "error": "..."}

:class:`HeaterOutputTracker` is a tick listener of the model: after every 100 ms station tick
it notes whether the heaters are energised (contactor closed and a non-zero duty or a
stuck-on heater) and the station time of every change, so the runner measures the time until
heaters off at the station's own resolution (0.1 plant s), not at its polling rate.
Times are station (= plant) seconds.
"""
from __future__ import annotations

import asyncio
import json
import math
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rtmd.drivers.sim import StationModel

__all__ = [
    "FAULT_METHODS", "HeaterOutputTracker", "heaters_energised", "set_heater_power_scale", "station_state",
    "handle_request",
    "FaultChannelServer", "send_request", "FaultChannelError",
]

#: The StationModel methods the channel may call (the fault API and the operator-free writes).
FAULT_METHODS = frozenset({
    "set_sensor_fault", "set_heater_fault", "set_estop", "stall", "power_cycle", "set_answer_mode",
    "force_contactor", "set_ambient", "set_noise", "set_heater_power_scale", "set_misbehaviour",
})
#: Longest request line accepted, bytes.
MAX_REQUEST_BYTES = 16 * 1024
#: Client timeout for one request, wall s.
CLIENT_TIMEOUT_WALL_S = 5.0


class FaultChannelError(RuntimeError):
    """The station refused a request, or its channel cannot be reached."""


def heaters_energised(model: StationModel) -> bool:
    """Whether any heater can draw power now: contactor closed and a duty > 0 or a stuck-on heater."""
    if not model.contactor_closed:
        return False
    return bool(np.any(model.duty_counts > 0)) or "stuck_on" in model.heater_faults.values()


def set_heater_power_scale(model: StationModel, scale: float) -> None:
    """Derate every heater to ``scale`` x its rated power from now on (aged elements: higher resistance).

    The station's current measurement follows the heat delivered (I = P / V at the supply voltage),
    so a derated heater draws ``scale`` x its rated current: weak, but not open.

    Raises
    ------
    ValueError
        ``scale`` not a finite number in (0, 1].
    """
    scale = float(scale)
    if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
        raise ValueError(f"scale must be a finite power factor in (0, 1], got {scale}")
    plant = model.plant
    plant.power_scale = np.full(plant.n_heaters, scale)
    # the model keeps the full-power draw for its current counts (drivers/sim.py, StationModel): the
    # currents must fall with the power, or the station would report rated currents for weak heaters
    model._full_power_w = plant.heater_power_w(np.ones(plant.n_heaters))


@dataclass
class HeaterOutputTracker:
    """Station times (s) at which the heaters became energised / de-energised (a model tick listener).

    Attributes
    ----------
    energised : the state after the last tick.
    changes : ``(t_s, energised)`` of every change, oldest first.
    forced_contactor : contactor feedback forced after every refresh (a welded or failed-open
        contactor's auxiliary contact), or None for the true feedback.
    """

    energised: bool = False
    changes: list[tuple[float, bool]] = field(default_factory=list)
    #: contactor feedback forced to this value after every refresh (None: the true feedback)
    forced_contactor: bool | None = None

    def __call__(self, model: StationModel) -> None:
        now = heaters_energised(model)
        if now != self.energised:
            self.energised = now
            self.changes.append((model.time_s, now))
        if self.forced_contactor is not None and model.image.contactor_closed != self.forced_contactor:
            model.override_image(model.image.with_(contactor_closed=self.forced_contactor))


def station_state(model: StationModel, tracker: HeaterOutputTracker | None) -> dict[str, Any]:
    """The station's own view of its outputs and flags (JSON-ready; temperatures C, duties 0..1)."""
    return {
        "time_s": model.time_s,
        "enabled": bool(model.enabled),
        "contactor_closed": model.contactor_closed,
        "watchdog_tripped": bool(model.watchdog_tripped),
        "watchdog_timeout_s": int(model.watchdog_timeout_s),
        "estop": bool(model.estop),
        "duty_max": float(model.duty_counts.max()) / 10000.0,
        "duty_mean": float(model.duty_counts.mean()) / 10000.0,
        "energised": heaters_energised(model),
        "power_cycles": int(model.power_cycles),
        "true_max_c": float(np.max(model.true_temperatures())),
        "true_c": [float(x) for x in model.true_temperatures()],
        "heater_faults": {str(k): v for k, v in model.heater_faults.items()},
        "sensor_faults": {str(k + 1): f.kind for k, f in model.sensor_faults.items()},
        "answer_mode": model.answer_mode,
        "ambient_c": float(model.plant.ambient_c),
        "noise_sigma_c": float(model.plant.sensors.noise_sigma_c),
        "heater_power_scale": [float(x) for x in model.plant.power_scale],
        "changes": [] if tracker is None else [[t, e] for t, e in tracker.changes],
    }


def handle_request(model: StationModel, tracker: HeaterOutputTracker | None, request: Any) -> dict[str, Any]:
    """Answer one request (pure apart from the fault it injects); refusals name what is wrong."""
    if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
        return {"ok": False, "error": "request must be a JSON object with a string 'cmd'"}
    cmd = request["cmd"]
    if cmd == "state":
        return {"ok": True, "result": station_state(model, tracker)}
    if cmd == "fault":
        method = request.get("method")
        args = request.get("args", {})
        if method not in FAULT_METHODS:
            return {"ok": False, "error": f"unknown fault method {method!r}; known: {sorted(FAULT_METHODS)}"}
        if not isinstance(args, dict):
            return {"ok": False, "error": f"fault args must be an object, got {type(args).__name__}"}
        try:
            if method == "set_ambient":
                model.plant.set_ambient(float(args["ambient_c"]))
            elif method == "set_noise":
                sigma = float(args["sigma_c"])
                if not (math.isfinite(sigma) and sigma >= 0):
                    raise ValueError(f"sigma_c must be a finite noise level >= 0 C, got {sigma}")
                model.plant.sensors.noise_sigma_c = sigma
            elif method == "set_heater_power_scale":
                set_heater_power_scale(model, args["scale"])
            elif method == "force_contactor":
                if tracker is None:
                    raise ValueError("no tick listener to force the contactor feedback with")
                closed = args.get("closed")
                if not (closed is None or isinstance(closed, bool)):
                    raise ValueError(f"closed must be true, false or null, got {closed!r}")
                tracker.forced_contactor = closed
                if closed is not None:
                    model.override_image(model.image.with_(contactor_closed=closed))
            else:
                getattr(model, method)(**args)
        except (TypeError, ValueError, KeyError) as err:
            return {"ok": False, "error": f"{method}: {err}"}
        return {"ok": True, "result": {"time_s": model.time_s, "method": method, "args": args}}
    return {"ok": False, "error": f"unknown cmd {cmd!r}; known: state, fault"}


class FaultChannelServer:
    """Serves :func:`handle_request` on a Unix socket (mode 0600) inside the station's event loop."""

    def __init__(self, path: str | Path, model: StationModel, tracker: HeaterOutputTracker | None) -> None:
        self.path = Path(path)
        self.model = model
        self.tracker = tracker
        self._server: asyncio.AbstractServer | None = None

    async def start(self) -> None:
        """Bind and listen (a stale socket file is replaced)."""
        if self.path.is_socket():
            self.path.unlink()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        os.fchmod(sock.fileno(), 0o600)
        sock.bind(str(self.path))
        self._server = await asyncio.start_unix_server(self._client, sock=sock, limit=MAX_REQUEST_BYTES)

    async def stop(self) -> None:
        """Stop listening and remove the socket file."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        if self.path.is_socket():
            self.path.unlink()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                try:
                    answer = handle_request(self.model, self.tracker, json.loads(line))
                except (json.JSONDecodeError, UnicodeDecodeError) as err:
                    answer = {"ok": False, "error": f"not a JSON line: {err}"}
                writer.write((json.dumps(answer) + "\n").encode())
                await writer.drain()
        except (ConnectionError, ValueError):
            pass
        finally:
            writer.close()


def send_request(path: str | Path, request: dict[str, Any], *,
                 timeout_wall_s: float = CLIENT_TIMEOUT_WALL_S) -> dict[str, Any]:
    """Send one request to a station's fault channel and return its ``result``.

    Raises
    ------
    FaultChannelError
        When the channel cannot be reached or the station refused the request.
    """
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout_wall_s)
            s.connect(str(path))
            s.sendall((json.dumps(request) + "\n").encode())
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                buf += chunk
    except OSError as err:
        raise FaultChannelError(f"station fault channel {path}: {err}") from err
    try:
        answer = json.loads(buf)
    except json.JSONDecodeError as err:
        raise FaultChannelError(f"station fault channel {path}: bad answer {buf[:200]!r}") from err
    if not answer.get("ok"):
        raise FaultChannelError(f"station refused {request}: {answer.get('error')}")
    return answer["result"]
