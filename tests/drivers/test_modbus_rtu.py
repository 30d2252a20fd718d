"""Modbus RTU over a serial line (issue 18, item 8): the station's RTU server and the daemon's RTU client
on the two ends of a pty pair made by socat (the null-modem cable of a bench).

socat (Debian package ``socat``; ``bash deploy/ci-tools.sh`` installs it, and under ``CI`` the
tests fail rather than skip without it) runs as a child process of the test; ending it closes both
ptys, which is the cable pulled out.
"""
from __future__ import annotations

import asyncio
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rtmd.drivers.codec import InputImage
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import build_station_model
from rtmd.drivers.station import StationConnectionError, StationError, StationExceptionReply, StationTimeout
from tests.deploy.conftest import require_tool

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)

#: Wall seconds socat gets to create its two ptys before the test gives up.
PTY_READY_WALL_S = 10.0
#: Poll period while waiting for the pty links, wall s.
PTY_POLL_WALL_S = 0.02
#: A known input image (every register distinct) read over the line.
IMAGE = InputImage(temperature_counts=tuple(range(231, 245)), fault_mask=0,
                   current_counts=tuple(3 * k for k in range(20)), heartbeat=4242, watchdog_tripped=False,
                   contactor_closed=True, estop_pressed=False, enabled=False)
#: Parity on the pty pair. io-map.md's line is 8E1, but a Linux pty refuses PARENB (tcsetattr: EINVAL;
#: parity is the UART's business, a pty has none): both ends run 8N1, the RTU framing (addresses,
#: function codes, CRC, the 3.5-character gaps) is the same.
PTY_PARITY = "N"
#: Request timeout of the RTU client in these tests, s (a pty answers in well under a millisecond).
RTU_TIMEOUT_S = 0.2


class PtyCable:
    """A pty pair joined by socat: ``station`` and ``daemon`` are the two device paths."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="rtmd-rtu-"))
        self.station = str(self.dir / "station")
        self.daemon = str(self.dir / "daemon")
        self.proc = subprocess.Popen(["socat", "-d", "-d", f"pty,raw,echo=0,link={self.station}",
                                      f"pty,raw,echo=0,link={self.daemon}"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + PTY_READY_WALL_S
        while not (os.path.exists(self.station) and os.path.exists(self.daemon)):
            if self.proc.poll() is not None:
                raise RuntimeError(f"socat exited: {self.proc.stderr.read().decode()}")  # type: ignore[union-attr]
            if time.monotonic() > deadline:
                self.pull()
                raise RuntimeError(f"socat made no pty pair within {PTY_READY_WALL_S} s")
            time.sleep(PTY_POLL_WALL_S)

    def pull(self) -> None:
        """Pull the cable: end socat (both ptys close)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=PTY_READY_WALL_S)

    def close(self) -> None:
        self.pull()
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def cable() -> Iterator[PtyCable]:
    """A fresh pty pair; without socat the test is skipped with the reason, except under CI where
    deploy/ci-tools.sh installs it (and a socat still missing fails), as for the deploy tools."""
    require_tool("socat")
    c = PtyCable()
    yield c
    c.close()


def rtu_client(cable: PtyCable, **kw: Any) -> ModbusStation:
    opts: dict[str, Any] = dict(serial_port=cable.daemon, parity=PTY_PARITY, timeout_s=RTU_TIMEOUT_S, retries=0,
                                backoff_initial_s=0.05, backoff_max_s=0.2, watchdog_timeout_s=10)
    opts.update(kw)
    return ModbusStation(**opts)


