"""The operator interface: JSON lines over a Unix socket whose file mode is the access control.

Each request is one JSON object on one line, ``{"cmd": "status"}``,
``{"cmd": "start", "recipe": "S1"}``, ``{"cmd": "manual", "duties": [...]}``;
each answer one line, ``{"ok": true, "result": {...}}`` or
``{"ok": false, "error": "..."}``. Every request gets an answer, whatever the handler raises:
an unexpected exception is an ``{"ok": false}`` answer naming it (logged once, its traceback at
debug level), and the connection stays open for the next request.

Connections are bounded: at most ``max_connections`` at a time (one more is answered with a
one-line refusal and closed at once), each closed after ``idle_timeout_s`` of wall time without a
request (or with an answer the client does not read), requests at most ``max_request_bytes``.
So no number of idle or slow clients can use up the daemon's file descriptors or hold its event
loop. Nothing listens on the network: the socket
is a file (mode 0660 by default: the service's user and group only; put it in
a folder only they can enter, such as systemd's ``RuntimeDirectory=``).

Every command is logged with its caller's credentials as the kernel gives them (``SO_PEERCRED``:
``caller_uid``, ``caller_gid``, ``caller_pid``): ``operator_request`` on arrival (``status`` at
debug level, any other command at info), the refusal or failure lines, and, through structlog's
context variables and :func:`current_caller`, whatever the handler logs or records meanwhile.

:class:`ControlServer` serves a handler coroutine inside the daemon's loop;
:func:`send_command` is the blocking client ``rtmd ctl`` uses (:class:`DaemonUnreachable` tells a
daemon that is not running from a socket the caller may not use).
"""
from __future__ import annotations

import asyncio
import contextvars
import errno
import json
import logging
import math
import os
import socket
import stat
import struct
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog

from rtmd.daemon.permissions import owning_group

__all__ = ["ControlServer", "send_command", "COMMANDS", "ControlError", "MAX_REQUEST_BYTES",
           "DEFAULT_SOCKET_MODE", "DEFAULT_MAX_CONNECTIONS", "DEFAULT_IDLE_TIMEOUT_WALL_S",
           "REFUSAL_ERRORS", "check_socket_mode", "check_socket_directory", "DaemonUnreachable", "Caller",
           "current_caller", "peer_credentials"]

#: The commands the daemon understands.
COMMANDS = ("status", "start", "release", "pause", "resume", "abort", "manual", "auto", "reset", "ambient", "ack",
            "shelve")
#: Longest request line accepted by default, bytes (``operator.max_request_bytes``).
MAX_REQUEST_BYTES = 64 * 1024
#: Operator connections open at once by default (``operator.max_connections``).
DEFAULT_MAX_CONNECTIONS = 16
#: Wall seconds a connection may stay without a request by default (``operator.idle_timeout_wall_s``).
DEFAULT_IDLE_TIMEOUT_WALL_S = 30.0
#: Exceptions a handler raises to refuse a command (its message is the answer, logged at info).
#: Anything else is unexpected: answered as an internal error naming it, traceback at debug level.
REFUSAL_ERRORS: tuple[type[BaseException], ...] = (ValueError, RuntimeError, LookupError, TypeError, OSError)
#: Log level of the request line of a command that changes something (with the caller), and of
#: ``status`` (polled by scripts and dashboards: debug, so it does not flood the journal).
COMMAND_LOG_LEVEL, STATUS_LOG_LEVEL = logging.INFO, logging.DEBUG
#: Client timeout for one request, s.
DEFAULT_CLIENT_TIMEOUT_S = 10.0

#: Default permission bits of the socket file: the service's user and group (read/write), nobody else.
DEFAULT_SOCKET_MODE = 0o660
#: Permission bits of a socket folder the server has to create (user all, group enter and list).
SOCKET_DIRECTORY_MODE = 0o750
#: Permission bits a socket file may never carry: any access for "other" users.
FORBIDDEN_SOCKET_BITS = 0o007

