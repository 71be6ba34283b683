"""PlanningProblem.profile_params: the one place a profile becomes eq. 2's parameters for a drive."""

import numpy as np
import pytest

from hfnav.planner.field import solve_field
from hfnav.planner.policy import validity
from hfnav.planner.profile import ProfileError
from hfnav.planner.travel import travel_frame
from hfnav.sim.learning import learn_profile, load_demos
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario
from tests.conftest import SCENARIOS

pytestmark = pytest.mark.slow


def _problem(name):
    return build_problem(load_scenario(SCENARIOS / f"{name}.toml"))


def test_profile_params_follow_the_goal_they_are_asked_for_and_the_frame_they_are_given():
    office = _problem("office")
    demos = load_demos(office)
    profile = learn_profile([(office, demos)], "cells").profile
    occ = office.cspace.occupied
    own = office.profile_params(profile)
    np.testing.assert_array_equal(
        own, profile.params_for(office.cspace, office.goal, direction=travel_frame(occ, office.goal))
    )
    back = office.with_goal(demos[0].recording.xy_m[0])  # the return trip, to where the demonstration began
    there = office.profile_params(profile, back.goal)
    np.testing.assert_array_equal(
        there, profile.params_for(office.cspace, back.goal, direction=travel_frame(occ, back.goal))
    )
    assert np.abs(there - own).max() > 1e-3
    # A frame given is the frame used: the reversed frame gives the reversed drift's parameters.
    flipped = -travel_frame(occ, office.goal)
    given = office.profile_params(profile, direction=flipped)
    np.testing.assert_array_equal(given, profile.params_for(office.cspace, office.goal, direction=flipped))
    assert np.abs(given - own).max() > 1e-3
    assert validity(solve_field(occ, back.goal, there)).valid_fraction == 1.0


def test_profile_params_name_the_source_of_a_profile_from_another_map():
    office, lounge = _problem("office"), _problem("lounge")
    profile = learn_profile([(office, load_demos(office))], "cells").profile
    with pytest.raises(ProfileError, match=r"^my\.npz: this per-cell profile was learned on"):
        lounge.profile_params(profile, source="my.npz")
