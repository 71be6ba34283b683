"""Helpers shared by the commands: errors, progress bars, atomic output."""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["InputError", "Progress", "check_writable_dir", "check_writable_file", "write_json_atomic"]


class InputError(ValueError):
    """Bad input from the command line; printed as one line, exit code 2."""


class Progress:
    """A one-line progress bar on stderr, drawn only when stdout is a terminal."""

    def __init__(self, label: str, total: float | None = None, *, unit: str = ""):
        self.label, self.total, self.unit = label, total, unit
        self.enabled = sys.stdout.isatty() and sys.stderr.isatty()
        self.start = time.perf_counter()
        self.last = 0.0

    def update(self, value: float, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.1:
            return
        self.last = now
        if self.total:
            frac = min(max(value / self.total, 0.0), 1.0)
            bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
            text = f"\r{self.label} [{bar}] {value:.0f}/{self.total:.0f}{self.unit} {note}"
        else:
            text = f"\r{self.label} {value:.0f}{self.unit} {note}"
        sys.stderr.write(text[:120].ljust(80))
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\r" + " " * 100 + "\r")
            sys.stderr.flush()


def check_writable_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` if needed and check that files can be written in it."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot create the output directory ({exc.strerror})") from None
    if not path.is_dir() or not os.access(path, os.W_OK | os.X_OK):
        raise InputError(f"{path}: the output directory is not writable")
    return path


def check_writable_file(path: str | os.PathLike, *, force: bool = True) -> Path:
    """Check that ``path`` can be written (its directory exists and is writable)."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected a file path")
    if not parent.is_dir():
        raise InputError(f"{path}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{path}: the directory {parent} is not writable")
    if path.exists() and not force:
        raise InputError(f"{path}: exists; pass --force to overwrite")
    return path


def _clean(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def write_json_atomic(path: str | os.PathLike, data) -> Path:
    """Write JSON through a temporary file and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(_clean(data), fh, indent=2)
            fh.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
