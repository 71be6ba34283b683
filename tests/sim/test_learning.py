"""A demonstration's hand, measured on the scenario's obstacles (sim/learning.py demo_hand)."""

import math
from pathlib import Path

import numpy as np
import pytest

from hfnav.sim.learning import demo_hand, disagreeing_hands, load_demos
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario
from hfnav.sim.transform import Rotation, write_rotated

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def _hand(path: Path, role: str) -> float:
    problem = build_problem(load_scenario(path))
    return demo_hand(problem, load_demos(problem, role)[0].xy_m)


def test_keep_right_keeps_its_hand_both_ways_and_the_wall_followed_back_is_on_the_left():
    # Keep right: the corridor's right wall nearest, out and back.
    assert _hand(SCENARIOS / "office.toml", "train") >= 0.8
    assert _hand(SCENARIOS / "office_return.toml", "heldout") >= 0.8
    # The gallery's wall followed on the right, and the same walls driven back, on the left.
    assert _hand(SCENARIOS / "gallery.toml", "train") >= 0.95
    assert _hand(SCENARIOS / "gallery_return.toml", "heldout") <= 0.05


def test_a_drive_too_short_near_any_obstacle_has_no_hand():
    problem = build_problem(load_scenario(SCENARIOS / "office.toml"))
    drive = load_demos(problem, "train")[0].xy_m
    assert np.isnan(demo_hand(problem, drive[:2]))  # a centimetre or so by the wall
    assert demo_hand(problem, drive) >= 0.8


def test_a_rotated_scenario_keeps_its_drive_s_hand(tmp_path):
    """Rotation keeps handedness (the issue's condition on the transform): the hand of a drive
    rotated with its scene, on the rotated scene's own ray-cast grid, is the same to a few percent."""
    scenario = load_scenario(SCENARIOS / "office_return.toml")
    before = _hand(scenario.path, "heldout")
    out = tmp_path / "turned.toml"
    write_rotated(scenario, Rotation(math.radians(30.0)), out, out.stem, lambda p: p)
    assert _hand(out, "heldout") == pytest.approx(before, abs=0.05)


def test_opposite_hands_are_found_and_a_drive_near_nothing_is_not_counted():
    assert disagreeing_hands([("a", 0.9), ("b", 0.1)]) == (("a", 0.9), ("b", 0.1))
    assert disagreeing_hands([("a", 0.9), ("b", 0.3)]) is None
    assert disagreeing_hands([("a", 0.3), ("b", 0.1), ("c", 0.75)]) == (("c", 0.75), ("b", 0.1))
    assert disagreeing_hands([("a", 1.0), ("b", np.nan)]) is None
    # One file learned twice: the shares come with their drives, not looked up by label.
    assert disagreeing_hands([("same.csv", 0.95), ("same.csv", 0.05)]) == (("same.csv", 0.95), ("same.csv", 0.05))
