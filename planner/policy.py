"""Descent directions, path extraction and the validity report of a harmonic field.

The direction at a free cell is the paper's central-difference gradient (section II.A.3),
``pi = -grad phi = grad u``. It is computed from ratios ``u_neighbour / u_cell =
exp(log u_neighbour - log u_cell)``, so that it stays exact where ``u`` itself is far below
what float64 can hold.

Paths are streamlines of the bilinearly interpolated direction field, integrated with Heun's
method in continuous cell coordinates (cell ``(i, j)`` centred at ``(x, y) = (j, i)``). When a
streamline would cross an obstacle or stops making progress, extraction falls back to the
discrete steepest-ascent chain of ``u`` over the four neighbours, which reaches a goal from
every cell that has a strictly better neighbour, as every goal-connected cell of a harmonic
field does (the maximum principle).

Optionally (``PathSettings.final_approach_cell``), a streamline ends with a straight segment to
the goal cell nearest it once it comes within that distance of that cell and the segment
crosses only goal-connected cells (a streamline can swing past a goal before it reaches it); a
path that falls back to the discrete chain ends as the chain does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hfnav.planner.field import NEIGHBOUR_OFFSETS_IJ, HarmonicField
from hfnav.planner.grid import in_bounds, segment_cells, xy_cell_to_ij

__all__ = [
    "PathResult",
    "PathSettings",
    "UnreachableError",
    "ValidityReport",
    "descent_directions",
    "extract_path",
    "validity",
]


class UnreachableError(ValueError):
    """A start cell is an obstacle, off the grid, or not connected to any goal."""


def _shifted(padded: np.ndarray, di: int, dj: int) -> np.ndarray:
    rows, cols = padded.shape[0] - 2, padded.shape[1] - 2
    return padded[1 + di : 1 + di + rows, 1 + dj : 1 + dj + cols]


def descent_directions(field: HarmonicField) -> np.ndarray:
    """Unit descent directions of the field, in cell coordinates.

    Returns
    -------
    ndarray, shape (2, rows, cols)
        ``(dx, dy)``: dx along columns (world x), dy along rows (world y). Zero at goals,
        obstacles, unreachable cells, and wherever the central difference vanishes.
    """
    log_u = field.log_u
    padded = np.pad(log_u, 1, constant_values=-np.inf)
    centre = np.where(field.reachable & ~field.goal, log_u, np.inf)
    with np.errstate(invalid="ignore", over="ignore", under="ignore"):
        ratio = [np.exp(_shifted(padded, di, dj) - centre) for di, dj in NEIGHBOUR_OFFSETS_IJ]
    dx = 0.5 * (ratio[1] - ratio[0])
    dy = 0.5 * (ratio[3] - ratio[2])
    norm = np.hypot(dx, dy)
    ok = np.isfinite(norm) & (norm > 0)
    safe = np.where(ok, norm, 1.0)
    return np.stack([np.where(ok, dx / safe, 0.0), np.where(ok, dy / safe, 0.0)])


def _best_neighbour(field: HarmonicField) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: the index (0-3) of the 4-neighbour with the largest log u, and whether it is
    strictly larger than the cell's own."""
    padded = np.pad(field.log_u, 1, constant_values=-np.inf)
    stacked = np.stack([_shifted(padded, di, dj) for di, dj in NEIGHBOUR_OFFSETS_IJ])
    best = stacked.argmax(axis=0)
    better = np.take_along_axis(stacked, best[None], axis=0)[0] > field.log_u
    return best, better


@dataclass(frozen=True)
class ValidityReport:
    """The epic benchmark's "percent valid", exact rather than sampled.

    A goal-connected cell is valid when the extracted path from it reaches a goal. The
    discrete fallback reaches a goal from exactly the cells whose chain of strictly better
    neighbours ends in a goal; since values strictly increase along a chain, it cannot cycle,
    so the chain ends in a goal iff every cell on it is a goal or has a strictly better
    neighbour.
    """

    free_cells: int
    reachable_cells: int
    valid_cells: int

    @property
    def valid_fraction(self) -> float:
        return self.valid_cells / self.reachable_cells if self.reachable_cells else 1.0


