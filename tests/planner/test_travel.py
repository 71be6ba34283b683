"""Direction-aware preferences: the drift parametrisation, exact gradients, completeness, symmetry."""

import numpy as np
import pytest

from hfnav.planner.demos import SupervisionSettings, supervision_from_demos
from hfnav.planner.field import solve_field, weights
from hfnav.planner.learn import LearnSettings
from hfnav.planner.policy import descent_directions, validity
from hfnav.planner.travel import (
    MAX_BACKWARD_DRIFT,
    MAX_DRIFT,
    TravelCells,
    TravelModel,
    TravelSpec,
    drift_anisotropy,
    drift_params,
    drift_params_vjp,
    travel_frame,
)
from hfnav.planner.travel_fit import (
    TravelFitSettings,
    TravelScene,
    cells_objective,
    fit_travel_cells,
    fit_travel_model,
    model_objective,
)
from tests.conftest import central_differences, random_problem


def _room(rng, rows=14, cols=20):
    occ = np.zeros((rows, cols), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    occ[4:10, 8:11] = True
    occ |= rng.random(occ.shape) < 0.03
    goal = np.zeros_like(occ)
    goal[7, cols - 3] = True
    occ[goal] = False
    occ[7, 2] = False
    return occ, goal


def _random_model(rng, spec, scale=0.3, chiral=True):
    return TravelModel(
        rng.normal(scale=scale, size=spec.n_even),
        rng.normal(scale=scale, size=spec.n_odd),
        rng.normal(scale=scale, size=spec.n_even) if chiral else np.zeros(spec.n_even),
        spec,
    )


def test_drift_gives_convex_weights_whose_mean_step_points_along_it(rng):
    b = rng.normal(scale=2.0, size=(2, 500))
    heading = rng.uniform(-np.pi, np.pi, 500)
    d = np.stack([np.cos(heading), np.sin(heading)])
    w = weights(drift_params(b, d)[:, :, None])[..., 0]
    assert (w > 0).all() and np.allclose(w.sum(axis=0), 1.0, atol=1e-14)
    step = np.stack([w[1] - w[0], w[3] - w[2]])  # (E - W, N - S)
    f = np.where(
        b[0] >= 0, MAX_DRIFT * np.tanh(b[0] / MAX_DRIFT), MAX_BACKWARD_DRIFT * np.tanh(b[0] / MAX_BACKWARD_DRIFT)
    )
    lat = MAX_DRIFT * np.tanh(b[1] / MAX_DRIFT)
    beta = np.stack([f * d[0] - lat * d[1], f * d[1] + lat * d[0]])
    cross = step[0] * beta[1] - step[1] * beta[0]
    assert np.abs(cross).max() <= 1e-12 * np.abs(beta).max()  # the same direction, at any heading
    assert ((step * beta).sum(axis=0) > 0).all()
    expected = np.hypot(*beta) / (np.sqrt(1 + beta[0] ** 2) + np.sqrt(1 + beta[1] ** 2))
    np.testing.assert_allclose(np.hypot(*step), expected, rtol=1e-12)


def test_anisotropy_of_the_stencil_is_small_for_moderate_drifts():
    assert drift_anisotropy(1.0) < 0.015
    assert 0.10 < drift_anisotropy(3.0) < 0.12


def test_vector_jacobian_product_matches_finite_differences(rng):
    b = rng.normal(size=(2, 40))
    heading = rng.uniform(-np.pi, np.pi, 40)
    d = np.stack([np.cos(heading), np.sin(heading)])
    g = rng.normal(size=(3, 40))
    got = drift_params_vjp(b, d, g)
    eps = 1e-6
    for k in range(2):
        e = np.zeros_like(b)
        e[k] = eps
        fd = ((drift_params(b + e, d) - drift_params(b - e, d)) * g).sum(axis=0) / (2 * eps)
        np.testing.assert_allclose(got[k], fd, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("handed", (None, True, False))
@pytest.mark.parametrize("case", range(3))
def test_the_adjoint_gradient_through_both_models_is_exact(case, handed):
    rng = np.random.default_rng([20261213, case])
    occ, goal = _room(rng)
    demo = np.array([[2.0, 7.0], [6.0, 11.5], [12.0, 11.5], [17.0, 7.0]])
    sup = supervision_from_demos(
        [demo], occ, goal, SupervisionSettings(mode="tube", radius_cell=2.0, pull=0.5), allow_blocked=True
    )
    scene = TravelScene(occ, goal, 0.1, sup)
    settings = TravelFitSettings(l2=1e-3, chiral_l2=1e-2, cell_l2=1e-2, smooth=1e-2)
    for objective in (
        model_objective([scene, scene], spec=TravelSpec(), settings=settings, handed=handed),
        cells_objective([scene], settings=settings, handed=handed),
    ):
        theta = rng.normal(scale=0.3, size=objective.n_params)
        _, grad, _ = objective.value_and_grad(theta)
        probe = rng.choice(objective.n_params, size=min(30, objective.n_params), replace=False)
        fd = central_differences(lambda th, o=objective: o.value_and_grad(th)[0], theta, probe, 1e-6)
        assert np.max(np.abs(fd - grad[probe])) <= 1e-6 * np.max(np.abs(fd))


def test_every_direction_aware_field_is_complete(rng):
    spec = TravelSpec()
    for _ in range(40):
        occ, goal, _ = random_problem(rng, t_max=1.0)
        if not (~occ & ~goal).any():
            continue
        model = _random_model(rng, spec, scale=float(rng.uniform(0.1, 3.0)))
        for params in (
            model.params(occ, 0.1, goal),
            TravelCells(model, rng.normal(scale=3.0, size=(2, *occ.shape))).params(occ, 0.1, goal),
        ):
            assert np.isfinite(params).all()
            assert validity(solve_field(occ, goal, params)).valid_fraction == 1.0


def _directions(occ, goal, model):
    return descent_directions(solve_field(occ, goal, model.params(occ, 0.1, goal)))


def test_a_model_turns_with_the_room(rng):
    """Rotating a room by 90 degrees rotates the learned field's directions with it."""
    occ, goal = _room(rng)
    model = _random_model(rng, TravelSpec())
    base = _directions(occ, goal, model)
    for k in (1, 2, 3):
        got = _directions(np.rot90(occ, k), np.rot90(goal, k), model)
        # np.rot90 of a grid whose rows grow with y turns the world clockwise: (dx, dy) -> (dy, -dx).
        expect = np.rot90(base, k, axes=(1, 2))
        for _ in range(k):
            expect = np.stack([expect[1], -expect[0]])
        angle = np.arccos(np.clip((got * expect).sum(axis=0), -1, 1))
        valid = np.abs(expect).sum(axis=0) > 0
        assert np.median(angle[valid]) < 1e-9 and np.percentile(angle[valid], 95) < 1e-6


def test_mirror_images_need_the_handed_part(rng):
    occ, goal = _room(rng)
    spec = TravelSpec()
    mirrored = (occ[::-1], goal[::-1])

    def mirror(d):
        return np.stack([d[0][::-1], -d[1][::-1]])

    def angles(model):
        got, expect = _directions(*mirrored, model), mirror(_directions(occ, goal, model))
        valid = np.abs(expect).sum(axis=0) > 0
        return np.arccos(np.clip((got * expect).sum(axis=0), -1, 1))[valid]

    achiral = _random_model(rng, spec, chiral=False)
    assert np.percentile(angles(achiral), 99) < 1e-6  # mirror-equivariant
    handed = TravelModel(achiral.fwd, achiral.lat, rng.normal(scale=0.5, size=spec.n_even), spec)
    assert np.percentile(angles(handed), 50) > 1e-3  # a handed model is not


def test_a_per_cell_drift_reverses_with_the_goal(rng):
    """In a corridor, a drift to the left of travel keeps the path right both ways."""
    occ = np.ones((9, 40), bool)
    occ[2:7, 1:39] = False
    left = np.zeros((2, *occ.shape))
    left[1] = 0.8
    spec = TravelSpec()
    cells = TravelCells(TravelModel(np.zeros(spec.n_even), np.zeros(spec.n_odd), np.zeros(spec.n_even), spec), left)
    for goal_col, start, right_rows in ((37, (2.0, 4.0), (2, 3)), (2, (37.0, 4.0), (5, 6))):  # east, west
        goal = np.zeros_like(occ)
        goal[4, goal_col] = True
        field = solve_field(occ, goal, cells.params(occ, 0.1, goal))
        from hfnav.planner.policy import extract_path

        path = extract_path(field, start).xy_cell
        middle = path[(path[:, 0] > 10) & (path[:, 0] < 30)]
        assert len(middle) and np.isin(np.round(middle[:, 1]).astype(int), right_rows).all()


def test_a_place_vector_pulls_to_the_same_side_both_ways(rng):
    """A preference declared not handed: the place vector's world drift is the same for a goal
    and for the reversed frame, where the residual's lateral drift turns with the frame."""
    occ, goal = _room(rng)
    spec = TravelSpec()
    zero = TravelModel(np.zeros(spec.n_even), np.zeros(spec.n_odd), np.zeros(spec.n_even), spec)
    d = travel_frame(occ, goal)
    moving = np.abs(d).sum(axis=0) > 0
    place = TravelCells(zero, np.zeros((2, *occ.shape)), rng.normal(scale=0.7, size=(2, *occ.shape)))
    there, back = place.params(occ, 0.1, goal, d), place.params(occ, 0.1, goal, -d)
    np.testing.assert_allclose(there[:, moving], back[:, moving], rtol=1e-12, atol=1e-14)
    lateral = np.zeros((2, *occ.shape))
    lateral[1] = rng.normal(scale=0.7, size=occ.shape)
    hand = TravelCells(zero, lateral)
    there, back = hand.params(occ, 0.1, goal, d), hand.params(occ, 0.1, goal, -d)
    np.testing.assert_allclose(there[1:, moving], -back[1:, moving], rtol=1e-12, atol=1e-14)  # the other side
    assert np.abs(there[1:, moving]).max() > 0.1
    for params in (place.params(occ, 0.1, goal), TravelCells(zero, lateral, place.place_xy).params(occ, 0.1, goal)):
        assert validity(solve_field(occ, goal, params)).valid_fraction == 1.0


@pytest.mark.parametrize("handed", (None, True, False))
def test_a_fit_scores_the_profile_it_returns(handed):
    """The objective's loss at theta is the loss of the profile it returns, applied as a run
    applies it: the fit and the deployed field use the same frame and signs."""
    from hfnav.planner.travel_fit import _Scene

    rng = np.random.default_rng([2026, 12, 24])
    occ, goal = _room(rng)
    demo = np.array([[2.0, 7.0], [6.0, 11.5], [12.0, 11.5], [17.0, 7.0]])
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(), allow_blocked=True)
    scene = TravelScene(occ, goal, 0.1, sup)
    settings = TravelFitSettings(l2=0.0, chiral_l2=0.0, cell_l2=0.0, smooth=0.0)
    prepared = _Scene(scene, settings)
    for objective in (
        model_objective([scene], spec=settings.spec, settings=settings, handed=handed),
        cells_objective([scene], settings=settings, handed=handed),
    ):
        theta = rng.normal(scale=0.4, size=objective.n_params)
        loss = objective.value_and_grad(theta)[0]
        params = objective.profile(theta).params(occ, 0.1, goal)
        deployed = prepared.objective.evaluate(params.reshape(3, -1)[:, prepared.objective.cells].ravel())[0]
        assert deployed / prepared.weight == pytest.approx(loss, rel=1e-12)


def test_a_preference_declared_not_handed_has_no_handed_part(rng):
    occ, goal = _room(rng)
    demo = np.array([[2.0, 7.0], [6.0, 11.5], [12.0, 11.5], [17.0, 7.0]])
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(), allow_blocked=True)
    scene = TravelScene(occ, goal, 0.1, sup)
    spec = TravelSpec()
    few = LearnSettings(threshold=0.0, max_evaluations=15, stall_window=25, stall_rtol=1e-4)
    settings = TravelFitSettings(learn=few, cells_learn=few)
    free = fit_travel_model([scene], settings=settings, handed=False).profile
    assert np.array_equal(free.chiral, np.zeros(spec.n_even)) and np.abs(free.lat).max() > 0
    told = fit_travel_model([scene], settings=settings, handed=True).profile
    unsaid = fit_travel_model([scene], settings=settings).profile
    assert np.abs(told.chiral).max() > 0 and not np.array_equal(told.chiral, unsaid.chiral)  # penalised as l2
    n_free = model_objective([scene], spec=spec, settings=settings, handed=False).n_params
    assert n_free == spec.n_even + spec.n_odd
    cells = cells_objective([scene], settings=settings, handed=False)
    assert cells.n_params == n_free + 3 * int((~occ).sum())
    prof = cells.profile(rng.normal(size=cells.n_params))
    assert prof.place_xy.shape == (2, *occ.shape) and np.array_equal(prof.residual[1], np.zeros(occ.shape))
    assert np.array_equal(prof.place_xy[:, occ], np.zeros((2, int(occ.sum()))))


