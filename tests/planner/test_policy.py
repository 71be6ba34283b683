import numpy as np
import pytest

from hfnav.planner.field import solve_field
from hfnav.planner.policy import (
    PathSettings,
    UnreachableError,
    descent_directions,
    discrete_chain,
    extract_path,
    segment_cells,
    validity,
)
from tests.conftest import random_problem, split_grid


def _assert_path_ok(f, res):
    assert res.reached_goal
    pts = res.xy_cell
    end = np.floor(pts[-1][::-1] + 0.5).astype(int)
    assert f.goal[tuple(end)]
    rows, cols = f.shape
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        ij = segment_cells(a, b)
        assert ((ij >= 0) & (ij < [rows, cols])).all()
        assert f.reachable[ij[:, 0], ij[:, 1]].all(), "path crosses a blocked cell"


@pytest.mark.slow  # 200 random problems: in make test
def test_property_valid_fraction_is_one_and_paths_reach_goals(rng):
    """200 random maps, goals and parameters |t| <= 6."""
    for case in range(200):
        occ, goal, params = random_problem(rng, t_max=6.0)
        f = solve_field(occ, goal, params)
        report = validity(f)
        assert report.valid_fraction == 1.0, f"case {case}"
        cells = np.argwhere(f.reachable & ~goal)
        if len(cells) == 0:
            continue
        d = descent_directions(f)
        for k in rng.choice(len(cells), size=min(4, len(cells)), replace=False):
            i, j = cells[k]
            start = np.array([j, i], float) + rng.uniform(-0.45, 0.45, 2)
            start_cell = np.floor(start[::-1] + 0.5).astype(int)
            if not f.reachable[tuple(start_cell)]:
                start = np.array([j, i], float)
            _assert_path_ok(f, extract_path(f, start, directions=d))
            base = extract_path(f, start, directions=d)
            reach = float(rng.uniform(1.0, 8.0))
            res = extract_path(f, start, directions=d, settings=PathSettings(final_approach_cell=reach))
            _assert_path_ok(f, res)
            # The streamline's points up to where it turns straight in, then one segment within reach.
            n = len(res.xy_cell)
            np.testing.assert_array_equal(res.xy_cell[:-1], base.xy_cell[: n - 1])
            if n < len(base.xy_cell):
                assert np.hypot(*(res.xy_cell[-1] - res.xy_cell[-2])) <= reach + 1e-9


def test_validity_counts_flat_phi_form_as_invalid(rng):
    # A long open map: phi rounds to 1.0 far from the goal in the paper's convention.
    occ = np.zeros((16, 400), bool)
    occ[1:-1, 2::4] = True
    occ[0, 2::8] = False
    occ[-1, 6::8] = False
    goal = np.zeros_like(occ)
    goal[8, 0] = True
    assert validity(solve_field(occ, goal)).valid_fraction == 1.0
    assert validity(solve_field(occ, goal, method="direct-phi")).valid_fraction < 0.5


def test_validity_pointer_doubling_matches_chain_following(rng):
    for _ in range(20):
        occ, goal, params = random_problem(rng, rows=12, cols=12)
        f = solve_field(occ, goal, params, method="direct-phi")  # has some invalid cells sometimes
        report = validity(f)
        count = 0
        for i, j in np.argwhere(f.reachable):
            chain = discrete_chain(f, (i, j))
            count += bool(goal[chain[-1]])
        assert report.valid_cells == count


def test_unreachable_and_blocked_starts_raise():
    occ, goal = split_grid()
    f = solve_field(occ, goal)
    with pytest.raises(UnreachableError, match="not connected"):
        extract_path(f, (7.0, 2.0))
    with pytest.raises(UnreachableError, match="obstacle"):
        extract_path(f, (4.0, 2.0))
    with pytest.raises(UnreachableError, match="off the"):
        extract_path(f, (20.0, 2.0))
    with pytest.raises(UnreachableError, match="finite"):
        extract_path(f, (np.nan, 2.0))


def test_segment_cells_exact():
    np.testing.assert_array_equal(segment_cells(np.array([0.0, 0.0]), np.array([0.4, 0.0])), [[0, 0]])
    np.testing.assert_array_equal(segment_cells(np.array([0.2, 0.0]), np.array([0.8, 0.0])), [[0, 0], [0, 1]])
    # A diagonal step that clips a corner visits the cell it clips.
    cells = segment_cells(np.array([0.4, 0.0]), np.array([0.7, 0.6]))
    assert [0, 1] in cells.tolist() and [1, 1] in cells.tolist()


