"""Temporary non-root accounts for the tests of what an operator may do (tests run as root in CI).

:func:`operator_accounts` makes a group (the service's group of a deployment), a member of it and
an outsider with ``groupadd``/``useradd``, and removes them afterwards. :func:`run_as` runs Python
code in a subprocess that drops to one of them with ``setgroups``/``setgid``/``setuid``.

The interpreter's standard library may live where the accounts cannot read (pyenv under /root), so
the code given to :func:`run_as` runs after ``preload`` (imports done as root); whatever it opens
after the drop (sockets, records files) is opened with the account's rights.
"""
from __future__ import annotations

import contextlib
import grp
import os
import pwd
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

needs_root_accounts = pytest.mark.skipif(
    os.geteuid() != 0 or not shutil.which("useradd") or not shutil.which("groupadd"),
    reason="needs root with useradd/groupadd to make a non-root operator of the group")

#: What a subprocess of :func:`run_as` imports before dropping its privileges.
PRELOAD = ("import os, sys, json, csv, io, grp, errno, socket, sqlite3, struct, numpy, rtmd.daemon.records, "
           "rtmd.commands.records, rtmd.commands.ctl, rtmd.daemon.control_socket, rtmd.daemon.locate, "
           "rtmd.daemon.config; from rtmd.cli import build_parser, main; build_parser()")


@dataclass(frozen=True)
class Accounts:
    """uid/gid of the temporary accounts: ``member`` in ``group``; ``outsider`` in a group of its own."""

    group: str
    gid: int
    member_uid: int
    outsider_uid: int
    outsider_gid: int


@contextlib.contextmanager
def operator_accounts() -> Iterator[Accounts]:
    """Make the temporary group, member and outsider; remove them at the end."""
    tag = uuid.uuid4().hex[:8]
    group, member, outsider = f"rtg{tag}", f"rtm{tag}", f"rto{tag}"
    subprocess.run(["groupadd", group], check=True)
    try:
        subprocess.run(["useradd", "-M", "-N", "-g", group, "-s", "/usr/sbin/nologin", member], check=True)
        subprocess.run(["useradd", "-M", "-U", "-s", "/usr/sbin/nologin", outsider], check=True)
        out = pwd.getpwnam(outsider)
        yield Accounts(group=group, gid=grp.getgrnam(group).gr_gid, member_uid=pwd.getpwnam(member).pw_uid,
                       outsider_uid=out.pw_uid, outsider_gid=out.pw_gid)
    finally:
        for u in (member, outsider):
            subprocess.run(["userdel", u], check=False, capture_output=True)
        subprocess.run(["groupdel", group], check=False, capture_output=True)
        subprocess.run(["groupdel", outsider], check=False, capture_output=True)


def run_as(uid: int, gid: int, argv: list[str], *, env: dict[str, str] | None = None,
           timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """``rtmd ARGV...`` in a subprocess running as uid/gid (no supplementary groups), from ``/``."""
    code = f"{PRELOAD}; os.setgroups([]); os.setgid({gid}); os.setuid({uid}); sys.exit(main(sys.argv[1:]))"
    full = {**os.environ, "PYTHONPATH": str(ROOT), "HOME": "/nonexistent", "PYTHONDONTWRITEBYTECODE": "1"}
    full.pop("RTMD_CONFIG", None)
    full.update(env or {})
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, env=full, cwd="/",
                          timeout=timeout_s)
