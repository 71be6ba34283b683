import numpy as np
import pytest

from hfnav.planner.demos import DemoError, SupervisionSettings, supervision_from_demos
from hfnav.planner.field import solve_field
from hfnav.planner.learn import FieldObjective, LearnSettings, learn
from hfnav.planner.metrics import hausdorff
from hfnav.planner.paper_baseline import PaperBaseline, learn_paper
from hfnav.planner.policy import extract_path, validity
from hfnav.sim.scenario import load_scenario
from tests.conftest import SCENARIOS, central_differences, random_problem

EXPERIMENTS = ("wall", "hallway", "circle", "five_goals")


def experiment(name):
    sc = load_scenario(SCENARIOS / f"paper_{name}.toml")
    grid, goal = sc.cell_grid()
    demo = np.array([[c, r] for r, c in sc.demos[0].cells_rc], float)
    return grid.occupied, goal, demo


def test_adjoint_gradient_matches_central_differences(rng):
    worst = 0.0
    for case in range(6):
        occ, goal, params = random_problem(
            rng, rows=int(rng.integers(6, 12)), cols=int(rng.integers(6, 12)), density=0.15, n_goals=1, t_max=1.5
        )
        f = solve_field(occ, goal)
        cells = np.argwhere(f.reachable & ~goal)
        if len(cells) < 6:
            continue
        demo = cells[rng.choice(len(cells), 3, replace=False)][:, ::-1].astype(float)
        demo = demo[np.argsort(demo[:, 0])]
        try:
            sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="nodes"), allow_blocked=True)
        except DemoError:
            continue
        obj = FieldObjective(occ, goal, sup, power=3.0, l2=0.01 * case, base_params=params)
        theta = obj.initial_theta()
        _, grad, _ = obj.evaluate(theta)
        idx = rng.choice(theta.size, size=min(12, theta.size), replace=False)
        fd = central_differences(lambda th, o=obj: o.evaluate(th, gradient=False)[0], theta, idx, 1e-5)
        scale = max(np.abs(fd).max(), 1e-12)
        worst = max(worst, float(np.abs(grad[idx] - fd).max() / scale))
    assert worst <= 1e-6


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_node_supervision_reaches_threshold_within_100_evaluations(name):
    occ, goal, demo = experiment(name)
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="nodes"))
    res = learn(occ, goal, sup, LearnSettings(threshold=1e-8, max_evaluations=100))
    assert res.reached_threshold and res.final_error < 1e-8
    assert res.evaluations <= 100
    assert validity(solve_field(occ, goal, res.params)).valid_fraction == 1.0


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_tube_supervision_follows_the_demonstration(name):
    occ, goal, demo = experiment(name)
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="tube"))
    res = learn(occ, goal, sup, LearnSettings(max_evaluations=300))
    f = solve_field(occ, goal, res.params)
    path = extract_path(f, demo[0])
    assert path.reached_goal
    generic = extract_path(solve_field(occ, goal), demo[0])
    h = hausdorff(path.xy_cell, demo, spacing=0.02)
    assert h <= 0.5, f"{name}: Hausdorff {h:.3f} cells"
    assert hausdorff(generic.xy_cell, demo, spacing=0.02) > 2 * h


def test_circle_table_one_angle_errors_beat_the_paper():
    occ, goal, demo = experiment("circle")
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="nodes"))
    res = learn(occ, goal, sup, LearnSettings(threshold=1e-8))
    # Table I lists 34 path cells with a mean angle error of about 0.07 rad.
    assert len(res.angle_error_rad) == 34
    assert res.angle_error_rad.mean() < 0.07


def test_several_demonstrations_and_goals_at_once():
    occ, goal, demo = experiment("five_goals")
    second = np.array([[4.0, 9.0], [10.0, 7.0], [16.0, 5.0], [20.0, 4.0], [27.0, 4.0]])  # to the bottom goal
    sup = supervision_from_demos([demo, second], occ, goal, SupervisionSettings(mode="tube"))
    res = learn(occ, goal, sup, LearnSettings(max_evaluations=300))
    f = solve_field(occ, goal, res.params)
    for d in (demo, second):
        p = extract_path(f, d[0])
        assert p.reached_goal
        end = np.floor(p.xy_cell[-1] + 0.5).astype(int)
        assert tuple(end) == tuple(np.floor(d[-1] + 0.5).astype(int))


def test_paper_baseline_descends():
    occ, goal, demo = experiment("hallway")
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="nodes"))
    res = learn_paper(occ, goal, sup, LearnSettings(optimizer="gd", learning_rate=1.0, max_evaluations=40))
    err = res.curve["error"]
    assert err[-1] < 0.1 * err[0]
    assert (np.diff(err[:10]) < 0).all()


def test_paper_gradient_approximates_the_exact_one():
    occ, goal, demo = experiment("wall")
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="nodes"))
    exact = FieldObjective(occ, goal, sup).evaluate(
        np.zeros(3 * int((solve_field(occ, goal).reachable & ~goal).sum()))
    )[1]
    paper = PaperBaseline(occ, goal, sup)
    _, approx, _ = paper.evaluate(paper.initial_theta())
    cos = exact @ approx / (np.linalg.norm(exact) * np.linalg.norm(approx))
    assert cos > 0.2  # a descent direction (measured 0.36), though far from the exact gradient


def test_demo_through_obstacle_is_rejected():
    occ, goal, _ = experiment("wall")
    with pytest.raises(DemoError, match="obstacle"):
        supervision_from_demos([np.array([[5.0, 16.0], [26.0, 16.0]])], occ, goal)
    with pytest.raises(DemoError, match="NaN"):
        supervision_from_demos([np.array([[5.0, 16.0], [np.nan, 16.0]])], occ, goal)


def test_tube_covers_the_nodes_and_pulls_back():
    occ, goal, demo = experiment("hallway")
    nodes = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="nodes"))
    tube = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="tube", radius_cell=1.5, pull=1.0))
    assert set(nodes.cells) <= set(tube.cells)
    assert len(tube) > 2 * len(nodes)
    np.testing.assert_allclose(np.hypot(*tube.direction.T), 1.0)


def test_lbfgs_is_restarted_until_it_finds_nothing_lower_and_that_counts_as_converged():
    """With ftol = gtol = 0, L-BFGS ends by itself only when its line search finds no decrease;
    the recorder restarts it at the best point and stops when a restart finds nothing lower."""
    from hfnav.planner.learn import CONVERGED_REASONS, Recorder

    scale = np.array([1.0, 10.0, 100.0])
    calls = []

    def value_and_grad(theta):
        calls.append(theta.copy())
        d = theta - 1.0
        return float(np.sum(scale * d**2)), 2 * scale * d, np.ones(1)

    rec = Recorder(LearnSettings(threshold=0.0, max_evaluations=500, max_seconds=60.0))
    theta = rec.minimize(value_and_grad, np.zeros(3))
    assert rec.reason == "no_descent" and rec.reason in CONVERGED_REASONS
    np.testing.assert_allclose(theta, 1.0, atol=1e-7)
    assert len(calls) < 500
    # The last restart began at the best point (evaluated again there) and found nothing lower.
    assert sum(np.array_equal(c, theta) for c in calls) >= 2
