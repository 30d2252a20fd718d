"""sd_notify over a Unix datagram socket, as systemd receives it."""
from __future__ import annotations

import socket
from pathlib import Path

from rtmd.daemon.notify import SystemdNotifier


def test_messages_reach_the_socket(tmp_path: Path) -> None:
    path = tmp_path / "notify"
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(str(path))
    rx.settimeout(2)
    n = SystemdNotifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "20000000"})
    assert n.enabled and n.watchdog_s == 20.0 and n.watchdog_interval_s == 10.0
    assert n.ready("first read ok")
    assert rx.recv(1024) == b"READY=1\nSTATUS=first read ok"
    assert n.watchdog()
    assert rx.recv(1024) == b"WATCHDOG=1"
    assert n.extend_timeout(30.0)
    assert rx.recv(1024) == b"EXTEND_TIMEOUT_USEC=30000000"
    assert n.stopping()
    assert rx.recv(1024) == b"STOPPING=1"
    n.close()
    rx.close()


def test_without_systemd_everything_is_a_no_op() -> None:
    n = SystemdNotifier({})
    assert not n.enabled and n.watchdog_interval_s is None
    assert n.ready() is False and n.watchdog() is False


def test_watchdog_for_another_pid_is_ignored() -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_s is None
