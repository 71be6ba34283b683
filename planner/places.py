"""Places a driver may be heading for, found in a free-space grid: room centres and doorways.

For shared control in a scene whose task names no goal, the intent filter needs candidate
goals. A topological segmentation of free space gives them (after the distance-transform
room segmentation of Bormann et al., "Room segmentation: survey, implementation, and analysis",
ICRA 2016):

1. the clearance of every free cell (its distance to the nearest occupied cell, or the border);
2. *rooms* are the 4-connected components of the cells with clearance above
   ``room_clearance_m``, of at least ``min_room_area_m2``; a room's centre is its cell of
   largest clearance (the most open point, away from furniture);
3. every other free cell joins the room it is reached from first, growing all rooms at once
   through free space (so a room never grows through a wall);
4. a *doorway* is where two grown rooms meet: for each pair of adjacent rooms, the cell of
   their common border with the largest clearance (the middle of the doorway).

Arrays in, arrays out. On a C-space grid (obstacles inflated by the chair's radius) the
clearances are what is left beyond the chair's own half width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

__all__ = ["Places", "PlaceSettings", "find_places", "route_directions"]

_FOUR = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class PlaceSettings:
    """Tuning of :func:`find_places`.

    Attributes
    ----------
    room_clearance_m : float
        Cells this far from every obstacle belong to a room; narrower free space joins rooms.
    min_room_area_m2 : float
        Smaller open patches (between furniture) are not rooms.
    max_places : int
        At most this many places: the largest rooms, then the doorways between them.
    """

    room_clearance_m: float = 0.35
    min_room_area_m2: float = 1.5
    max_places: int = 16

    def __post_init__(self) -> None:
        if not self.room_clearance_m > 0 or not self.min_room_area_m2 > 0 or self.max_places < 1:
            raise ValueError("room_clearance_m and min_room_area_m2 must be > 0 and max_places >= 1")


@dataclass(frozen=True)
class Places:
    """Room centres and doorways of a grid.

    Attributes
    ----------
    ij : ndarray of int, shape (n, 2)
        ``(row, col)`` of each place: the rooms first (largest first), then the doorways.
    kind : tuple of str
        ``"room"`` or ``"door"`` per place.
    room_labels : ndarray of int, shape (rows, cols)
        The room each cell belongs to (1..k), 0 elsewhere.
    """

    ij: np.ndarray
    kind: tuple[str, ...]
    room_labels: np.ndarray


def find_places(occupied: np.ndarray, resolution_m: float, settings: PlaceSettings | None = None) -> Places:
    """Room centres and doorways of the free cells of ``occupied`` (rows, cols) at ``resolution_m``."""
    settings = settings or PlaceSettings()
    occupied = np.asarray(occupied, dtype=bool)
    if occupied.ndim != 2:
        raise ValueError(f"occupied must be 2D, got shape {occupied.shape}")
    if not resolution_m > 0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    free = ~occupied
    clearance = ndimage.distance_transform_edt(np.pad(free, 1))[1:-1, 1:-1] * resolution_m
    core = free & (clearance > settings.room_clearance_m)
    labels, n = ndimage.label(core, structure=_FOUR)
    if n:
        area = np.bincount(labels.ravel(), minlength=n + 1)[1:] * resolution_m**2
        big = np.flatnonzero(area >= settings.min_room_area_m2) + 1
        order = big[np.argsort(-area[big - 1], kind="stable")]
    else:
        order = np.zeros(0, np.int64)
    rooms = np.zeros_like(labels)
    for new, old in enumerate(order, start=1):
        rooms[labels == old] = new
    centres = [np.array(ndimage.maximum_position(clearance, rooms, k), int) for k in range(1, len(order) + 1)]
    grown = _grow(rooms, free)
    doors = _doorways(grown, clearance)
    ij = (centres + doors)[: settings.max_places]
    kind = (("room",) * len(centres) + ("door",) * len(doors))[: settings.max_places]
    return Places(np.array(ij, int).reshape(-1, 2), kind, grown)


def _grow(rooms: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Labels spread through free 4-neighbours, one cell a step, until nothing changes."""
    grown = rooms.copy()
    for _ in range(grown.size):
        padded = np.pad(grown, 1)
        nbr = np.stack([padded[1:-1, :-2], padded[1:-1, 2:], padded[:-2, 1:-1], padded[2:, 1:-1]]).max(axis=0)
        new = free & (grown == 0) & (nbr > 0)
        if not new.any():
            break
        grown[new] = nbr[new]
    return grown


