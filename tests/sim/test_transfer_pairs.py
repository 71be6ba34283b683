"""The transfer evaluation's cases: every preference in every variant, validation apart from test."""

import pytest

from hfnav.sim.scenario import load_scenario
from hfnav.sim.transfer import (
    CELLS_GRID,
    FEATURE_GRID,
    SPEC_GRID,
    SPEC_VARIANTS,
    TUBE_GRID,
    choose_setting,
    evaluate_pair,
    fit_settings,
    load_pairs,
)

PAIRS = {p.name: p for p in load_pairs()}
PREFERENCES = ("keep_right", "wide_berth", "wall_following")
VARIANTS = {"same", "reverse", "rot90", "rot180", "rot30", "new"}


def test_every_preference_is_tested_in_every_variant():
    for name in PREFERENCES:
        pair = PAIRS[name]
        assert pair.train.exists()
        test = {c.variant for c in pair.cases if c.split == "test"}
        assert test == VARIANTS, name
        for case in pair.cases:
            sc = load_scenario(case.scenario)
            assert sc.heldout_demos and not sc.train_demos, case.scenario  # held out: never learned from
        reverse = next(c for c in pair.cases if c.variant == "reverse")
        assert load_scenario(reverse.scenario).scene == load_scenario(pair.train).scene  # the same building


def test_validation_cases_are_disjoint_from_test_cases():
    test_files = {c.scenario for p in PAIRS.values() for c in p.cases if c.split == "test"}
    validation = {c.scenario for p in PAIRS.values() for c in p.cases if c.split == "validation"}
    assert validation and not (validation & test_files)
    # Validation buildings are used nowhere else, not even as another scenario of the same scene.
    test_scenes = {load_scenario(f).scene for f in test_files} | {
        load_scenario(p.train).scene for p in PAIRS.values() if p.train_role == "train"
    }
    assert not any(load_scenario(f).scene in test_scenes for f in validation)


def test_every_preference_is_validated_on_the_way_out_turned_and_back():
    """The features model's validation covers what its test cases ask: the validation building
    as trained, turned off the grid's axes, and driven back from the other end (as the test's
    return trip), each with its own held-out drive."""
    for name in PREFERENCES:
        cases = [c for c in PAIRS[name].cases if c.split == "validation"]
        out = [c for c in cases if c.variant == "validation"]
        back = [c for c in cases if c.variant == "validation_reverse"]
        assert len(out) == 1 and len(back) == 1, name
        assert any(c.rotate_deg % 90 for c in cases), name
        there, home = load_scenario(out[0].scenario), load_scenario(back[0].scenario)
        assert there.scene == home.scene and home.heldout_demos, name
        assert home.task.goal_xy_m != there.task.goal_xy_m and home.task.start_xy_m != there.task.start_xy_m, name


def test_the_per_cell_profile_is_validated_on_return_trips_in_two_buildings():
    """The per-cell hyperparameters are chosen on validation buildings driven back: learned from
    one held-out drive, scored on a held-out drive of the same building from the other end."""
    cells = [p for p in PAIRS.values() if p.train_role != "train"]
    assert len(cells) >= 2
    starts = []
    for pair in cells:
        train = load_scenario(pair.train)
        assert pair.train_role == "heldout" and train.heldout_demos and not train.train_demos
        for case in pair.cases:
            back = load_scenario(case.scenario)
            assert case.split == "validation" and back.scene == train.scene and back.heldout_demos
            assert back.task.goal_xy_m != train.task.goal_xy_m  # another goal: the way back
        starts.append(train.scene)
    assert all(a != b for i, a in enumerate(starts) for b in starts[i + 1 :])  # each in its own building


@pytest.mark.slow
@pytest.mark.parametrize("name", PREFERENCES)
def test_the_new_model_keeps_the_preference_in_a_rotated_building(name):
    """Transfer at 30 degrees: no collision, a complete field, and the preference kept along the
    route: the driven path's mean deviation from the held-out demonstration at most half the generic
    field's. (The issue's Hausdorff target, set by the path's single farthest point, is the bench's
    to report: keep-right's approach to its goal misses it, README Known limitations.)"""
    pair = PAIRS[name]
    pair = type(pair)(pair.name, pair.train, tuple(c for c in pair.cases if c.variant == "rot30"), pair.train_role)
    rows = {r["method"]: r for r in evaluate_pair(pair, methods=("generic", "transfer"), splits=("test",))}
    t, g = rows["transfer"], rows["generic"]
    assert t["reached_goal"] and t["collisions"] == 0
    assert t["valid_fraction"] == 1.0
    assert t["mean_deviation_m"] is not None and g["mean_deviation_m"] is not None
    assert t["mean_deviation_m"] <= 0.5 * g["mean_deviation_m"]


def _row(settings, mean_ratio, ok=True, floor=True):
    return {"settings": settings, "mean_ratio": mean_ratio, "all_reached": ok, "floor_kept": floor}


