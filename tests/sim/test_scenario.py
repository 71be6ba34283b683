import pytest

from hfnav.sim.scenario import ScenarioError, load_scenario
from tests.conftest import SCENARIOS

MINIMAL = """
name = "t"
[[scene.walls]]
from_xy_m = [0.0, 0.0]
to_xy_m = [4.0, 0.0]
[task]
start_xy_m = [1.0, 1.0]
goal_xy_m = [3.0, 1.0]
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_every_shipped_scenario_loads():
    files = sorted(SCENARIOS.glob("*.toml"))
    assert len(files) >= 8
    for f in files:
        sc = load_scenario(f)
        assert sc.name and sc.path == f
        for d in sc.demos:
            assert d.file is None or d.file.exists()


def test_learning_region_is_a_scenario_setting(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL + "\n[learn.optimizer]\nregion = 'demos'\nregion_margin_cell = 5\n"))
    assert sc.learn.settings.region == "demos" and sc.learn.settings.region_margin_cell == 5


def test_minimal_scenario_and_goal_lists(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL))
    assert sc.task.goal_xy_m == ((3.0, 1.0),)
    sc = load_scenario(
        write(tmp_path, MINIMAL.replace("goal_xy_m = [3.0, 1.0]", "goal_xy_m = [[3.0, 1.0], [2.0, 1.5]]"))
    )
    assert sc.task.goal_xy_m == ((3.0, 1.0), (2.0, 1.5))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: "bogus = 1\n" + t, "unknown key 'bogus'"),
        (lambda t: t.replace("[task]", "[task]\nspeed = 3"), "unknown key 'task.speed'"),
        (lambda t: t + "\n[grid]\nresolution_m = -0.1\n", "'grid.resolution_m' must be > 0"),
        (lambda t: t + '\n[grid]\nresolution_m = "fine"\n', "'grid.resolution_m' must be a number"),
        (
            lambda t: t.replace("start_xy_m = [1.0, 1.0]", "start_xy_m = [1.0]"),
            "'task.start_xy_m' must be a list of 2 numbers",
        ),
        (lambda t: t.replace("start_xy_m = [1.0, 1.0]", "start_xy_m = [nan, 1.0]"), "finite"),
        (lambda t: t + "\n[chair]\nmax_speed_mps = 3.0\n", "indoor limits"),
        (lambda t: t + "\n[chair]\nwheel_radius_m = true\n", "must be a number"),
        (lambda t: t + "\n[controller]\nrollout_samples = 1\n", "rollout_samples must be in [2, 100]"),
        (lambda t: t + "\n[controller]\nrollout_samples = 2.5\n", "rollout_samples"),
        (lambda t: t + "\n[controller]\ncomfort_first = 1\n", "comfort_first"),
        (lambda t: t + "\n[controller]\nfinal_approach_m = -0.5\n", "final_approach_m must be in [0, 20] m"),
        (lambda t: t + "\n[controller]\nfinal_approach_m = inf\n", "'controller.final_approach_m' must be finite"),
        (lambda t: t.replace('name = "t"', ""), "missing 'name'"),
        (lambda t: t + "\n[[demos]]\nfile = 'a.csv'\ncells_rc = [[1, 2], [2, 3]]\n", "exactly one of file or cells_rc"),
        (lambda t: t + "\n[learn.supervision]\nmode = 'blob'\n", "mode must be"),
        (lambda t: t + "\n[learn.optimizer]\nregion = 'room'\n", "region must be"),
        (lambda t: t + "\n[learn.optimizer]\nregion_margin_cell = 0\n", "region_margin_cell must be in 1..10000"),
    ],
)
def test_invalid_scenarios_name_file_and_key(tmp_path, edit, message):
    path = write(tmp_path, edit(MINIMAL))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(path) in str(err.value)
    assert message in str(err.value)


def test_toml_syntax_error_gives_the_line(tmp_path):
    path = write(tmp_path, MINIMAL + "\n[task\n")
    with pytest.raises(ScenarioError, match=r"TOML syntax error.*line 1[0-9]"):
        load_scenario(path)


def test_missing_file_and_missing_map(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "nope.toml")
    text = MINIMAL.replace("[[scene.walls]]", '[scene]\nmap = "missing.yaml"\n[[scene.walls]]')
    with pytest.raises(ScenarioError, match="missing.yaml"):
        load_scenario(write(tmp_path, text))


def test_a_scenario_can_take_its_scene_from_another(tmp_path):
    sc = load_scenario(SCENARIOS / "office_return.toml")
    office = load_scenario(SCENARIOS / "office.toml")
    assert sc.scene == office.scene and sc.grid == office.grid
    assert sc.task.start_xy_m == (13.6, 6.6) and sc.task.goal_xy_m == ((1.0, 4.0),)
    # No other scene keys beside it, and no loops.
    path = write(tmp_path, '[scene]\nfrom = "b.toml"\nwall_height_m = 2.0\n', "a.toml")
    with pytest.raises(ScenarioError, match="give no other"):
        load_scenario(write(tmp_path, 'name = "a"\n' + path.read_text(), "a.toml"))
    write(tmp_path, 'name = "b"\n[scene]\nfrom = "a.toml"\n', "b.toml")
    write(tmp_path, 'name = "a"\n[scene]\nfrom = "b.toml"\n', "a.toml")
    with pytest.raises(ScenarioError, match="loop"):
        load_scenario(tmp_path / "a.toml")