Handler = Callable[[str, dict[str, Any]], Awaitable[dict[str, Any]]]
log = structlog.get_logger("rtmd.control_socket")


class ControlError(RuntimeError):
    """A command was refused by the daemon, or the daemon cannot be reached."""


class DaemonUnreachable(ControlError):
    """The daemon's socket cannot be connected to (not running, or no permission); ``errno`` says which."""

    def __init__(self, message: str, errno_: int | None) -> None:
        super().__init__(message)
        self.errno = errno_


#: errno values of a socket nobody listens on (no file, or a stale file of a stopped daemon).
NOT_LISTENING_ERRNOS = (errno.ENOENT, errno.ECONNREFUSED, errno.ENOTDIR)
#: errno values of a socket (or folder) the caller may not use.
PERMISSION_ERRNOS = (errno.EACCES, errno.EPERM)
#: ``struct ucred`` of SO_PEERCRED: pid, uid, gid (three C ints).
_UCRED = struct.Struct("3i")


@dataclass(frozen=True)
class Caller:
    """Who sent an operator command: the peer's credentials the kernel gives (SO_PEERCRED)."""

    pid: int
    uid: int
    gid: int

    def fields(self) -> dict[str, int]:
        """As log and record fields: ``caller_uid``, ``caller_gid``, ``caller_pid``."""
        return {"caller_uid": self.uid, "caller_gid": self.gid, "caller_pid": self.pid}


_CALLER: contextvars.ContextVar[Caller | None] = contextvars.ContextVar("rtmd_operator_caller", default=None)


def current_caller() -> Caller | None:
    """The caller of the operator command being handled (inside the handler), else None."""
    return _CALLER.get()


def peer_credentials(sock: socket.socket | None) -> Caller | None:
    """The peer of a connected Unix socket (SO_PEERCRED), or None where the platform has none."""
    if sock is None or not hasattr(socket, "SO_PEERCRED"):
        return None
    try:
        pid, uid, gid = _UCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size))
    except OSError:
        return None
    return Caller(pid=pid, uid=uid, gid=gid)