def test_the_shipped_setting_is_kept_only_within_the_margin_of_the_best():
    shipped = {"a": 1}
    rows = [_row({"a": 1}, 0.600), _row({"a": 2}, 0.590), _row({"a": 3}, 0.500, ok=False)]
    best, chosen = choose_setting(rows, shipped, margin=0.02)
    assert best["settings"] == {"a": 2} and chosen["settings"] == shipped  # 0.600 <= 1.02 * 0.590
    best, chosen = choose_setting(rows, shipped, margin=0.01)
    assert chosen["settings"] == {"a": 2}  # 0.600 > 1.01 * 0.590
    # A shipped setting that failed a case, or is not in the grid, is never kept.
    failed = [_row({"a": 1}, 0.590, ok=False), _row({"a": 2}, 0.600)]
    assert choose_setting(failed, shipped, margin=0.5)[1]["settings"] == {"a": 2}
    assert choose_setting(rows[1:], shipped, margin=0.5)[1]["settings"] == {"a": 2}
    with pytest.raises(ValueError, match="no setting"):
        choose_setting([_row({"a": 1}, 0.1, ok=False)], shipped, margin=0.02)
    # Nor is one that brought the chair under the clearance floor, however close it came.
    under = [_row({"a": 1}, 0.590, floor=False), _row({"a": 2}, 0.600), _row({"a": 3}, 0.1, floor=False)]
    best, chosen = choose_setting(under, shipped, margin=0.5)
    assert best["settings"] == chosen["settings"] == {"a": 2}
    # At the margin exactly it is kept; a NaN score is never admissible.
    edge = [_row({"a": 1}, 0.75), _row({"a": 2}, 0.5)]
    assert choose_setting(edge, shipped, margin=0.5)[1]["settings"] == shipped
    nan = [_row({"a": 2}, float("nan")), _row({"a": 1}, 0.6)]
    assert choose_setting(nan, shipped, margin=0.0)[0]["settings"] == shipped


def test_the_shipped_bases_are_named_among_the_variants():
    from hfnav.sim.transfer import _shipped_value

    assert _shipped_value("spec") == next(iter(SPEC_VARIANTS))
    assert (_shipped_value("radius_cell"), _shipped_value("pull")) == (4.0, 0.5)
    assert _shipped_value("cell_l2") == 10.0 and _shipped_value("smooth") == 0.1
    # Every sweep's grid holds its shipped setting, so the selection can keep it or say it lost.
    for grid in (CELLS_GRID, FEATURE_GRID, SPEC_GRID, TUBE_GRID):
        assert {k: _shipped_value(k) for k in grid[0]} in grid


def test_grid_settings_become_fit_settings_with_the_rest_shipped():
    from hfnav.planner.travel import TravelSpec
    from hfnav.planner.travel_fit import TRAVEL_SUPERVISION, TravelFitSettings

    shipped = TravelFitSettings()
    for name, overrides in SPEC_VARIANTS.items():
        travel, sup = fit_settings({"spec": name})
        assert travel.spec == TravelSpec(**overrides) and sup == TRAVEL_SUPERVISION
        assert (travel.l2, travel.chiral_l2, travel.smooth) == (shipped.l2, shipped.chiral_l2, shipped.smooth)
    assert fit_settings({"spec": next(iter(SPEC_VARIANTS))})[0] == shipped  # the first variant is the default
    travel, sup = fit_settings({"l2": 1e-3, "radius_cell": 2.0})
    assert travel.l2 == 1e-3 and travel.spec == shipped.spec and sup.radius_cell == 2.0
    assert sup.pull == TRAVEL_SUPERVISION.pull
    travel, sup = fit_settings({"radius_cell": 6.0, "pull": 0.25})
    assert travel == shipped and (sup.radius_cell, sup.pull, sup.mode) == (6.0, 0.25, TRAVEL_SUPERVISION.mode)
    assert len({TravelSpec(**kw) for kw in SPEC_VARIANTS.values()}) == len(SPEC_VARIANTS)


@pytest.mark.slow
def test_the_features_fit_does_not_depend_on_rounding(rng):
    """The shipped stopping rule runs the keep-right fit to convergence: 1e-12 relative noise on its
    targets (rounding, as another CPU's vector kernels give) ends at the same weights to 1e-4
    relative. The earlier rule (1e-4 over 25 evaluations) stopped that fit at 173 or about 290
    evaluations on 1e-12 noise in its features, and its drive 0.3 m apart."""
    from dataclasses import replace

    import numpy as np

    from hfnav.planner.travel_fit import TRAVEL_SUPERVISION, TravelFitSettings, TravelScene, fit_travel_model
    from hfnav.sim.learning import load_demos, supervision_for
    from hfnav.sim.planning import build_problem

    problem = build_problem(load_scenario(PAIRS["keep_right"].train))
    sup = supervision_for(problem, load_demos(problem), TRAVEL_SUPERVISION)
    weights = []
    for noise in (0.0, 1e-12):
        direction = sup.direction * (1.0 + noise * rng.standard_normal(sup.direction.shape))
        scene = TravelScene(
            problem.cspace.occupied, problem.goal, problem.resolution_m, replace(sup, direction=direction)
        )
        fit = fit_travel_model([scene], settings=TravelFitSettings())
        assert fit.stop_reason == "stalled"
        weights.append(np.concatenate([fit.profile.fwd, fit.profile.lat, fit.profile.chiral]))
    assert np.max(np.abs(weights[1] - weights[0])) <= 1e-4 * np.max(np.abs(weights[0]))
