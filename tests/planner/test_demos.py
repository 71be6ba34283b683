"""A path's hand (right_side_share): which side its nearest obstacle is on, invariant to rotation."""

import numpy as np
import pytest

from hfnav.planner.demos import right_side_share


def corridor(rows=12, cols=40):
    blocked = np.zeros((rows, cols), bool)
    blocked[0], blocked[-1] = True, True
    return blocked


def test_a_drive_along_the_south_wall_eastward_has_it_on_the_right_and_driven_back_on_the_left():
    blocked = corridor()
    east = np.column_stack([np.linspace(8, 31, 50), np.full(50, 2.5)])  # near row 0 (low y): south
    assert right_side_share(blocked, east, near_cell=4) == 1.0
    assert right_side_share(blocked, east[::-1], near_cell=4) == 0.0
    north_side = east + [0, 6.5]  # 2 cells from the north wall
    assert right_side_share(blocked, north_side, near_cell=4) == 0.0


def test_only_stretches_near_an_obstacle_count_and_a_path_near_none_has_no_hand():
    blocked = corridor(rows=30)
    far = np.column_stack([np.linspace(8, 31, 50), np.full(50, 14.5)])
    assert np.isnan(right_side_share(blocked, far, near_cell=4))
    # Eastward by the south wall (on the right), then 8.5 cells from the north wall (on the left,
    # nearer than the south one but beyond near_cell): only the first part counts.
    bend = np.concatenate([np.column_stack([np.linspace(8, 20, 30), np.full(30, 2.5)]), [[24, 20.5], [31, 20.5]]])
    assert right_side_share(blocked, bend, near_cell=4) == 1.0
    assert right_side_share(blocked, bend, near_cell=9) < 0.8  # with the north wall counted
    assert np.isnan(right_side_share(blocked, bend[:1], near_cell=4))
    # A hand needs enough of the way near an obstacle: the near stretch is about 13.5 cells long.
    assert right_side_share(blocked, bend, near_cell=4, min_length_cell=11.0) == 1.0
    assert np.isnan(right_side_share(blocked, bend, near_cell=4, min_length_cell=14.0))


def _random_case(rng):
    rows, cols = rng.integers(15, 40, size=2)
    blocked = rng.random((rows, cols)) < 0.04
    blocked = blocked | np.roll(blocked, 1, axis=0) | np.roll(blocked, 1, axis=1)  # 2x2 blobs
    n = int(rng.integers(3, 9))
    path = np.column_stack([rng.uniform(1, cols - 2, n), rng.uniform(1, rows - 2, n)])
    return blocked, path


@pytest.mark.parametrize("seed", range(12))
def test_the_hand_is_kept_by_rotation_and_swapped_by_reversal_and_mirror(seed):
    blocked, path = _random_case(np.random.default_rng([7, seed]))
    rows, cols = blocked.shape
    share = right_side_share(blocked, path, near_cell=5)
    assert 0.0 <= share <= 1.0
    # Driven back: the same samples, the tangent negated: exactly the other hand.
    assert right_side_share(blocked, path[::-1], near_cell=5) == pytest.approx(1.0 - share, abs=1e-12)
    # Turned by 90 degrees counter-clockwise with its grid: (x, y) -> (rows - 1 - y, x).
    turned = right_side_share(blocked.T[:, ::-1], np.column_stack([rows - 1 - path[:, 1], path[:, 0]]), near_cell=5)
    # Mirrored across the grid's vertical axis: (x, y) -> (cols - 1 - x, y).
    mirrored = right_side_share(blocked[:, ::-1], np.column_stack([cols - 1 - path[:, 0], path[:, 1]]), near_cell=5)
    # Exact but for an obstacle exactly as near on either side (none at these random points).
    assert turned == pytest.approx(share, abs=1e-12)
    assert mirrored == pytest.approx(1.0 - share, abs=1e-12)


def test_bad_paths_are_refused():
    blocked = corridor()
    for bad in (np.zeros((3, 3)), np.array([[0.0, 1.0], [np.nan, 2.0]])):
        with pytest.raises(ValueError, match="xy_cell"):
            right_side_share(blocked, bad, near_cell=4)
    with pytest.raises(ValueError, match="near_cell"):
        right_side_share(blocked, np.zeros((2, 2)), near_cell=0)


def _first_crossing_by_sampling(xy_cell, blocked):
    """The first cell off the grid or blocked along a polyline, found by sampling it every 1e-3
    cell (cell k spans k - 0.5 to k + 0.5): slow, and another way than walking the cell borders."""
    for a, b in zip(xy_cell[:-1], xy_cell[1:], strict=True):
        n = int(np.ceil(np.hypot(*(b - a)) / 1e-3)) + 2
        for i, j in np.floor(a + np.linspace(0, 1, n)[:, None] * (b - a) + 0.5).astype(int)[:, ::-1]:
            if not (0 <= i < blocked.shape[0] and 0 <= j < blocked.shape[1]):
                return "off", (int(i), int(j))
            if blocked[i, j]:
                return "blocked", (int(i), int(j))
    return None


def test_first_crossing_follows_a_segment_only_near_the_grid_and_finds_the_same_cell():
    from hfnav.planner.demos import first_crossing

    rng = np.random.default_rng(7)
    for _ in range(300):
        rows, cols = rng.integers(3, 15, size=2)
        blocked = rng.random((rows, cols)) < 0.1
        xy = rng.uniform(-8, max(rows, cols) + 8, size=(rng.integers(2, 6), 2))
        assert first_crossing(xy, blocked) == _first_crossing_by_sampling(xy, blocked), xy
    blocked = np.zeros((10, 10), bool)
    for far in ([1e300, 1.0], [-1e15, -1e15], [2.0, 1e12], [np.inf, 1.0], [np.nan, 2.0]):  # 1e300 cells to walk
        assert first_crossing(np.array([[2.0, 2.0], far, [5.0, 5.0]]), blocked)[0] == "off"
        assert first_crossing(np.array([far, [5.0, 5.0]]), blocked)[0] == "off"
