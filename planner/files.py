"""Reading input files safely: regular files only, bounded in size, every error naming the file.

A FIFO or a device given as an input would block a read or never end, a directory cannot be
read, and a file far larger than any valid input of its kind is refused before it is read, so
that a wrong path costs a clear message instead of a hang or all the memory.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

__all__ = ["check_input_file", "read_text"]


def check_input_file(path: str | os.PathLike, what: str, error: type[Exception], *, max_bytes: int) -> Path:
    """``path`` if it is a readable regular file of at most ``max_bytes``; else ``error(message)``."""
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise error(f"{path}: a symbolic link loop, not a {what}") from None
        raise error(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if stat.S_ISDIR(info.st_mode):
        raise error(f"{path}: is a directory, not a {what}")
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{path}: not a regular file (a FIFO, socket or device), not a {what}")
    if info.st_size > max_bytes:
        raise error(f"{path}: {info.st_size / 1e6:.1f} MB, larger than any {what} ({max_bytes / 1e6:.0f} MB at most)")
    if not os.access(path, os.R_OK):
        raise error(f"{path}: permission denied")
    return path


def read_text(path: str | os.PathLike, what: str, error: type[Exception], *, max_bytes: int) -> str:
    """The text of a UTF-8 input file, checked by :func:`check_input_file`."""
    path = check_input_file(path, what, error, max_bytes=max_bytes)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file (not UTF-8), not a {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror})") from None
