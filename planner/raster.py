"""Conservative rasterisation: every cell that any obstacle touches is marked, at any resolution.

A grid cell is the closed square of side ``resolution_m`` about its centre. An oriented
rectangle (a wall, a box, a merged run of map cells) and a cell are two convex polygons, so they
overlap exactly when no edge normal of either separates them (the separating axis theorem). The
test is run on the four normals for every cell in the rectangle's bounding box, vectorised, so
walls at any angle and posts far thinner than a cell are never lost, unlike a ray through each
cell's centre, which misses anything that does not cover a centre.

Overlaps thinner than ``touch_tol_m`` do not count, so a rectangle whose side lies on a cell
boundary (a map extruded at its own resolution) does not spill into the neighbouring cells.

:func:`downsample_any` is the matching conservative resampling of one grid onto another frame:
a target cell is marked if any source cell marked overlaps it. :func:`rectangle_distance_m` gives
the exact distance from every cell centre to the rectangles, so that a C-space inflated from the
geometry is not thickened by the cells' own extent. :class:`ObstacleGeometry` holds a scene's
obstacles as measured (the rectangles, and the cells of what is not a rectangle), and
:func:`rectangle_clearance` gives the exact distance from any points to the rectangles, for the
footprint check: a grid's squares can sit up to half a cell inside a wall's face, and a thin wall
at an angle can leave whole cells unmarked between a centre-ray grid's cells.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hfnav.planner.grid import OccupancyGrid

__all__ = [
    "TOUCH_TOL_M",
    "ObstacleGeometry",
    "downsample_any",
    "rasterize_rectangles",
    "rectangle_clearance",
    "rectangle_distance_m",
]

TOUCH_TOL_M = 1e-7


def _rectangles(center_xy_m, half_size_xy_m, yaw_rad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (N, 2), half sizes (N, 2) and yaws (N,) as float arrays, one row per rectangle."""
    centres = np.asarray(center_xy_m, float).reshape(-1, 2)
    halves = np.asarray(half_size_xy_m, float).reshape(-1, 2)
    yaws = np.asarray(yaw_rad, float).reshape(-1)
    if not (len(centres) == len(halves) == len(yaws)):
        raise ValueError("center_xy_m, half_size_xy_m and yaw_rad need one row per rectangle")
    return centres, halves, yaws


def _offset_distance(dx, dy, cos, sin, half_x, half_y) -> np.ndarray:
    """Distance (broadcast shape) from points at world offsets ``(dx, dy)`` from a rectangle's
    centre to the rectangle of half sizes ``half_x``, ``half_y`` turned by ``(cos, sin)``; 0 inside."""
    along = np.maximum(np.abs(dx * cos + dy * sin) - half_x, 0.0)
    across = np.maximum(np.abs(-dx * sin + dy * cos) - half_y, 0.0)
    return np.hypot(along, across)


def rasterize_rectangles(
    template: OccupancyGrid,
    center_xy_m: np.ndarray,
    half_size_xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    *,
    touch_tol_m: float = TOUCH_TOL_M,
) -> np.ndarray:
    """Cells of ``template``'s frame that any of the oriented rectangles overlaps.

    Parameters
    ----------
    template : OccupancyGrid
        Gives the frame (origin, resolution, shape); its occupancy is not used.
    center_xy_m : (N, 2) array
        Rectangle centres, world metres.
    half_size_xy_m : (N, 2) array
        Half extents along the rectangle's own x and y axes, metres (> 0).
    yaw_rad : (N,) array
        Rotation of each rectangle's x axis from the world x axis, radians.
    touch_tol_m : float, keyword-only
        Overlaps thinner than this do not count.

    Returns
    -------
    (rows, cols) bool array, row 0 at the bottom (the grid's axis order).
    """
    centres, halves, yaws = _rectangles(center_xy_m, half_size_xy_m, yaw_rad)
    if not (np.isfinite(centres).all() and np.isfinite(halves).all() and np.isfinite(yaws).all()):
        raise ValueError("rectangles need finite centres, sizes and angles")
    if (halves <= 0).any():
        raise ValueError("rectangles need positive half sizes")
    cos, sin = np.abs(np.cos(yaws)), np.abs(np.sin(yaws))
    # Half extents of each rectangle's world-axis bounding box.
    box = np.column_stack([halves[:, 0] * cos + halves[:, 1] * sin, halves[:, 0] * sin + halves[:, 1] * cos])
    aligned = (cos < 1e-12) | (sin < 1e-12)
    out = _rasterize_axis_aligned(template, centres[aligned], box[aligned], touch_tol_m)
    res = template.resolution_m
    ox, oy = template.origin_xy_m
    rows, cols = template.shape
    r = 0.5 * res
    for (cx, cy), (hx, hy), (ex, ey), yaw in zip(
        centres[~aligned], halves[~aligned], box[~aligned], yaws[~aligned], strict=True
    ):
        ranges = _cell_ranges(template, np.array([[cx, cy]]), np.array([[ex, ey]]), touch_tol_m)
        c0, c1, r0, r1 = (int(v[0]) for v in ranges)
        if c0 >= c1 or r0 >= r1:
            continue
        c, s = math.cos(yaw), math.sin(yaw)
        reach = r * (abs(c) + abs(s))  # the cell square's half extent along a rotated axis
        dx = (ox + (np.arange(c0, c1) + 0.5) * res - cx)[None, :]
        dy = (oy + (np.arange(r0, r1) + 0.5) * res - cy)[:, None]
        hit = (np.abs(dx) < r + ex - touch_tol_m) & (np.abs(dy) < r + ey - touch_tol_m)
        hit &= np.abs(dx * c + dy * s) < hx + reach - touch_tol_m
        hit &= np.abs(-dx * s + dy * c) < hy + reach - touch_tol_m
        out[r0:r1, c0:c1] |= hit
    return out


