"""Benchmark of the fieldbus layer: one full Modbus TCP I/O cycle on loopback, CAN throughput on the virtual bus.

Run: ``.venv/bin/python benchmarks/bench_io.py [--cycles 500] [--frames 20000]``

* Modbus: the simulated station runs as a separate process (``rtmd station
  --modbus-tcp``, real time); the client times full cycles of the daemon's
  I/O: read all inputs (3 x FC4, FC2, FC1, FC3 read-back of the watchdog),
  write 20 duties (one FC16), kick the watchdog (FC6). Reports median, p99
  and max in ms (target p99 < 20 ms). The same cycle against a server in the
  client's own process is reported too.
* CAN: station frames sent by the node on python-can's ``virtual`` bus and
  decoded by the client's listener (cantools, DBC): frames per second end to
  end, and the node's encode-and-send rate for full image publications.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import can

from rtmd.drivers.can import ID_TEMPERATURES, CanStation
from rtmd.drivers.can_node import StationCanNode
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import build_station_model

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
#: Untimed cycles before measuring (connections, caches).
WARMUP_CYCLES = 20
#: Percentile reported besides the median.
TAIL_PERCENTILE = 99
#: Time allowed for the station process to come up, s.
STARTUP_TIMEOUT_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def time_cycles(station: ModbusStation, cycles: int) -> list[float]:
    """Wall time (s) of each full cycle: read inputs, write 20 duties, kick."""
    rng = np.random.default_rng(0)
    await station.connect()
    await station.set_enable(True)
    out = []
    for k in range(WARMUP_CYCLES + cycles):
        u = rng.uniform(0, 1, 20)
        t0 = time.perf_counter()
        await station.read_inputs()
        await station.write_duties(u)
        await station.kick_watchdog()
        dt = time.perf_counter() - t0
        if k >= WARMUP_CYCLES:
            out.append(dt)
    await station.close()
    return out


def summary_ms(samples: list[float]) -> tuple[float, float, float]:
    a = np.asarray(samples) * 1e3
    return float(np.median(a)), float(np.percentile(a, TAIL_PERCENTILE)), float(a.max())


def bench_modbus_process(cycles: int) -> list[float]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "rtmd.cli", "station", "--modbus-tcp", f"127.0.0.1:{port}",
                             "--time-scale", "1", "--resolution", "coarse"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("ready"):
            raise RuntimeError(f"station process did not start: {line!r}")
        st = ModbusStation(host="127.0.0.1", port=port, timeout_s=1.0)
        return asyncio.run(time_cycles(st, cycles))
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def bench_modbus_inprocess(cycles: int) -> list[float]:
    model = build_station_model("S1", resolution="coarse")
    port = free_port()

    async def go() -> list[float]:
        server = StationModbusServer(model, port=port)
        await server.start()
        try:
            return await time_cycles(ModbusStation(host="127.0.0.1", port=port, timeout_s=1.0), cycles)
        finally:
            await server.stop()
    return asyncio.run(go())


def bench_can(frames: int) -> tuple[float, float]:
    """(end-to-end decoded frames per s, node publications per s x 10 frames)."""
    model = build_station_model("S1", resolution="coarse")
    channel = f"bench-{os.getpid()}"

    async def go() -> tuple[float, float]:
        node_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        node = StationCanNode(model, node_bus)
        client = CanStation(interface="virtual", channel=channel, first_frames_timeout_s=0)  # node sends later
        await client.connect()
        await client.stop_heartbeat()
        publications = frames // 10
        t0 = time.perf_counter()
        for _ in range(publications):
            node.pump(force=True)
        t_send = time.perf_counter() - t0
        sent = node.frames_sent
        while client.store.received < sent:
            await asyncio.sleep(0.001)
            if time.perf_counter() - t0 > 120:
                raise RuntimeError("frames lost on the virtual bus")
        t_all = time.perf_counter() - t0
        assert ID_TEMPERATURES[-1] in client.store.latest
        await client.close()
        node_bus.shutdown()
        return sent / t_all, sent / t_send
    return asyncio.run(go())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=500)
    ap.add_argument("--frames", type=int, default=20000)
    args = ap.parse_args()
    proc = summary_ms(bench_modbus_process(args.cycles))
    inproc = summary_ms(bench_modbus_inprocess(args.cycles))
    e2e, send = bench_can(args.frames)
    print(f"Modbus TCP loopback, full I/O cycle ({args.cycles} cycles; 6 reads + FC16 + kick):")
    print(f"  station in its own process : median {proc[0]:.2f} ms, p{TAIL_PERCENTILE} {proc[1]:.2f} ms, "
          f"max {proc[2]:.2f} ms")
    print(f"  station in the same process: median {inproc[0]:.2f} ms, p{TAIL_PERCENTILE} {inproc[1]:.2f} ms, "
          f"max {inproc[2]:.2f} ms")
    print(f"CAN virtual bus ({args.frames} station frames): {e2e:,.0f} frames/s decoded end to end, "
          f"{send:,.0f} frames/s encoded and sent by the node")
    import pymodbus
    print(f"python {sys.version.split()[0]}, pymodbus {pymodbus.__version__}, python-can {can.__version__}, "
          f"{os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
