"""Errors that are the user's to fix, and their one-line messages.

The CLI prints a :class:`UserError` as one line (``radiosity: <message>``) and
exits with status 2, without a traceback (``--debug`` shows it).  The message
names the file, key, path or value at fault.  :func:`user_message` turns the
other errors a user can cause (a full disk, a directory that cannot be
written) into the same kind of line; a bug gets none and keeps its traceback.
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path


class UserError(Exception):
    """A problem with the user's input or environment, reported in one line."""


class DiskFullError(UserError):
    """The job's file system filled up; the message says what the job needs and how to go on."""


# OSErrors that the user's environment causes and can fix: no traceback for them
USER_ERRNOS = {
    errno.ENOSPC: "disk full",
    errno.EDQUOT: "disk quota exceeded",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.ENOTDIR: "a path component is a file, not a directory",
    errno.EEXIST: "exists and is not a directory",
    errno.ENOENT: "no such file or directory",
    errno.EISDIR: "is a directory",
}
FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def is_disk_full(err: BaseException) -> bool:
    return isinstance(err, OSError) and err.errno in FULL_ERRNOS


def user_message(err: BaseException) -> str | None:
    """The one line for an error that is the user's to fix, or None for anything else (a bug).

    A :class:`UserError` is its own message; an ``OSError`` with one of
    :data:`USER_ERRNOS` becomes ``PATH: reason``.
    """
    if isinstance(err, UserError):
        return _one_line(str(err))
    if isinstance(err, OSError) and err.errno in USER_ERRNOS:
        where = err.filename if err.filename is not None else "(unknown path)"
        reason = err.strerror or USER_ERRNOS[err.errno]
        return _one_line(f"{where}: {reason}")
    return None


def _one_line(text: str) -> str:
    return " ".join(text.split()) if "\n" in text else text


def directory_error(root: Path, err: OSError, what: str = "job directory") -> UserError:
    """A :class:`UserError` for a ``what`` that cannot be created or written (``err`` from mkdir or a write)."""
    reason = {
        errno.ENOTDIR: "a component of the path is a regular file",
        errno.EEXIST: "exists and is not a directory",
        errno.EROFS: "on a read-only file system",
        errno.EACCES: "not writable (permission denied)",
        errno.EPERM: "not writable (operation not permitted)",
    }.get(err.errno, err.strerror or str(err))
    where = err.filename if err.filename not in (None, str(root)) else None
    detail = f" ({where})" if where and Path(where) != Path(root) else ""
    return UserError(f"{root}: cannot use as the {what}: {reason}{detail}")


def disk_full(err: OSError, root: Path, needed_bytes: int | None = None) -> DiskFullError:
    """A :class:`DiskFullError` for ``err`` (ENOSPC or EDQUOT) met while writing job ``root``.

    Names the file being written (when the error carries it), the space free
    on the job's file system, what the job needs where known, and the resume
    command (finished shards and sweeps are kept).
    """
    where = err.filename or root
    parts = [f"{where}: {USER_ERRNOS.get(err.errno, 'disk full')}"]
    try:
        parts.append(f"{format_bytes(shutil.disk_usage(root).free)} free on {root}'s file system")
    except OSError:
        pass
    used = _tree_bytes(Path(root))
    if needed_bytes:
        parts.append(f"{format_bytes(used)} written so far; the visibility store needs up to "
                     f"{format_bytes(needed_bytes)} (before compression)")
    else:
        parts.append(f"{format_bytes(used)} written so far")
    return DiskFullError("; ".join(parts) + f"; free some space, then `radiosity resume {root}` continues")


def _tree_bytes(root: Path) -> int:
    total = 0
    for dirpath, _, files in os.walk(root):
        for name in files:
            try:
                total += os.lstat(os.path.join(dirpath, name)).st_size
            except OSError:
                pass
    return total


def format_bytes(n: float) -> str:
    """``1234567`` -> ``"1.2 MB"`` (decimal units)."""
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"
