"""The demonstration CSV format, written by ``hfnav teleop`` and read by ``learn`` and ``run``.

::

    # hfnav demonstration
    # scenario: apartment
    # resolution_m: 0.1
    # control_rate_hz: 30
    # seed: 0
    # input: script:demos/apartment_right.script
    # units: t_s seconds, x_m y_m metres (world), yaw_rad radians, v_mps m/s, omega_radps rad/s
    t_s,x_m,y_m,yaw_rad,v_mps,omega_radps,v_cmd_mps,omega_cmd_radps,collisions
    0.000000,1.000000,2.000000,0.000000,0.000000,0.000000,0.000000,0.000000,0

Lines starting with ``#`` are comments; ``key: value`` comments form the header. Columns
``t_s,x_m,y_m,yaw_rad`` are required, others optional. Poses are the axle midpoint, ground truth.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hfnav.planner.files import parse_number, read_text, shown

__all__ = ["ASSIST_COLUMNS", "COLUMNS", "DemoCsvError", "DemoRecording", "DemoWriter", "TickRecorder", "read_demo_csv"]

MAX_DEMO_BYTES = 256_000_000  # about 3 million rows: days of driving at 30 Hz
REQUIRED = ("t_s", "x_m", "y_m", "yaw_rad")
COLUMNS = ("t_s", "x_m", "y_m", "yaw_rad", "v_mps", "omega_radps", "v_cmd_mps", "omega_cmd_radps", "collisions")
# Added by an assisted recording (header "assist: safety" or "blend"): the user's own command,
# the assist's, the executed request (before the chair's rate limits, which v_cmd_mps is after)
# and the arbitration weight (0: the user's command, 1: the assist's).
ASSIST_COLUMNS = (
    "v_user_mps", "omega_user_radps", "v_assist_mps", "omega_assist_radps",
    "v_executed_mps", "omega_executed_radps", "assist_weight",
)  # fmt: skip


class DemoCsvError(ValueError):
    """A demonstration file is missing or malformed; the message names the file."""


@dataclass(frozen=True)
class DemoRecording:
    """A loaded demonstration.

    Attributes
    ----------
    path : Path
    header : dict of str -> str
    columns : dict of str -> ndarray (n,)
    """

    path: Path
    header: dict = field(default_factory=dict)
    columns: dict = field(default_factory=dict)

    @property
    def xy_m(self) -> np.ndarray:
        """Poses (n, 2), world metres."""
        return np.column_stack([self.columns["x_m"], self.columns["y_m"]])

    @property
    def t_s(self) -> np.ndarray:
        return self.columns["t_s"]

    @property
    def assist(self) -> str:
        """The shared-control mode it was recorded with ("off" for the user's own driving)."""
        return self.header.get("assist", "off")

    @property
    def yaw_rad(self) -> np.ndarray:
        return self.columns["yaw_rad"]

    def path_xy_m(self, min_step_m: float = 0.01) -> np.ndarray:
        """Poses thinned so consecutive points are at least ``min_step_m`` apart (drops standstill)."""
        xy = self.xy_m
        keep = [0]
        for k in range(1, len(xy)):
            if np.hypot(*(xy[k] - xy[keep[-1]])) >= min_step_m:
                keep.append(k)
        if keep[-1] != len(xy) - 1 and np.hypot(*(xy[-1] - xy[keep[-1]])) > 1e-9:
            keep.append(len(xy) - 1)
        return xy[keep]


def read_demo_csv(path: str | os.PathLike) -> DemoRecording:
    """Load and validate a demonstration CSV.

    Raises
    ------
    DemoCsvError
        For a missing file, missing columns, non-numeric, NaN or infinite values, fewer than
        two rows, or time that does not increase.
    """
    path = Path(path)
    text = read_text(path, "demonstration file", DemoCsvError, max_bytes=MAX_DEMO_BYTES).removeprefix("\ufeff")
    header, body = {}, []
    for line in text.splitlines():
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                header[key.strip()] = value.strip()
        elif line.strip():
            body.append(line)
    if not body:
        raise DemoCsvError(f"{shown(path)}: no column header line")
    try:
        names, rows = _parse_rows(path, csv.reader(io.StringIO("\n".join(body))))
    except csv.Error as exc:
        raise DemoCsvError(f"{shown(path)}: malformed CSV ({exc})") from None
    if len(rows) < 2:
        raise DemoCsvError(f"{shown(path)}: needs at least two poses, found {len(rows)}")
    data = np.array(rows)
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise DemoCsvError(f"{shown(path)}: NaN or infinite value in column {shown(names[c])}, data row {r + 1}")
    columns = {n: data[:, k] for k, n in enumerate(names)}
    dt = np.diff(columns["t_s"])
    if (dt <= 0).any():
        r = int(np.flatnonzero(dt <= 0)[0])
        raise DemoCsvError(f"{shown(path)}: time does not increase at data row {r + 2}")
    return DemoRecording(path, header, columns)


def _parse_rows(path: Path, reader) -> tuple[list[str], list[list[float]]]:
    names = [n.strip() for n in next(reader)]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise DemoCsvError(f"{shown(path)}: column {shown(twice[0])} is given twice")
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise DemoCsvError(f"{shown(path)}: missing column(s) {', '.join(missing)} (need {','.join(REQUIRED)})")
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if len(row) != len(names):
            raise DemoCsvError(f"{shown(path)}: data row {lineno - 1} has {len(row)} fields, expected {len(names)}")
        try:
            rows.append([parse_number(v) for v in row])
        except ValueError:
            raise DemoCsvError(f"{shown(path)}: data row {lineno - 1} has a non-numeric value") from None
    return names, rows


class DemoWriter:
    """Writes a demonstration tick by tick, flushed every row, so a killed recording loads up to
    its last tick. (``hfnav teleop`` gives it the temporary path of its output set.)"""

    def __init__(self, path: str | os.PathLike, header: dict, columns: tuple[str, ...] = COLUMNS):
        self.path, self.columns = Path(path), tuple(columns)
        self.fh = open(self.path, "w", buffering=1)
        self.fh.write("# hfnav demonstration\n")
        for key, value in header.items():
            self.fh.write(f"# {key}: {value}\n")
        self.fh.write(",".join(self.columns) + "\n")
        self.fh.flush()
        self.rows = 0

    def write(self, **values) -> None:
        self.fh.write(",".join(_fmt(values.get(c, 0.0)) for c in self.columns) + "\n")
        self.fh.flush()
        self.rows += 1

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.flush()
            os.fsync(self.fh.fileno())
            self.fh.close()

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TickRecorder:
    """The writer's interface, kept in memory (for evaluations that drive many episodes)."""

    def __init__(self, columns: tuple[str, ...] = COLUMNS + ASSIST_COLUMNS):
        self.columns = tuple(columns)
        self.data: dict[str, list[float]] = {c: [] for c in self.columns}

    def write(self, **values) -> None:
        for c in self.columns:
            self.data[c].append(float(values.get(c, 0.0)))

    def arrays(self) -> dict[str, np.ndarray]:
        """Each column (n,)."""
        return {c: np.array(v) for c, v in self.data.items()}


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.6f}"
