"""Reading input files safely: regular files only, bounded in size, every error naming the file.

A FIFO or a device given as an input would block a read or never end, a directory cannot be
read, and a file far larger than any valid input of its kind is refused before it is read, so
that a wrong path costs a clear message instead of a hang or all the memory.
"""

from __future__ import annotations

import errno
import math
import os
import re
import stat
from pathlib import Path

__all__ = ["check_input_file", "is_finite_number", "parse_number", "read_text", "shown"]

# A decimal number as people write it: Python's float() also takes "2_5" (as 25) and digits of
# other scripts, which no input file of ours means.
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE | re.ASCII)


def parse_number(text: str) -> float:
    """``float(text)`` for a plain decimal number (surrounding blanks allowed); ValueError otherwise."""
    stripped = text.strip()
    if not _NUMBER.fullmatch(stripped):
        raise ValueError(f"not a number: {text!r}")
    return float(stripped)


def is_finite_number(value) -> bool:
    """True for an int or float (not a bool) that is a finite float: NaN, infinities and integers
    too large for a float (as TOML and YAML may hold) are not."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def shown(path: str | os.PathLike) -> str:
    """A path as an error message shows it: as is, or quoted with escapes if it holds a line break
    or another control character (a name read from a file may), so the message stays one line."""
    text = os.fspath(path)
    return text if text.isprintable() else repr(text)


def check_input_file(path: str | os.PathLike, what: str, error: type[Exception], *, max_bytes: int) -> Path:
    """``path`` if it is a readable regular file of at most ``max_bytes``; else ``error(message)``."""
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{shown(path)}: {what} not found") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise error(f"{shown(path)}: a symbolic link loop, not a {what}") from None
        raise error(f"{shown(path)}: cannot read the {what} ({exc.strerror})") from None
    if stat.S_ISDIR(info.st_mode):
        raise error(f"{shown(path)}: is a directory, not a {what}")
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{shown(path)}: not a regular file (a FIFO, socket or device), not a {what}")
    if info.st_size > max_bytes:
        raise error(
            f"{shown(path)}: {info.st_size / 1e6:.1f} MB, larger than any {what} ({max_bytes / 1e6:.0f} MB at most)"
        )
    if not os.access(path, os.R_OK):
        raise error(f"{shown(path)}: permission denied")
    return path


def read_text(path: str | os.PathLike, what: str, error: type[Exception], *, max_bytes: int) -> str:
    """The text of a UTF-8 input file, checked by :func:`check_input_file`."""
    path = check_input_file(path, what, error, max_bytes=max_bytes)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise error(f"{shown(path)}: not a text file (not UTF-8), not a {what}") from None
    except OSError as exc:
        raise error(f"{shown(path)}: cannot read the {what} ({exc.strerror})") from None
