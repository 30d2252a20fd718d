"""Structured JSON logs on stdout (journald), the libraries' stdlib records in the same format.

:func:`configure_logging` sets structlog up once with the stdlib bridge: the
daemon's own events (``structlog.get_logger()``) and the records of pymodbus,
python-can and APScheduler (stdlib ``logging``) all pass through one
:class:`structlog.stdlib.ProcessorFormatter` and come out as one JSON object
per line with ``timestamp``, ``level``, ``logger`` and ``event``.
"""
from __future__ import annotations

import logging
import sys
from typing import TextIO

import structlog

__all__ = ["configure_logging", "LIBRARY_LOGGERS"]

#: Stdlib loggers of the libraries the daemon uses; they propagate to the root handler.
LIBRARY_LOGGERS = ("pymodbus", "can", "apscheduler", "asyncio")
#: Library loggers that log every routine action at INFO (APScheduler: each job run) start at WARNING.
QUIET_LOGGERS = ("apscheduler.executors", "apscheduler.scheduler")
#: Marker on the handler this module installs (so reconfiguring replaces it, not duplicates it).
_HANDLER_NAME = "rtmd-json"


def configure_logging(level: str = "info", *, stream: TextIO | None = None) -> None:
    """Configure structlog and the stdlib root logger to write JSON lines to ``stream`` (stdout).

    Parameters
    ----------
    level : ``debug``, ``info``, ``warning`` or ``error``.
    stream : where the lines go (default ``sys.stdout``).
    """
    lvl = getattr(logging, level.upper())
    shared = [
        structlog.contextvars.merge_contextvars,
        structlog.stdlib.add_log_level,
        structlog.stdlib.add_logger_name,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    structlog.configure(
        processors=[*shared, structlog.stdlib.PositionalArgumentsFormatter(),
                    structlog.processors.StackInfoRenderer(), structlog.processors.format_exc_info,
                    structlog.stdlib.ProcessorFormatter.wrap_for_formatter],
        logger_factory=structlog.stdlib.LoggerFactory(),
        wrapper_class=structlog.stdlib.BoundLogger,
        cache_logger_on_first_use=False,
    )
    formatter = structlog.stdlib.ProcessorFormatter(
        foreign_pre_chain=[*shared, structlog.stdlib.ExtraAdder(), structlog.processors.format_exc_info],
        processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta,
                    structlog.processors.JSONRenderer(default=str)],
    )
    handler = logging.StreamHandler(stream if stream is not None else sys.stdout)
    handler.set_name(_HANDLER_NAME)
    handler.setFormatter(formatter)
    root = logging.getLogger()
    for h in list(root.handlers):
        if h.get_name() == _HANDLER_NAME:
            root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(lvl)
    # the libraries' loggers (and their children, which a library or an earlier configuration may
    # have given handlers, levels or propagate=False) all go through the one JSON handler
    for name in list(logging.root.manager.loggerDict):
        if any(name == lib or name.startswith(lib + ".") for lib in LIBRARY_LOGGERS):
            lg = logging.getLogger(name)
            lg.handlers.clear()
            lg.setLevel(logging.NOTSET)
            lg.disabled = False
    for name in LIBRARY_LOGGERS:
        logging.getLogger(name).propagate = True
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(max(lvl, logging.WARNING))
