"""``rtmd run`` as a subprocess against the sim station's Modbus TCP server in this process.

The server's StationModel is driven by a wall-clock ModelClock at the daemon's time scale; the
test sees what the daemon did only through the station (enable, duties) and the records file.
SIGTERM: heaters off, records flushed, exit 0. kill -9 (slow): at most the cycle in flight lost.
"""
from __future__ import annotations

import asyncio
import json
import os
import signal
import sqlite3
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import ModelClock, build_station_model
from tests.daemon.conftest import SHORT_TOML, TEST_PLANT_CYCLES, warm_model
from tests.daemon.test_service_modbus import free_port

REPO = Path(__file__).resolve().parents[2]
#: Plant seconds per wall second (Ts = 200 s is 4 s of wall time, supervision 5 s is 100 ms).
TIME_SCALE = 50.0
#: Station watchdog, plant s (2 s of wall time).
WATCHDOG_S = 100.0
#: Wall time allowed for the daemon to start (imports, ROM, first read), s.
START_TIMEOUT_WALL_S = 60.0
#: Wall time allowed for the daemon to stop after SIGTERM, s.
STOP_TIMEOUT_WALL_S = 20.0
#: Cycle records to wait for before signalling.
CYCLES_BEFORE_SIGNAL = 2
#: Poll period of the records file, wall s.
POLL_WALL_S = 0.1


def write_config(tmp_path: Path, port: int) -> Path:
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "short.toml").write_text(SHORT_TOML)
    cfg = tmp_path / "rtmd.toml"
    cfg.write_text(f"""
[station]
backend = "modbus"
watchdog_timeout_s = {WATCHDOG_S}
bus_loss_timeout_s = 20.0
[station.options]
host = "127.0.0.1"
port = {port}
[controller]
duty_rate_limit = 0.3
[service]
supervision_period_s = 5.0
time_scale = {TIME_SCALE}
state_directory = "{tmp_path}"
autostart_recipe = "short"
[recipes]
directory = "{recipes}"
[metrics]
enabled = false
""")
    return cfg


def cycle_rows(db: Path) -> list[tuple[int, float]]:
    """(cycle, wall) of every committed cycle record of the last run (empty if none yet)."""
    if not db.exists():
        return []
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)
        try:
            return con.execute("SELECT cycle, wall FROM cycles WHERE run_id = (SELECT MAX(id) FROM runs) "
                               "ORDER BY cycle").fetchall()
        finally:
            con.close()
    except sqlite3.OperationalError:
        return []


async def run_daemon_until(tmp_path: Path, sig: int) -> tuple[int | None, float, object, Path, str]:
    """Start ``rtmd run``, wait for cycle records, send ``sig``; return (rc, signal wall time, model, db, out)."""
    port = free_port()
    model = warm_model(build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES))
    # the station waits with its watchdog disabled until the daemon arms it (its process takes
    # seconds to start, many plant minutes at this time scale)
    model.set_watchdog_timeout(0)
    server = StationModbusServer(model, port=port)
    clock = ModelClock(model, time_scale=TIME_SCALE)
    cfg = write_config(tmp_path, port)
    db = tmp_path / "rtmd-records.sqlite"
    await server.start()
    clock.start()
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "rtmd.cli", "run", "--config", str(cfg), "--allow-root",  # CI runs as root
        cwd=REPO, env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
    out = b""
    try:
        deadline = time.monotonic() + START_TIMEOUT_WALL_S + CYCLES_BEFORE_SIGNAL * 200.0 / TIME_SCALE
        while len(cycle_rows(db)) < CYCLES_BEFORE_SIGNAL:
            assert proc.returncode is None, "the daemon exited early"
            assert time.monotonic() < deadline, "no cycle records in time"
            await asyncio.sleep(POLL_WALL_S)
        # land the signal between two cycles, away from a commit
        await asyncio.sleep(0.5 * 200.0 / TIME_SCALE)
        t_sig = time.time()
        proc.send_signal(sig)
        out, _ = await asyncio.wait_for(proc.communicate(), timeout=STOP_TIMEOUT_WALL_S)
        # the station keeps running after the daemon is gone: its watchdog must drop what is left
        await asyncio.sleep(0.2)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await clock.stop()
        await server.stop()
    return proc.returncode, t_sig, model, db, out.decode(errors="replace")


def test_sigterm_switches_heaters_off_flushes_records_and_exits_0(tmp_path: Path) -> None:
    rc, _, model, db, out = asyncio.run(run_daemon_until(tmp_path, signal.SIGTERM))
    assert rc == 0, out[-3000:]
    assert not model.enabled and np.all(model.duty_counts == 0) and not model.watchdog_tripped
    con = sqlite3.connect(db)
    status, reason = con.execute("SELECT status, reason FROM runs ORDER BY id DESC LIMIT 1").fetchone()
    assert status == "stopped" and reason == "SIGTERM"
    events = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    names = [e.get("event") for e in events]
    assert "daemon_started" in names and "daemon_stopped" in names and "control_cycle" in names
    started = next(e for e in events if e.get("event") == "daemon_started")
    # the log says what runs: the default symmetric MPC weighs the cavity surface (issue 17)
    assert (started["controller"], started["field_cost"]) == ("symmetric", True)
    assert not [e for e in events if e.get("level") in ("error", "critical")], out[-3000:]


@pytest.mark.slow
def test_kill_9_loses_at_most_the_cycle_in_flight(tmp_path: Path) -> None:
    rc, t_kill, model, db, out = asyncio.run(run_daemon_until(tmp_path, signal.SIGKILL))
    assert rc == -signal.SIGKILL
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    rows = con.execute("SELECT cycle, wall FROM cycles WHERE run_id = (SELECT MAX(id) FROM runs) "
                       "ORDER BY cycle").fetchall()
    cycles = [c for c, _ in rows]
    assert cycles == list(range(len(cycles)))  # numbering without a gap, no half-written row
    # every cycle the daemon logged as done is in the file (the log line follows the commit)
    logged = sum(1 for line in out.splitlines() if '"control_cycle"' in line and '"mode": "auto"' in line)
    assert len(cycles) >= logged
    # and the cycles due before the kill are all there but at most the one in flight
    ts_wall = 200.0 / TIME_SCALE
    due = int(np.floor((t_kill - rows[0][1]) / ts_wall)) + 1
    assert len(cycles) >= due - 1, (len(cycles), due)
    # a dead daemon's outputs: the station's watchdog dropped them
    assert con.execute("SELECT status FROM runs ORDER BY id DESC LIMIT 1").fetchone()[0] == "running"
