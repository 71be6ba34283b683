"""Region learning (planner/region.py) against the whole-map learner, and the ordering it uses."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from hfnav.planner.demos import SupervisionSettings, supervision_from_demos
from hfnav.planner.field import assemble, factorize, goal_connected, solve_field, weights
from hfnav.planner.learn import FieldObjective, LearningError, LearnSettings, learn, make_objective
from hfnav.planner.ordering import nested_dissection
from hfnav.planner.region import RegionObjective, learning_region
from tests.conftest import central_differences


def corridor_problem(rng, n=40):
    """A cluttered square with a clear band across it, a goal at its east end and a wavy demo."""
    occ = rng.random((n, n)) < 0.1
    occ[n // 2 - 2 : n // 2 + 2, :] = False
    goal = np.zeros_like(occ)
    goal[n // 2, n - 5] = True
    ys = n // 2 + rng.uniform(-1.2, 1.2, 4)
    demo = np.stack([np.linspace(3.0, n - 5.0, 4), ys], axis=1)
    demo[-1] = (n - 5.0, n // 2)
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings())
    return occ, goal, sup


def region_of(occ, goal, sup, margin=2):
    if margin == 0:
        region = np.zeros(occ.shape, bool)
        region.flat[sup.cells] = True
        return region
    return learning_region(goal_connected(occ, goal) & ~goal, sup.cells, margin_cell=margin)


def test_region_loss_and_gradient_equal_the_whole_map_learners(rng):
    worst_loss = worst_grad = 0.0
    for case in range(8):
        occ, goal, sup = corridor_problem(rng)
        if case < 2:  # the supervised cells alone: their neighbours lie outside, next to the region
            region = np.zeros(occ.shape, bool)
            region.flat[sup.cells] = True
        else:
            region = region_of(occ, goal, sup, margin=case % 3)
            if case == 7:  # a second goal, away from the region
                goal = goal.copy()
                free = np.argwhere(~occ & ~region)
                goal[tuple(free[0])] = True
        base = rng.normal(0.0, 0.7, (3, *occ.shape)) if case % 2 else None
        full = FieldObjective(occ, goal, sup, l2=0.01, base_params=base, region=region)
        reduced = RegionObjective(occ, goal, sup, region, l2=0.01, base_params=base)
        assert reduced.n_params == full.n_params == 3 * int(region.sum())
        assert reduced.touch_cells.size > 0  # the outside really is eliminated
        theta = rng.normal(0.0, 1.5, full.n_params)
        lf, gf, cf = full.evaluate(theta)
        lr, gr, cr = reduced.evaluate(theta)
        worst_loss = max(worst_loss, abs(lf - lr) / abs(lf))
        worst_grad = max(worst_grad, float(np.abs(gf - gr).max() / np.abs(gf).max()))
        np.testing.assert_allclose(cr, cf, rtol=0, atol=1e-12)
    assert worst_loss <= 1e-12
    assert worst_grad <= 1e-9


def test_eliminating_the_outside_in_two_halves_changes_nothing(rng):
    for _ in range(3):
        occ, goal, sup = corridor_problem(rng, n=44)
        region = region_of(occ, goal, sup)
        whole = RegionObjective(occ, goal, sup, region)
        halves = RegionObjective(occ, goal, sup, region, chunk_cells=100)
        assert np.array_equal(np.sort(whole.touch_cells), np.sort(halves.touch_cells))
        theta = rng.normal(0.0, 1.5, whole.n_params)
        lw, gw, _ = whole.evaluate(theta)
        lh, gh, _ = halves.evaluate(theta)
        assert abs(lw - lh) <= 1e-12 * abs(lw)
        assert np.abs(gw - gh).max() <= 1e-9 * np.abs(gw).max()


def test_schur_complement_in_halves_equals_the_dense_elimination(rng):
    n = 24
    occ = rng.random((n, n)) < 0.1
    goal = np.zeros_like(occ)
    goal[3, 3] = True
    occ[goal] = False
    unknown = goal_connected(occ, goal) & ~goal
    system = assemble(unknown, goal.astype(float), weights(rng.normal(0, 1, (3, n, n))))
    keep = rng.random(system.cells.size) < 0.05
    from hfnav.planner.region import schur_complement

    for chunk in (10**9, 50):
        S, kept, _ = schur_complement(system.A, system.cells, n, keep, chunk)
        dense = system.A.toarray()
        drop = np.setdiff1d(np.arange(system.cells.size), kept)
        expected = dense[np.ix_(kept, kept)] - dense[np.ix_(kept, drop)] @ np.linalg.solve(
            dense[np.ix_(drop, drop)], dense[np.ix_(drop, kept)]
        )
        np.testing.assert_allclose(S, expected, rtol=0, atol=1e-12)
        assert (S - np.diag(np.diag(S)) <= 1e-15).all()  # still an M-matrix's signs
        if chunk == 50:
            assert kept.size > keep.sum()  # the split line was kept too


def test_region_gradient_matches_central_differences_on_the_reduced_system(rng):
    worst = 0.0
    for case in range(4):
        occ, goal, sup = corridor_problem(rng, n=30)
        obj = RegionObjective(occ, goal, sup, region_of(occ, goal, sup, margin=case % 2), l2=0.0)
        theta = rng.normal(0.0, 1.0, obj.n_params)
        _, grad, _ = obj.evaluate(theta)
        idx = rng.choice(theta.size, 12, replace=False)
        fd = central_differences(lambda th, o=obj: o.evaluate(th, gradient=False)[0], theta, idx, 1e-6)
        worst = max(worst, float(np.abs(grad[idx] - fd).max() / max(np.abs(fd).max(), 1e-12)))
    assert worst <= 1e-6


def test_region_learning_equals_the_whole_map_learner_on_small_maps(rng):
    occ, goal, sup = corridor_problem(rng, n=36)
    settings = LearnSettings(threshold=1e-6, max_evaluations=60, region="demos", region_margin_cell=2)
    reduced = learn(occ, goal, sup, settings)
    # The whole-map learner over the same cells: the same optimiser on the same function.
    region = region_of(occ, goal, sup, margin=2)
    from hfnav.planner.learn import Recorder

    full = FieldObjective(occ, goal, sup, region=region)
    rec = Recorder(settings)
    rec.minimize(full.evaluate, full.initial_theta())
    expected = rec.result(full.params, full.sup_cells)
    assert reduced.evaluations == expected.evaluations
    np.testing.assert_allclose(reduced.params, expected.params, rtol=0, atol=1e-8)
    assert np.abs(reduced.params[:, ~region]).max() == 0.0  # generic outside the region
    assert reduced.final_error < 0.5 * FieldObjective(occ, goal, sup).evaluate(np.zeros(3 * full.cells.size))[0]


def test_reduced_system_is_an_m_matrix_with_a_non_negative_right_side(rng):
    occ, goal, sup = corridor_problem(rng)
    obj = RegionObjective(occ, goal, sup, region_of(occ, goal, sup), base_params=rng.normal(0, 1, (3, *occ.shape)))
    assert (obj.Z >= 0).all() and (obj.g_touch >= 0).all()
    theta = rng.normal(0.0, 2.0, obj.n_params)
    A, b, _ = obj.reduced_system(theta)
    off = A - sp.diags(A.diagonal())
    assert off.max() <= 0.0 and (A.diagonal() > 0).all() and (b >= 0).all()
    assert (np.asarray(A.sum(axis=1)).ravel() >= -1e-12).all()  # weakly diagonally dominant rows
    _, _, u = obj.solve(theta)
    assert (u >= 0).all()
    # The whole map solved with the same parameters gives the same field on the region.
    params = obj.params(theta)
    field = solve_field(occ, goal, params)
    scale = np.exp(obj.g_log_scale)
    np.testing.assert_allclose(u[obj.cell_padded] * scale, field.u.flat[obj.cells], rtol=1e-10)


def obj_cells_region(occ, goal, sup):
    return region_of(occ, goal, sup, margin=2)


def test_region_learns_on_a_map_whose_field_needs_peeling():
    # A one-cell corridor decays by about 0.27 per cell: 1400 cells fall to about 1e-800.
    rows, length = 3, 1400
    occ = np.ones((rows, length), bool)
    occ[1, :] = False
    goal = np.zeros_like(occ)
    goal[1, 0] = True
    # A wider stretch, deep in the corridor, where a demonstration keeps to one side.
    occ = np.pad(occ, ((2, 2), (0, 0)), constant_values=True)
    occ[2:5, 1300:1360] = False
    goal = np.pad(goal, ((2, 2), (0, 0)))
    demo = np.array([[1355.0, 4.0], [1310.0, 4.0], [1302.0, 3.0], [1299.0, 3.0]])
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(radius_cell=1.0))
    field = solve_field(occ, goal)
    assert field.rounds > 1 and field.log_u[obj_cells_region(occ, goal, sup)].max() < np.log(1e-300)
    with pytest.raises(LearningError, match="1e-250"):
        learn(occ, goal, sup, LearnSettings(region="map", max_evaluations=3))
    obj = make_objective(occ, goal, sup, LearnSettings(region="demos", region_margin_cell=2))
    # The region's own solve equals the peeled field there, relative to each value.
    _, _, u = obj.solve(obj.initial_theta())
    log_u = np.log(u[obj.cell_padded]) + obj.g_log_scale
    np.testing.assert_allclose(log_u, field.log_u.flat[obj.cells], rtol=0, atol=1e-9)
    res = learn(occ, goal, sup, LearnSettings(region="demos", region_margin_cell=2, max_evaluations=80))
    assert res.final_error < 0.2 * obj.evaluate(obj.initial_theta(), gradient=False)[0]


def test_auto_region_switches_on_the_map_size(rng):
    occ, goal, sup = corridor_problem(rng, n=30)
    unknown = int((goal_connected(occ, goal) & ~goal).sum())
    small = make_objective(occ, goal, sup, LearnSettings(region_auto_cells=unknown))
    large = make_objective(occ, goal, sup, LearnSettings(region_auto_cells=unknown - 1))
    assert isinstance(small, FieldObjective) and isinstance(large, RegionObjective)


def test_nested_dissection_is_a_permutation_with_the_last_cells_last(rng):
    for _ in range(10):
        mask = rng.random((int(rng.integers(1, 60)), int(rng.integers(1, 60)))) < rng.uniform(0.2, 1.0)
        r, c = np.nonzero(mask)
        last = rng.random(r.size) < 0.1
        order = nested_dissection(r, c, leaf_cells=int(rng.integers(1, 40)), last=last)
        k = int(last.sum())
        assert np.array_equal(order[r.size - k :], np.flatnonzero(last))


def test_nested_dissection_reduces_fill_and_solves_the_same_system():
    n = 80
    occ = np.zeros((n, n), bool)
    goal = np.zeros_like(occ)
    goal[n // 2, n // 2] = True
    system = assemble(~occ & ~goal, goal.astype(float), weights(np.zeros((3, n, n))))
    r, c = np.divmod(system.cells, n)
    order = nested_dissection(r, c, leaf_cells=16)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        natural = splu(system.A, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    nd = factorize(system.A[order][:, order].tocsc(), permc_spec="NATURAL")
    assert nd.nnz < 0.5 * natural.nnz
    x = np.empty(system.cells.size)
    x[order] = nd.solve(system.b[order])
    np.testing.assert_allclose(x, natural.solve(system.b), rtol=1e-12)


def test_solve_field_in_nested_dissection_order_equals_minimum_degree(rng):
    occ = rng.random((70, 90)) < 0.2
    goal = np.zeros_like(occ)
    goal[35, 45] = True
    occ[goal] = False
    a = solve_field(occ, goal, rng.normal(0, 1, (3, 70, 90)), ordering="mmd")
    b = solve_field(occ, goal, a.params, ordering="nd")
    finite = np.isfinite(a.log_u)
    assert np.array_equal(finite, np.isfinite(b.log_u))
    np.testing.assert_allclose(b.log_u[finite], a.log_u[finite], rtol=0, atol=1e-11)
    with pytest.raises(ValueError, match="ordering must be one of"):
        solve_field(occ, goal, ordering="metis")


def test_a_region_too_wide_for_its_dense_coupling_is_refused_or_learned_on_the_map(rng, monkeypatch):
    import hfnav.planner.learn as learn_module

    occ, goal, sup = corridor_problem(rng, n=30)
    monkeypatch.setattr(learn_module, "REGION_MAX_COUPLED", 10)
    with pytest.raises(LearningError, match="bordered by"):
        make_objective(occ, goal, sup, LearnSettings(region="demos"))
    assert isinstance(make_objective(occ, goal, sup, LearnSettings(region_auto_cells=0)), FieldObjective)
    with pytest.raises(ValueError, match="region_margin_cell must be in 1..10000"):
        LearnSettings(region_margin_cell=2**63)
