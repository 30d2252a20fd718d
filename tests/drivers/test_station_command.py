"""``rtmd station`` as a separate process, and the true-temperature recorder."""
from __future__ import annotations

import asyncio
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtmd.commands.station import parse_can, parse_host_port
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.sim import build_station_model
from rtmd.drivers.true_record import TRUE_RECORD_HEADER, TrueTemperatureRecorder
from tests.drivers.contract import free_port

TIME_SCALE = 200.0


def test_recorder_rows_every_10_plant_seconds(tmp_path: Path) -> None:
    m = build_station_model("S1", resolution="coarse")
    m.set_watchdog_timeout(0)
    m.set_enable(True)
    m.write_duty_counts(np.full(20, 10000))
    path = tmp_path / "true.csv"
    rec = TrueTemperatureRecorder(path, m)
    m.advance(35.0)
    rec.close()
    rows = list(csv.reader(path.open()))
    assert ",".join(rows[0]) == TRUE_RECORD_HEADER
    assert [float(r[0]) for r in rows[1:]] == [0.0, 10.0, 20.0, 30.0]
    # the values are the plant's noiseless temperatures at the sensor points at those instants
    m2 = build_station_model("S1", resolution="coarse")
    m2.set_watchdog_timeout(0)
    m2.set_enable(True)
    m2.write_duty_counts(np.full(20, 10000))
    m2.advance(30.0)
    assert np.allclose([float(v) for v in rows[4][1:]], m2.true_temperatures(), atol=1e-4)
    # continuing an existing file appends below the same header
    rec = TrueTemperatureRecorder(path, m)
    m.advance(10.0)
    rec.close()
    assert len(path.read_text().splitlines()) == 1 + 4 + 1
    bad = tmp_path / "other.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="refusing to append"):
        TrueTemperatureRecorder(bad, m)
    assert bad.read_text() == "a,b\n1,2\n"


def test_argument_parsing() -> None:
    assert parse_host_port("127.0.0.1:15020") == ("127.0.0.1", 15020)
    assert parse_can("socketcan:vcan0") == ("socketcan", "vcan0")
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_host_port("localhost")
    with pytest.raises(ValueError, match="INTERFACE:CHANNEL"):
        parse_can("vcan0")


def test_station_process_serves_modbus_and_records(tmp_path: Path) -> None:
    port = free_port()
    record = tmp_path / "true.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rtmd.cli", "station", "--modbus-tcp", f"127.0.0.1:{port}",
         "--time-scale", str(TIME_SCALE), "--scenario", "S2", "--resolution", "coarse",
         "--duration", "120", "--record", str(record)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("ready: simulated station on modbus-tcp")

        async def talk() -> tuple[np.ndarray, int, int]:
            st = ModbusStation(host="127.0.0.1", port=port, time_scale=TIME_SCALE, timeout_s=0.5)
            await st.connect()
            first = await st.read_inputs()
            await asyncio.sleep(0.1)                     # 20 plant seconds
            second = await st.read_inputs()
            await st.close()
            return first.temperatures_c, first.heartbeat, second.heartbeat
        temps, hb0, hb1 = asyncio.run(talk())
        assert np.all(np.isfinite(temps[:6])) and np.all(np.isnan(temps[6:]))   # S2: T1..T6 fitted
        assert hb1 - hb0 >= 10                        # the station runs ~200x faster than the wall
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    rows = record.read_text().splitlines()
    assert rows[0] == TRUE_RECORD_HEADER
    times = [float(r.split(",")[0]) for r in rows[1:]]
    assert times[:13] == [10.0 * k for k in range(13)]


def test_station_command_rejects_bad_address() -> None:
    res = subprocess.run([sys.executable, "-m", "rtmd.cli", "station", "--modbus-tcp", "nohost"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "HOST:PORT" in res.stderr


def _serve(port: int, *extra: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "rtmd.cli", "station", "--modbus-tcp", f"127.0.0.1:{port}",
         "--time-scale", str(TIME_SCALE), "--resolution", "coarse", "--duration", "60", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    return proc


def test_pipelined_station_process_answers_a_daemon_that_pipelines_its_reads() -> None:
    """``--pipelined`` serves every read of a batch (one TCP segment); the station as shipped does not
    (it leaves the batch unanswered or drops the link), which is why pipeline_reads is off by default."""
    from rtmd.drivers.station import StationConnectionError, StationTimeout

    async def read_pipelined(port: int) -> np.ndarray:
        st = ModbusStation(host="127.0.0.1", port=port, time_scale=TIME_SCALE, timeout_s=0.3, pipeline_reads=True)
        await st.connect()
        try:
            return (await st.read_inputs()).temperatures_c
        finally:
            await st.close()

    for extra, pipelined in ((("--pipelined",), True), ((), False)):
        port = free_port()
        proc = _serve(port, *extra)
        try:
            line = proc.stdout.readline()
            assert line.startswith("ready: simulated station on modbus-tcp"), line
            assert ("(pipelined)" in line) is pipelined
            if pipelined:
                temps = asyncio.run(read_pipelined(port))
                assert np.all(np.isfinite(temps)) and np.all((temps > 0) & (temps < 60))
            else:
                with pytest.raises((StationTimeout, StationConnectionError)):
                    asyncio.run(read_pipelined(port))
        finally:
            proc.kill()
            proc.communicate(timeout=30)


def test_pipelined_is_refused_off_modbus_tcp() -> None:
    res = subprocess.run([sys.executable, "-m", "rtmd.cli", "station", "--can", "virtual:x", "--pipelined"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "--pipelined serves Modbus TCP only" in res.stderr
