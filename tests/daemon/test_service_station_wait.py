"""Start-up waits for the station (issue 14, item 10).

The daemon over Modbus TCP against the project's simulated station (``drivers/modbus_server.py``,
in this process) that starts only after the daemon: the daemon tries again with a capped
exponential backoff, logging each try with the address and the error; meanwhile ``status`` (over the
operator socket) says ``waiting_for_station`` with the last error, the ``rtmd_waiting_for_station``
gauge is 1, nothing is written, systemd gets WATCHDOG=1 and EXTEND_TIMEOUT_USEC but no READY=1. Once the station is
up the daemon connects and runs its recipe. With ``service.station_wait_give_up_wall_s`` it gives up with
exit status 4 and one line naming the address.
"""
from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from structlog.testing import capture_logs

from rtmd.daemon.control_socket import ControlError, send_command
from rtmd.daemon.exit_codes import EXIT_STATION_UNREACHABLE
from rtmd.daemon.service import STATION_WAIT_EXTEND_WALL_S, WAITING_FOR_STATION, Daemon
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import ModelClock, build_station_model
from tests.daemon.conftest import SHORT_TOML, TEST_PLANT_CYCLES, make_config, warm_model
from tests.daemon.test_daemon_clock import RecordingNotifier
from tests.daemon.test_service_modbus import free_port

#: Plant seconds per wall second (Ts = 200 s is 4 s of wall time).
TIME_SCALE = 50.0
#: Station watchdog, plant s (2 s of wall time).
WATCHDOG_S = 100.0
#: Bus-loss timeout, plant s (a slow Modbus answer at this time scale is no bus loss).
BUS_LOSS_S = 20.0
#: The backoff of the station wait, wall s: first interval and cap.
WAIT_INITIAL_WALL_S = 0.1
WAIT_MAX_WALL_S = 0.4
#: Failed tries before the station is started (the backoff has reached its cap by then).
TRIES_BEFORE_UP = 4
#: Wall time allowed for a state to be reached, s (a bound, not a measurement).
WAIT_WALL_S = 60.0
#: Wall time ``rtmd run`` as a process may take to give up (imports, ROM, 1 s of waiting), s (a bound).
SUBPROCESS_WAIT_WALL_S = 120.0
REPO = Path(__file__).resolve().parents[2]


async def _until(cond: Callable[[], bool], task: asyncio.Task[Any], what: str) -> None:
    deadline = time.monotonic() + WAIT_WALL_S
    while not cond():
        assert not task.done(), f"the daemon ended while waiting for {what}: {task.result()}"
        assert time.monotonic() < deadline, f"no {what} within {WAIT_WALL_S} s"
        await asyncio.sleep(0.02)


def _modbus_config(tmp_path: Path, port: int, **service: Any) -> Any:
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "short.toml").write_text(SHORT_TOML)
    return make_config(
        tmp_path,
        station={"backend": "modbus", "watchdog_timeout_s": WATCHDOG_S, "bus_loss_timeout_s": BUS_LOSS_S,
                 "options": {"host": "127.0.0.1", "port": port, "connect_attempts": 1, "timeout_s": 0.5}},
        service={"autostart_recipe": "short", "station_wait_initial_wall_s": WAIT_INITIAL_WALL_S,
                 "station_wait_max_wall_s": WAIT_MAX_WALL_S, **service},
        recipes={"directory": str(recipes)})


