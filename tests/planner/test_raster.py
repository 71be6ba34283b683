import math

import numpy as np
import pytest

from hfnav.planner.grid import OccupancyGrid
from hfnav.planner.raster import downsample_any, rasterize_rectangles, rectangle_clearance, rectangle_distance_m


def _clip(poly: list[tuple[float, float]], x0, y0, x1, y1) -> list[tuple[float, float]]:
    """Sutherland-Hodgman: the part of a convex polygon inside an axis-aligned box."""
    for axis, bound, keep_below in ((0, x0, False), (0, x1, True), (1, y0, False), (1, y1, True)):
        out = []
        for k, p in enumerate(poly):
            q = poly[(k + 1) % len(poly)]
            p_in = (p[axis] <= bound) if keep_below else (p[axis] >= bound)
            q_in = (q[axis] <= bound) if keep_below else (q[axis] >= bound)
            if p_in:
                out.append(p)
            if p_in != q_in:
                t = (bound - p[axis]) / (q[axis] - p[axis])
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
        poly = out
        if not poly:
            return []
    return poly


def _area(poly) -> float:
    return 0.5 * abs(sum(p[0] * q[1] - q[0] * p[1] for p, q in zip(poly, poly[1:] + poly[:1], strict=True)))


def _overlap_areas(template: OccupancyGrid, centre, half, yaw) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [
        (centre[0] + c * u - s * v, centre[1] + s * u + c * v)
        for u, v in ((-half[0], -half[1]), (half[0], -half[1]), (half[0], half[1]), (-half[0], half[1]))
    ]
    res = template.resolution_m
    ox, oy = template.origin_xy_m
    areas = np.zeros(template.shape)
    for i in range(template.shape[0]):
        for j in range(template.shape[1]):
            cell = _clip(corners, ox + j * res, oy + i * res, ox + (j + 1) * res, oy + (i + 1) * res)
            areas[i, j] = _area(cell) if len(cell) >= 3 else 0.0
    return areas


def test_oriented_rectangles_mark_exactly_the_cells_they_overlap(rng):
    """Against exact polygon clipping: every cell with overlap area marked, none without."""
    template = OccupancyGrid(np.zeros((24, 30), bool), 0.1, (-0.4, 0.3))
    for _ in range(40):
        centre = rng.uniform([0.0, 0.8], [2.2, 2.2])
        half = rng.uniform(0.004, 0.6, 2)
        yaw = float(rng.uniform(-np.pi, np.pi))
        marked = rasterize_rectangles(template, [centre], [half], [yaw])
        areas = _overlap_areas(template, centre, half, yaw)
        assert marked[areas > 1e-9].all(), "a cell the rectangle overlaps was lost"
        assert (areas[marked] > 0).all(), "a cell the rectangle does not overlap was marked"


@pytest.mark.parametrize("degrees", [0.0, 17.0, 45.0, 90.0, 133.0])
def test_one_centimetre_walls_at_any_angle_leave_no_gap(degrees):
    """A 1 cm wall crossing a 10 cm grid: the marked cells form an unbroken 8-connected chain,
    so no path of free cells crosses it."""
    from scipy import ndimage

    template = OccupancyGrid(np.zeros((60, 60), bool), 0.1, (0.0, 0.0))
    yaw = math.radians(degrees)
    marked = rasterize_rectangles(template, [(3.03, 2.98)], [(6.0, 0.005)], [yaw])
    # The wall runs edge to edge, so the free cells fall in two 4-connected parts.
    assert ndimage.label(~marked, structure=[[0, 1, 0], [1, 1, 1], [0, 1, 0]])[1] == 2
    # A centre ray per cell would lose it: no centre lies inside a 1 cm wall off the centres.
    centres = template.ij_to_xy_m(np.argwhere(np.ones(template.shape, bool)))
    c, s = math.cos(yaw), math.sin(yaw)
    across = np.abs(-(centres[:, 0] - 3.03) * s + (centres[:, 1] - 2.98) * c)
    assert (across < 0.005).sum() < 0.2 * marked.sum()


def test_thin_posts_off_cell_centres_are_never_lost(rng):
    template = OccupancyGrid(np.zeros((40, 40), bool), 0.1, (0.0, 0.0))
    centres = rng.uniform(0.2, 3.8, (200, 2))
    marked = rasterize_rectangles(template, centres, np.full((200, 2), 0.025), rng.uniform(0, np.pi, 200))
    ij = template.xy_m_to_ij(centres)
    assert marked[ij[:, 0], ij[:, 1]].all()


