"""The learned-profile safety drives (sim/profile_safety.py)."""

from pathlib import Path

import numpy as np

from hfnav.planner.profile import GridFingerprint, Profile
from hfnav.planner.travel import TravelModel, TravelSpec
from hfnav.sim.planning import build_problem
from hfnav.sim.profile_safety import profile_safety
from hfnav.sim.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_leaving_the_generic_field_out_drives_the_same_pairs_alike():
    """The gates drive profiles alone; the pairs drawn, and each profile's arrivals, collisions
    and closest approach, are those of the full run's."""
    problem = build_problem(load_scenario(SCENARIOS / "sandbox.toml"))
    spec, rng = TravelSpec(), np.random.default_rng(7)
    model = TravelModel(*(0.3 * rng.normal(size=n) for n in (spec.n_even, spec.n_odd, spec.n_even)), spec)
    profile = Profile("features", GridFingerprint.of(problem.cspace), model.to_arrays())
    profiles = {"random": (profile, None, 0.1)}
    scenes = {"sandbox": problem}
    full = profile_safety(scenes, profiles, pairs=2, rng=np.random.default_rng(3))
    alone = profile_safety(scenes, profiles, pairs=2, rng=np.random.default_rng(3), generic=False)
    assert [r["profile"] for r in full] == ["generic", "random"] and [r["profile"] for r in alone] == ["random"]
    keys = ("episodes", "reached", "collisions", "min_clearance_m")
    assert {k: alone[0][k] for k in keys} == {k: full[1][k] for k in keys}
    assert alone[0]["episodes"] == 2 and alone[0]["clearance_violations"] == 0
