"""JSON logs: the daemon's structlog events and the libraries' stdlib records in one format."""
from __future__ import annotations

import io
import json
import logging

import structlog

from rtmd.daemon.logging import configure_logging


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