def rectangle_distance_m(
    template: OccupancyGrid,
    center_xy_m: np.ndarray,
    half_size_xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    *,
    max_distance_m: float,
) -> np.ndarray:
    """Euclidean distance from each cell centre to the nearest oriented rectangle (0 inside).

    Parameters as :func:`rasterize_rectangles`; ``max_distance_m`` (keyword-only, >= 0) bounds
    the work: cells farther than it from every rectangle get ``inf``.

    Returns
    -------
    (rows, cols) float array of metres, row 0 at the bottom.
    """
    if not (math.isfinite(max_distance_m) and max_distance_m >= 0):
        raise ValueError(f"max_distance_m must be finite and >= 0, got {max_distance_m}")
    centres, halves, yaws = _rectangles(center_xy_m, half_size_xy_m, yaw_rad)
    out = np.full(template.shape, np.inf)
    if len(centres) == 0:
        return out
    res = template.resolution_m
    ox, oy = template.origin_xy_m
    cos, sin = np.cos(yaws), np.sin(yaws)
    reach = np.column_stack([halves[:, 0] * np.abs(cos) + halves[:, 1] * np.abs(sin),
                             halves[:, 0] * np.abs(sin) + halves[:, 1] * np.abs(cos)]) + max_distance_m  # fmt: skip
    c0, c1, r0, r1 = _cell_ranges(template, centres, reach + 0.5 * res, 0.0)
    for k in np.flatnonzero((c1 > c0) & (r1 > r0)):
        dx = (ox + (np.arange(c0[k], c1[k]) + 0.5) * res - centres[k, 0])[None, :]
        dy = (oy + (np.arange(r0[k], r1[k]) + 0.5) * res - centres[k, 1])[:, None]
        d = _offset_distance(dx, dy, cos[k], sin[k], halves[k, 0], halves[k, 1])
        block = out[r0[k] : r1[k], c0[k] : c1[k]]
        np.minimum(block, np.where(d <= max_distance_m, d, np.inf), out=block)
    return out


@dataclass(frozen=True)
class ObstacleGeometry:
    """A scene's obstacles as the footprint check and the C-space see them.

    Attributes
    ----------
    center_xy_m : (N, 2) array
        Centres of the oriented rectangles (walls, boxes, a map's merged runs), world metres.
    half_size_xy_m : (N, 2) array
        Their half extents along their own axes, metres.
    yaw_rad : (N,) array
        Their rotations from the world x axis, radians.
    others : tuple of OccupancyGrid
        The obstacles that are not rectangles, as the squares of each grid's occupied cells, each
        grid in its own frame (URDF models on a fine lattice, a map's blocked unknown space in the
        planning grid's cells).
    """

    center_xy_m: np.ndarray
    half_size_xy_m: np.ndarray
    yaw_rad: np.ndarray
    others: tuple[OccupancyGrid, ...] = ()

    def cell_distance_m(self, template: OccupancyGrid, *, max_distance_m: float) -> np.ndarray:
        """Metres (rows, cols) from each cell centre of ``template``'s frame to the nearest
        obstacle (0 inside one); farther than ``max_distance_m`` from every rectangle, a cell may
        get the distance to the other obstacles only, or ``inf``. Distances to another frame's
        cells are read at the fine cell holding each centre, less that cell's half diagonal, so
        they never exceed the true distance to those squares."""
        distance = rectangle_distance_m(
            template, self.center_xy_m, self.half_size_xy_m, self.yaw_rad, max_distance_m=max_distance_m
        )
        for grid in self.others:
            if not grid.occupied.any():
                continue
            edt = grid.obstacle_distance_m(border_is_obstacle=False)
            same = grid.shape == template.shape and grid.resolution_m == template.resolution_m
            if same and np.allclose(grid.origin_xy_m, template.origin_xy_m, rtol=0, atol=1e-9):
                distance = np.minimum(distance, edt)
                continue
            ij = grid.xy_m_to_ij(template.ij_to_xy_m(np.argwhere(np.ones(template.shape, bool))))
            on = grid.contains_ij(ij)
            read = np.full(len(ij), np.inf)
            read[on] = edt[ij[on, 0], ij[on, 1]] - math.sqrt(0.5) * grid.resolution_m
            distance = np.minimum(distance, np.maximum(read, 0.0).reshape(template.shape))
        return distance


