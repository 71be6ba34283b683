"""Bad input: each case runs the real command and expects one line on stderr, exit 2, no traceback,
and nothing half-written left behind."""

import os
import subprocess
import sys

import numpy as np
import pytest

from hfnav.planner.grid import OccupancyGrid, save_ros_map
from hfnav.planner.profile import GridFingerprint, Profile, save_profile
from tests.conftest import ROOT, SCENARIOS, TINY_GRID_SCENARIO

GRID = TINY_GRID_SCENARIO

DEMO_HEADER = "t_s,x_m,y_m,yaw_rad\n"


def hfnav(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "hfnav.tools.cli", *map(str, args)],
        capture_output=True, text=True, cwd=cwd or ROOT, stdin=subprocess.DEVNULL, timeout=300,
        env=dict(os.environ),
    )  # fmt: skip


def assert_bad_input(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert str(n) in lines[0], lines[0]


@pytest.fixture
def tiny(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(GRID)
    return p


def test_missing_scenario_file(tmp_path):
    out = tmp_path / "out"
    proc = hfnav("run", tmp_path / "nope.toml", "--out", out)
    assert_bad_input(proc, "nope.toml", "not found")
    assert not out.exists() or not any(out.iterdir())


def test_toml_syntax_error_names_the_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\n[task\n')
    assert_bad_input(hfnav("learn", p, "--out", tmp_path / "p.npz"), "bad.toml", "line 2")
    assert not (tmp_path / "p.npz").exists()


def test_unknown_key(tmp_path, tiny):
    tiny.write_text(GRID.replace("[task]", "[task]\nspeed_mps = 1.0"))
    assert_bad_input(hfnav("learn", tiny, "--out", tmp_path / "p.npz"), "tiny.toml", "unknown key 'task.speed_mps'")


def test_wrong_type_and_out_of_range(tmp_path, tiny):
    tiny.write_text(GRID.replace("resolution_m = 1.0", "resolution_m = -0.5"))
    assert_bad_input(hfnav("learn", tiny, "--out", tmp_path / "p.npz"), "tiny.toml", "grid.resolution_m", "> 0")
    tiny.write_text(GRID.replace("resolution_m = 1.0", 'resolution_m = "coarse"'))
    assert_bad_input(hfnav("learn", tiny, "--out", tmp_path / "p.npz"), "tiny.toml", "must be a number")


@pytest.mark.parametrize(
    ("setting", "needle"),
    [("rollout_samples = 1", "rollout_samples must be in [2, 100]"), ("rollout_samples = 2.5", "rollout_samples"),
     ("comfort_first = 1", "comfort_first")],
)  # fmt: skip
def test_bad_footprint_check_settings_write_nothing(tmp_path, tiny, setting, needle):
    tiny.write_text(GRID + f"\n[controller]\n{setting}\n")
    out = tmp_path / "out"
    assert_bad_input(hfnav("run", tiny, "--out", out), "tiny.toml", needle)
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize(
    ("start", "needle"),
    [("[4.5, 2.5]", "inside an obstacle"), ("[40.0, 1.0]", "off the map")],
)
def test_start_inside_obstacle_or_off_the_map(tmp_path, tiny, start, needle):
    tiny.write_text(GRID.replace("start_xy_m = [2.5, 2.5]", f"start_xy_m = {start}"))
    out = tmp_path / "out"
    assert_bad_input(hfnav("run", tiny, "--out", out), "tiny.toml", needle)
    assert not out.exists()  # the folder the failed run created is removed again


def test_goal_off_the_map_and_inside_an_obstacle(tmp_path, tiny):
    text = GRID.replace("#...##.G.#", "#...##...#").replace("[task]", "[task]\ngoal_xy_m = [4.5, 2.5]")
    tiny.write_text(text)
    assert_bad_input(hfnav("run", tiny, "--out", tmp_path / "o"), "tiny.toml", "goal 1", "inside an obstacle")
    tiny.write_text(text.replace("goal_xy_m = [4.5, 2.5]", "goal_xy_m = [-3.0, 1.0]"))
    assert_bad_input(hfnav("run", tiny, "--out", tmp_path / "o"), "tiny.toml", "off the map")


def test_unreachable_goal(tmp_path, tiny):
    blocked = GRID.replace("#........#", "#....#...#").replace("#...##.G.#", "#...###G.#")
    tiny.write_text(blocked)
    assert_bad_input(hfnav("run", tiny, "--out", tmp_path / "o"), "tiny.toml", "unreachable")


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("t_s,x_m,y_m\n0,1,1\n1,2,1\n", "missing column(s) yaw_rad"),
        (DEMO_HEADER + "0,2.5,2.5,0\n1,nan,2.5,0\n", "NaN or infinite"),
        (DEMO_HEADER + "0,2.5,2.5,0\n1,inf,2.5,0\n", "NaN or infinite"),
        (DEMO_HEADER + "0,2.5,2.5,0\n0,3.5,2.5,0\n", "time does not increase"),
        (DEMO_HEADER + "0,2.5,2.5,0\n1,7.5,2.5,0\n", "passes through an obstacle"),
    ],
)
def test_bad_demonstration_csv(tmp_path, tiny, body, needle):
    (tmp_path / "demo.csv").write_text("# hfnav demonstration\n" + body)
    tiny.write_text(GRID + '\n[[demos]]\nfile = "demo.csv"\n')
    out = tmp_path / "p.npz"
    proc = hfnav("learn", tiny, "--out", out)
    assert_bad_input(proc, "demo.csv", needle)
    assert not out.exists()


def test_profile_for_another_grid_shape(tmp_path, tiny):
    prof = tmp_path / "other.npz"
    save_profile(prof, Profile("cells-axis", GridFingerprint((7, 9), 1.0, (0.0, 0.0)), {"params": np.zeros((3, 7, 9))}))
    assert_bad_input(hfnav("run", tiny, "--out", tmp_path / "o", "--profile", prof), "other.npz", "7x9 grid", "6x10")


def test_ros_yaml_pointing_to_missing_image(tmp_path):
    (tmp_path / "m.yaml").write_text("image: gone.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n")
    assert_bad_input(hfnav("field", tmp_path / "m.yaml", "--goal-xy-m", "1", "1", "--json"), "m.yaml", "gone.pgm")


def test_output_path_that_cannot_be_written(tmp_path, tiny):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_bad_input(hfnav("run", tiny, "--out", blocker / "sub"), "cannot create the output directory")
    assert_bad_input(hfnav("learn", tiny, "--out", blocker / "p.npz"), "cannot create the directory")
    save_ros_map(OccupancyGrid(np.zeros((8, 8), bool), 0.1), tmp_path / "m.yaml")
    assert_bad_input(
        hfnav("field", tmp_path / "m.yaml", "--goal-xy-m", "0.4", "0.4", "--out", blocker / "f.npz"), "f.npz"
    )


def test_run_refuses_options_it_would_ignore(tmp_path, tiny):
    out, profile = tmp_path / "o", tmp_path / "p.npz"
    for extra, needle in (
        (["--profile", profile, "--no-learn"], "give one of them"),
        (["--profile", profile, "--max-evaluations", "3"], "--max-evaluations sets how to learn, and --profile"),
        (["--no-learn", "--model", "features"], "--model sets how to learn, and --no-learn"),
        (["--no-learn", "--handed", "yes"], "--handed sets how to learn"),
        (["--profile", profile, "--accept-incomplete"], "--accept-incomplete sets how to learn"),
    ):
        assert_bad_input(hfnav("run", tiny, "--out", out, *extra), needle)
        assert not out.exists()
    held_out_only = SCENARIOS / "office_return.toml"
    proc = hfnav("run", held_out_only, "--out", out, "--max-evaluations", "3")
    assert_bad_input(
        proc, "--max-evaluations sets how to learn", "office_return.toml has no demonstration to learn from"
    )
    assert not out.exists()


def test_learning_from_held_out_demonstrations_only_is_refused_saying_so(tmp_path):
    proc = hfnav("learn", SCENARIOS / "office_return.toml", "--out", tmp_path / "p.npz")
    assert_bad_input(proc, "office_return.toml", 'are all role = "heldout"')
    assert not (tmp_path / "p.npz").exists()


def test_teleop_refuses_a_terminal_it_does_not_have(tmp_path):
    assert_bad_input(hfnav("teleop", SCENARIOS / "gallery.toml", "--out", tmp_path / "d.csv"), "terminal")
    assert not (tmp_path / "d.csv").exists()


@pytest.mark.slow
def test_exit_codes_success_and_failed_task(tmp_path):
    ok = hfnav("run", SCENARIOS / "paper_five_goals.toml", "--out", tmp_path / "o", "--no-learn")
    assert ok.returncode == 0, ok.stderr
    # A timeout too short to arrive: the run completes but fails its task.
    text = (SCENARIOS / "paper_five_goals.toml").read_text().replace("timeout_s = 120.0", "timeout_s = 2.0")
    (tmp_path / "short.toml").write_text(text)
    proc = hfnav("run", tmp_path / "short.toml", "--out", tmp_path / "o2", "--no-learn")
    assert proc.returncode == 1, proc.stderr
    assert (tmp_path / "o2" / "paper_five_goals.json").exists()


def test_a_failed_run_leaves_no_empty_output_folders(tmp_path):
    import subprocess
    import sys

    from tests.conftest import ROOT, SCENARIOS

    out = tmp_path / "deep" / "a" / "b"
    proc = subprocess.run(
        [sys.executable, "-m", "hfnav.tools.cli", "run", str(SCENARIOS / "apartment_free.toml"), "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.returncode == 2 and "no goal" in proc.stderr
    assert list(tmp_path.iterdir()) == []
