"""Structured JSON logs on stdout (journald), the libraries' stdlib records in the same format.

:func:`configure_logging` sets structlog up once with the stdlib bridge: the
daemon's own events (``structlog.get_logger()``) and the records of pymodbus,
python-can and APScheduler (stdlib ``logging``) all pass through one
:class:`structlog.stdlib.ProcessorFormatter` and come out as one JSON object
per line with ``timestamp``, ``level``, ``logger`` and ``event``.

Under systemd (stdout connected to the journal: ``JOURNAL_STREAM`` names the
device and inode of that very stream, systemd.exec(5)) each line also carries
its syslog priority, so ``journalctl -p err`` filters: a ``PRIORITY`` field in
the JSON, and a ``<N>`` prefix on the line, the sd-daemon(3) convention that
journald reads from a stream (``SyslogLevelPrefix=yes``, the default) and
strips before storing the message. Anywhere else (a terminal, a pipe, a file)
the lines are plain JSON.
"""
from __future__ import annotations

import logging
import os
import sys
import threading
from collections.abc import Mapping, MutableMapping
from typing import Any, TextIO

import structlog

__all__ = ["configure_logging", "log_thread_exception", "LIBRARY_LOGGERS", "SYSLOG_PRIORITY", "JournaldRenderer",
           "journal_stream", "syslog_priority"]

#: Stdlib loggers of the libraries the daemon uses; they propagate to the root handler.
LIBRARY_LOGGERS = ("pymodbus", "can", "apscheduler", "asyncio")
#: Library loggers that log every routine action at INFO (APScheduler: each job run) start at WARNING.
QUIET_LOGGERS = ("apscheduler.executors", "apscheduler.scheduler")
#: Marker on the handler this module installs (so reconfiguring replaces it, not duplicates it).
_HANDLER_NAME = "rtmd-json"
#: Syslog priority of each log level (syslog(3): LOG_CRIT 2, LOG_ERR 3, LOG_WARNING 4, LOG_INFO 6,
#: LOG_DEBUG 7); ``exception`` is an error with a traceback.
SYSLOG_PRIORITY: dict[str, int] = {"critical": 2, "exception": 3, "error": 3, "warning": 4, "warn": 4,
                                   "info": 6, "debug": 7, "notset": 7}
#: Priority of a record whose level is missing or unknown: LOG_NOTICE (5), between info and warning.
UNKNOWN_LEVEL_PRIORITY = 5
#: The environment variable systemd sets to ``DEVICE:INODE`` of the journal stream (systemd.exec(5)).
JOURNAL_STREAM_ENV = "JOURNAL_STREAM"


def syslog_priority(level: object) -> int:
    """The syslog priority (0..7) of a structlog/stdlib level name (``"error"`` -> 3)."""
    return SYSLOG_PRIORITY.get(str(level).lower(), UNKNOWN_LEVEL_PRIORITY)


def journal_stream(stream: TextIO, env: Mapping[str, str] | None = None) -> bool:
    """Whether ``stream`` is the journal stream systemd connected this process to.

    ``JOURNAL_STREAM`` alone is not enough: a child whose output is piped elsewhere inherits it, so
    the variable's device and inode are compared with the stream's own (systemd.exec(5)).
    """
    value = (os.environ if env is None else env).get(JOURNAL_STREAM_ENV, "")
    dev, sep, ino = value.partition(":")
    if not sep or not dev.isdigit() or not ino.isdigit():
        return False
    try:
        st = os.fstat(stream.fileno())
    except (AttributeError, OSError, ValueError):  # StringIO, a closed or detached stream
        return False
    return (st.st_dev, st.st_ino) == (int(dev), int(ino))


class JournaldRenderer:
    """Render an event as one JSON line; for journald add its ``PRIORITY`` and the ``<N>`` prefix.

    Parameters
    ----------
    journald : add the priority (field and line prefix); False renders plain JSON.
    """

    def __init__(self, *, journald: bool) -> None:
        self.journald = bool(journald)
        self._json = structlog.processors.JSONRenderer(default=str)

    def __call__(self, logger: Any, method_name: str, event_dict: MutableMapping[str, Any]) -> str:
        """The line for ``event_dict`` (structlog's renderer signature)."""
        if not self.journald:
            return str(self._json(logger, method_name, event_dict))
        priority = syslog_priority(event_dict.get("level", method_name))
        event_dict["PRIORITY"] = priority
        line = str(self._json(logger, method_name, event_dict))
        return f"<{priority}>{line}"


def configure_logging(level: str = "info", *, stream: TextIO | None = None, journald: bool | None = None) -> None:
    """Configure structlog and the stdlib root logger to write JSON lines to ``stream`` (stdout).

    Parameters
    ----------
    level : ``debug``, ``info``, ``warning`` or ``error``.
    stream : where the lines go (default ``sys.stdout``).
    journald : give each line its syslog priority (``PRIORITY`` field and ``<N>`` prefix); None
        (default): when ``stream`` is the journal stream systemd started the process with.
    """
    lvl = getattr(logging, level.upper())
    out = stream if stream is not None else sys.stdout
    if journald is None:
        journald = journal_stream(out)
    shared: list[structlog.typing.Processor] = [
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
                    JournaldRenderer(journald=journald)],
    )
    handler = logging.StreamHandler(out)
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
    threading.excepthook = log_thread_exception


def log_thread_exception(args: threading.ExceptHookArgs) -> None:
    """An exception that ended a thread (a library's: python-can's receive thread when its bus goes,
    a worker's) as one ``thread_failed`` error line with its traceback, like every other line, in
    place of Python's traceback on stderr; ``SystemExit`` ends a thread silently, as by default.
    Installed by :func:`configure_logging` as :data:`threading.excepthook`."""
    if args.exc_type is SystemExit:
        return
    name = args.thread.name if args.thread is not None else "?"
    structlog.get_logger("rtmd.daemon").error(
        "thread_failed", thread=name, error=f"{args.exc_type.__name__}: {args.exc_value}",
        exc_info=(args.exc_type, args.exc_value, args.exc_traceback))
