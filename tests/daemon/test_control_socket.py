"""Operator socket: JSON lines, file mode as access control, refusals carried to the client."""
from __future__ import annotations

import asyncio
import math
import os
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