def validity(field: HarmonicField) -> ValidityReport:
    """Count the goal-connected cells from which the extracted path reaches a goal."""
    best, better = _best_neighbour(field)
    ok_cell = field.goal | (field.reachable & better)
    # A cell is valid iff no cell on its chain lacks a better neighbour: follow the chain
    # pointers by doubling, carrying "all ok so far".
    rows, cols = field.shape
    flat = np.arange(rows * cols)
    di = np.array([d[0] for d in NEIGHBOUR_OFFSETS_IJ])[best.ravel()]
    dj = np.array([d[1] for d in NEIGHBOUR_OFFSETS_IJ])[best.ravel()]
    nxt = flat + di * cols + dj
    stop = ~(field.reachable.ravel() & ~field.goal.ravel() & ok_cell.ravel())
    nxt = np.where(stop, flat, nxt)
    good = ok_cell.ravel().copy()
    while True:
        good_next = good & good[nxt]
        nxt_next = nxt[nxt]
        if np.array_equal(nxt_next, nxt) and np.array_equal(good_next, good):
            break
        good, nxt = good_next, nxt_next
    valid = good & field.reachable.ravel() & field.goal.ravel()[nxt]
    return ValidityReport(
        free_cells=int((~field.occupied).sum()),
        reachable_cells=int(field.reachable.sum()),
        valid_cells=int(valid.sum()),
    )


@dataclass(frozen=True)
class PathSettings:
    """Tuning of streamline extraction.

    Attributes
    ----------
    step_cell : float
        Integration step, in cells (<= 0.5).
    stall_cells : float
        Fall back to the discrete chain after this many cells of travel without entering a
        cell of higher u.
    max_length_factor : float
        Give the streamline at most this many steps per reachable cell before falling back.
    final_approach_cell : float
        Within this distance (cells) of a goal cell that a straight, goal-connected segment
        reaches, end with that segment. 0 follows the streamline to the end.
    """

    step_cell: float = 0.25
    stall_cells: float = 3.0
    max_length_factor: float = 4.0
    final_approach_cell: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.step_cell <= 0.5:
            raise ValueError(f"step_cell must be in (0, 0.5], got {self.step_cell}")
        if self.stall_cells <= 0 or self.max_length_factor <= 0:
            raise ValueError("stall_cells and max_length_factor must be > 0")
        if not 0 <= self.final_approach_cell < np.inf:
            raise ValueError(f"final_approach_cell must be finite and >= 0, got {self.final_approach_cell}")


@dataclass(frozen=True)
class PathResult:
    """An extracted path.

    Attributes
    ----------
    xy_cell : ndarray, shape (n, 2)
        Points in continuous cell coordinates (x along columns, y along rows).
    reached_goal : bool
    fallback_from : int
        Index of the first point produced by the discrete fallback, or -1 if none was needed.
    """

    xy_cell: np.ndarray
    reached_goal: bool
    fallback_from: int = -1


def _interpolate(direction_p: np.ndarray, usable_p: np.ndarray, xy: np.ndarray) -> np.ndarray | None:
    """Bilinear direction at ``xy`` over the four cell centres around it, skipping blocked ones.

    ``direction_p`` (2, rows + 2, cols + 2) and ``usable_p`` are padded by one blocked cell, so
    that no corner of a point on the grid falls off it; points further out get ``None``.
    """
    x0, y0 = int(np.floor(xy[0])) + 1, int(np.floor(xy[1])) + 1
    if not (0 <= y0 < usable_p.shape[0] - 1 and 0 <= x0 < usable_p.shape[1] - 1):
        return None
    fx, fy = xy[0] + 1 - x0, xy[1] + 1 - y0
    acc = np.zeros(2)
    total = 0.0
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            wgt = wx * wy
            if wgt > 0 and usable_p[y0 + dy, x0 + dx]:
                acc += wgt * direction_p[:, y0 + dy, x0 + dx]
                total += wgt
    norm = float(np.hypot(*acc))
    if total == 0 or norm < 1e-9 * total:
        return None
    return acc / norm


