import numpy as np
import pytest

from hfnav.planner.grid import OccupancyGrid, save_ros_map
from hfnav.sim.chair import Chair
from hfnav.sim.planning import TaskError, build_problem
from hfnav.sim.scenario import load_scenario
from hfnav.sim.world import RAY_BATCH, World, merge_rectangles
from tests.conftest import SCENARIOS


def test_merge_rectangles_covers_exactly(rng):
    for _ in range(20):
        mask = rng.random((int(rng.integers(1, 30)), int(rng.integers(1, 30)))) < 0.4
        cover = np.zeros(mask.shape, int)
        for r0, c0, r1, c1 in merge_rectangles(mask):
            cover[r0:r1, c0:c1] += 1
        np.testing.assert_array_equal(cover, mask.astype(int))


def _map_scenario(tmp_path, grid):
    save_ros_map(grid, tmp_path / "m.yaml")
    (tmp_path / "s.toml").write_text(
        f'name = "m"\n[scene]\nmap = "m.yaml"\nwall_height_m = 0.8\n[grid]\nresolution_m = {grid.resolution_m}\n'
    )
    return load_scenario(tmp_path / "s.toml")


def test_extruded_ros_map_ray_casts_back_to_the_same_grid(tmp_path, rng):
    # More cells than one ray batch, so chunking is exercised.
    occ = rng.random((150, 140)) < 0.08
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    assert occ.size > RAY_BATCH
    grid = OccupancyGrid(occ, 0.05, (-2.0, 1.0))
    sc = _map_scenario(tmp_path, grid)
    with World(sc) as world:
        measured = world.ray_cast_occupancy()
        # The chair is masked out of the rays: spawning it changes nothing.
        free = np.argwhere(~occ)[len(np.argwhere(~occ)) // 2]
        Chair(world.client, sc.chair, grid.ij_to_xy_m(free), 0.0)
        with_chair = world.ray_cast_occupancy()
    assert measured.shape == grid.shape and measured.origin_xy_m == grid.origin_xy_m
    iou = (measured.occupied & occ).sum() / (measured.occupied | occ).sum()
    assert iou >= 0.99
    np.testing.assert_array_equal(with_chair.occupied, measured.occupied)


def test_scene_occupancy_sees_walls_boxes_and_models():
    sc = load_scenario(SCENARIOS / "lounge.toml")
    with World(sc) as world:
        grid = world.ray_cast_occupancy()
    table = grid.xy_m_to_ij(np.array([3.6, 3.4]))  # pybullet_data table top
    crate = grid.xy_m_to_ij(np.array([1.0, 6.2]))
    wall = grid.xy_m_to_ij(np.array([4.5, 0.0]))
    open_floor = grid.xy_m_to_ij(np.array([5.5, 2.5]))
    assert grid.occupied[tuple(table)] and grid.occupied[tuple(crate)] and grid.occupied[tuple(wall)]
    assert not grid.occupied[tuple(open_floor)]


def test_bad_tasks_are_reported(tmp_path):
    base = (SCENARIOS / "gallery.toml").read_text()
    cases = {
        "start_xy_m = [0.75, 5.0]": ("start_xy_m = [5.0, 3.2]", "inside an obstacle"),
        "goal_xy_m = [9.0, 0.75]": ("goal_xy_m = [30.0, 0.75]", "off the map"),
    }
    for old, (new, message) in cases.items():
        p = tmp_path / "g.toml"
        p.write_text(base.replace(old, new).replace('file = "demos/', f'file = "{SCENARIOS}/demos/'))
        sc = load_scenario(p)
        with World(sc) as world, pytest.raises(TaskError, match=message):
            build_problem(sc, world=world)


def test_unreachable_goal_is_reported(tmp_path):
    text = """
name = "split"
[[scene.walls]]
from_xy_m = [0.0, 0.0]
to_xy_m = [6.0, 0.0]
[[scene.walls]]
from_xy_m = [6.0, 0.0]
to_xy_m = [6.0, 3.0]
[[scene.walls]]
from_xy_m = [6.0, 3.0]
to_xy_m = [0.0, 3.0]
[[scene.walls]]
from_xy_m = [0.0, 3.0]
to_xy_m = [0.0, 0.0]
[[scene.walls]]
from_xy_m = [3.0, 0.0]
to_xy_m = [3.0, 3.0]
[task]
start_xy_m = [1.5, 1.5]
goal_xy_m = [4.5, 1.5]
"""
    (tmp_path / "s.toml").write_text(text)
    sc = load_scenario(tmp_path / "s.toml")
    with pytest.raises(TaskError, match="unreachable"):
        build_problem(sc)