def test_travel_frame_points_toward_the_goal():
    occ = np.ones((7, 30), bool)
    occ[1:6, 1:29] = False
    goal = np.zeros_like(occ)
    goal[3, 27] = True
    d = travel_frame(occ, goal)
    assert (d[0, 3, 2:26] > 0.99).all()


def test_a_fit_uses_the_feature_bases_of_its_settings(rng):
    """The bases are a fit setting: both profile kinds are built on them, and a wrong type is refused."""
    occ, goal = _room(rng)
    demo = np.array([[2.0, 7.0], [6.0, 11.5], [12.0, 11.5], [17.0, 7.0]])
    sup = supervision_from_demos(
        [demo], occ, goal, SupervisionSettings(mode="tube", radius_cell=2.0, pull=0.5), allow_blocked=True
    )
    scene = TravelScene(occ, goal, 0.1, sup)
    spec = TravelSpec(centres_m=(0.0, 0.4, 1.0), width_m=0.4, turn_horizon_m=0.5)
    settings = TravelFitSettings(spec=spec, cells_spec=spec)
    model = model_objective([scene], spec=settings.spec, settings=settings)
    cells = cells_objective([scene], settings=settings)
    # The per-cell profile's model has bases of its own: the features' do not change it.
    assert (
        cells_objective([scene], settings=TravelFitSettings(spec=spec)).n_params
        == cells_objective([scene], settings=TravelFitSettings()).n_params
    )
    default = cells_objective([scene], settings=TravelFitSettings())
    assert model.n_params == 2 * spec.n_even + spec.n_odd
    assert cells.n_params - default.n_params == (2 * spec.n_even + spec.n_odd) - (
        2 * TravelSpec().n_even + TravelSpec().n_odd
    )
    assert cells.profile(np.zeros(cells.n_params)).model.spec == spec
    few = LearnSettings(threshold=0.0, max_evaluations=2, stall_window=25, stall_rtol=1e-4)
    fitted = fit_travel_model([scene], settings=TravelFitSettings(spec=spec, learn=few))
    assert fitted.profile.spec == spec and fitted.profile.fwd.shape == (spec.n_even,)
    with pytest.raises(ValueError, match="spec must be a TravelSpec"):
        TravelFitSettings(spec={"centres_m": (0.0,)})
    with pytest.raises(ValueError, match="cells_spec must be a TravelSpec"):
        TravelFitSettings(cells_spec=None)