def extract_path(
    field: HarmonicField,
    start_xy_cell,
    *,
    settings: PathSettings | None = None,
    directions: np.ndarray | None = None,
) -> PathResult:
    """Follow the field from ``start_xy_cell`` to a goal.

    Parameters
    ----------
    field : HarmonicField
    start_xy_cell : array-like, shape (2,)
        Start in continuous cell coordinates; its nearest cell must be goal-connected.
    settings : PathSettings, optional
    directions : ndarray, shape (2, rows, cols), optional
        Precomputed :func:`descent_directions`, to save work over many starts.

    Raises
    ------
    UnreachableError
        When the start cell is off the grid, an obstacle, or not connected to a goal.
    """
    settings = settings or PathSettings()
    rows, cols = field.shape
    p = np.asarray(start_xy_cell, dtype=float).copy()
    if p.shape != (2,) or not np.isfinite(p).all():
        raise UnreachableError(f"start must be a finite (x, y) point, got {start_xy_cell}")
    cell = tuple(int(v) for v in xy_cell_to_ij(p))
    if not in_bounds(cell, field.shape):
        raise UnreachableError(f"start {tuple(p)} (cell {cell}) is off the {rows}x{cols} grid")
    if field.occupied[cell]:
        raise UnreachableError(f"start cell {cell} is an obstacle")
    if not field.reachable[cell]:
        raise UnreachableError(f"start cell {cell} is not connected to any goal")
    if directions is None:
        directions = descent_directions(field)
    usable = field.reachable
    usable_p = np.pad(usable, 1)
    direction_p = np.pad(directions, ((0, 0), (1, 1), (1, 1)))
    log_u = field.log_u
    h = settings.step_cell
    points = [p.copy()]
    best = log_u[cell]
    since_best = 0
    stall_steps = int(np.ceil(settings.stall_cells / h))
    max_steps = int(settings.max_length_factor * usable.sum() / h) + 16

    def free_segment(a, b):
        ij = segment_cells(a, b)
        return bool(in_bounds(ij, usable.shape).all() and usable[ij[:, 0], ij[:, 1]].all())

    def finish(points):
        # End at the goal cell's centre: the segment stays inside that (free) cell.
        points.append(np.array([cell[1], cell[0]], dtype=float))
        return PathResult(np.array(points), True)

    reach = settings.final_approach_cell
    goal_ij = np.argwhere(field.goal) if reach > 0 else np.zeros((0, 2), int)
    window = int(np.ceil(reach)) + 1

    def straight_in(p):
        """The centre (x, y) of the goal cell nearest ``p``, if it lies within ``reach`` and a
        straight segment to it crosses only usable cells; otherwise None (no other goal cell
        is tried)."""
        if len(goal_ij) > 4 * window * window:  # a large goal region: look only around p
            i, j = int(np.floor(p[1] + 0.5)), int(np.floor(p[0] + 0.5))
            i0, j0 = max(i - window, 0), max(j - window, 0)
            near = np.argwhere(field.goal[i0 : i + window + 1, j0 : j + window + 1]) + [i0, j0]
        else:
            near = goal_ij
        if len(near) == 0:
            return None
        xy = near[:, ::-1].astype(float)
        g = xy[np.argmin(np.hypot(*(xy - p).T))]
        if np.hypot(*(g - p)) > reach:
            return None
        # A segment through a cell corner touches only two of its four cells: check it shifted
        # a hair to either side too, so that it never slips between two diagonal obstacles.
        side = 1e-6 * np.array([p[1] - g[1], g[0] - p[0]]) / max(float(np.hypot(*(g - p))), 1e-12)
        return g if all(free_segment(p + o, g + o) for o in (0.0, side, -side)) else None

    for _ in range(max_steps):
        if field.goal[cell]:
            return finish(points)
        g = straight_in(p) if reach > 0 else None
        if g is not None:
            points.append(g)
            return PathResult(np.array(points), True)
        k1 = _interpolate(direction_p, usable_p, p)
        if k1 is None:
            break
        k2 = _interpolate(direction_p, usable_p, p + h * k1)
        step = h * (k1 + k2) / 2 if k2 is not None else h * k1
        q = p + step
        if not free_segment(p, q):
            break
        p = q
        points.append(p.copy())
        cell = tuple(int(v) for v in xy_cell_to_ij(p))
        if log_u[cell] > best:
            best, since_best = log_u[cell], 0
        else:
            since_best += 1
            if since_best > stall_steps:
                break
    if field.goal[cell]:
        return finish(points)
    fallback_from = len(points)
    chain = discrete_chain(field, cell)
    points.extend(np.array([[j, i] for i, j in chain], dtype=float))
    reached = bool(field.goal[chain[-1]])
    return PathResult(np.array(points), reached, fallback_from)


def discrete_chain(field: HarmonicField, start_ij: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells from ``start_ij`` along strictly increasing u to a goal (or to where it stops)."""
    log_u = field.log_u
    chain = [tuple(start_ij)]
    i, j = start_ij
    limit = int(field.reachable.sum()) + 1
    for _ in range(limit):
        if field.goal[i, j]:
            break
        best, best_ij = log_u[i, j], None
        for di, dj in NEIGHBOUR_OFFSETS_IJ:
            a, b = i + di, j + dj
            if in_bounds((a, b), field.shape) and log_u[a, b] > best:
                best, best_ij = log_u[a, b], (a, b)
        if best_ij is None:
            break
        i, j = best_ij
        chain.append(best_ij)
    return chain
