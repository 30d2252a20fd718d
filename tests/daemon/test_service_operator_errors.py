"""Every operator command answers over the socket, with the reason, and the daemon goes on (issue 14, item 7).

A ControlLoop on the simulated station behind a real :class:`ControlServer`: the probes of the issue
(``start nope``, a 400-digit duty, ``abort`` while the station refuses writes) each get an
``{"ok": false, "error": ...}`` answer that names what is wrong, on a connection that stays usable,
and the loop keeps its control cycles and supervision running.
"""
from __future__ import annotations

import asyncio
import json
import socket
from pathlib import Path
from typing import Any

import numpy as np

from rtmd.daemon.control_socket import ControlServer
from rtmd.daemon.service import ALARM_COMMAND_FAILED, ControlLoop, ExplicitClockDriver
from rtmd.drivers.sim import SimStation, build_station_model
from rtmd.drivers.station import StationExceptionReply
from tests.daemon.conftest import SHORT, TEST_PLANT_CYCLES, make_config

#: Modbus exception code the refusing station answers writes with (4: server device failure).
REFUSAL_CODE = 4
#: Wall time a client waits for an answer, s (a bound, not a measurement).
CLIENT_WAIT_WALL_S = 20.0
#: Plant time the loop runs after the probes, s (two control cycles).
AFTER_S = 400.0


class WriteRefusingStation(SimStation):
    """The sim station, but once ``refuse_writes`` is set, duty and enable writes get exception 4
    (reads and watchdog kicks still answer); every write attempt is kept in ``write_attempts``."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.refuse_writes = False
        self.write_attempts: list[tuple[str, Any]] = []

    async def write_duties(self, duties: Any) -> None:
        self.write_attempts.append(("duties", np.asarray(duties, dtype=float).copy()))
        if self.refuse_writes:
            raise StationExceptionReply("write refused", code=REFUSAL_CODE, where="HR 0..19")
        await super().write_duties(duties)

    async def set_enable(self, enabled: bool) -> None:
        self.write_attempts.append(("enable", bool(enabled)))
        if self.refuse_writes:
            raise StationExceptionReply("write refused", code=REFUSAL_CODE, where="coil 0")
        await super().set_enable(enabled)


def _loop(tmp_path: Path, components: Any) -> tuple[ControlLoop, ExplicitClockDriver, Any, WriteRefusingStation]:
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    cfg = make_config(tmp_path, recipes={"directory": str(recipes)})
    model = build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES)
    station = WriteRefusingStation(model, watchdog_timeout_s=cfg.station.watchdog_timeout_s)
    loop = ControlLoop(cfg, station, components)
    return loop, ExplicitClockDriver(loop, model), model, station


def _conversation(path: Path, requests: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Send the requests one after the other on ONE connection; the answers in order."""
    out = []
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(CLIENT_WAIT_WALL_S)
        s.connect(str(path))
        f = s.makefile("rwb")
        for req in requests:
            f.write(json.dumps(req).encode() + b"\n")
            f.flush()
            line = f.readline()
            assert line, f"connection dropped after {req}"
            out.append(json.loads(line))
    return out


async def _serve(loop: ControlLoop, drv: ExplicitClockDriver, path: Path) -> ControlServer:
    server = ControlServer(path, lambda cmd, args: loop.command(cmd, args, drv.t_s))
    await server.start()
    return server


def test_unknown_recipe_and_a_400_digit_duty_are_refused_naming_them_and_the_loop_goes_on(
        tmp_path: Path, components) -> None:
    loop, drv, model, _ = _loop(tmp_path, components)
    sock = tmp_path / "op.sock"
    huge = int("9" * 400)  # json writes it as 400 digits; float() of it overflows

    async def main() -> tuple[list[dict[str, Any]], dict[str, Any]]:
        await drv.start()
        server = await _serve(loop, drv, sock)
        answers = await asyncio.get_running_loop().run_in_executor(None, _conversation, sock, [
            {"cmd": "start", "recipe": "nope"},
            {"cmd": "manual", "duties": [huge] + [0.0] * 19},
            {"cmd": "manual", "duties": [0.1] * 19 + ["x"]},
            {"cmd": "manual", "duties": [0.1] * 3},
            {"cmd": "status"},
        ])
        await drv.run_until(drv.t_s + AFTER_S)
        st = loop.status(drv.t_s)
        await server.stop()
        await loop.shutdown("test")
        return answers, st

    (start, big, text, short, status), st = asyncio.run(main())
    assert start["ok"] is False
    assert "recipe 'nope' not found" in start["error"]
    assert f"{tmp_path / 'recipes' / 'nope.toml'} (recipes.directory)" in start["error"]
    assert "shipped recipes (S1, S2)" in start["error"]
    assert big == {"ok": False, "error": "manual: duty of U1 is an integer of 400 digits, not a duty 0..1"}
    assert text == {"ok": False, "error": "manual: duty of U20 is not a number: 'x'"}
    assert short["ok"] is False and "a list of 20 duties 0..1, got a list of 3" in short["error"]
    assert status["ok"] is True and status["result"]["mode"] == "idle"  # same connection, still answering
    # nothing was written for the refused commands and the loop kept running: idle, cycles on, no alarm
    assert st["mode"] == "idle" and not st["alarms"] and st["alive"]
    assert not model.enabled and np.all(model.duty_counts == 0)


def test_abort_while_the_station_refuses_writes_answers_the_error_and_latches_heaters_off(
        tmp_path: Path, components) -> None:
    loop, drv, model, station = _loop(tmp_path, components)
    sock = tmp_path / "op.sock"

    async def main() -> tuple[list[dict[str, Any]], int, dict[str, Any]]:
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 200.0)  # heating
        assert model.enabled and np.any(model.duty_counts > 0)
        server = await _serve(loop, drv, sock)
        station.refuse_writes = True
        n_before = len(station.write_attempts)
        answers = await asyncio.get_running_loop().run_in_executor(None, _conversation, sock, [
            {"cmd": "abort"}, {"cmd": "status"}])
        attempts = station.write_attempts[n_before:]
        await drv.run_until(drv.t_s + AFTER_S)  # the supervision goes on, latched
        st = loop.status(drv.t_s)
        await server.stop()
        await loop.shutdown("test")
        return answers, attempts, st

    (abort, status), attempts, st = asyncio.run(main())
    assert abort["ok"] is False
    err = abort["error"]
    assert err.startswith("abort: the station sim failed the command's write (StationExceptionReply: write refused: "
                          f"exception code {REFUSAL_CODE}")
    assert f"latched in fault ({ALARM_COMMAND_FAILED}), heaters off attempted" in err
    assert status["ok"] is True and status["result"]["mode"] == "fault"  # the connection still answers
    assert ALARM_COMMAND_FAILED in status["result"]["alarms"]
    # heaters off was attempted: zero duties written (the abort's own write and the trip's)
    zero_writes = [a for kind, a in attempts if kind == "duties" and not np.any(a)]
    assert len(zero_writes) >= 2
    assert st["mode"] == "fault" and ALARM_COMMAND_FAILED in st["alarms"]
