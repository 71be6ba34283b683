"""Reference directions from demonstrations (the paper's ``grad P``, section IV).

A demonstration is a polyline in continuous cell coordinates (``x`` along columns, ``y``
along rows, cell centres at integers). Two supervision modes turn it into per-cell target
directions:

``nodes``
    The paper's: the cells the polyline passes through, each with the polyline's mean
    tangent inside it.
``tube``
    Every free cell whose centre lies within ``radius_cell`` of the polyline, with the
    tangent at its closest point plus ``pull`` times the vector back to that point. A path
    that starts a little off the demonstration is then led back onto it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from hfnav.planner.grid import in_bounds, segment_cells, xy_cell_to_ij

__all__ = [
    "DemoError",
    "Supervision",
    "SupervisionSettings",
    "densify",
    "first_crossing",
    "right_side_share",
    "supervision_from_demos",
    "with_background",
]


class DemoError(ValueError):
    """A demonstration is malformed, leaves the map, or passes through an obstacle."""


@dataclass(frozen=True)
class SupervisionSettings:
    """How demonstrations become target directions.

    Attributes
    ----------
    mode : {"tube", "nodes"}
    radius_cell : float
        Tube radius, in cells.
    pull : float
        Weight of the pull back toward the demonstration, per cell of offset.
    spacing_cell : float
        Resampling step of the polyline, in cells.
    """

    mode: str = "tube"
    radius_cell: float = 1.5
    pull: float = 1.0
    spacing_cell: float = 0.05

    def __post_init__(self) -> None:
        if self.mode not in ("tube", "nodes"):
            raise ValueError(f"mode must be 'tube' or 'nodes', got {self.mode!r}")
        if self.radius_cell <= 0 or self.pull < 0 or self.spacing_cell <= 0:
            raise ValueError("radius_cell and spacing_cell must be > 0, pull >= 0")


@dataclass(frozen=True)
class Supervision:
    """Target directions at cells.

    Attributes
    ----------
    cells : ndarray of int, shape (k,)
        Flat (row-major) cell indices, unique.
    direction : ndarray, shape (k, 2)
        Unit target direction ``(dx, dy)`` in cell coordinates.
    weight : ndarray, shape (k,)
        Per-cell weight of the loss term (1 for every cell here).
    on_path : ndarray of bool, shape (k,)
        True for cells the demonstration passes through.
    """

    cells: np.ndarray
    direction: np.ndarray
    weight: np.ndarray
    on_path: np.ndarray

    def __len__(self) -> int:
        return int(self.cells.size)


def densify(xy_cell: np.ndarray, spacing_cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline at about ``spacing_cell``.

    Returns
    -------
    points : ndarray, shape (m, 2)
    tangents : ndarray, shape (m, 2)
        Unit direction of the segment each point lies on.
    """
    xy = np.asarray(xy_cell, dtype=float)
    seg = np.diff(xy, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    keep = length > 1e-12
    seg, length, starts = seg[keep], length[keep], xy[:-1][keep]
    if len(seg) == 0:
        raise DemoError("the demonstration has no length")
    points, tangents = [], []
    for a, d, ln in zip(starts, seg, length, strict=True):
        n = max(int(np.ceil(ln / spacing_cell)), 1)
        s = np.arange(n)[:, None] / n
        points.append(a + s * d)
        tangents.append(np.repeat((d / ln)[None], n, axis=0))
    points.append(xy[-1:])
    tangents.append(tangents[-1][-1:])
    return np.concatenate(points), np.concatenate(tangents)


def _clip_segment(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The end of the part of segment ``a`` -> ``b`` (``a`` inside the box) inside the box."""
    d = b - a
    t = 1.0
    for axis in (0, 1):
        if d[axis] > 0:
            t = min(t, (hi[axis] - a[axis]) / d[axis])
        elif d[axis] < 0:
            t = min(t, (lo[axis] - a[axis]) / d[axis])
    return a + t * d


def first_crossing(xy_cell: np.ndarray, blocked: np.ndarray) -> tuple[str, tuple[int, int]] | None:
    """Where a polyline (n, 2) in cell coordinates first leaves the grid or enters a blocked cell.

    Returns ``("off", ij)`` or ``("blocked", ij)`` for the first such cell along it, else None.
    A segment is followed only until it is two cells off the grid, so that a point far away (a
    coordinate of 1e300) costs no more than one at the border.
    """
    rows, cols = blocked.shape
    lo, hi = np.array([-2.5, -2.5]), np.array([cols + 1.5, rows + 1.5])
    # A point beyond float range in cells (1e308 m on a 0.5 m grid) is far off all the same.
    xy_cell = np.clip(np.nan_to_num(np.asarray(xy_cell, float), nan=np.inf), -1e300, 1e300)
    for a, b in zip(xy_cell[:-1], xy_cell[1:], strict=True):
        if not (np.all(a >= lo) and np.all(a <= hi)):  # only the first point can be: the others end a segment
            ij = xy_cell_to_ij(a[None])[0]
            return "off", (int(ij[0]), int(ij[1]))
        ij = segment_cells(a, _clip_segment(a, b, lo, hi))
        off = ~in_bounds(ij, blocked.shape)
        bad = off.copy()
        bad[~off] = blocked[ij[~off, 0], ij[~off, 1]]
        if bad.any():
            k = int(np.argmax(bad))
            return ("off" if off[k] else "blocked"), (int(ij[k, 0]), int(ij[k, 1]))
    return None


def _check_demo(xy: np.ndarray, usable: np.ndarray, k: int, allow_blocked: bool = False) -> None:
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
        raise DemoError(f"demonstration {k}: needs at least two (x, y) points")
    if not np.isfinite(xy).all():
        raise DemoError(f"demonstration {k}: contains NaN or infinite coordinates")
    crossing = first_crossing(xy, np.zeros(usable.shape, bool) if allow_blocked else ~usable)
    if crossing is not None:
        kind, (i, j) = crossing
        if kind == "off":
            raise DemoError(f"demonstration {k}: leaves the map near cell {(i, j)}")
        raise DemoError(f"demonstration {k}: passes through obstacle cell (row {i}, col {j})")


def supervision_from_demos(
    demos: list[np.ndarray],
    occupied: np.ndarray,
    goal: np.ndarray,
    settings: SupervisionSettings | None = None,
    *,
    allow_blocked: bool = False,
) -> Supervision:
    """Target directions for one or more demonstrations on one grid.

    Parameters
    ----------
    demos : list of ndarray, each shape (n_k, 2)
        Polylines in continuous cell coordinates.
    occupied, goal : ndarray of bool, shape (rows, cols)
    settings : SupervisionSettings, optional
    allow_blocked : bool
        Accept demonstrations that graze blocked cells (a driven demonstration may touch the
        inflated C-space margin); samples in blocked cells are then dropped.

    Raises
    ------
    DemoError
        When a demonstration is degenerate, non-finite, leaves the map or crosses an obstacle.
    """
    settings = settings or SupervisionSettings()
    rows, cols = occupied.shape
    usable = ~occupied
    pts, tans = [], []
    for k, demo in enumerate(demos):
        xy = np.asarray(demo, dtype=float)
        _check_demo(xy, usable, k, allow_blocked)
        p, t = densify(xy, settings.spacing_cell)
        pij = xy_cell_to_ij(p)
        ok = usable[pij[:, 0], pij[:, 1]]
        pts.append(p[ok])
        tans.append(t[ok])
    points = np.concatenate(pts)
    tangents = np.concatenate(tans)
    ij = xy_cell_to_ij(points)
    path_flat = ij[:, 0] * cols + ij[:, 1]
    goal_flat = goal.ravel()
    on_goal = goal_flat[path_flat]

    # Mean tangent of the samples inside each path cell.
    sel = ~on_goal
    path_cells, inverse = np.unique(path_flat[sel], return_inverse=True)
    mean_tangent = np.zeros((len(path_cells), 2))
    np.add.at(mean_tangent, inverse, tangents[sel])

    if settings.mode == "nodes":
        cells, direction = path_cells, mean_tangent
    else:
        r = settings.radius_cell
        tree = cKDTree(points)
        lo = np.floor(points.min(axis=0) - r).astype(int)
        hi = np.ceil(points.max(axis=0) + r).astype(int)
        xs = np.arange(max(lo[0], 0), min(hi[0], cols - 1) + 1)
        ys = np.arange(max(lo[1], 0), min(hi[1], rows - 1) + 1)
        gx, gy = np.meshgrid(xs, ys)
        centres = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(float)
        flat = gy.ravel() * cols + gx.ravel()
        dist, nearest = tree.query(centres)
        inside = (dist <= r) & usable.ravel()[flat] & ~goal_flat[flat]
        centres, flat, nearest = centres[inside], flat[inside], nearest[inside]
        direction = tangents[nearest] + settings.pull * (points[nearest] - centres)
        # Path cells keep their mean tangent; the pull vanishes on the path anyway.
        if len(path_cells):
            pos = np.minimum(np.searchsorted(path_cells, flat), len(path_cells) - 1)
            is_path = path_cells[pos] == flat
            direction[is_path] = mean_tangent[pos[is_path]]
        cells = flat
    norm = np.hypot(direction[:, 0], direction[:, 1])
    ok = norm > 1e-9
    cells, direction = cells[ok], direction[ok] / norm[ok, None]
    order = np.argsort(cells)
    cells, direction = cells[order], direction[order]
    on_path = np.isin(cells, path_cells)
    if len(cells) == 0:
        raise DemoError("the demonstrations cover no free non-goal cell")
    return Supervision(cells, direction, np.ones(len(cells)), on_path)


def with_background(sup: Supervision, cells: np.ndarray, direction: np.ndarray, weight: float) -> Supervision:
    """``sup`` plus target ``direction`` (k, 2) at ``cells`` (k,) it does not supervise, each with ``weight``.

    Used to supervise the rest of a map lightly with the generic field's own directions, so that
    a model fitted to a demonstration behaves as usual where the demonstration says nothing.
    """
    cells = np.asarray(cells)
    fresh = ~np.isin(cells, sup.cells)
    norm = np.hypot(*np.asarray(direction, float)[fresh].T)
    keep = norm > 1e-9
    add_cells = cells[fresh][keep]
    add_dir = np.asarray(direction, float)[fresh][keep] / norm[keep, None]
    all_cells = np.concatenate([sup.cells, add_cells])
    order = np.argsort(all_cells, kind="stable")
    return Supervision(
        all_cells[order],
        np.concatenate([sup.direction, add_dir])[order],
        np.concatenate([sup.weight, np.full(len(add_cells), float(weight))])[order],
        np.concatenate([sup.on_path, np.zeros(len(add_cells), bool)])[order],
    )


def right_side_share(
    blocked: np.ndarray, xy_cell: np.ndarray, *, near_cell: float, step_cell: float = 0.5, min_length_cell: float = 0.0
) -> float:
    """The hand of a path: the share of its length along which the nearest obstacle is on its right.

    1 for a drive with the wall on its right all the way (keeping right in a corridor, a wall
    followed on the right), 0 for one with every nearest obstacle on its left. Only the stretches
    within ``near_cell`` of an obstacle count; NaN if they are shorter than ``min_length_cell``
    together, or there are none. The share is the same for the path rotated with its grid, and
    ``1 - share`` for the same path run backwards or mirrored (up to ties
    between equally near obstacle cells). It tells a handed drive from its mirror image, which the
    frame-of-travel model's ``chiral`` weights learn (:mod:`hfnav.planner.travel`).

    Parameters
    ----------
    blocked : ndarray of bool, shape (rows, cols)
        Obstacle cells; the ring of cells just off the grid counts as blocked.
    xy_cell : ndarray, shape (n, 2)
        The path in continuous cell coordinates (``x`` along columns, ``y`` along rows).
    near_cell : float
        Distance (cells, from the path to the nearest obstacle cell's centre) within which a
        stretch counts.
    step_cell : float
        Resampling step along the path, cells.
    min_length_cell : float
        The least length of counted stretches (cells) that gives a share.
    """
    xy = np.asarray(xy_cell, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or not np.isfinite(xy).all():
        raise ValueError(f"xy_cell must be a finite (n, 2) array, got shape {xy.shape}")
    if not (near_cell > 0 and step_cell > 0):
        raise ValueError(f"near_cell and step_cell must be > 0, got {near_cell} and {step_cell}")
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    if len(xy) < 2 or s[-1] <= 0:
        return float("nan")
    # Samples spaced evenly from both ends, so that the path driven back is sampled at the same points.
    at = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / step_cell)), 2) + 1)
    p = np.column_stack([np.interp(at, s, xy[:, 0]), np.interp(at, s, xy[:, 1])])
    tangent = np.gradient(p, axis=0)
    padded = np.pad(np.asarray(blocked, bool), 1, constant_values=True)
    edge = padded & ndimage.binary_dilation(~padded)  # the obstacle cells a free point can be nearest to
    if not edge.any():
        return float("nan")
    rc = np.argwhere(edge) - 1.0
    dist, k = cKDTree(rc[:, ::-1]).query(p, distance_upper_bound=near_cell)
    counted = np.isfinite(dist)
    to_obstacle = rc[np.minimum(k, len(rc) - 1), ::-1] - p
    cross = tangent[:, 0] * to_obstacle[:, 1] - tangent[:, 1] * to_obstacle[:, 0]
    counted &= cross != 0
    if not counted.any() or counted.sum() * (s[-1] / (len(at) - 1)) < min_length_cell:
        return float("nan")
    return float(np.mean(cross[counted] < 0))
