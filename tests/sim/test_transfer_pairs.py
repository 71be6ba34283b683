import pytest

from hfnav.sim.transfer import evaluate_pair, load_pairs

pytestmark = pytest.mark.slow  # simulation-heavy: `make test-fast` leaves these out

PAIRS = {p.name: p for p in load_pairs()}


def test_the_shipped_pairs_cover_three_preferences():
    assert set(PAIRS) == {"keep_right", "wide_berth", "wall_following"}
    for p in PAIRS.values():
        assert p.train.exists() and p.test.exists() and p.train != p.test


@pytest.mark.parametrize("name", ["keep_right", "wide_berth", "wall_following"])
def test_transferred_preference_halves_the_distance_to_the_heldout_demo(name):
    rows = {r["method"]: r for r in evaluate_pair(PAIRS[name], methods=("generic", "transfer"))}
    t, g = rows["transfer"], rows["generic"]
    assert t["reached_goal"] and t["collisions"] == 0
    assert t["valid_fraction"] == 1.0
    assert t["hausdorff_to_heldout_m"] <= 0.5 * g["hausdorff_to_heldout_m"]
