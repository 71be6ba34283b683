from dataclasses import replace

import numpy as np
import pytest

from hfnav.planner.field import solve_field
from hfnav.sim.episode import plan_path_xy_m, random_starts, run_episode
from hfnav.sim.learning import learn_profile, load_demos
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario
from tests.conftest import SCENARIOS

pytestmark = pytest.mark.slow  # simulation-heavy: `make test-fast` leaves these out

INDOOR = ("apartment", "office", "lounge", "gallery", "sandbox")


def _problem(name):
    return build_problem(load_scenario(SCENARIOS / f"{name}.toml"))


@pytest.mark.parametrize("name", INDOOR)
def test_twenty_random_starts_reach_the_goal_without_collision(name):
    problem = _problem(name)
    field = solve_field(problem.cspace.occupied, problem.goal)
    rng = np.random.default_rng(7)
    failures = []
    for xy, yaw in random_starts(problem, 20, rng):
        ep = run_episode(problem, field, label="generic", start_xy_m=xy, start_yaw_rad=yaw)
        if not (ep.reached_goal and ep.collisions == 0):
            failures.append((xy.round(2).tolist(), round(yaw, 2), ep.end_reason))
        else:
            assert np.hypot(*(ep.xy_m[-1] - problem.goal_xy_m[0])) <= problem.scenario.task.goal_radius_m + 0.02
    assert not failures


@pytest.mark.parametrize("name", INDOOR)
def test_learned_field_reproduces_the_driven_demonstration(name):
    problem = _problem(name)
    demos = load_demos(problem)
    profile = learn_profile([(problem, demos)], "cells").profile  # the product's default
    field = solve_field(problem.cspace.occupied, problem.goal, profile.params_for(problem.cspace, problem.goal))
    rec = demos[0].recording
    demo_xy = rec.xy_m
    ep = run_episode(
        problem, field, label="learned", start_xy_m=demo_xy[0], start_yaw_rad=float(rec.yaw_rad[0]), demo_xy_m=demo_xy
    )
    generic = run_episode(
        problem, solve_field(problem.cspace.occupied, problem.goal), label="generic",
        start_xy_m=demo_xy[0], start_yaw_rad=float(rec.yaw_rad[0]), demo_xy_m=demo_xy,
    )  # fmt: skip
    assert ep.reached_goal and ep.collisions == 0
    assert ep.hausdorff_to_demo_m <= 0.25
    assert generic.hausdorff_to_demo_m > ep.hausdorff_to_demo_m


def test_episode_ends_on_collision_and_counts_it():
    problem = _problem("gallery")
    field = solve_field(problem.cspace.occupied, problem.goal)
    start = np.array([2.0, 3.0])

    def into_the_pillar(xy):  # a planner that leads straight through the pillar at (5.0, 3.2)
        return np.array([xy, [5.0, 3.2], [8.0, 3.2]])

    unchecked = replace(problem.scenario, controller=replace(problem.scenario.controller, footprint_check=False))
    ep = run_episode(
        replace(problem, scenario=unchecked),
        field,
        label="g",
        start_xy_m=start,
        start_yaw_rad=0.0,
        planner=into_the_pillar,
    )
    assert ep.end_reason == "collision" and ep.collisions == 1
    t_s, body = ep.collision_events[0]
    assert 2.0 < t_s < 10.0 and np.hypot(*(ep.xy_m[-1] - [5.0, 3.2])) < 1.0
    # With the footprint check the same planner stops the chair short of the pillar instead.
    safe = run_episode(problem, field, label="g", start_xy_m=start, start_yaw_rad=0.0, planner=into_the_pillar)
    assert safe.collisions == 0 and not safe.reached_goal


def test_random_starts_come_from_the_seed_and_leave_room_to_turn():
    problem = _problem("office")
    a = random_starts(problem, 5, np.random.default_rng(3))
    b = random_starts(problem, 5, np.random.default_rng(3))
    c = random_starts(problem, 5, np.random.default_rng(4))
    assert all(np.array_equal(x, y) and t == u for (x, t), (y, u) in zip(a, b, strict=True))
    assert any(not np.array_equal(x, y) for (x, _), (y, _) in zip(a, c, strict=True))
    chair = problem.scenario.chair
    room = 0.5 * np.hypot(chair.length_m, chair.width_m) + chair.inflation_margin_m
    clearance = problem.grid.obstacle_distance_m(border_is_obstacle=False)
    for xy, yaw in a:
        ij = tuple(problem.grid.xy_m_to_ij(xy))
        assert problem.reachable[ij] and clearance[ij] >= room and -np.pi <= yaw <= np.pi
        assert problem.distance_to_goal_m(xy) >= 1.0


def test_a_path_that_ends_short_of_the_goal_is_not_counted_as_reaching_it():
    """A field with a local minimum gives a path that ends in a free cell: the chair stops at its
    end, which is not the goal (it was counted as the goal before)."""
    problem = _problem("gallery")
    field = solve_field(problem.cspace.occupied, problem.goal)
    start = np.array([2.0, 3.0])

    def to_a_dead_end(xy):  # a path that stops a metre and a half on, in free space
        return np.array([xy, [3.5, 3.0]])

    ep = run_episode(problem, field, label="g", start_xy_m=start, start_yaw_rad=0.0, planner=to_a_dead_end)
    assert ep.end_reason == "path_end" and not ep.reached_goal and ep.collisions == 0
    assert np.hypot(*(ep.xy_m[-1] - [3.5, 3.0])) <= problem.scenario.task.goal_radius_m + 0.05
    # The same chair on the field's own path does reach the goal.
    ok = run_episode(problem, field, label="g", start_xy_m=start, start_yaw_rad=0.0)
    assert ok.end_reason == "goal" and ok.reached_goal


def _with_final_approach(problem, final_approach_m):
    sc = problem.scenario
    return replace(problem, scenario=replace(sc, controller=replace(sc.controller, final_approach_m=final_approach_m)))


def test_the_plan_runs_straight_in_over_the_scenarios_final_approach():
    problem = _problem("office")
    field = solve_field(problem.cspace.occupied, problem.goal)
    goal_xy = problem.goal_xy_m[0]
    reach = problem.scenario.controller.final_approach_m
    assert reach == 0.75  # the shipped default, as the README's scenario reference gives it
    centre = problem.cspace.ij_to_xy_m(problem.cspace.xy_m_to_ij(goal_xy)[None])[0]  # the goal cell's
    streamline_only = _with_final_approach(problem, 0.0)
    rng = np.random.default_rng(11)
    for xy, _ in random_starts(problem, 6, rng):
        stream = plan_path_xy_m(streamline_only, field, xy)
        plan = plan_path_xy_m(problem, field, xy)
        # The same streamline until its first point within reach of the goal's cell, then one segment.
        inside = np.flatnonzero(np.hypot(*(stream - centre).T) <= reach + 1e-9)
        k = int(inside[0])
        assert len(plan) == k + 2
        np.testing.assert_allclose(plan[: k + 1], stream[: k + 1], atol=1e-9)
        np.testing.assert_allclose(plan[-1], centre, atol=1e-9)
        assert np.hypot(*(plan[-1] - plan[-2])) <= reach + 1e-9
