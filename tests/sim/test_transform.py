"""Rotated scenarios: exact quarter turns, conservative maps at other angles, demonstrations turned with them."""

import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hfnav.sim.demo_csv import read_demo_csv
from hfnav.sim.learning import load_demos
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario
from hfnav.sim.transform import Rotation, dump_toml, rotate_map, rotate_scenario
from tests.conftest import ROOT, SCENARIOS


def _turning(xy: np.ndarray) -> float:
    """Sum of the cross products of consecutive steps: how much the path turns left (> 0) or right."""
    step = np.diff(xy, axis=0)
    return float(np.sum(step[:-1, 0] * step[1:, 1] - step[:-1, 1] * step[1:, 0]))


def test_a_quarter_turn_of_a_map_is_a_permutation_of_its_cells(rng):
    classes = rng.integers(0, 3, size=(13, 21)).astype(np.int8)
    res, origin = 0.05, (0.4, -1.2)
    ii, jj = np.indices(classes.shape)
    for k in (1, 2, 3):
        rot = Rotation(k * math.pi / 2, (0.1, 0.2))
        turned, new_origin = rotate_map(classes, origin, res, rot)
        assert sorted(turned.shape) == sorted(classes.shape)
        centres = rot.xy(np.stack([origin[0] + (jj + 0.5) * res, origin[1] + (ii + 0.5) * res], axis=-1))
        c = np.floor((centres[..., 0] - new_origin[0]) / res + 1e-6).astype(int)
        r = np.floor((centres[..., 1] - new_origin[1]) / res + 1e-6).astype(int)
        np.testing.assert_array_equal(turned[r, c], classes)  # each cell lands on one, unchanged


@pytest.mark.parametrize("degrees", [17.0, 30.0, 45.0, 200.0])
def test_a_map_turned_by_any_angle_loses_no_obstacle(rng, degrees):
    classes = np.where(rng.random((40, 50)) < 0.05, 2, 0).astype(np.int8)
    res, origin = 0.1, (-2.0, 1.0)
    rot = Rotation(math.radians(degrees), (0.3, 0.7))
    turned, new_origin = rotate_map(classes, origin, res, rot)
    # Every point of every occupied cell (sampled densely) lands in an occupied cell of the result.
    ii, jj = np.nonzero(classes == 2)
    for fy in (0.02, 0.5, 0.98):
        for fx in (0.02, 0.5, 0.98):
            pts = np.column_stack([origin[0] + (jj + fx) * res, origin[1] + (ii + fy) * res])
            q = rot.xy(pts)
            c = np.floor((q[:, 0] - new_origin[0]) / res).astype(int)
            r = np.floor((q[:, 1] - new_origin[1]) / res).astype(int)
            assert (turned[r, c] == 2).all()


def test_rotation_keeps_handedness():
    rec = read_demo_csv(SCENARIOS / "demos" / "office_b_keep_right.csv")
    for degrees in (30.0, 90.0, 180.0, -75.0):
        turned = Rotation(math.radians(degrees), (3.0, -1.0)).xy(rec.xy_m)
        assert _turning(turned) == pytest.approx(_turning(rec.xy_m), rel=1e-9)
    assert _turning(rec.xy_m * [1, -1]) == pytest.approx(-_turning(rec.xy_m))  # a mirror would flip it


def _transform(scenario: str, degrees: float, out) -> subprocess.CompletedProcess:
    """``hfnav transform`` of a shipped scenario, run as a user would, with no standard input."""
    return subprocess.run(
        [sys.executable, "-m", "hfnav.tools.cli", "transform", str(SCENARIOS / scenario),
         "--rotate-deg", str(degrees), "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip


def test_the_command_rotates_a_scene_its_task_and_its_demonstration(tmp_path):
    out = tmp_path / "office_b_rot30.toml"
    proc = _transform("office_b.toml", 30, out)
    assert proc.returncode == 0, proc.stderr
    original, turned = load_scenario(SCENARIOS / "office_b.toml"), load_scenario(out)
    rot = Rotation(math.radians(30.0))
    assert turned.name == "office_b_rot30" and len(turned.scene.walls) == len(original.scene.walls)
    np.testing.assert_allclose(turned.scene.walls[0].from_xy_m, rot.xy(original.scene.walls[0].from_xy_m), atol=1e-8)
    np.testing.assert_allclose(turned.task.goal_xy_m[0], rot.xy(original.task.goal_xy_m[0]), atol=1e-8)
    assert turned.task.start_yaw_rad == pytest.approx(original.task.start_yaw_rad + math.radians(30.0))
    a, b = read_demo_csv(original.demos[0].file), read_demo_csv(turned.demos[0].file)
    np.testing.assert_allclose(b.xy_m, rot.xy(a.xy_m), atol=2e-6)
    np.testing.assert_allclose(np.cos(b.yaw_rad - a.yaw_rad), math.cos(math.radians(30.0)), atol=1e-5)
    np.testing.assert_array_equal(b.columns["v_mps"], a.columns["v_mps"])
    # The rotated building is a valid problem, its demonstration still clear of every obstacle.
    problem = build_problem(turned)
    assert load_demos(problem, "heldout")[0].recording.xy_m.shape == a.xy_m.shape
    # All or nothing: a second run into the same files is refused without --force, nothing changed.
    before = out.read_text()
    again = _transform("office_b.toml", 45, out)
    assert again.returncode == 2 and "--force" in again.stderr and out.read_text() == before


def test_a_rotation_keeps_what_the_user_said_of_the_preference():
    raw = tomllib.loads((SCENARIOS / "office_b.toml").read_text())
    raw.setdefault("learn", {})["handed"] = False
    new, _ = rotate_scenario(raw, Rotation(math.radians(30.0)), name="x", source=SCENARIOS / "office_b.toml")
    assert new["learn"]["handed"] is False and tomllib.loads(dump_toml(new))["learn"]["handed"] is False


def test_a_scene_on_a_real_map_rotates_with_its_map(tmp_path):
    out = tmp_path / "sandbox_rot120.toml"
    proc = _transform("sandbox.toml", 120, out)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "sandbox_rot120_map.yaml").exists() and (tmp_path / "sandbox_rot120_map.pgm").exists()
    turned = build_problem(load_scenario(out))
    demo = load_demos(turned, "train")[0]
    assert turned.distance_to_goal_m(demo.xy_m[-1]) < 0.35
    original = build_problem(load_scenario(SCENARIOS / "sandbox.toml"))
    # Conservative resampling only adds obstacle cells: the free area shrinks a little, never grows.
    free_before, free_after = (~original.grid.occupied).sum(), (~turned.grid.occupied).sum()
    assert 0.85 * free_before < free_after <= free_before


TOML_KEYS = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)
TOML_SCALARS = st.one_of(
    st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=False), st.booleans(), st.text(max_size=20)
)


@given(
    doc=st.dictionaries(
        TOML_KEYS,
        st.one_of(
            TOML_SCALARS,
            st.lists(TOML_SCALARS, max_size=4),
            st.dictionaries(TOML_KEYS, TOML_SCALARS, max_size=3),
            st.lists(st.dictionaries(TOML_KEYS, TOML_SCALARS, min_size=1, max_size=3), min_size=1, max_size=3),
        ),
        max_size=5,
    )
)
@settings(max_examples=200)
def test_dump_toml_round_trips_any_text_and_numbers(doc):
    assert tomllib.loads(dump_toml(doc)) == doc