def test_the_daemon_waits_for_a_late_modbus_station_with_heaters_off_then_runs_normally(
        tmp_path: Path, components) -> None:
    port = free_port()
    cfg = _modbus_config(tmp_path, port)
    model = warm_model(build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES))
    model.set_watchdog_timeout(0)  # disabled until the daemon arms it
    server = StationModbusServer(model, port=port)
    clock = ModelClock(model, time_scale=TIME_SCALE)
    notifier = RecordingNotifier()
    sock = cfg.operator.socket_path

    async def main() -> dict[str, Any]:
        daemon = Daemon(cfg, time_scale=TIME_SCALE, components=components, notifier=notifier)
        task = asyncio.create_task(daemon.run())
        aio = asyncio.get_running_loop()
        try:
            await _until(lambda: (daemon.loop.station_wait or {}).get("attempts", 0) >= TRIES_BEFORE_UP, task,
                         f"{TRIES_BEFORE_UP} failed tries")
            waiting = await aio.run_in_executor(None, lambda: send_command(sock, "status"))
            try:
                await aio.run_in_executor(None, lambda: send_command(sock, "manual", duties=[0.5] * 20))
                refused = ""
            except ControlError as err:
                refused = str(err)
            expo_waiting = daemon.loop.metrics.exposition().decode()
            outputs_waiting = (model.enabled, int(model.duty_counts.max()))
            t_up = time.monotonic()
            await server.start()
            clock.start()
            await _until(lambda: daemon.loop.mode == "auto" and daemon.loop.cycle_no >= 2, task,
                         "two control cycles in auto")
            running = daemon.loop.status(daemon.plant_time())
            expo_running = daemon.loop.metrics.exposition().decode()
            heating = (model.enabled, int(model.duty_counts.max()), model.watchdog_tripped)
            daemon.request_stop("test over")
            rc = await asyncio.wait_for(task, WAIT_WALL_S)
        finally:
            if not task.done():
                task.cancel()
            await clock.stop()
            await server.stop()
        return dict(waiting=waiting, refused=refused, expo_waiting=expo_waiting, outputs_waiting=outputs_waiting,
                    t_up=t_up, running=running, expo_running=expo_running, heating=heating, rc=rc)

    with capture_logs() as logs:
        r = asyncio.run(main())
    addr = f"modbus 127.0.0.1:{port}"
    # waiting: status over the socket, the refusal of anything else, the gauge and the state enum
    w = r["waiting"]
    assert w["mode"] == WAITING_FOR_STATION and w["station"]["waiting"] and not w["station"]["answered"]
    assert w["station"]["address"] == addr and w["station"]["attempts"] >= TRIES_BEFORE_UP
    assert "StationConnectionError" in w["station"]["last_error"] and f"127.0.0.1:{port}" in w["station"]["last_error"]
    assert r["refused"].startswith(f"manual refused: waiting for the station {addr} to answer (last error: ")
    assert "nothing is written to it until it does" in r["refused"]
    assert "\nrtmd_waiting_for_station 1.0\n" in r["expo_waiting"]
    assert f'rtmd_control_state{{rtmd_control_state="{WAITING_FOR_STATION}"}} 1.0' in r["expo_waiting"]
    assert r["outputs_waiting"] == (False, 0)
    # each try logged with the address and the error; the backoff doubles up to its cap
    tries = [e for e in logs if e["event"] == "station_wait"]
    assert len(tries) >= TRIES_BEFORE_UP and all(e["address"] == addr and e["error"] for e in tries)
    assert [e["attempt"] for e in tries] == list(range(1, len(tries) + 1))
    pauses = [e["retry_in_wall_s"] for e in tries]
    assert pauses[:3] == [WAIT_INITIAL_WALL_S, 2 * WAIT_INITIAL_WALL_S, WAIT_MAX_WALL_S]
    assert all(p == WAIT_MAX_WALL_S for p in pauses[2:])
    # systemd: WATCHDOG=1 while waiting, READY=1 only after the station came up
    ready = [t for t, f in notifier.sent if "READY=1" in f]
    kicks_waiting = [t for t, f in notifier.sent if "WATCHDOG=1" in f and t < r["t_up"]]
    assert len(ready) == 1 and ready[0] > r["t_up"]
    assert len(kicks_waiting) >= 2
    # and TimeoutStartSec= is extended while waiting (systemd would kill a start that takes too long)
    extends = [f for t, f in notifier.sent if t < r["t_up"] and any(x.startswith("EXTEND_TIMEOUT_USEC=") for x in f)]
    assert extends and all(f == (f"EXTEND_TIMEOUT_USEC={int(STATION_WAIT_EXTEND_WALL_S * 1e6)}",) for f in extends)
    # then the daemon works normally: the recipe runs, heating, no alarm, the gauge back at 0
    run = r["running"]
    assert run["mode"] == "auto" and run["recipe"] == "short" and not run["alarms"] and run["station"]["answered"]
    assert "\nrtmd_waiting_for_station 0.0\n" in r["expo_running"]
    assert r["heating"][0] and r["heating"][1] > 0 and not r["heating"][2]
    assert r["rc"] == 0
    assert not model.enabled and np.all(model.duty_counts == 0)  # stopped: heaters off


def test_a_stop_while_waiting_for_the_station_ends_cleanly(tmp_path: Path, components) -> None:
    cfg = _modbus_config(tmp_path, free_port())

    async def main() -> tuple[int, str, str]:
        daemon = Daemon(cfg, time_scale=TIME_SCALE, components=components)
        task = asyncio.create_task(daemon.run())
        await _until(lambda: (daemon.loop.station_wait or {}).get("attempts", 0) >= 1, task, "a failed try")
        waiting = daemon.loop.mode
        daemon.request_stop("SIGTERM")
        return await asyncio.wait_for(task, WAIT_WALL_S), waiting, daemon.loop.mode

    rc, waiting, mode = asyncio.run(main())
    # stopped from the wait: the state machine went waiting_for_station -> stopping
    assert rc == 0 and waiting == WAITING_FOR_STATION and mode == "stopping"
    assert not cfg.operator.socket_path.exists()


def test_rtmd_run_gives_up_after_the_configured_wait_with_exit_4_and_one_line_naming_the_address(
        tmp_path: Path) -> None:
    """``rtmd run`` as a process: its whole stderr is the one line (the JSON log goes to stdout)."""
    port = free_port()  # nothing listens there
    cfg = tmp_path / "rtmd.toml"
    cfg.write_text(f"""
[station]
backend = "modbus"
watchdog_timeout_s = 10.0
[station.options]
host = "127.0.0.1"
port = {port}
connect_attempts = 1
[service]
state_directory = "{tmp_path}"
station_wait_initial_wall_s = 0.1
station_wait_max_wall_s = 0.2
station_wait_give_up_wall_s = 1.0
[metrics]
enabled = false
""")
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "rtmd.cli", "run", "--config", str(cfg), "--allow-root"],  # CI: root
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=SUBPROCESS_WAIT_WALL_S)
    err = proc.stderr.splitlines()
    assert proc.returncode == EXIT_STATION_UNREACHABLE, proc.stderr[-3000:] + proc.stdout[-3000:]
    assert len(err) == 1, proc.stderr
    assert err[0].startswith(f"rtmd run: station modbus 127.0.0.1:{port}: no answer after ")
    assert "(service.station_wait_give_up_wall_s = 1): StationConnectionError: " in err[0]
    events = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    tries = [e for e in events if e.get("event") == "station_wait"]
    assert len(tries) >= 2 and all(e["address"] == f"modbus 127.0.0.1:{port}" for e in tries)
    assert not cfg.with_name("rtmd.sock").exists()  # the socket it served while waiting is removed
