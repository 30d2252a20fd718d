"""JSON logs: the daemon's structlog events and the libraries' stdlib records in one format."""
from __future__ import annotations

import io
import json
import logging

import structlog

from rtmd.daemon.structured_log import configure_logging


def test_structlog_and_stdlib_records_are_the_same_json() -> None:
    buf = io.StringIO()
    configure_logging("info", stream=buf)
    try:
        structlog.get_logger("rtmd.daemon").info("cycle", cycle=3, reference_c=120.0)
        logging.getLogger("pymodbus.logging").warning("connection lost to %s", "127.0.0.1:5020")
        logging.getLogger("apscheduler.scheduler").debug("dropped below the level")
        lines = [json.loads(x) for x in buf.getvalue().splitlines()]
    finally:
        logging.getLogger().handlers.clear()
        structlog.reset_defaults()
    assert len(lines) == 2
    own, lib = lines
    assert own["event"] == "cycle" and own["cycle"] == 3 and own["level"] == "info"
    assert own["logger"] == "rtmd.daemon" and "timestamp" in own
    assert lib["event"] == "connection lost to 127.0.0.1:5020" and lib["level"] == "warning"
    assert lib["logger"] == "pymodbus.logging" and "timestamp" in lib


def _capture(journald: bool | None, stream: io.TextIOBase | None = None) -> list[str]:
    buf = stream if stream is not None else io.StringIO()
    configure_logging("debug", stream=buf, journald=journald)
    try:
        log = structlog.get_logger("rtmd.daemon")
        log.debug("step", n=1)
        log.info("cycle", cycle=3)
        log.warning("late", by_s=0.4)
        log.error("fault_latched", reason="overtemp")
        logging.getLogger("pymodbus.logging").error("connection lost")
        logging.getLogger("can.interfaces").critical("bus off")
        buf.flush()
        if isinstance(buf, io.StringIO):
            return buf.getvalue().splitlines()
        buf.seek(0)
        return buf.read().splitlines()
    finally:
        logging.getLogger().handlers.clear()
        structlog.reset_defaults()


#: syslog(3) priorities, written out independently of the module's table.
LOG_CRIT, LOG_ERR, LOG_WARNING, LOG_INFO, LOG_DEBUG = 2, 3, 4, 6, 7


def test_under_journald_every_line_carries_its_syslog_priority() -> None:
    lines = _capture(journald=True)
    expected = [LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERR, LOG_ERR, LOG_CRIT]
    assert len(lines) == len(expected)
    for line, prio in zip(lines, expected, strict=True):
        prefix, body = line[:3], line[3:]
        assert prefix == f"<{prio}>", line  # sd-daemon(3): journald reads and strips it
        rec = json.loads(body)
        assert rec["PRIORITY"] == prio
    # what `journalctl -p err` keeps: priority <= 3
    kept = [json.loads(x[3:])["event"] for x in lines if int(x[1]) <= LOG_ERR]
    assert kept == ["fault_latched", "connection lost", "bus off"]


def test_outside_journald_lines_are_plain_json() -> None:
    lines = _capture(journald=False)
    recs = [json.loads(x) for x in lines]  # no prefix: every line parses as it is
    assert [r["level"] for r in recs] == ["debug", "info", "warning", "error", "error", "critical"]
    assert all("PRIORITY" not in r for r in recs)


def test_the_journal_stream_is_recognised_by_device_and_inode(tmp_path, monkeypatch) -> None:
    import os

    from rtmd.daemon.structured_log import journal_stream

    with open(tmp_path / "journal", "w+") as f, open(tmp_path / "other", "w+") as g:
        st = os.fstat(f.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert journal_stream(f, env)
        assert not journal_stream(g, env)  # inherited variable, output redirected elsewhere
        assert not journal_stream(f, {})
        assert not journal_stream(f, {"JOURNAL_STREAM": "garbage"})
        assert not journal_stream(io.StringIO(), env)
        # auto-detection in configure_logging (journald=None) reads the process environment
        monkeypatch.setenv("JOURNAL_STREAM", env["JOURNAL_STREAM"])
        assert _capture(journald=None, stream=f)[3].startswith("<3>{")
        assert _capture(journald=None, stream=g)[3].startswith("{")


def test_rtmd_run_under_a_journal_stream_prefixes_its_lines(tmp_path) -> None:
    """A real process started as systemd would (stdout a stream named by JOURNAL_STREAM)."""
    import os
    import subprocess
    import sys

    out = tmp_path / "stdout"
    code = ("import structlog; from rtmd.daemon.structured_log import configure_logging; configure_logging('info'); "
            "structlog.get_logger('rtmd.daemon').error('fault_latched'); "
            "structlog.get_logger('rtmd.daemon').info('cycle')")
    with out.open("w") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        subprocess.run([sys.executable, "-c", code], stdout=f, env=env, check=True, timeout=60)
    lines = out.read_text().splitlines()
    assert [x[:3] for x in lines] == ["<3>", "<6>"]
    assert json.loads(lines[0][3:])["event"] == "fault_latched"


def test_an_exception_that_ends_a_thread_is_one_error_line_with_its_traceback() -> None:
    import threading

    buf = io.StringIO()
    before = threading.excepthook
    configure_logging("info", stream=buf)

    def receive() -> None:
        raise RuntimeError("Cannot operate on a closed bus")

    try:
        t = threading.Thread(target=receive, name="Notifier for bus can0")
        t.start()
        t.join()
        quiet = threading.Thread(target=lambda: (_ for _ in ()).throw(SystemExit(0)))
        quiet.start()
        quiet.join()
        lines = [json.loads(x) for x in buf.getvalue().splitlines()]
    finally:
        threading.excepthook = before
        logging.getLogger().handlers.clear()
        structlog.reset_defaults()
    assert len(lines) == 1, lines  # SystemExit ends its thread silently
    (line,) = lines
    assert line["event"] == "thread_failed" and line["level"] == "error"
    assert line["thread"] == "Notifier for bus can0"
    assert line["error"] == "RuntimeError: Cannot operate on a closed bus"
    assert "Traceback" in line["exception"] and "in receive" in line["exception"]