def _swirl_field():
    """A room whose field circles its goal: a drift round a point 3 cells east of the goal."""
    from hfnav.planner.travel import drift_params

    occ = np.zeros((21, 21), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    goal = np.zeros_like(occ)
    goal[10, 10] = True
    ii, jj = np.mgrid[:21, :21]
    x, y = jj - 13.0, ii - 10.0
    r = np.maximum(np.hypot(x, y), 1e-9)
    lateral = np.stack([np.zeros((21, 21)), np.ones((21, 21))])  # (forward, left) drift
    return solve_field(occ, goal, drift_params(lateral, np.stack([-x / r, -y / r]))), goal


def test_final_approach_runs_straight_in_where_the_streamline_swings_past():
    f, goal = _swirl_field()
    start = np.array([10.0, 18.0])  # north of the goal: the streamline curls round it
    swing = extract_path(f, start).xy_cell
    res = extract_path(f, start, settings=PathSettings(final_approach_cell=5.0))
    _assert_path_ok(f, res)
    straight = res.xy_cell

    def arc_inside(path, r):
        inside = np.hypot(*(path - [10.0, 10.0]).T) <= r
        k = int(np.argmax(inside))
        return float(np.hypot(*np.diff(path[k:], axis=0).T).sum()), float(np.hypot(*(path[k] - [10.0, 10.0])))

    arc, entry = arc_inside(swing, 5.0)
    assert arc > 1.8 * entry  # the case is one the streamline swings in
    arc, entry = arc_inside(straight, 5.0)
    assert arc <= entry + 0.3  # one step of 0.25 cell past the 5-cell circle, then straight
    np.testing.assert_array_equal(straight[-1], [10.0, 10.0])
    # Until it comes within reach, the path is the streamline's.
    k = len(straight) - 2
    np.testing.assert_allclose(straight[: k + 1], swing[: k + 1])


def test_final_approach_never_cuts_through_a_wall():
    occ = np.zeros((12, 12), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    occ[1:9, 6] = True  # a wall between the start's side and the goal's, open at its north end
    goal = np.zeros_like(occ)
    goal[2, 8] = True
    f = solve_field(occ, goal)
    res = extract_path(f, np.array([4.0, 2.0]), settings=PathSettings(final_approach_cell=20.0))
    _assert_path_ok(f, res)
    assert res.xy_cell[:, 1].max() > 8.5  # round the wall's end, not through it


def test_final_approach_never_slips_between_diagonal_obstacles():
    """A straight segment through a cell corner touches two of its four cells; the two it misses
    are blocked here (a staircase wall whose cells meet only at corners, open at its south end)."""
    occ = np.zeros((14, 14), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    for i in range(1, 9):
        occ[i, 8 - i] = True  # cells with i + j = 8
    occ[1, 7] = occ[1, 6] = False
    goal = np.zeros_like(occ)
    goal[5, 6] = True
    f = solve_field(occ, goal)
    start = np.array([4.0, 3.0])  # cell (3, 4): the segment to (6, 5) passes the corner of (3, 5) and (4, 4)
    res = extract_path(f, start, settings=PathSettings(final_approach_cell=3.0))
    _assert_path_ok(f, res)
    assert len(res.xy_cell) > 2  # round the wall, not through the corner
    for a, b in zip(res.xy_cell[:-1], res.xy_cell[1:], strict=True):
        for side in (1e-6, -1e-6):
            n = side * np.array([a[1] - b[1], b[0] - a[0]]) / max(np.hypot(*(b - a)), 1e-12)
            ij = segment_cells(a + n, b + n)
            assert f.reachable[ij[:, 0], ij[:, 1]].all()


def test_final_approach_takes_the_nearest_goal_cell_of_a_region():
    occ = np.zeros((30, 40), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    goal = np.zeros_like(occ)
    goal[2:28, 30:38] = True  # a goal region of 208 cells: the windowed look-up
    goal[15, 5] = True  # and a lone goal cell, first in row-major order near the start
    f = solve_field(occ, goal)
    start = np.array([26.5, 14.2])  # 3.5 cells from the region's nearest cell, (14, 30)
    res = extract_path(f, start, settings=PathSettings(final_approach_cell=5.0))
    _assert_path_ok(f, res)
    np.testing.assert_array_equal(res.xy_cell, [start, [30.0, 14.0]])  # straight in from the start
    far = extract_path(f, np.array([12.0, 14.0]), settings=PathSettings(final_approach_cell=5.0))
    _assert_path_ok(f, far)
    assert np.hypot(*(far.xy_cell[-1] - [5.0, 15.0])) < 1e-9  # the lone cell, 7.07 cells off, is out of reach
    assert np.hypot(*(far.xy_cell[-1] - far.xy_cell[-2])) <= 5.0 + 1e-9


def test_final_approach_must_be_finite_and_not_negative():
    for bad in (-1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="final_approach_cell"):
            PathSettings(final_approach_cell=bad)
