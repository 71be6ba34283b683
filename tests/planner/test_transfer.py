import numpy as np

from hfnav.planner.demos import SupervisionSettings, supervision_from_demos
from hfnav.planner.features import FeatureSpec, axis_distances_m, cell_features
from hfnav.planner.field import solve_field
from hfnav.planner.maxent_irl import MaxEntGrid, fit_maxent_irl, irl_path_xy_cell
from hfnav.planner.policy import validity
from hfnav.planner.transfer import FeatureModel, fit_feature_model
from tests.conftest import random_problem


def _corridor(length):
    occ = np.zeros((12, length), bool)
    occ[0, :] = occ[-1, :] = True
    goal = np.zeros_like(occ)
    goal[6, length - 2] = True
    demo = np.array([[1.0, 6.0], [4.0, 3.0], [length - 6.0, 3.0], [length - 2.0, 6.0]])
    return occ, goal, demo


def test_axis_distances_are_exact():
    occ = np.zeros((5, 7), bool)
    occ[2, 5] = True
    d = axis_distances_m(occ, 0.5, 10.0)
    assert d[1, 2, 0] == (5 - 0 - 0.5) * 0.5  # east from (2, 0) to the obstacle at column 5
    assert d[0, 2, 6] == 0.25  # west from (2, 6): the obstacle is the next cell
    assert d[2, 0, 3] == 0.5 * 0.5  # south from row 0: the border
    phi = cell_features(occ, 0.5)
    assert phi.shape == (FeatureSpec().n_features, 5, 7) and (phi[:, occ] == 0).all()


def test_feature_model_gradient_is_the_chain_rule_of_the_adjoint(rng):
    occ, goal, demo = _corridor(20)
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="tube"))
    spec = FeatureSpec()
    from hfnav.planner.learn import FieldObjective

    obj = FieldObjective(occ, goal, sup)
    phi = cell_features(occ, 0.1, spec, goal).reshape(spec.n_features, -1)[:, obj.cells]
    w = rng.normal(0, 0.3, (3, spec.n_features))

    def f(wf):
        return obj.evaluate((wf.reshape(3, -1) @ phi).ravel(), gradient=False)[0]

    _, g, _ = obj.evaluate((w @ phi).ravel())
    grad = (g.reshape(3, -1) @ phi.T).ravel()
    h = 1e-6
    for k in rng.choice(w.size, 8, replace=False):
        e = np.zeros(w.size)
        e[k] = h
        fd = (f(w.ravel() + e) - f(w.ravel() - e)) / (2 * h)
        assert abs(fd - grad[k]) <= 1e-6 * max(1.0, np.abs(grad).max())


def test_a_side_preference_transfers_to_a_longer_corridor_and_stays_valid():
    occ_a, goal_a, demo_a = _corridor(40)
    occ_b, goal_b, demo_b = _corridor(55)
    sup = supervision_from_demos([demo_a], occ_a, goal_a, SupervisionSettings(mode="tube"))
    fit = fit_feature_model([(occ_a, goal_a, 0.1, sup)])
    model = FeatureModel.from_arrays(fit.model.to_arrays())  # the profile round trip
    fb = solve_field(occ_b, goal_b, model.params(occ_b, 0.1, goal_b))
    assert validity(fb).valid_fraction == 1.0
    from hfnav.planner.metrics import hausdorff
    from hfnav.planner.policy import extract_path

    learned = hausdorff(extract_path(fb, demo_b[0]).xy_cell, demo_b, spacing=0.05)
    generic = hausdorff(extract_path(solve_field(occ_b, goal_b), demo_b[0]).xy_cell, demo_b, spacing=0.05)
    assert learned <= 0.5 * generic


def test_transferred_fields_are_valid_on_random_maps(rng):
    occ_a, goal_a, demo_a = _corridor(30)
    sup = supervision_from_demos([demo_a], occ_a, goal_a, SupervisionSettings(mode="tube"))
    model = fit_feature_model([(occ_a, goal_a, 0.1, sup)], max_evaluations=60).model
    for _ in range(20):
        occ, goal, _ = random_problem(rng)
        assert validity(solve_field(occ, goal, model.params(occ, 0.1, goal))).valid_fraction == 1.0


def test_maxent_irl_soft_values_policy_and_paths(rng):
    occ, goal, demo = _corridor(24)
    grid = MaxEntGrid(occ, goal, 0.1, FeatureSpec())
    theta = rng.normal(0, 0.2, FeatureSpec().n_features)
    cost = grid.costs(theta)
    v = grid.soft_values(cost)
    pi = grid.policy(cost, v)
    np.testing.assert_allclose(pi[:, ~grid.is_goal].sum(axis=0), 1.0, atol=1e-9)
    assert (v[~grid.is_goal] < 0).all() and (v[grid.is_goal] == 0).all()
    res = fit_maxent_irl([(occ, goal, 0.1, [demo])], max_evaluations=30)
    assert np.isfinite(res.neg_log_likelihood)
    path = irl_path_xy_cell(res.model, occ, goal, 0.1, (6, 1))
    end = np.floor(path[-1][::-1] + 0.5).astype(int)
    assert goal[tuple(end)]
    steps = np.abs(np.diff(path, axis=0)).max(axis=1)
    assert (steps <= 1).all()