def test_a_rectangle_on_cell_boundaries_does_not_spill():
    template = OccupancyGrid(np.zeros((10, 10), bool), 0.05, (1.0, 2.0))
    marked = rasterize_rectangles(template, [(1.0 + 0.15, 2.0 + 0.1)], [(0.1, 0.05)], [0.0])
    expected = np.zeros((10, 10), bool)
    expected[1:3, 1:5] = True
    np.testing.assert_array_equal(marked, expected)


@pytest.mark.parametrize("factor", [1, 2, 3])
def test_downsample_any_is_the_block_or(rng, factor):
    fine = rng.random((36, 42)) < 0.05
    source = OccupancyGrid(fine, 0.05, (0.0, 0.0))
    template = OccupancyGrid(np.zeros((36 // factor, 42 // factor), bool), 0.05 * factor, (0.0, 0.0))
    expected = fine.reshape(36 // factor, factor, 42 // factor, factor).any(axis=(1, 3))
    np.testing.assert_array_equal(downsample_any(fine, source, template), expected)


def test_downsample_any_with_offset_origins_covers_every_marked_cell(rng):
    fine = rng.random((50, 50)) < 0.03
    source = OccupancyGrid(fine, 0.05, (0.013, -0.021))
    template = OccupancyGrid(np.zeros((20, 20), bool), 0.13, (-0.05, -0.1))
    coarse = downsample_any(fine, source, template)
    centres = source.ij_to_xy_m(np.argwhere(fine))
    ij = template.xy_m_to_ij(centres)
    inside = template.contains_ij(ij)
    assert coarse[ij[inside, 0], ij[inside, 1]].all()
    assert coarse.sum() <= 4 * fine.sum()


def test_bad_rectangles_are_refused():
    template = OccupancyGrid(np.zeros((4, 4), bool), 0.1, (0.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        rasterize_rectangles(template, [(np.nan, 0.0)], [(0.1, 0.1)], [0.0])
    with pytest.raises(ValueError, match="positive"):
        rasterize_rectangles(template, [(0.0, 0.0)], [(0.0, 0.1)], [0.0])
    with pytest.raises(ValueError, match="one row"):
        rasterize_rectangles(template, [(0.0, 0.0)], [(0.1, 0.1)], [0.0, 1.0])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.hypot(*(p - (a + t[:, None] * ab)).T)


def test_rectangle_distance_is_the_exact_euclidean_distance(rng):
    from matplotlib.path import Path as PolygonPath

    template = OccupancyGrid(np.zeros((30, 36), bool), 0.1, (-0.3, 0.2))
    centres = template.ij_to_xy_m(np.argwhere(np.ones(template.shape, bool)))
    for _ in range(20):
        centre = rng.uniform([0.5, 0.8], [2.8, 2.6])
        half = rng.uniform(0.005, 0.5, 2)
        yaw = float(rng.uniform(-np.pi, np.pi))
        d = rectangle_distance_m(template, [centre], [half], [yaw], max_distance_m=0.6)
        c, s = math.cos(yaw), math.sin(yaw)
        signs = ((-1, -1), (1, -1), (1, 1), (-1, 1))
        corners = np.array(
            [centre + [c * a * half[0] - s * b * half[1], s * a * half[0] + c * b * half[1]] for a, b in signs]
        )
        edges = np.min([_segment_distance(centres, corners[k], corners[(k + 1) % 4]) for k in range(4)], axis=0)
        inside = PolygonPath(corners).contains_points(centres)
        expected = np.where(inside, 0.0, edges).reshape(template.shape)
        near = expected <= 0.6
        np.testing.assert_allclose(d[near], expected[near], atol=1e-12)
        assert np.isinf(d[expected > 0.6 + 1e-9]).all()


def test_inflating_by_geometry_distance_is_never_thicker_than_by_cell_squares(rng):
    template = OccupancyGrid(np.zeros((40, 40), bool), 0.1, (0.0, 0.0))
    centres, halves, yaws = rng.uniform(0.5, 3.5, (6, 2)), rng.uniform(0.01, 0.3, (6, 2)), rng.uniform(0, 3, 6)
    grid = template.with_occupied(rasterize_rectangles(template, centres, halves, yaws))
    distance = rectangle_distance_m(template, centres, halves, yaws, max_distance_m=0.5)
    by_geometry = grid.inflate(0.38, border_is_obstacle=False, distance_m=distance)
    by_squares = grid.inflate(0.38, border_is_obstacle=False)
    assert (by_geometry.occupied <= by_squares.occupied).all()
    assert (grid.occupied <= by_geometry.occupied).all()
    with pytest.raises(ValueError, match="shape"):
        grid.inflate(0.38, distance_m=distance[:-1])


def _polygon_distance(points, centre, half, yaw) -> np.ndarray:
    from matplotlib.path import Path as PolygonPath

    c, s = math.cos(yaw), math.sin(yaw)
    signs = ((-1, -1), (1, -1), (1, 1), (-1, 1))
    corners = np.array(
        [centre + [c * a * half[0] - s * b * half[1], s * a * half[0] + c * b * half[1]] for a, b in signs]
    )
    edges = np.min([_segment_distance(points, corners[k], corners[(k + 1) % 4]) for k in range(4)], axis=0)
    return np.where(PolygonPath(corners).contains_points(points), 0.0, edges)


@pytest.mark.parametrize("bin_m", [None, 0.05, 1.0])
def test_rectangle_clearance_is_the_exact_distance_to_the_nearest_rectangle(rng, bin_m):
    """Seeded scenes of walls and posts at any angle, any size: the binned lookup returns exactly
    the distance to the nearest rectangle's polygon (0 inside), saturated at the cap, whatever the
    bin size; off the bins' extent, the cap."""
    near = inside = 0
    for _ in range(10):
        n = int(rng.integers(1, 12))
        centres, halves = rng.uniform(0.0, 4.0, (n, 2)), rng.uniform(0.005, 1.5, (n, 2))
        yaws = rng.uniform(-np.pi, np.pi, n)
        points = rng.uniform(-2.0, 6.0, (3000, 2))
        expected = np.min(
            [_polygon_distance(points, *rect) for rect in zip(centres, halves, yaws, strict=True)], axis=0
        )
        for cap in (0.04, 0.1, 2.0):
            got = rectangle_clearance(centres, halves, yaws, saturate_m=cap, bin_m=bin_m)(points)
            np.testing.assert_allclose(got, np.minimum(expected, cap), rtol=0, atol=1e-12)
        near, inside = near + (expected < 0.1).sum(), inside + (expected == 0).sum()
    assert near > 500 and inside > 100  # points near and inside rectangles were tried


def test_rectangle_clearance_builds_its_bins_in_chunks_to_the_same_answer(rng, monkeypatch):
    """The bins are built a bounded number of (bin, rectangle) pairs at a time; chunks of a few
    pairs (a rectangle's pairs split across chunks, chunks of one rectangle) change nothing."""
    from hfnav.planner import raster

    centres, halves = rng.uniform(0.0, 4.0, (40, 2)), rng.uniform(0.005, 0.8, (40, 2))
    yaws = rng.uniform(-np.pi, np.pi, 40)
    points = rng.uniform(-1.0, 5.0, (2000, 2))
    whole = rectangle_clearance(centres, halves, yaws, saturate_m=0.1)(points)
    for pairs in (1, 7, 100):
        monkeypatch.setattr(raster, "_PAIRS_PER_CHUNK", pairs)
        np.testing.assert_array_equal(rectangle_clearance(centres, halves, yaws, saturate_m=0.1)(points), whole)
    assert (whole < 0.1).sum() > 100


def test_rectangle_clearance_edge_cases():
    none = rectangle_clearance(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), saturate_m=0.1)
    np.testing.assert_array_equal(none(np.zeros((3, 2))), [0.1, 0.1, 0.1])
    one = rectangle_clearance([[0.0, 0.0]], [[0.5, 0.05]], [0.0], saturate_m=0.1)
    np.testing.assert_allclose(one(np.array([[0.0, 0.12], [0.55, 0.05], [100.0, 100.0]])), [0.07, 0.05, 0.1])
    assert one(np.zeros((0, 2))).shape == (0,)
    with pytest.raises(ValueError, match="finite"):
        one(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="saturate_m"):
        rectangle_clearance([[0.0, 0.0]], [[0.5, 0.05]], [0.0], saturate_m=np.inf)