class ControlServer:
    """Serves the operator commands on a Unix socket.

    Parameters
    ----------
    path : the socket file.
    mode : its permission bits (0o660 by default).
    handler : ``await handler(cmd, args) -> result dict``; raise ``ValueError``/``RuntimeError`` to refuse
        (any other exception is answered too, as an internal error).
    max_connections : connections served at once; one more is refused with a one-line answer and closed.
    idle_timeout_s : wall seconds a connection may wait for its next request (or take to read an
        answer) before it is closed with a one-line answer.
    max_request_bytes : longest request line, bytes (a longer one is refused and the connection closed).
    """

    def __init__(self, path: str | Path, handler: Handler, *, mode: int = DEFAULT_SOCKET_MODE,
                 max_connections: int = DEFAULT_MAX_CONNECTIONS,
                 idle_timeout_s: float = DEFAULT_IDLE_TIMEOUT_WALL_S,
                 max_request_bytes: int = MAX_REQUEST_BYTES) -> None:
        check_socket_mode(mode)
        if max_connections < 1 or not idle_timeout_s > 0 or max_request_bytes < 1:
            raise ValueError("ControlServer needs max_connections >= 1, idle_timeout_s > 0, max_request_bytes >= 1")
        self.path = Path(path)
        self.mode = mode
        self.max_connections = int(max_connections)
        self.idle_timeout_s = float(idle_timeout_s)
        self.max_request_bytes = int(max_request_bytes)
        self._handler = handler
        self._server: asyncio.AbstractServer | None = None
        self._open: set[asyncio.StreamWriter] = set()
        #: connections refused over the cap, and closed for idling, since start (for tests and logs)
        self.refused = 0
        self.timed_out = 0

    @property
    def connections(self) -> int:
        """Operator connections open now (served, not counting refused ones)."""
        return len(self._open)

    async def start(self) -> None:
        """Bind the socket (removing a stale one; refusing if another daemon listens) and serve."""
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise OSError(f"operator socket path {self.path} exists and is not a socket")
            if _listening(self.path):
                raise OSError(f"operator socket {self.path} is in use: is another rtmd daemon running?")
            self.path.unlink()
        self.path.parent.mkdir(mode=SOCKET_DIRECTORY_MODE, parents=True, exist_ok=True)
        check_socket_directory(self.path.parent)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            # Linux binds the file with the socket inode's mode (less the umask): set it before bind,
            # so the socket is never reachable by anyone else, not even between bind and chmod
            os.fchmod(sock.fileno(), self.mode)
            sock.bind(str(self.path))
            os.chmod(self.path, self.mode)
            self._server = await asyncio.start_unix_server(self._serve, sock=sock, limit=self.max_request_bytes)
        except BaseException:
            sock.close()
            raise

    async def stop(self) -> None:
        """Stop serving and remove the socket file."""
        if self._server is not None:
            self._server.close()
            for w in list(self._open):
                w.close()
            await self._server.wait_closed()
            self._server = None
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if len(self._open) >= self.max_connections:
            self.refused += 1
            log.warning("operator_connection_refused", open=len(self._open), max_connections=self.max_connections)
            try:
                writer.write(_line({"ok": False, "error": f"too many operator connections ({len(self._open)} open, "
                                                         f"operator.max_connections = {self.max_connections}): "
                                                         "connection refused, try again later"}))
            except (ConnectionError, RuntimeError):
                pass
            writer.close()  # at once: its file descriptor is not held (no drain, no wait)
            return
        self._open.add(writer)
        caller = peer_credentials(writer.get_extra_info("socket"))
        try:
            while True:
                try:
                    line = await asyncio.wait_for(reader.readline(), self.idle_timeout_s)
                except TimeoutError:
                    self.timed_out += 1
                    msg = (f"no request for {self.idle_timeout_s:g} s (operator.idle_timeout_wall_s): "
                           "connection closed")
                    await self._reply(writer, {"ok": False, "error": msg})
                    break
                except (asyncio.LimitOverrunError, ValueError):
                    await self._reply(writer, {"ok": False, "error": f"request longer than {self.max_request_bytes} "
                                                                     "bytes (operator.max_request_bytes)"})
                    break
                if not line:
                    break
                await self._reply(writer, await self._dispatch(line, caller))
        except (TimeoutError, ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._open.discard(writer)
            writer.close()

    async def _reply(self, writer: asyncio.StreamWriter, obj: dict[str, Any]) -> None:
        """Write one answer line; a client that does not read it within the idle timeout is dropped."""
        writer.write(_line(obj))
        await asyncio.wait_for(writer.drain(), self.idle_timeout_s)

    async def _dispatch(self, line: bytes, caller: Caller | None = None) -> dict[str, Any]:
        try:
            req = json.loads(line)
        except (ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError, nested too deep
            return {"ok": False, "error": f"request is not UTF-8 JSON: {err}"}
        if not isinstance(req, dict) or not isinstance(req.get("cmd"), str):
            return {"ok": False, "error": 'request must be an object with a string "cmd"'}
        cmd = req.pop("cmd")
        if cmd not in COMMANDS:
            return {"ok": False, "error": f"unknown command {cmd!r}; known: {', '.join(COMMANDS)}"}
        who = caller.fields() if caller is not None else {}
        # every line logged while the command runs (the daemon's "operator_command" too) names the
        # caller: structlog's contextvars, merged by rtmd.daemon.structured_log
        token = _CALLER.set(caller)
        try:
            with structlog.contextvars.bound_contextvars(**who):
                log.log(STATUS_LOG_LEVEL if cmd == "status" else COMMAND_LOG_LEVEL, "operator_request",
                        cmd=cmd, **who)
                try:
                    result = await self._handler(cmd, req)
                except REFUSAL_ERRORS as err:
                    log.info("operator_command_refused", cmd=cmd, error=_reason(err), **who)
                    return {"ok": False, "error": _reason(err)}
                except Exception as err:
                    log.warning("operator_command_failed", cmd=cmd, error=f"{type(err).__name__}: {err}", **who)
                    log.debug("operator_command_failed_traceback", cmd=cmd, exc_info=True)
                    return {"ok": False, "error": f"{cmd}: internal error: {type(err).__name__}: {err}"}
        finally:
            _CALLER.reset(token)
        return {"ok": True, "result": result}


def _reason(err: BaseException) -> str:
    """The text of a refusal: the message (a KeyError's without its quotes), or the type if empty."""
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
    return text or type(err).__name__


def check_socket_mode(mode: int) -> None:
    """Refuse socket permission bits that give every local user the heaters (any "other" bit).

    Raises
    ------
    ValueError
        Naming the mode and what to use instead.
    """
    if not 0 <= mode <= 0o777:
        raise ValueError(f"operator socket mode {mode:#o} is not a permission mode 0..0777")
    if mode & FORBIDDEN_SOCKET_BITS:
        raise ValueError(f"operator socket mode {mode:04o} lets every local user command the heaters; "
                         f"use {DEFAULT_SOCKET_MODE:04o} or stricter (the service's user and group only)")


def check_socket_directory(folder: Path) -> None:
    """Refuse a socket folder that anyone may write (another user could replace the socket).

    Raises
    ------
    OSError
        Naming the folder and its mode.
    """
    st = folder.stat()
    if st.st_mode & stat.S_IWOTH:
        raise PermissionError(f"operator socket folder {folder} is writable by every user (mode "
                              f"{stat.S_IMODE(st.st_mode):04o}): put the socket in a folder only the service "
                              "can write, e.g. /run/rtmd (systemd RuntimeDirectory=)")


def _line(obj: dict[str, Any]) -> bytes:
    """One answer line: JSON (arrays as lists, NaN/inf as null) and a newline."""
    return json.dumps(_plain(obj), allow_nan=False).encode() + b"\n"


def _plain(o: Any) -> Any:
    """JSON-ready copy: arrays to lists, NaN/inf to None."""
    if hasattr(o, "tolist"):
        o = o.tolist()
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if o is None or isinstance(o, (str, int, bool)):
        return o
    return str(o)



def _unreachable(path: Path, err: OSError) -> DaemonUnreachable:
    """The client's message for a failed connect: not running, no permission, or the OS's reason."""
    if err.errno in PERMISSION_ERRNOS:
        return DaemonUnreachable(f"permission denied on {path}: add your user to the {owning_group(path)} group "
                                 "(the operator socket is for the service's user and group)", err.errno)
    if err.errno in NOT_LISTENING_ERRNOS:
        return DaemonUnreachable(f"cannot reach the daemon at {path} (not running?)", err.errno)
    return DaemonUnreachable(f"cannot reach the daemon at {path}: {err.strerror or err}", err.errno)


def _listening(path: Path) -> bool:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.settimeout(1.0)
        s.connect(str(path))
        return True
    except OSError:
        return False
    finally:
        s.close()


def send_command(path: str | Path, cmd: str, *, timeout_s: float = DEFAULT_CLIENT_TIMEOUT_S,
                 **args: Any) -> dict[str, Any]:
    """Send one command to the daemon and return its result.

    Raises
    ------
    ControlError
        If the daemon cannot be reached or refuses the command (its reason in the message).
    """
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    try:
        try:
            s.connect(str(path))
        except OSError as err:
            raise _unreachable(Path(path), err) from None
        s.sendall(json.dumps({"cmd": cmd, **args}).encode() + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                raise ControlError(f"the daemon at {path} closed the connection without answering")
            buf += chunk
    except TimeoutError:
        raise ControlError(f"no answer from the daemon at {path} within {timeout_s} s") from None
    finally:
        s.close()
    ans = json.loads(buf)
    if not ans.get("ok"):
        raise ControlError(ans.get("error", "refused"))
    return ans.get("result", {})
