"""Exit statuses of ``rtmd run`` (no heavy imports: ``rtmd run --help`` lists them before numpy loads)."""
from __future__ import annotations

__all__ = ["EXIT_OK", "EXIT_INTERNAL_ERROR", "EXIT_CONFIG_ERROR", "EXIT_RECORDS_UNWRITABLE",
           "EXIT_STATION_UNREACHABLE", "EXIT_LISTEN_FAILED", "EXIT_CODES"]

#: Exit status of a clean stop (SIGTERM/SIGINT: heaters off, records flushed).
EXIT_OK = 0
#: Exit status of ``rtmd run`` when the stop could not write the records or the checkpoint (heaters
#: off all the same); 0 is a clean stop, 2 (the CLI's) a configuration error.
EXIT_RECORDS_UNWRITABLE = 3
#: Exit status of ``rtmd run`` on an unexpected error (a bug): one line on stderr, the traceback in the log.
EXIT_INTERNAL_ERROR = 1
#: Exit status of ``rtmd run`` for an invalid configuration (``rtmd.commands.EXIT_USER_ERROR``).
EXIT_CONFIG_ERROR = 2
#: Exit status of ``rtmd run`` when the station did not answer within ``service.station_wait_give_up_wall_s``.
EXIT_STATION_UNREACHABLE = 4
#: Exit status of ``rtmd run`` when the operator socket or the metrics address cannot be listened on.
EXIT_LISTEN_FAILED = 5
#: Every exit status of ``rtmd run`` and what it means (``rtmd run --help``, docs/operation.md).
EXIT_CODES: dict[int, str] = {
    EXIT_OK: "stopped cleanly (SIGTERM/SIGINT; heaters off, records flushed)",
    EXIT_INTERNAL_ERROR: "unexpected error (a bug: the traceback is in the log)",
    EXIT_CONFIG_ERROR: "invalid configuration, mold, ROM, recipe or option (named on stderr)",
    EXIT_RECORDS_UNWRITABLE: "records or checkpoint file cannot be written (at start, during the run or at "
                             "the stop; heaters off all the same)",
    EXIT_STATION_UNREACHABLE: "the station did not answer within service.station_wait_give_up_wall_s",
    EXIT_LISTEN_FAILED: "the operator socket or the metrics address cannot be listened on",
}