_PAIRS_PER_CHUNK = 1 << 20  # (bin, rectangle) pairs measured at once when the bins are built


def rectangle_clearance(
    center_xy_m: np.ndarray,
    half_size_xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    *,
    saturate_m: float,
    bin_m: float | None = None,
) -> Callable[[np.ndarray], np.ndarray]:
    """A function: points (n, 2) -> ``min(exact distance to the nearest rectangle, saturate_m)``
    (n,), 0 inside a rectangle.

    The plane is cut into square bins (``bin_m``, default ``max(0.1, saturate_m / 2)``), and
    each bin lists the rectangles that can come within ``saturate_m`` of it (its centre within
    ``saturate_m`` plus half its diagonal of the rectangle), so a point is measured against a few
    rectangles, not all. Points that are not finite raise ``ValueError``.
    """
    if not (math.isfinite(saturate_m) and saturate_m >= 0):
        raise ValueError(f"saturate_m must be finite and >= 0, got {saturate_m}")
    centres, halves, yaws = _rectangles(center_xy_m, half_size_xy_m, yaw_rad)
    cap = float(saturate_m)

    def check(points_xy_m) -> np.ndarray:
        pts = np.asarray(points_xy_m, float).reshape(-1, 2)
        if not np.isfinite(pts).all():
            raise ValueError("points must be finite")
        return pts

    if len(centres) == 0:
        return lambda pts: np.full(len(check(pts)), cap)
    b = float(bin_m) if bin_m is not None else max(0.1, 0.5 * cap)
    cos, sin = np.cos(yaws), np.sin(yaws)
    extent = np.column_stack([halves[:, 0] * np.abs(cos) + halves[:, 1] * np.abs(sin),
                              halves[:, 0] * np.abs(sin) + halves[:, 1] * np.abs(cos)])  # fmt: skip
    lo = (centres - extent).min(axis=0) - cap - b
    hi = (centres + extent).max(axis=0) + cap + b
    nx, ny = (np.ceil((hi - lo) / b).astype(int) + 1).tolist()
    reach = cap + b / math.sqrt(2.0) + 1e-9
    j0, i0 = np.floor((centres - extent - reach - lo) / b).astype(np.int64).T
    j1, i1 = (np.floor((centres + extent + reach - lo) / b).astype(np.int64) + 1).T
    width, count = j1 - j0, (j1 - j0) * (i1 - i0)
    pairs_bin, pairs_rect = [], []
    # Every (bin, rectangle) pair of each rectangle's bounding bins, in chunks of rectangles to
    # bound the memory, rectangles in order (the bins list them in that order).
    cum = np.cumsum(count)
    ends = np.searchsorted(cum, np.arange(_PAIRS_PER_CHUNK, cum[-1], _PAIRS_PER_CHUNK)) + 1
    edges = np.unique(np.concatenate([[0], np.minimum(ends, len(count)), [len(count)]]))
    for lo_k, hi_k in zip(edges[:-1], edges[1:], strict=True):
        ks = np.arange(lo_k, hi_k)
        rect = np.repeat(ks, count[ks])
        local = np.arange(len(rect)) - np.repeat(np.cumsum(count[ks]) - count[ks], count[ks])
        jj = j0[rect] + local % width[rect]
        ii = i0[rect] + local // width[rect]
        dx = lo[0] + (jj + 0.5) * b - centres[rect, 0]
        dy = lo[1] + (ii + 0.5) * b - centres[rect, 1]
        near = _offset_distance(dx, dy, cos[rect], sin[rect], halves[rect, 0], halves[rect, 1]) <= reach
        pairs_bin.append(ii[near] * nx + jj[near])
        pairs_rect.append(rect[near])
    bins, rects = np.concatenate(pairs_bin), np.concatenate(pairs_rect)
    order = np.argsort(bins, kind="stable")
    bins, rects = bins[order], rects[order]
    counts = np.bincount(bins, minlength=nx * ny)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])

    def clearance(points_xy_m: np.ndarray) -> np.ndarray:
        pts = check(points_xy_m)
        out = np.full(len(pts), cap)
        ij = np.floor((pts - lo) / b).astype(np.int64)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        asked = np.flatnonzero(inside)
        flat = ij[asked, 1] * nx + ij[asked, 0]
        n = counts[flat]
        listed = n > 0
        asked, flat, n = asked[listed], flat[listed], n[listed]
        if len(asked) == 0:
            return out
        widest, total = int(n.max()), int(n.sum())
        p = pts[asked]
        if len(asked) * widest <= 2 * total:
            # Bins of about equal lists: a (point, slot) table, the short lists padded.
            slot = np.arange(widest)[None, :]
            valid = slot < n[:, None]
            k = rects[np.where(valid, starts[flat][:, None] + slot, 0)]
            d = _offset_distance(p[:, None, 0] - centres[k, 0], p[:, None, 1] - centres[k, 1], cos[k], sin[k],
                                 halves[k, 0], halves[k, 1])  # fmt: skip
            out[asked] = np.minimum(np.where(valid, d, np.inf).min(axis=1), cap)
            return out
        # Else each point against exactly the rectangles its bin lists: a row per (point, rectangle).
        first = np.cumsum(n) - n
        k = rects[np.repeat(starts[flat], n) + np.arange(total) - np.repeat(first, n)]
        p = np.repeat(p, n, axis=0)
        d = _offset_distance(
            p[:, 0] - centres[k, 0], p[:, 1] - centres[k, 1], cos[k], sin[k], halves[k, 0], halves[k, 1]
        )
        out[asked] = np.minimum(np.minimum.reduceat(d, first), cap)
        return out

    return clearance


