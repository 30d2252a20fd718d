"""Every ``rtmd ...`` command in the code blocks of docs/operation.md parses, and the operator's ones run.

The ``rtmd ctl`` and ``rtmd records`` commands run as written (no --config, no --socket) against an
installed layout rebuilt in a temporary folder: ``etc/rtmd/rtmd.toml`` and ``mold1.toml``, the
units' runtime and state folders (``rtmd.daemon.locate``'s folders pointed there), and a real
control loop over the simulated station answering on both units' sockets. The rest (``run``,
``check-config``, ``station``, ...) start daemons or servers and are parsed only.
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import shlex
import shutil
from pathlib import Path

import pytest
from structlog.testing import capture_logs

import rtmd.daemon.locate as locate
from rtmd.cli import build_parser, main
from tests.commands.test_ctl_daemon import ServerThread
from tests.daemon.conftest import make_config, make_loop

DOC = Path(__file__).resolve().parents[2] / "docs" / "operation.md"
#: The commands run against the rebuilt installed layout (the others are only parsed).
RUN_PREFIXES = (("ctl",), ("records",))
#: Commands expected to be refused by the daemon (exit 1): release without a wait-for-operator hold, and
#: ack/shelve of a warning that is not active on the quiet loop behind the doc's commands.
REFUSED = {"rtmd ctl release", "rtmd ctl ack spread_warning", "rtmd ctl shelve spread_warning --for-s 1800"}


def doc_commands(text: str) -> list[str]:
    """The ``rtmd`` commands of the doc's code blocks (indented or fenced), one per ``a | b`` alternative,
    without their trailing comments."""
    cmds: list[str] = []
    fenced = False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not (fenced or line.startswith("    ")):
            continue
        body = line.strip()
        if not body.startswith("rtmd "):
            continue
        words = shlex.split(body, comments=True)
        if "|" in words:
            i = words.index("|")
            head, alts = words[:i - 1], [words[i - 1], *[w for w in words[i + 1:] if w != "|"]]
            cmds.extend(shlex.join([*head, a]) for a in alts)
        else:
            cmds.append(shlex.join(words))
    return cmds


def test_the_doc_has_the_operator_commands() -> None:
    cmds = doc_commands(DOC.read_text())
    for must in ("rtmd ctl status", "rtmd ctl --mold mold1 status", "rtmd ctl pause", "rtmd ctl resume",
                 "rtmd records summary -1", "rtmd records list"):
        assert must in cmds, must
    assert not any("--csv" in c for c in cmds)


@pytest.mark.parametrize("cmd", doc_commands(DOC.read_text()))
def test_every_command_of_the_doc_parses(cmd: str) -> None:
    args = build_parser().parse_args(shlex.split(cmd)[1:])
    assert callable(args.func)


def test_the_operator_commands_of_the_doc_run_on_an_installed_layout(
        tmp_path: Path, components, monkeypatch: pytest.MonkeyPatch) -> None:
    etc, run_dir, state = tmp_path / "etc/rtmd", tmp_path / "run/rtmd", tmp_path / "var/lib/rtmd"
    for d in (etc, run_dir / "mold1", state / "mold1"):
        d.mkdir(parents=True)
    installed = '[service]\nstate_directory = "/var/lib/rtmd"\n[operator]\nsocket_path = "/run/rtmd/rtmd.sock"\n'
    (etc / "rtmd.toml").write_text(installed)
    (etc / "mold1.toml").write_text(installed)
    monkeypatch.setattr(locate, "INSTALLED_CONFIG_DIR", etc)
    monkeypatch.setattr(locate, "INSTALLED_RUNTIME_DIR", run_dir)
    monkeypatch.setattr(locate, "INSTALLED_STATE_DIR", state)
    monkeypatch.delenv("RTMD_CONFIG", raising=False)
    monkeypatch.chdir(tmp_path)
    cfg = make_config(state)      # the daemon of rtmd.service: records in the unit's state folder
    loop, drv, _ = make_loop(cfg, components)

    def handler(cmd, args):
        return loop.command(cmd, args, drv.t_s)

    main_srv = ServerThread(run_dir / "rtmd.sock", handler)
    mold_srv = ServerThread(run_dir / "mold1/rtmd.sock", handler)
    cmds = [c for c in doc_commands(DOC.read_text()) if tuple(shlex.split(c)[1:2]) in RUN_PREFIXES]
    ctl_cmds = [c for c in cmds if c.startswith("rtmd ctl")]
    rec_cmds = [c for c in cmds if c.startswith("rtmd records")]
    results: dict[str, tuple[int, str, str]] = {}
    try:
        main_srv.call(drv.start())
        with capture_logs():
            for c in ctl_cmds:
                results[c] = _run(c)
                if c == "rtmd ctl start S1":   # two control periods of the run, so it has cycles to show
                    main_srv.call(drv.run_until(drv.t_s + 2 * cfg.model.Ts_s))
        main_srv.call(loop.shutdown("test"))
    finally:
        main_srv.close()
        mold_srv.close()
    shutil.copy(cfg.records.path, state / "mold1" / cfg.records.path.name)   # mold1's records
    for c in rec_cmds:
        results[c] = _run(c)
    # without pyarrow: a clear error naming rtmd[parquet] (tests/commands/test_records_command.py)
    parquet_code = 0 if importlib.util.find_spec("pyarrow") is not None else 2
    for c, (code, out, err) in results.items():
        want = 1 if c in REFUSED else parquet_code if "parquet" in c else 0
        assert code == want, (c, out, err)
        assert "Traceback" not in err, (c, err)
        if not c.startswith("rtmd ctl --json"):   # the daemon's raw answer may hold nulls; nothing else does
            assert "null" not in out, (c, out)
    assert results["rtmd ctl --mold mold1 status"][1].startswith("mode ")
    assert re.match(r"started run 1: recipe S1 from ", results["rtmd ctl start S1"][1])
    assert (tmp_path / "run.csv").is_file() and (tmp_path / "run.png").is_file()


def _run(cmd: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(shlex.split(cmd)[1:])
    return code, out.getvalue(), err.getvalue()
