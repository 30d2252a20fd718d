"""Cost of the OPC UA server to the daemon's event loop: one refresh of the address space, and one
encrypted read of every reading by a client in the same process.

Run (one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_opcua.py [--n 200]

A ControlLoop over the simulated S1 station (test resolution) has one reading; the server is
built as ``rtmd run`` builds it (Basic256Sha256 SignAndEncrypt, a users file) on a free loopback
port. Printed: median and 99th percentile wall ms of :meth:`OpcuaServer.refresh` (what the
periodic task does each ``opcua.update_period_wall_s``), of a client's connection with its log-in
(:data:`CONNECTS` of them; client and server work both counted) and of a client read of the 14
readings (the server's share runs on the daemon's event loop too). Needs ``rtmd[opcua]``.
"""
from __future__ import annotations

import argparse
import asyncio
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from rtmd.daemon.config import parse_config
from rtmd.daemon.opcua import NAMESPACE_URI, ROOT, OpcuaServer
from rtmd.daemon.opcua_auth import add_user, make_certificate
from rtmd.daemon.service import ControlLoop, build_components
from rtmd.drivers.sim import SimStation, build_station_model

#: Client connections timed (each an RSA handshake and a scrypt password check).
CONNECTS = 10
#: Percentile reported besides the median.
TAIL_PERCENTILE = 99


async def bench(n: int, d: Path) -> dict[str, tuple[float, float]]:
    cert, key = make_certificate(d / "server")
    ccert, ckey = make_certificate(d / "client", application_uri="urn:rtmd:bench-client")
    add_user(d / "users", "bench", "operator", "bench-password")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = parse_config({"service": {"state_directory": str(d)}, "metrics": {"enabled": False},
                        "opcua": {"enabled": True, "endpoint": f"opc.tcp://127.0.0.1:{port}", "certificate": str(cert),
                                  "private_key": str(key), "users_file": str(d / "users")}}, base=d)
    model = build_station_model("S1", resolution="test")
    loop = ControlLoop(cfg, SimStation(model, watchdog_timeout_s=cfg.station.watchdog_timeout_s), build_components(cfg))
    await loop.station.connect()
    loop.last_snapshot = await loop.station.read_inputs()
    srv = OpcuaServer(cfg.opcua, loop, lambda: 0.0)
    await srv.start()
    out: dict[str, tuple[float, float]] = {}
    try:
        t = []
        for _ in range(n):
            t0 = time.perf_counter()
            await srv.refresh()
            t.append(time.perf_counter() - t0)
        out["refresh"] = (float(np.median(t)) * 1e3, float(np.percentile(t, TAIL_PERCENTILE)) * 1e3)
        async def client() -> Client:
            c = Client(cfg.opcua.endpoint)
            c.application_uri = "urn:rtmd:bench-client"
            await c.set_security(SecurityPolicyBasic256Sha256, str(ccert), str(ckey),
                                 mode=ua.MessageSecurityMode.SignAndEncrypt)
            c.set_user("bench")
            c.set_password("bench-password")
            return c

        t = []
        for _ in range(CONNECTS):
            c = await client()
            t0 = time.perf_counter()
            await c.connect()
            t.append(time.perf_counter() - t0)
            await c.disconnect()
        out["connect + log in (both ends)"] = (float(np.median(t)) * 1e3,
                                                float(np.percentile(t, TAIL_PERCENTILE)) * 1e3)
        c = await client()
        async with c:
            idx = await c.get_namespace_index(NAMESPACE_URI)
            nodes = [c.get_node(ua.NodeId(f"{ROOT}.Readings.{sid}", idx)) for sid in loop.sensor_ids]
            t = []
            for _ in range(n):
                t0 = time.perf_counter()
                await c.read_values(nodes)
                t.append(time.perf_counter() - t0)
        out["read 14 readings"] = (float(np.median(t)) * 1e3, float(np.percentile(t, TAIL_PERCENTILE)) * 1e3)
    finally:
        await srv.stop()
        loop.recorder.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=200, help="repetitions (default %(default)s)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        res = asyncio.run(bench(args.n, Path(tmp)))
    print(f"| operation | median ms | p{TAIL_PERCENTILE} ms |\n|---|---|---|")
    for k, (med, tail) in res.items():
        print(f"| {k} | {med:.2f} | {tail:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
