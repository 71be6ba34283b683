"""Helpers shared by the commands: the input error, progress bars, the output folder."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from hfnav.planner.files import parse_number

__all__ = [
    "InputError",
    "Progress",
    "available_memory_bytes",
    "check_memory",
    "check_writable_dir",
    "missing_dirs",
    "remove_empty_dirs",
    "memory_limit_cells",
    "finite_float",
    "non_negative_float",
    "number_type",
    "positive_float",
    "positive_int",
    "seed",
    "solve_memory_bytes",
    "tcp_answers",
]


class InputError(ValueError):
    """Bad input from the command line; printed as one line, exit code 2."""


class Progress:
    """A one-line progress bar on stderr, drawn only when stdout and stderr are terminals.

    ``total`` is the value at which the bar is full. :meth:`done` draws it full at the value
    reached (work that stops early, as learning at its threshold, ends as a full bar) and ends
    the line.
    """

    def __init__(self, label: str, total: float, *, unit: str = ""):
        self.label, self.total, self.unit = label, float(total), unit
        self.enabled = sys.stdout.isatty() and sys.stderr.isatty()
        self.last = 0.0
        self.value = 0.0
        self.note = ""

    def update(self, value: float, note: str = "") -> None:
        self.value, self.note = value, note
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.1:
            return
        self.last = now
        self._draw(value)

    def _draw(self, value: float) -> None:
        frac = min(max(value / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        text = f"\r{self.label} [{bar}] {value:.0f}/{self.total:.0f}{self.unit} {self.note}"
        sys.stderr.write(text[:120].ljust(80))
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            if self.value > 0:
                self.total = min(self.total, self.value)
            self._draw(self.total)
            sys.stderr.write("\n")
            sys.stderr.flush()


def missing_dirs(path: str | os.PathLike) -> list[Path]:
    """The folders of ``path`` that do not exist yet, deepest first (what a ``mkdir -p`` creates)."""
    path, out = Path(path).absolute(), []
    while not path.exists() and path != path.parent:
        out.append(path)
        path = path.parent
    return out


def remove_empty_dirs(dirs: list[Path]) -> None:
    """Remove ``dirs`` (deepest first) while they are empty: undo a failed command's ``mkdir -p``."""
    for d in dirs:
        try:
            d.rmdir()
        except OSError:
            return


def check_writable_dir(path: str | os.PathLike) -> Path:
    """Create the output folder ``path`` if needed and check that files can be written in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot create the output directory ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise InputError(f"{path}: the output directory is not writable")
    return path


# -- argument types: every number is checked where it is parsed ------------------------------


def number_type(kind: type, ok, problem: str, name: str):
    """An argparse type: ``kind(text)``, finite, and ``ok(value)``; else ``problem``."""

    def convert(text: str):
        try:
            value = parse_number(text)
            if kind is int:
                if not text.strip().lstrip("+-").isdigit():  # not 1e3 or 2.0
                    raise ValueError(text)
                value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'a whole number' if kind is int else 'a number'}, got '{text}'"
            ) from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got '{text}'")
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{problem}, got {text}")
        return value

    convert.__name__ = name
    return convert


finite_float = number_type(float, lambda v: True, "", "finite_float")
positive_float = number_type(float, lambda v: v > 0, "must be > 0", "positive_float")
non_negative_float = number_type(float, lambda v: v >= 0, "must be >= 0", "non_negative_float")
# The reaction-time model's longest lag: the user's release within about a second is tested to 1.2 s.
lag_seconds = number_type(float, lambda v: 0 <= v <= 1.2, "must be between 0 and 1.2", "lag_seconds")
positive_int = number_type(int, lambda v: v >= 1, "must be >= 1", "positive_int")
# A seed for numpy.random.default_rng.
seed = number_type(int, lambda v: 0 <= v < 2**63, "must be between 0 and 2**63 - 1", "seed")


# -- resources ----------------------------------------------------------------------------------


def solve_memory_bytes(unknowns: int) -> float:
    """Peak memory of one field solve (and its learning) on ``unknowns`` cells, bytes.

    The LU of a five-point stencil fills in about ``n log n``; calibrated on this machine's
    solves (willow_garage, 1.14 M unknowns: 0.96 GB peak, the interpreter's 0.12 GB included;
    small_mine 0.29 M: 0.35 GB), with some room above.
    """
    n = max(int(unknowns), 1)
    return 150e6 + 40.0 * n * math.log2(n + 2)


def available_memory_bytes() -> float:
    """Memory available to a new allocation now (MemAvailable, or free pages where it is missing)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))


def check_memory(unknowns: int, source, limit_gb: float | None = None) -> None:
    """Refuse, before any work, a problem whose solve would need more memory than is available
    (or than ``limit_gb``), naming both."""
    need = solve_memory_bytes(unknowns)
    have = limit_gb * 1e9 if limit_gb is not None else 0.9 * available_memory_bytes()
    if need > have:
        where = "--max-memory-gb" if limit_gb is not None else "available"
        raise InputError(
            f"{source}: {unknowns:,} free cells need about {need / 1e9:.1f} GB to solve, more than the "
            f"{have / 1e9:.1f} GB {where}; use a coarser resolution or a smaller map, or pass --max-memory-gb"
        )


def memory_limit_cells(limit_gb: float | None = None) -> int:
    """The most cells a grid may have for its solve to fit the memory available (or ``limit_gb``)."""
    have = limit_gb * 1e9 if limit_gb is not None else 0.9 * available_memory_bytes()
    lo, hi = 1, 1 << 40
    while lo < hi:  # solve_memory_bytes grows monotonically
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if solve_memory_bytes(mid) <= have else (lo, mid - 1)
    return lo


def tcp_answers(host: str, port: int, timeout_s: float = 2.0) -> str | None:
    """None if something accepts a TCP connection at ``host:port`` within ``timeout_s``, else why not."""
    import socket

    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    return None
