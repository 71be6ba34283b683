"""Geometric nested dissection of cells on a grid: a fill-reducing elimination order.

George, "Nested dissection of a regular finite element mesh" (SIAM J. Numer. Anal., 1973).
A set of grid cells is split by one row or column of its cells (a separator: with four
neighbours, no cell on one side touches a cell on the other), each side is ordered in the
same way, and the separator comes last. Eliminating in that order keeps the fill of an LU
factorisation of a five-point system near ``O(n log n)``, and puts the dense work in a few
large, late fronts.

The separator is the row or column, across the longer side of the cells' bounding box and
within its middle third, that holds the fewest cells: on a floor plan that is usually a wall
with a door in it, a separator of a few cells.

Any symmetric permutation keeps an M-matrix an M-matrix, so factorising in this order keeps
the no-cancellation property of :func:`hfnav.planner.field.factorize`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["nested_dissection"]

_SIDE = np.array([0, 2, 1], np.int32)


def nested_dissection(
    rows: np.ndarray, cols: np.ndarray, *, leaf_cells: int = 64, last: np.ndarray | None = None
) -> np.ndarray:
    """An elimination order of grid cells.

    Parameters
    ----------
    rows, cols : ndarray of int, shape (n,)
        Grid row and column of each cell (unique pairs).
    leaf_cells : int
        Parts of at most this many cells are not split further; they keep their given order.
    last : ndarray of bool, shape (n,), optional
        Cells to order after all others, in their given order (for a Schur complement on them).

    Returns
    -------
    ndarray of int, shape (n,)
        A permutation: position ``p`` of the order holds cell ``order[p]``.
    """
    rows = np.asarray(rows, dtype=np.int32)
    cols = np.asarray(cols, dtype=np.int32)
    if rows.shape != cols.shape or rows.ndim != 1:
        raise ValueError(f"rows and cols must be 1D of one length, got {rows.shape} and {cols.shape}")
    if leaf_cells < 1:
        raise ValueError(f"leaf_cells must be >= 1, got {leaf_cells}")
    n = rows.size
    final_start = np.full(n, -1, np.int64)
    cells = np.arange(n, dtype=np.int32)
    if last is not None:
        last = np.asarray(last, dtype=bool)
        if last.shape != rows.shape:
            raise ValueError(f"last must have shape {rows.shape}, got {last.shape}")
        cells = cells[~last]
        final_start[last] = cells.size
    # Level by level over every part at once. Each part owns an interval of the order: its
    # first side, then its second side, then its separator. A cell is done when it lands in a
    # separator or a leaf; it is then placed by (its interval's start, its own index).
    part = np.zeros(cells.size, np.int32)
    part_start = np.zeros(1, np.int64)
    while cells.size:
        n_parts = part_start.size
        size = np.bincount(part, minlength=n_parts)
        r, c = rows[cells], cols[cells]
        r0 = np.full(n_parts, np.iinfo(np.int32).max, np.int32)
        c0 = r0.copy()
        r1 = np.full(n_parts, np.iinfo(np.int32).min, np.int32)
        c1 = r1.copy()
        np.minimum.at(r0, part, r)
        np.minimum.at(c0, part, c)
        np.maximum.at(r1, part, r)
        np.maximum.at(c1, part, c)
        by_col = (c1 - c0) >= (r1 - r0)
        lo = np.where(by_col, c0, r0)
        span = np.where(by_col, c1 - c0, r1 - r0)
        split = (size > leaf_cells) & (span >= 2)
        key = np.where(by_col[part], c, r) - lo[part]
        # Leaves and unsplittable parts are done.
        leaf = ~split[part]
        final_start[cells[leaf]] = part_start[part[leaf]]
        keep = ~leaf
        cells, part, key = cells[keep], part[keep], key[keep]
        if not cells.size:
            break
        # Cells per (part, line): each part's lines in one flat histogram.
        base = np.zeros(n_parts + 1, np.int64)
        np.cumsum(np.where(split, span + 1, 0), out=base[1:])
        counts = np.bincount(base[part] + key, minlength=int(base[-1]))
        # Candidate lines: the middle third, not the ends; fewest cells, then nearest the middle.
        parts = np.flatnonzero(split)
        first = np.maximum(span[parts] // 3, 1)
        last_line = np.minimum(span[parts] - span[parts] // 3, span[parts] - 1)
        n_cand = last_line - first + 1
        cand_part = np.repeat(parts, n_cand)
        offsets = np.arange(n_cand.sum()) - np.repeat(np.cumsum(n_cand) - n_cand, n_cand)
        cand = np.repeat(first, n_cand) + offsets
        score = counts[base[cand_part] + cand] * (2 * (int(span.max()) + 1)) + np.abs(2 * cand - span[cand_part])
        order = np.lexsort((score, cand_part))
        firsts = np.flatnonzero(np.r_[True, cand_part[order][1:] != cand_part[order][:-1]])
        pick = np.zeros(n_parts, np.int64)
        pick[cand_part[order][firsts]] = cand[order][firsts]
        # 0 below the line, 1 above it, 2 on it (the separator).
        side = _SIDE[np.sign(key - pick[part]) + 1]
        child = part * 3 + side
        child_size = np.bincount(child, minlength=3 * n_parts).reshape(n_parts, 3)
        child_start = part_start[:, None] + np.concatenate(
            [np.zeros((n_parts, 1), np.int64), np.cumsum(child_size, axis=1)[:, :2]], axis=1
        )
        sep = side == 2
        final_start[cells[sep]] = child_start.ravel()[child[sep]]
        cells, child = cells[~sep], child[~sep]
        present = np.zeros(3 * n_parts, bool)
        present[child] = True
        part = (np.cumsum(present, dtype=np.int32) - 1)[child]
        part_start = child_start.ravel()[present]
    return np.lexsort((np.arange(n), final_start))
