"""Operator socket: JSON lines, file mode as access control, refusals carried to the client."""
from __future__ import annotations

import asyncio
import math
import os
import socket
import stat
from pathlib import Path
from typing import Any

import pytest

from rtmd.daemon.control_socket import ControlError, ControlServer, send_command


async def _handler(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
    if cmd == "start" and args.get("recipe") != "S1":
        raise ValueError(f"no recipe {args.get('recipe')!r}")
    return {"cmd": cmd, "args": args, "reading": math.nan}


def test_commands_round_trip_and_mode(tmp_path: Path) -> None:
    path = tmp_path / "rtmd.sock"

    async def main() -> None:
        server = ControlServer(path, _handler, mode=0o660)
        await server.start()
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o660
        loop = asyncio.get_running_loop()
        ok = await loop.run_in_executor(None, lambda: send_command(path, "start", recipe="S1"))
        assert ok == {"cmd": "start", "args": {"recipe": "S1"}, "reading": None}
        with pytest.raises(ControlError, match="no recipe 'S7'"):
            await loop.run_in_executor(None, lambda: send_command(path, "start", recipe="S7"))
        with pytest.raises(ControlError, match="unknown command 'boil'"):
            await loop.run_in_executor(None, lambda: send_command(path, "boil"))
        # a second server on the same live socket is refused
        with pytest.raises(OSError, match="in use"):
            await ControlServer(path, _handler).start()
        await server.stop()
        assert not path.exists()

    asyncio.run(main())


def test_stale_socket_is_replaced_and_unreachable_daemon_reported(tmp_path: Path) -> None:
    path = tmp_path / "s.sock"
    with pytest.raises(ControlError, match="cannot reach"):
        send_command(path, "status")

    async def main() -> None:
        import socket
        s = socket.socket(socket.AF_UNIX)
        s.bind(str(path))  # a socket file nobody listens on (daemon killed)
        s.close()
        server = ControlServer(path, _handler)
        await server.start()
        res = await asyncio.get_running_loop().run_in_executor(None, lambda: send_command(path, "status"))
        assert res["cmd"] == "status"
        await server.stop()

    asyncio.run(main())


# ---------------------------------------------------------------- every command answers; bounded connections
#: Wall time a client waits for an answer or for the server to close, s (a bound, not a measurement).
CLIENT_WAIT_WALL_S = 10.0


def _connect(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(CLIENT_WAIT_WALL_S)
    s.connect(str(path))
    return s


def _ask(s: socket.socket, req: bytes) -> dict[str, Any]:
    """Send one request line on an open connection and read one answer line."""
    import json
    s.sendall(req + b"\n")
    return json.loads(_read_line(s))


def _read_line(s: socket.socket) -> bytes:
    buf = b""
    while not buf.endswith(b"\n"):
        chunk = s.recv(65536)
        if not chunk:
            break
        buf += chunk
    return buf


def _closed_by_server(s: socket.socket) -> bool:
    return s.recv(1) == b""


async def _failing_handler(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
    if cmd == "pause":
        return {"ratio": 1 / 0}
    if cmd == "manual":
        raise OverflowError("int too large to convert to float")
    return {"cmd": cmd}


def test_an_unexpected_exception_is_answered_logged_once_and_the_connection_stays_usable(tmp_path: Path) -> None:
    from structlog.testing import capture_logs
    path = tmp_path / "rtmd.sock"

    async def main() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        server = ControlServer(path, _failing_handler)
        await server.start()
        loop = asyncio.get_running_loop()

        def client() -> list[dict[str, Any]]:
            with _connect(path) as s:
                return [_ask(s, b'{"cmd": "pause"}'), _ask(s, b'{"cmd": "manual", "duties": [1]}'),
                        _ask(s, b'{"cmd": "status"}')]

        with capture_logs() as logs:
            answers = await loop.run_in_executor(None, client)
        await server.stop()
        return answers, logs

    (pause, manual, status), logs = asyncio.run(main())
    assert pause == {"ok": False, "error": "pause: internal error: ZeroDivisionError: division by zero"}
    assert manual["ok"] is False and "int too large" in manual["error"] and "OverflowError" in manual["error"]
    assert status == {"ok": True, "result": {"cmd": "status"}}  # same connection, after both failures
    failed = [e for e in logs if e["event"] == "operator_command_failed"]
    assert [e["cmd"] for e in failed] == ["pause", "manual"]  # once each
    tracebacks = [e for e in logs if e["event"] == "operator_command_failed_traceback"]
    assert [e["log_level"] for e in tracebacks] == ["debug", "debug"] and all(e["exc_info"] for e in tracebacks)


def test_connections_over_the_cap_are_refused_at_once_and_idle_ones_are_closed(tmp_path: Path) -> None:
    path = tmp_path / "rtmd.sock"
    cap, extra = 3, 4

    async def main() -> dict[str, Any]:
        server = ControlServer(path, _handler, max_connections=cap, idle_timeout_s=0.5)
        await server.start()
        loop = asyncio.get_running_loop()
        idle = [await loop.run_in_executor(None, _connect, path) for _ in range(cap)]
        while server.connections < cap:  # accepted by the kernel first, then by the event loop
            await asyncio.sleep(0.01)

        def over_the_cap() -> list[tuple[bytes, bool]]:
            out = []
            for _ in range(extra):
                with _connect(path) as s:
                    out.append((_read_line(s), _closed_by_server(s)))
            return out

        refused = await loop.run_in_executor(None, over_the_cap)
        timed_out = await loop.run_in_executor(None, lambda: [(_read_line(s), _closed_by_server(s)) for s in idle])
        for s in idle:
            s.close()
        fresh = await loop.run_in_executor(None, lambda: send_command(path, "status"))
        res = {"refused": refused, "timed_out": timed_out, "fresh": fresh, "open_after": server.connections,
               "counts": (server.refused, server.timed_out)}
        await server.stop()
        return res

    res = asyncio.run(main())
    for line, closed in res["refused"]:
        assert b'"ok": false' in line and b"too many operator connections" in line and b"max_connections = 3" in line
        assert closed
    for line, closed in res["timed_out"]:
        assert b"no request for 0.5 s" in line and b"operator.idle_timeout_wall_s" in line and closed
    assert res["fresh"]["cmd"] == "status"
    assert res["counts"] == (extra, cap)


def test_a_request_over_the_line_limit_is_refused_naming_the_limit(tmp_path: Path) -> None:
    path = tmp_path / "rtmd.sock"

    async def main() -> tuple[bytes, bool]:
        server = ControlServer(path, _handler, max_request_bytes=1024)
        await server.start()

        def client() -> tuple[bytes, bool]:
            with _connect(path) as s:
                s.sendall(b'{"cmd": "status", "pad": "' + b"x" * 4096 + b'"}\n')
                return _read_line(s), _closed_by_server(s)

        out = await asyncio.get_running_loop().run_in_executor(None, client)
        await server.stop()
        return out

    line, closed = asyncio.run(main())
    assert b"request longer than 1024 bytes (operator.max_request_bytes)" in line and closed
