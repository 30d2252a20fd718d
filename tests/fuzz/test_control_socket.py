"""Fuzz: operator socket commands (``rtmd.daemon.control_socket``), parser alone and a live daemon loop.

* The request parser (``ControlServer._dispatch``) on arbitrary bytes and arbitrary JSON: every
  line gets exactly one answer object ``{"ok": bool, ...}`` that serializes as strict JSON, and
  a refusal carries a non-empty reason; nothing escapes as an exception.
* A live socket of a :class:`~rtmd.daemon.service.ControlLoop` on the explicit-clock simulated
  station: arbitrary command lines (known commands with arbitrary arguments, garbage, long
  lines, lines without newline) over one connection; every line is answered, the duties in force
  stay within 0..1, and afterwards the daemon still answers ``status``.
"""
from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rtmd.daemon.config import DaemonConfig
from rtmd.daemon.control_socket import COMMANDS, MAX_REQUEST_BYTES, ControlServer, _plain
from rtmd.daemon.service import Components, build_components
from tests.daemon.conftest import make_config, make_loop
from tests.fuzz.conftest import fuzz
from tests.fuzz.mutation import json_values

#: Wall seconds a client waits for one answer of the live socket.
ANSWER_TIMEOUT_S = 5.0


async def _refuse_some(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
    if args:
        raise ValueError(f"{cmd}: unexpected arguments {sorted(args)}")
    return {"cmd": cmd, "nan": float("nan")}


def _check_answer(ans: dict[str, Any]) -> None:
    assert isinstance(ans, dict) and isinstance(ans.get("ok"), bool), ans
    json.dumps(_plain(ans), allow_nan=False)   # what the server writes (NaN -> null)
    if not ans["ok"]:
        assert isinstance(ans.get("error"), str) and ans["error"].strip(), ans


requests = st.one_of(
    st.binary(max_size=200),
    json_values.map(lambda v: json.dumps(v).encode()),
    st.builds(lambda cmd, args: json.dumps({"cmd": cmd, **args}).encode(),
              st.one_of(st.sampled_from(COMMANDS), st.text(max_size=8)),
              st.dictionaries(st.text(max_size=8), json_values, max_size=3)),
    st.integers(1, 3000).map(lambda n: b"[" * n + b"]" * n),       # deep nesting
    st.integers(1, 3000).map(lambda n: b'{"cmd": ' * n),            # deep, unterminated
)


@fuzz(200)
@given(line=requests)
def test_the_parser_answers_every_line(tmp_path: Path, line: bytes) -> None:
    server = ControlServer(tmp_path / "s.sock", _refuse_some)
    ans = asyncio.run(server._dispatch(line))
    _check_answer(ans)


# ------------------------------------------------------------------ live socket
@pytest.fixture(scope="module")
def fuzz_components() -> Components:
    return build_components(DaemonConfig())


live_lines = st.one_of(
    st.builds(lambda cmd, args: json.dumps({"cmd": cmd, **args}).encode() + b"\n",
              st.sampled_from(COMMANDS),
              st.dictionaries(st.sampled_from(["recipe", "duties", "reason", "x"]),
                              st.one_of(json_values, st.sampled_from(["S1", "S2", "/nonexistent", "../rtmd"]),
                                        st.lists(st.floats(-1, 2), min_size=20, max_size=20)), max_size=2)),
    st.binary(max_size=100).filter(lambda b: b"\n" not in b).map(lambda b: b + b"\n"),
)


async def _ask(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, line: bytes) -> dict[str, Any]:
    writer.write(line)
    await writer.drain()
    return json.loads(await asyncio.wait_for(reader.readline(), ANSWER_TIMEOUT_S))


@pytest.mark.timeout(120)
@fuzz(12)
@given(lines=st.lists(live_lines, min_size=1, max_size=8))
def test_a_live_loop_answers_arbitrary_commands(tmp_path_factory: pytest.TempPathFactory,
                                                fuzz_components: Components, lines: list[bytes]) -> None:
    state = tmp_path_factory.mktemp("live")
    cfg = make_config(state)
    loop, driver, _ = make_loop(cfg, fuzz_components)

    async def main() -> None:
        await driver.start()
        server = ControlServer(cfg.operator.socket_path, lambda cmd, args: loop.command(cmd, args, driver.t_s))
        await server.start()
        try:
            reader, writer = await asyncio.open_unix_connection(str(cfg.operator.socket_path),
                                                                limit=4 * MAX_REQUEST_BYTES)
            for line in lines:
                _check_answer(await _ask(reader, writer, line))
                assert np.all((loop.u_prev >= 0) & (loop.u_prev <= 1)), loop.u_prev
                await driver.run_until(driver.t_s + cfg.service.supervision_period_s)
            status = await _ask(reader, writer, b'{"cmd": "status"}\n')
            assert status["ok"] and status["result"]["mode"] in ("idle", "auto", "manual", "fault"), status
            # a request line longer than the limit is refused with a reason, not a dropped daemon
            too_long = await _ask(reader, writer, b" " * (MAX_REQUEST_BYTES + 10) + b"\n")
            _check_answer(too_long)
            writer.close()
        finally:
            await server.stop()
            await loop.shutdown("fuzz done")

    asyncio.run(main())