def downsample_any(source: np.ndarray, source_grid: OccupancyGrid, template: OccupancyGrid) -> np.ndarray:
    """Resample a (rows, cols) bool mask of ``source_grid``'s frame onto ``template``'s frame:
    a target cell is True if any True source cell overlaps it (by more than :data:`TOUCH_TOL_M`).

    Any resolutions and origins. Returns a (rows, cols) bool array in ``template``'s frame.
    """
    source = np.asarray(source, bool)
    if source.shape != source_grid.shape:
        raise ValueError(f"mask shape {source.shape} is not the source grid's {source_grid.shape}")
    ij = np.argwhere(source)
    halves = np.full((len(ij), 2), 0.5 * source_grid.resolution_m)
    return _rasterize_axis_aligned(template, source_grid.ij_to_xy_m(ij).reshape(-1, 2), halves, TOUCH_TOL_M)


def _cell_ranges(template: OccupancyGrid, centres: np.ndarray, halves: np.ndarray, tol_m: float):
    """Half-open column and row ranges (c0, c1, r0, r1), each (N,), of the cells that the
    axis-aligned rectangles overlap by more than ``tol_m``, clipped to the grid."""
    res = template.resolution_m
    ox, oy = template.origin_xy_m
    rows, cols = template.shape
    tol = tol_m / res
    c0 = np.clip(np.floor((centres[:, 0] - halves[:, 0] - ox) / res + tol), 0, cols).astype(int)
    c1 = np.clip(np.ceil((centres[:, 0] + halves[:, 0] - ox) / res - tol), 0, cols).astype(int)
    r0 = np.clip(np.floor((centres[:, 1] - halves[:, 1] - oy) / res + tol), 0, rows).astype(int)
    r1 = np.clip(np.ceil((centres[:, 1] + halves[:, 1] - oy) / res - tol), 0, rows).astype(int)
    return c0, c1, r0, r1


def _rasterize_axis_aligned(template: OccupancyGrid, centres: np.ndarray, halves: np.ndarray, tol_m: float):
    """Many axis-aligned rectangles at once, through one difference array over their ranges."""
    rows, cols = template.shape
    c0, c1, r0, r1 = _cell_ranges(template, centres.reshape(-1, 2), halves.reshape(-1, 2), tol_m)
    ok = (c1 > c0) & (r1 > r0)
    diff = np.zeros((rows + 1, cols + 1), np.int64)
    np.add.at(diff, (r0[ok], c0[ok]), 1)
    np.add.at(diff, (r0[ok], c1[ok]), -1)
    np.add.at(diff, (r1[ok], c0[ok]), -1)
    np.add.at(diff, (r1[ok], c1[ok]), 1)
    return np.cumsum(np.cumsum(diff, axis=0), axis=1)[:rows, :cols] > 0
