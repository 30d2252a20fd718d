"""systemd notifications (sd_notify) over the ``NOTIFY_SOCKET`` Unix datagram socket, no dependency.

``READY=1`` after the first successful read, ``WATCHDOG=1`` only while the
control cycle is alive (and while waiting for the station at start), ``STOPPING=1`` on shutdown,
``STATUS=...`` free text, ``EXTEND_TIMEOUT_USEC=...`` while waiting for the station at start (so
``TimeoutStartSec=`` does not kill a daemon that waits for a station booting slower than the PC).
Without ``NOTIFY_SOCKET`` (not under systemd) every call is a no-op.
An address starting with ``@`` is an abstract socket.
"""
from __future__ import annotations

import os
import socket
from collections.abc import Mapping

__all__ = ["SystemdNotifier"]

#: Environment variables systemd sets for a Type=notify service.
NOTIFY_SOCKET_ENV = "NOTIFY_SOCKET"
WATCHDOG_USEC_ENV = "WATCHDOG_USEC"
WATCHDOG_PID_ENV = "WATCHDOG_PID"
#: Microseconds per second.
USEC_PER_S = 1_000_000
#: Fraction of WatchdogSec between two WATCHDOG=1 (systemd's recommendation: half).
WATCHDOG_KICK_FRACTION = 0.5


class SystemdNotifier:
    """Sends sd_notify messages; ``enabled`` is False when not started by systemd.

    Parameters
    ----------
    env : the environment to read ``NOTIFY_SOCKET``/``WATCHDOG_USEC`` from (default ``os.environ``).
    """

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        addr = env.get(NOTIFY_SOCKET_ENV, "")
        self._addr: str | bytes | None = None
        if addr:
            self._addr = b"\0" + addr[1:].encode() if addr.startswith("@") else addr
        self._sock: socket.socket | None = None
        usec = env.get(WATCHDOG_USEC_ENV)
        pid = env.get(WATCHDOG_PID_ENV)
        wd_for_us = pid is None or pid == str(os.getpid())
        #: WatchdogSec of the unit, s (None when the watchdog is off).
        self.watchdog_s: float | None = int(usec) / USEC_PER_S if usec and wd_for_us else None

    @property
    def enabled(self) -> bool:
        """Whether a notify socket is configured."""
        return self._addr is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """Wall seconds between two WATCHDOG=1 (half of WatchdogSec), None when the watchdog is off."""
        return None if self.watchdog_s is None else self.watchdog_s * WATCHDOG_KICK_FRACTION

    def notify(self, *fields: str) -> bool:
        """Send ``fields`` (``"READY=1"``, ...) as one datagram; return whether it was sent."""
        if self._addr is None:
            return False
        if self._sock is None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        try:
            self._sock.sendto("\n".join(fields).encode(), self._addr)
        except OSError:
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (and a status line)."""
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the control loop is alive."""
        return self.notify("WATCHDOG=1")

    def extend_timeout(self, seconds: float) -> bool:
        """``EXTEND_TIMEOUT_USEC``: the start (or stop) may take ``seconds`` more from now, s."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={int(round(seconds * USEC_PER_S))}")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``."""
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        """``STATUS=text``."""
        return self.notify(f"STATUS={text}")

    def close(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
