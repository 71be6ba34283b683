import os
from dataclasses import replace
from pathlib import Path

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
        measured = world.measure_occupancy()
        # The chair is masked out of the rays: spawning it changes nothing.
        free = np.argwhere(~occ)[len(np.argwhere(~occ)) // 2]
        Chair(world.client, sc.chair, grid.ij_to_xy_m(free), 0.0)
        with_chair = world.measure_occupancy()
    assert measured.shape == grid.shape and measured.origin_xy_m == grid.origin_xy_m
    iou = (measured.occupied & occ).sum() / (measured.occupied | occ).sum()
    assert iou >= 0.99
    np.testing.assert_array_equal(with_chair.occupied, measured.occupied)


def test_scene_occupancy_sees_walls_boxes_and_models():
    sc = load_scenario(SCENARIOS / "lounge.toml")
    with World(sc) as world:
        grid = world.measure_occupancy()
    table = grid.xy_m_to_ij(np.array([3.6, 3.4]))  # pybullet_data table top
    crate = grid.xy_m_to_ij(np.array([1.0, 6.2]))
    wall = grid.xy_m_to_ij(np.array([4.5, 0.0]))
    open_floor = grid.xy_m_to_ij(np.array([5.5, 2.5]))
    assert grid.occupied[tuple(table)] and grid.occupied[tuple(crate)] and grid.occupied[tuple(wall)]
    assert not grid.occupied[tuple(open_floor)]
    assert grid.meta["occupancy"] == "centre"  # the default for a scene without a map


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


def _slam_map(rng, shape=(90, 120), resolution_m=0.05) -> OccupancyGrid:
    """Walls one or two cells thick, ragged, with specks and unknown-free interiors."""
    occ = np.zeros(shape, bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    occ[40:42, 10:70] = True
    occ[rng.random(shape) < 0.01] = True
    return OccupancyGrid(occ, resolution_m, (-1.37, 0.52))


@pytest.mark.parametrize("factor", [1, 2, 3])
def test_measured_grid_contains_the_conservative_downsample_of_the_map(tmp_path, rng, factor):
    from hfnav.planner.raster import downsample_any

    source = _slam_map(rng)
    sc = _map_scenario(tmp_path, source)
    spec = replace(sc.grid, resolution_m=source.resolution_m * factor)
    with World(sc) as world:
        measured = world.measure_occupancy(spec)
        centre = world.measure_occupancy(replace(spec, occupancy="centre"))
    template = OccupancyGrid(np.zeros(measured.shape, bool), measured.resolution_m, measured.origin_xy_m)
    expected = downsample_any(source.occupied, source, template)
    np.testing.assert_array_equal(measured.occupied, expected)
    if factor == 3:  # the old centre rays lose obstacle cells once the grid is coarser
        assert (expected & ~centre.occupied).sum() > 0.2 * expected.sum()


@pytest.mark.slow
def test_thin_walls_and_posts_are_never_lost(tmp_path, rng):
    """1 cm walls at 0, 17 and 45 degrees and 5 cm posts off the cell centres: every point the
    physics reports as obstacle (dense rays 1 cm apart) lies in a marked cell."""
    walls = "".join(
        f"[[scene.walls]]\nfrom_xy_m = [{x0}, {y0}]\nto_xy_m = [{x0 + 3 * np.cos(np.radians(a)):.4f}, "
        f"{y0 + 3 * np.sin(np.radians(a)):.4f}]\nthickness_m = 0.01\n"
        for a, (x0, y0) in zip((0, 17, 45), ((0.23, 0.31), (0.52, 1.13), (4.07, 0.21)), strict=True)
    )
    posts = "".join(
        f"[[scene.boxes]]\ncenter_xy_m = [{x:.4f}, {y:.4f}]\nsize_m = [0.05, 0.05, 0.9]\nyaw_rad = {t:.3f}\n"
        for x, y, t in zip(rng.uniform(0.5, 6.5, 12), rng.uniform(2.5, 3.5, 12), rng.uniform(0, 1.5, 12), strict=True)
    )
    (tmp_path / "s.toml").write_text(
        f'name = "thin"\n{walls}{posts}[grid]\nresolution_m = 0.1\nbounds_xy_m = [[0, 0], [7.5, 4.5]]\n'
        'occupancy = "conservative"\n'
    )
    sc = load_scenario(tmp_path / "s.toml")
    with World(sc) as world:
        grid = world.measure_occupancy()
        xs, ys = np.meshgrid(np.arange(0.005, 7.5, 0.01), np.arange(0.005, 4.5, 0.01))
        points = np.column_stack([xs.ravel(), ys.ravel()])
        hit = world._ray_hits(points, sc.grid)
        centre = world.measure_occupancy(replace(sc.grid, occupancy="centre"))
    ij = grid.xy_m_to_ij(points[hit])
    assert hit.sum() > 1000
    assert grid.occupied[ij[:, 0], ij[:, 1]].all()
    assert (grid.occupied & ~centre.occupied).sum() > 50  # what the centre rays lost


def test_static_pieces_are_joined_into_few_bodies_that_still_collide(tmp_path, rng):
    occ = np.zeros((200, 200), bool)
    occ[2:-2:2, 2:-2:2] = rng.random((98, 98)) < 0.6  # isolated specks: one piece each
    occ[:, :3] = True
    grid = OccupancyGrid(occ, 0.05, (0.0, 0.0))
    sc = _map_scenario(tmp_path, grid)
    with World(sc) as world:
        assert len(world.boxes) > 4096
        assert len(world.static_bodies) == 2
        measured = world.measure_occupancy(replace(sc.grid, occupancy="centre"))
        np.testing.assert_array_equal(measured.occupied, occ)
        # A chair placed across the thick wall touches it.
        chair = Chair(world.client, sc.chair, np.array([0.2, 5.0]), 0.0)
        for _ in range(5):
            world.step()
        assert world.contacts(chair.body)


def _resident_mb() -> float:
    with open("/proc/self/statm") as f:  # the process's resident memory now (Linux)
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def test_building_a_joined_world_again_holds_no_more_memory(tmp_path, rng):
    """PyBullet keeps a mesh handed to it as vertices after its client disconnects (about 15 MB
    per 4096 boxes, each time a World is built); the joined bodies are read from mesh files,
    which it caches, so building the same scene again costs nothing more."""
    occ = np.zeros((200, 200), bool)
    occ[2:-2:2, 2:-2:2] = rng.random((98, 98)) < 0.6
    sc = _map_scenario(tmp_path, OccupancyGrid(occ, 0.05, (0.0, 0.0)))
    for _ in range(4):  # the allocator's pools fill over the first few
        with World(sc) as world:
            assert len(world.static_bodies) == 2
    before = _resident_mb()
    for _ in range(6):
        with World(sc):
            pass
    assert _resident_mb() - before < 20.0  # the vertices' way: about 6 x 17 MB


def test_a_killed_process_s_mesh_folder_is_removed_by_the_next(tmp_path, monkeypatch):
    """A worker ended by SIGTERM runs no exit handler; the next process to make its mesh folder
    removes the folders of processes that have ended, and keeps those of live ones."""
    import subprocess
    import sys

    from hfnav.sim import world as world_module

    monkeypatch.setattr(world_module.tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(world_module, "_MESH_DIR", [])
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = tmp_path / f"hfnav-meshes-{int(ended.stdout)}-x1"
    live = tmp_path / f"hfnav-meshes-{os.getppid()}-x2"
    for folder in (dead, live):
        folder.mkdir()
        (folder / "m.obj").write_text("v 0 0 0\n")
    path = Path(world_module._mesh_file(np.zeros((3, 3)), np.arange(3)))
    assert not dead.exists() and live.exists()
    assert path.parent.name.startswith(f"hfnav-meshes-{os.getpid()}-") and path.read_text().count("\n") == 4


def test_unknown_cells_are_blocked_for_planning_but_are_not_walls(tmp_path):
    from PIL import Image

    pixels = np.full((40, 50), 254, np.uint8)
    pixels[0, :] = pixels[-1, :] = pixels[:, 0] = pixels[:, -1] = 0
    pixels[10:20, 30:40] = 205  # unknown
    Image.fromarray(pixels).save(tmp_path / "m.pgm")
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    base = 'name = "u"\n[scene]\nmap = "m.yaml"\n{}[grid]\nresolution_m = 0.1\n'
    unknown = np.zeros((40, 50), bool)
    unknown[20:30, 30:40] = True  # image rows run top down
    for line, blocked in (("", True), ('unknown = "free"\n', False)):
        (tmp_path / "s.toml").write_text(base.format(line))
        sc = load_scenario(tmp_path / "s.toml")
        with World(sc) as world:
            grid = world.measure_occupancy()
            rays = world._ray_hits(grid.ij_to_xy_m(np.argwhere(unknown)), sc.grid)
        np.testing.assert_array_equal(grid.meta["unknown"], unknown)
        assert grid.meta["occupancy"] == "conservative"  # the default for a map
        assert grid.occupied[unknown].all() == blocked and grid.occupied[unknown].any() == blocked
        assert not rays.any()  # no wall stands in unknown space


def test_a_conservative_grid_is_inflated_from_the_geometry_not_its_cells(tmp_path):
    """A wall 8 cm thick between y = 1.96 and 2.04 m: its cells reach y = 2.1, but the C-space
    (radius 0.38 m) ends 0.38 m from the wall itself."""
    (tmp_path / "s.toml").write_text(
        'name = "w"\n[[scene.walls]]\nfrom_xy_m = [0.5, 2.0]\nto_xy_m = [5.5, 2.0]\nthickness_m = 0.08\n'
        '[grid]\nresolution_m = 0.1\nbounds_xy_m = [[0, 0], [6, 4]]\ninflate_m = 0.38\noccupancy = "conservative"\n'
        "[task]\ngoal_xy_m = [3.05, 3.05]\n"
    )
    sc = load_scenario(tmp_path / "s.toml")
    problem = build_problem(sc)
    column = problem.grid.xy_m_to_ij(np.array([3.05, 0.0]))[1]
    rows_y = {round(y, 2): problem.grid.xy_m_to_ij(np.array([3.05, y]))[0] for y in (2.35, 2.45, 1.55, 1.65)}
    assert problem.grid.occupied[rows_y[2.35] - 3, column]  # y = 2.05: a cell the wall touches
    assert problem.cspace.occupied[rows_y[2.35], column]  # 0.31 m from the wall
    assert not problem.cspace.occupied[rows_y[2.45], column]  # 0.41 m: free, though 0.35 m from its cells
    assert problem.cspace.occupied[rows_y[1.65], column] and not problem.cspace.occupied[rows_y[1.55], column]
    squares = problem.grid.inflate(0.38)
    assert squares.occupied[rows_y[2.45], column]  # the old inflation from the cells' squares


def test_the_footprint_checks_distance_is_the_physics_distance_at_30_degree_walls(rng):
    """The check measures against the boxes themselves: near the ward's walls (30 degrees, 0.1 m
    cells) its distance equals PyBullet's closest distance to the static bodies, to 1 mm (Bullet's
    own tolerance), where the centre-ray grid's squares overstate the room by several cm."""
    from hfnav.sim.controller import obstacle_clearance

    sc = load_scenario(SCENARIOS / "ward.toml")
    with World(sc) as world:
        problem = build_problem(sc, world=world)
        exact = obstacle_clearance(problem.grid, border=False, geometry=problem.obstacles)
        squares = obstacle_clearance(problem.grid, border=False)
        lo = np.array(problem.grid.origin_xy_m)
        pts = rng.uniform(lo, lo + np.array(problem.grid.shape[::-1]) * problem.grid.resolution_m, (20000, 2))
        d = exact(pts)
        pts = pts[(d > 0.005) & (d < 0.15)][:60]
        assert len(pts) == 60
        pb, radius = world.pb, 0.002
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=world.client)
        probe = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, physicsClientId=world.client)
        physics = []
        for x, y in pts:
            pb.resetBasePositionAndOrientation(probe, [x, y, 0.3], [0, 0, 0, 1], physicsClientId=world.client)
            near = [
                c[8]
                for s in world.static_bodies
                for c in pb.getClosestPoints(probe, s, 0.3, physicsClientId=world.client)
            ]
            physics.append(min(near) + radius)
        np.testing.assert_allclose(exact(pts), physics, rtol=0, atol=1e-3)
        assert (squares(pts) - np.array(physics)).max() > 0.02  # what the grid's squares would have said
