"""The MaxEnt IRL baseline: its gradient against finite differences, and its paths."""

import numpy as np
import pytest
from scipy.special import logsumexp

from hfnav.planner.features import FeatureSpec
from hfnav.planner.maxent_irl import MaxEntGrid, MaxEntObjective, fit_maxent_irl, irl_path_xy_cell


def _corridor(rows: int, cols: int, rng: np.random.Generator):
    occ = np.zeros((rows, cols), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[rows // 3 : 2 * rows // 3, cols // 2] = True
    occ |= rng.random(occ.shape) < 0.04
    goal = np.zeros_like(occ)
    goal[rows // 2, cols - 3] = True
    occ[goal] = False
    occ[rows // 2, 2] = False
    return occ, goal


def _assert_gradient_matches_finite_differences(objective, theta: np.ndarray, eps: float = 1e-6) -> None:
    _, grad = objective(theta)
    fd = np.array(
        [(objective(theta + eps * e)[0] - objective(theta - eps * e)[0]) / (2 * eps) for e in np.eye(len(theta))]
    )
    assert np.max(np.abs(fd - grad)) <= 1e-6 * np.max(np.abs(fd))


@pytest.mark.parametrize("case", range(6))
def test_gradient_matches_finite_differences(case):
    rng = np.random.default_rng([20261213, case])
    rows, cols = int(rng.integers(9, 14)), int(rng.integers(14, 40))
    occ, goal = _corridor(rows, cols, rng)
    # A demonstration around the obstacle's top: long, so the walk takes many steps to absorb.
    # Cases 4 and 5 stop two cells short of the goal, as a drive within the goal radius does.
    end = cols - 3 - (2 if case >= 4 else 0)
    demo = np.array([[2.0, rows // 2], [cols // 2, rows - 2], [end, rows // 2]], float)
    spec = FeatureSpec()
    objective = MaxEntObjective([(occ, goal, 0.1, [demo])], spec, l2=1e-2)
    theta = rng.normal(scale=0.3, size=spec.n_features)
    _assert_gradient_matches_finite_differences(objective, theta)


def test_visitation_counts_every_step_until_absorption():
    rng = np.random.default_rng(5)
    occ, goal = _corridor(9, 30, rng)
    grid = MaxEntGrid(occ, goal, 0.1, FeatureSpec())
    cost = grid.costs(np.zeros(FeatureSpec().n_features))
    pi = grid.policy(cost, grid.soft_values(cost))
    start = int(grid.index[(9 // 2) * 30 + 2])
    mu = grid.visitation(pi, start)
    # All the mass that leaves the start reaches a goal: the goal's visits sum to one walk.
    assert mu.min() >= -1e-12 and mu[start] >= 1.0
    assert mu[grid.is_goal].sum() == pytest.approx(1.0, abs=1e-9)


def test_fitted_path_ends_in_the_goal():
    rng = np.random.default_rng(9)
    occ, goal = _corridor(11, 24, rng)
    demo = np.array([[2.0, 5.0], [12.0, 9.0], [21.0, 5.0]])
    fit = fit_maxent_irl([(occ, goal, 0.1, [demo])], max_evaluations=15)
    path = irl_path_xy_cell(fit.model, occ, goal, 0.1, (5, 2))
    end = path[-1].astype(int)
    assert goal[end[1], end[0]]


def test_a_preference_declared_not_handed_gets_no_handed_cost():
    """With the direction-aware features, a declared-not-handed fit holds the odd (signed lateral)
    weights at zero, leaving a cost of even features only; an undeclared fit uses them."""
    from hfnav.planner.travel import TravelSpec

    rng = np.random.default_rng(11)
    occ, goal = _corridor(11, 24, rng)
    demo = np.array([[2.0, 5.0], [12.0, 9.0], [21.0, 5.0]])
    spec = TravelSpec()
    free = fit_maxent_irl([(occ, goal, 0.1, [demo])], spec=spec, max_evaluations=10, handed=False).model.theta
    said = fit_maxent_irl([(occ, goal, 0.1, [demo])], spec=spec, max_evaluations=10).model.theta
    assert np.array_equal(free[spec.n_even :], np.zeros(spec.n_odd)) and np.abs(free[: spec.n_even]).max() > 0
    assert np.abs(said[spec.n_even :]).max() > 0


@pytest.mark.parametrize("case", range(8))
def test_the_loss_is_the_policys_probability_of_the_demonstrated_moves(case):
    """The negative log-likelihood is minus the log of the product of the policy's probabilities
    of the demonstrated moves, for a drive that stops short of the goal and turns round the
    obstacle's upper end (over random cells); before, the stretch left out to the goal was not
    counted, and a fit made it as costly as it liked and drove the loss below zero."""
    rng = np.random.default_rng([20261218, case])
    rows, cols = int(rng.integers(9, 14)), int(rng.integers(16, 40))
    occ, goal = _corridor(rows, cols, rng)
    top = rows // 3 - 1  # just above the obstacle: the path turns round its upper end
    demo = np.array([[2.0, rows // 2], [cols // 2 - 1, top], [cols // 2 + 1, top], [cols - 6, rows // 2]], float)
    objective = MaxEntObjective([(occ, goal, 0.1, [demo])], FeatureSpec(), l2=0.0)
    assert not objective.data[-1][0].is_goal[objective.data[-1][2]]  # stops short of the goal
    for scale in (0.3, 1.0, 3.0):
        theta = rng.normal(scale=scale, size=FeatureSpec().n_features)
        nll, _ = objective(theta)
        log_p = 0.0
        for grid, _, _, moves in objective.data:
            cost = grid.costs(theta)
            q = -cost + grid.soft_values(cost)[np.maximum(grid.next, 0)]
            log_pi = q - logsumexp(q, axis=0)  # the policy's log-probabilities, without underflow
            log_p += float(np.sum(log_pi[moves[:, 0], moves[:, 1]]))
        assert nll == pytest.approx(-log_p, rel=1e-8) and nll >= 0.0


def test_a_fit_on_a_drive_that_stops_short_of_the_goal_keeps_a_probability_below_one():
    rng = np.random.default_rng(3)
    occ, goal = _corridor(11, 30, rng)
    demo = np.array([[2.0, 5.0], [15.0, 9.0], [23.0, 5.0]])  # four cells short of the goal
    fit = fit_maxent_irl([(occ, goal, 0.1, [demo])], max_evaluations=60)
    assert (
        0.0
        <= fit.neg_log_likelihood
        < MaxEntObjective([(occ, goal, 0.1, [demo])], FeatureSpec(), 1e-2)(np.zeros(FeatureSpec().n_features))[0]
    )


def test_a_step_past_a_corner_takes_the_moves_that_join_it():
    occ = np.zeros((6, 6), bool)
    occ[2, 3] = True  # a diagonal from (2, 2) to (3, 3) would cut its corner
    goal = np.zeros_like(occ)
    goal[4, 4] = True
    grid = MaxEntGrid(occ, goal, 0.1, FeatureSpec())
    a, b = int(grid.index[2 * 6 + 2]), int(grid.index[3 * 6 + 3])
    (moves,) = grid.path_segments([a, b])
    assert len(moves) == 2 and moves[0][1] == a  # round the corner: two orthogonal moves
    k, s = moves[-1]
    assert grid.next[k, s] == b and grid.next[moves[0][0], a] == moves[1][1]


def test_a_squeeze_between_two_obstacles_splits_the_path_and_each_part_counts():
    """A diagonal step between two blocked cells has no two-move way round: the path is split
    there, each part is scored from its first cell to its last, and the gradient stays exact."""
    occ = np.zeros((7, 9), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[3, 4] = occ[2, 5] = True  # the step (2, 4) -> (3, 5) squeezes between them
    goal = np.zeros_like(occ)
    goal[5, 7] = True
    demo = np.array([[1.0, 1.0], [4.0, 2.0], [5.0, 3.0], [6.0, 4.0]])  # (x, y) = (col, row)
    objective = MaxEntObjective([(occ, goal, 0.1, [demo])], FeatureSpec(), l2=1e-2)
    assert len(objective.data) == 2
    (g1, _, last1, _), (g2, first2, _, _) = objective.data
    assert g1.states[last1] == 2 * 9 + 4 and g2.states[first2] == 3 * 9 + 5
    theta = np.random.default_rng(4).normal(scale=0.3, size=FeatureSpec().n_features)
    _assert_gradient_matches_finite_differences(objective, theta)


def test_a_demonstration_is_scored_only_up_to_its_first_goal_cell():
    occ = np.zeros((5, 8), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    goal = np.zeros_like(occ)
    goal[2, 4] = True
    grid = MaxEntGrid(occ, goal, 0.1, FeatureSpec())
    row = [int(grid.index[2 * 8 + j]) for j in range(1, 7)]  # along row 2, through the goal and on
    (moves,) = grid.path_segments(row)
    assert len(moves) == 3 and grid.is_goal[grid.next[moves[-1][0], moves[-1][1]]]
