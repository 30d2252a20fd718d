"""``rtmd run``'s process environment: one BLAS thread and two malloc arenas, re-executed once to apply them."""
from __future__ import annotations

import sys
import types

import pytest

import rtmd.commands.run as run_cmd

VARIABLES = (*run_cmd.BLAS_THREAD_VARIABLES, run_cmd.MALLOC_ARENA_VARIABLE, run_cmd.REEXEC_MARK)


@pytest.fixture
def execs(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """The argv of each ``os.execv`` the function makes (none is made), as if started by ``python -m rtmd.cli``."""
    calls: list[list[str]] = []
    for v in VARIABLES:
        monkeypatch.delenv(v, raising=False)
    main = types.ModuleType("__main__")
    main.__spec__ = types.SimpleNamespace(name="rtmd.cli")  # type: ignore[assignment]
    monkeypatch.setitem(sys.modules, "__main__", main)
    monkeypatch.setattr(run_cmd.os, "execv", lambda exe, argv: calls.append(list(argv)))
    return calls


def test_the_daemon_re_executes_once_with_the_arenas_and_one_blas_thread(execs: list[list[str]]) -> None:
    run_cmd._process_environment(malloc_arenas=run_cmd.DAEMON_MALLOC_ARENAS)
    assert len(execs) == 1 and execs[0][0] == sys.executable
    env = run_cmd.os.environ
    assert env[run_cmd.MALLOC_ARENA_VARIABLE] == "2"
    assert all(env[v] == "1" for v in run_cmd.BLAS_THREAD_VARIABLES)
    # the re-executed process has them all and the mark: it goes on, no second exec
    run_cmd._process_environment(malloc_arenas=run_cmd.DAEMON_MALLOC_ARENAS)
    assert len(execs) == 1


def test_the_units_settings_are_kept_and_need_no_re_exec(execs: list[list[str]],
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    for v in run_cmd.BLAS_THREAD_VARIABLES:
        monkeypatch.setenv(v, "1")
    monkeypatch.setenv(run_cmd.MALLOC_ARENA_VARIABLE, "4")  # an operator's own value stays
    run_cmd._process_environment(malloc_arenas=run_cmd.DAEMON_MALLOC_ARENAS)
    assert execs == [] and run_cmd.os.environ[run_cmd.MALLOC_ARENA_VARIABLE] == "4"


def test_the_offline_commands_set_no_arenas(execs: list[list[str]], monkeypatch: pytest.MonkeyPatch) -> None:
    for v in run_cmd.BLAS_THREAD_VARIABLES:
        monkeypatch.setenv(v, "1")
    run_cmd._process_environment()  # experiment, commission: BLAS threads only
    assert execs == [] and run_cmd.MALLOC_ARENA_VARIABLE not in run_cmd.os.environ