def _doorways(grown: np.ndarray, clearance: np.ndarray) -> list[np.ndarray]:
    """Per pair of touching rooms, the most open cell of their common border."""
    best: dict[tuple[int, int], tuple[float, tuple[int, int]]] = {}
    for di, dj in ((0, 1), (1, 0)):
        a = grown[: grown.shape[0] - di, : grown.shape[1] - dj]
        b = grown[di:, dj:]
        meet = (a > 0) & (b > 0) & (a != b)
        for i, j in np.argwhere(meet):
            la, lb = int(a[i, j]), int(b[i, j])
            key = (min(la, lb), max(la, lb))
            c = float(clearance[i, j])
            if key not in best or c > best[key][0]:
                best[key] = (c, (int(i), int(j)))
    return [np.array(best[k][1]) for k in sorted(best)]


def route_directions(occupied: np.ndarray, goal: np.ndarray, *, lookahead_cells: int) -> np.ndarray:
    """Unit headings, at every free cell, along the shortest route to the nearest goal cell.

    Routes are shortest paths on the free cells, 8-connected (a diagonal step only where both
    cells beside it are free), from :func:`scipy.sparse.csgraph.dijkstra`. The heading at a
    cell points at the cell ``lookahead_cells`` steps further along its route (or the goal),
    which smooths the 45-degree steps of the grid into the direction a driver would head.

    Returns
    -------
    ndarray, shape (2, rows, cols)
        ``(dx, dy)`` (columns, rows); zero at obstacles, at goal cells and where no goal is reached.
    """
    occupied = np.asarray(occupied, dtype=bool)
    goal = np.asarray(goal, dtype=bool)
    if goal.shape != occupied.shape or (goal & occupied).any():
        raise ValueError("goal must be free cells of the grid's shape")
    if lookahead_cells < 1:
        raise ValueError(f"lookahead_cells must be >= 1, got {lookahead_cells}")
    rows, cols = occupied.shape
    free = ~occupied
    index = np.full(occupied.shape, -1, np.int64)
    cells = np.flatnonzero(free)
    index.flat[cells] = np.arange(cells.size)
    heads, tails, lengths = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1 = 0, rows - di
        c0, c1 = max(0, -dj), cols - max(0, dj)
        a = free[r0:r1, c0:c1] & free[r0 + di : r1 + di, c0 + dj : c1 + dj]
        if di and dj:  # no corner cutting
            a &= free[r0 + di : r1 + di, c0:c1] & free[r0:r1, c0 + dj : c1 + dj]
        i, j = np.nonzero(a)
        i, j = i + r0, j + c0
        heads.append(index[i, j])
        tails.append(index[i + di, j + dj])
        lengths.append(np.full(i.size, np.hypot(di, dj)))
    graph = sp.csr_matrix(
        (np.concatenate(lengths), (np.concatenate(heads), np.concatenate(tails))), shape=(cells.size,) * 2
    )
    sources = index.flat[np.flatnonzero(goal)]
    _, pred, _ = dijkstra(graph, directed=False, indices=sources, min_only=True, return_predecessors=True)
    ahead = np.arange(cells.size)
    for _ in range(int(lookahead_cells)):
        ahead = np.where(pred[ahead] >= 0, pred[ahead], ahead)
    r, c = np.divmod(cells, cols)
    ra, ca = np.divmod(cells[ahead], cols)
    d = np.stack([ca - c, ra - r]).astype(float)
    norm = np.hypot(d[0], d[1])
    d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), 0.0)
    out = np.zeros((2, rows, cols))
    out[:, r, c] = d
    return out
