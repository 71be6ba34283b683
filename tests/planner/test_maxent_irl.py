"""The MaxEnt IRL baseline: its gradient against finite differences, and its paths."""

import numpy as np
import pytest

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


@pytest.mark.parametrize("case", range(4))
def test_gradient_matches_finite_differences(case):
    rng = np.random.default_rng([20261213, case])
    rows, cols = int(rng.integers(9, 14)), int(rng.integers(14, 40))
    occ, goal = _corridor(rows, cols, rng)
    # A demonstration around the obstacle's top: long, so the walk takes many steps to absorb.
    demo = np.array([[2.0, rows // 2], [cols // 2, rows - 2], [cols - 3, rows // 2]], float)
    spec = FeatureSpec()
    objective = MaxEntObjective([(occ, goal, 0.1, [demo])], spec, l2=1e-2)
    theta = rng.normal(scale=0.3, size=spec.n_features)
    _, grad = objective(theta)
    eps = 1e-6
    fd = np.array(
        [(objective(theta + eps * e)[0] - objective(theta - eps * e)[0]) / (2 * eps) for e in np.eye(len(theta))]
    )
    assert np.max(np.abs(fd - grad)) <= 1e-6 * np.max(np.abs(fd))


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
