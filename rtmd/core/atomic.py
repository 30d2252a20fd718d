"""Atomic file writes: the one way rtmd writes a whole file (checkpoints, ROMs, reports, figures, exports).

The content goes to a temporary file in the target's own folder (same file system, so the rename is
atomic), named ``.<name>.<pid>-<token>.tmp<suffix>``: hidden, unique per writer, and ending with the
target's suffix so that writers which choose the format by the extension (matplotlib's ``savefig``,
``numpy.savez``) still do. The file is fsync'ed, ``os.replace``'d onto the target, and the folder is
fsync'ed. On any error the temporary file is removed and the target is the old file, untouched, or
absent; a reader never sees half a file.
"""
from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = ["TMP_TAG", "atomic_open", "atomic_path", "temporary_path", "write_bytes_atomic", "write_text_atomic"]

#: What every temporary file's name carries before the target's suffix.
TMP_TAG = ".tmp"
#: Permission bits of a new file before the umask (what ``open(path, "w")`` uses).
DEFAULT_PERMISSIONS = 0o666
#: Bytes of randomness in a temporary name (with the pid: two writers never share a name).
_TOKEN_BYTES = 4


def temporary_path(path: str | Path) -> Path:
    """The temporary file to write before it replaces ``path``: ``.<name>.<pid>-<token>.tmp<suffix>``."""
    p = Path(path)
    return p.with_name(f".{p.name}.{os.getpid()}-{secrets.token_hex(_TOKEN_BYTES)}{TMP_TAG}{p.suffix}")


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for a writer that takes a file name; on a clean exit the
    file written there is fsync'ed and replaces ``path`` (folders created), then the folder is fsync'ed.

    Raises
    ------
    OSError
        From any step (the temporary file is removed first); an error in the ``with`` block is re-raised
        the same way. A writer that wrote nothing leaves ``path`` as it was (FileNotFoundError).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(p)
    try:
        yield tmp
        _fsync_path(tmp)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_path(p.parent)


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", *, permissions: int = DEFAULT_PERMISSIONS,
                **open_kwargs: Any) -> Iterator[IO[Any]]:
    """Open a new temporary file beside ``path`` (``mode`` "w" or "wb", ``open``'s other keywords, the
    file created with ``permissions`` less the umask); on a clean exit it replaces ``path`` as
    :func:`atomic_path` does."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode {mode!r} is not 'w' or 'wb'")
    with atomic_path(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, permissions)
        with os.fdopen(fd, mode, **open_kwargs) as fh:
            yield fh


def write_text_atomic(path: str | Path, text: str, *, encoding: str = "utf-8",
                      permissions: int = DEFAULT_PERMISSIONS) -> Path:
    """Write ``text`` to ``path`` atomically (folders created); return the path."""
    with atomic_open(path, "w", permissions=permissions, encoding=encoding) as fh:
        fh.write(text)
    return Path(path)


def write_bytes_atomic(path: str | Path, data: bytes, *, permissions: int = DEFAULT_PERMISSIONS) -> Path:
    """Write ``data`` to ``path`` atomically (folders created); return the path."""
    with atomic_open(path, "wb", permissions=permissions) as fh:
        fh.write(data)
    return Path(path)