def test_a_busy_machine_does_not_change_a_per_cell_fit(rng, monkeypatch):
    """The per-cell fit is bounded by evaluations and a stall rule, so a slow clock (a busy machine)
    must not stop them early: with a clock that advances a second a reading, the per-cell fit
    ends where it ends with the real one. (With a 120 s limit, a busy machine stopped the
    office's fit early: 228 evaluations against 252, 2026-12-24.)"""
    import itertools

    from hfnav.planner import learn
    from hfnav.planner.travel_fit import fit_travel_cells

    occ, goal = _room(rng)
    demo = np.array([[2.0, 7.0], [6.0, 11.5], [12.0, 11.5], [17.0, 7.0]])
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(), allow_blocked=True)
    scenes = [TravelScene(occ, goal, 0.1, sup)]
    real = fit_travel_cells(scenes)
    clock = itertools.count(0.0, 1.0)
    monkeypatch.setattr(learn.time, "perf_counter", lambda: next(clock))
    busy = fit_travel_cells(scenes)
    assert busy.seconds > 120  # the slow clock passed the old limit
    assert busy.evaluations == real.evaluations and busy.stop_reason == real.stop_reason
    np.testing.assert_array_equal(busy.profile.residual, real.profile.residual)


def test_a_fit_from_several_scenes_does_not_depend_on_their_order(rng):
    """The scenes' terms are summed in an order fixed by their content (occupancy, goal,
    supervision, shape and cell size), so listing them otherwise gives the same fit to the bit:
    a room driven there and back, and (for the features model) the same drive on 15 cm cells."""
    occ, there = _room(rng)
    back = np.zeros_like(there)
    back[7, 2] = True
    out = np.array([[2.0, 7.0], [6.0, 11.5], [12.0, 11.5], [17.0, 7.0]])
    scenes = [
        TravelScene(
            occ, goal, 0.1, supervision_from_demos([demo], occ, goal, SupervisionSettings(), allow_blocked=True)
        )
        for goal, demo in ((there, out), (back, out[::-1]))
    ]
    coarse = TravelScene(occ, there, 0.15, scenes[0].supervision)  # differs only in its cell size
    few = LearnSettings(threshold=0.0, max_evaluations=40, stall_window=0)
    settings = TravelFitSettings(learn=few, cells_learn=few)
    for fit, listed in ((fit_travel_model, [*scenes, coarse]), (fit_travel_cells, scenes)):
        a, b = fit(listed, settings=settings), fit(listed[::-1], settings=settings)
        assert a.evaluations == b.evaluations >= 20 and a.final_error == b.final_error
        for key, value in a.profile.to_arrays().items():
            np.testing.assert_array_equal(value, b.profile.to_arrays()[key], err_msg=f"{fit.__name__} {key}")
