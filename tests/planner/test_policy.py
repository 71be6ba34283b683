import numpy as np
import pytest

from hfnav.planner.field import solve_field
from hfnav.planner.policy import (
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