def test_rtu_reads_writes_and_exception_replies_over_a_pty_pair(cable: PtyCable) -> None:
    model = build_station_model("S1", resolution="coarse")
    server = StationModbusServer(model, serial_port=cable.station, parity=PTY_PARITY)
    client = rtu_client(cable)
    assert client.address == f"{cable.daemon} (RTU)" and server.address == f"{cable.station} (RTU)"

    async def main() -> dict[str, Any]:
        await server.start()
        try:
            await client.connect()
            out: dict[str, Any] = {"armed": model.watchdog_timeout_s}
            model.override_image(IMAGE)
            snap = await client.read_inputs()
            out["snap"] = snap
            duties = np.linspace(0.0, 0.95, 20)
            await client.write_duties(duties)
            await client.set_enable(True)
            out["counts"], out["enabled"] = model.duty_counts.copy(), model.enabled
            out["read_back"] = await client.read_duties()
            await client.kick_watchdog()
            # exception replies, each naming the address, and nothing changed
            before = model.duty_counts.copy()
            with pytest.raises(StationExceptionReply) as e2:
                await client._write_register(25, 1)                  # not in the table: code 2
            with pytest.raises(StationExceptionReply) as e3:
                await client._call("HR 0..19", lambda c: c.write_registers(0, [10001] * 20, device_id=1))
            out["codes"] = (e2.value.code, e3.value.code, "HR 25" in str(e2.value))
            out["unchanged"] = bool(np.array_equal(model.duty_counts, before))
            model.set_answer_mode("exception", code=4)           # station failure: code 4 to everything
            with pytest.raises(StationExceptionReply) as e4:
                await client.read_inputs()
            out["code4"] = e4.value.code
            model.set_answer_mode("normal")
            out["after"] = (await client.read_inputs()).enabled  # the line is usable again
            await client.close()
            return out
        finally:
            await server.stop()

    out = asyncio.run(main())
    assert out["armed"] == 10
    snap = out["snap"]
    np.testing.assert_array_equal(snap.temperatures_c, np.arange(231, 245) / 10)   # 0.1 C counts
    np.testing.assert_array_equal(snap.currents_a, np.arange(20) * 3 / 100)        # 0.01 A counts
    assert snap.heartbeat == 4242 and snap.fault_mask == 0 and snap.contactor_closed and not snap.estop_pressed
    np.testing.assert_array_equal(out["counts"], np.round(np.linspace(0.0, 0.95, 20) * 10000).astype(int))
    np.testing.assert_allclose(out["read_back"], np.linspace(0.0, 0.95, 20), atol=1e-4)
    assert out["enabled"] is True
    assert out["codes"] == (2, 3, True) and out["unchanged"]
    assert out["code4"] == 4 and out["after"] is True


def test_a_pulled_rtu_cable_fails_reads_and_the_station_watchdog_drops_the_heaters(cable: PtyCable) -> None:
    model = build_station_model("S1", resolution="coarse")
    server = StationModbusServer(model, serial_port=cable.station, parity=PTY_PARITY)
    client = rtu_client(cable, watchdog_timeout_s=5)

    async def main() -> tuple[Any, ...]:
        await server.start()
        try:
            await client.connect()
            await client.write_duties(np.full(20, 0.5))
            await client.set_enable(True)
            on = (model.enabled, int(model.duty_counts.max()))
            cable.pull()
            errors = []
            for _ in range(3):
                try:
                    await client.read_inputs()
                    errors.append(None)
                except StationError as err:
                    errors.append(type(err))
            # nobody kicks the station any more: its own watchdog drops the outputs
            model.advance(model.watchdog_timeout_s + 1.0)
            return on, errors, (model.watchdog_tripped, model.enabled, int(model.duty_counts.max()))
        finally:
            await client.close()
            await server.stop()

    on, errors, after = asyncio.run(main())
    assert on == (True, 5000)
    assert all(e is not None and issubclass(e, (StationConnectionError, StationTimeout)) for e in errors), errors
    assert after == (True, False, 0)


def test_rtu_line_argument() -> None:
    from rtmd.commands.station import parse_rtu_line

    assert parse_rtu_line(None) == dict(baudrate=19200, bytesize=8, parity="E", stopbits=1)   # io-map.md
    assert parse_rtu_line("9600:8n2") == dict(baudrate=9600, bytesize=8, parity="N", stopbits=2)
    for bad in ("19200", "19200:8X1", "fast:8E1", "19200:9E1", "0:8E1"):
        with pytest.raises(ValueError, match="--rtu-line expects BAUD"):
            parse_rtu_line(bad)


def test_rtmd_station_serves_rtu_in_its_own_process(cable: PtyCable) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "rtmd.cli", "station", "--modbus-rtu", cable.station,
                             "--rtu-line", f"19200:8{PTY_PARITY}1", "--resolution", "coarse"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    try:
        ready = proc.stdout.readline()  # type: ignore[union-attr]
        assert ready.startswith(f"ready: simulated station on modbus-rtu {cable.station} (RTU)"), \
            ready + proc.stderr.read()  # type: ignore[union-attr]
        client = rtu_client(cable)

        async def main() -> Any:
            await client.connect()
            try:
                return await client.read_inputs()
            finally:
                await client.close()

        snap = asyncio.run(main())
        # the simulated S1 mold at rest: every control thermocouple near its 23 C ambient
        assert [int(s) for s in snap.status[:6]] == [0] * 6 and np.all(np.abs(snap.temperatures_c[:6] - 23.0) < 2.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped at plant time" in out
