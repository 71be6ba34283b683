"""The transfer evaluation's cases: every preference in every variant, validation apart from test."""

import pytest

from hfnav.sim.scenario import load_scenario
from hfnav.sim.transfer import evaluate_pair, load_pairs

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


@pytest.mark.slow
@pytest.mark.parametrize("name", PREFERENCES)
def test_the_new_model_keeps_the_preference_in_a_rotated_building(name):
    """Transfer at 30 degrees: no collision, a complete field, and at least as close as generic."""
    pair = PAIRS[name]
    pair = type(pair)(pair.name, pair.train, tuple(c for c in pair.cases if c.variant == "rot30"), pair.train_role)
    rows = {r["method"]: r for r in evaluate_pair(pair, methods=("generic", "transfer"), splits=("test",))}
    t, g = rows["transfer"], rows["generic"]
    assert t["reached_goal"] and t["collisions"] == 0
    assert t["valid_fraction"] == 1.0
    assert t["hausdorff_to_heldout_m"] <= g["hausdorff_to_heldout_m"]
