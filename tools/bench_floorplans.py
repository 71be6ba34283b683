"""Bench sections for real floor plans: conservative occupancy and maps of many wall pieces.

Same contract as :mod:`hfnav.tools.bench_sections`: each section takes ``quick``, a seeded
generator and ``say``, and returns JSON-ready rows.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hfnav.planner.grid import OccupancyGrid, read_ros_map, save_ros_map
from hfnav.planner.raster import downsample_any
from hfnav.tools.bench_sections import INDOOR, SCENARIOS, _median_time

__all__ = ["bench_occupancy", "bench_static_pieces", "markdown", "slam_like_map"]

SLAM_MAPS = ("maps/nav2/tb3_sandbox.yaml", "maps/nav2/tb3_sandbox_x2.yaml")


def slam_like_map(rng: np.random.Generator, pieces: int, *, size_xy_m=(24.0, 10.0), resolution_m=0.05):
    """A room with ragged walls and specks along them, as SLAM leaves them, whose occupied cells
    merge into about ``pieces`` rectangles; a 3 m band along the middle stays clear.

    Returns an OccupancyGrid (rows, cols), origin (0, 0), row 0 at the bottom.
    """
    from hfnav.sim.world import merge_rectangles

    cols, rows = (int(round(v / resolution_m)) for v in size_xy_m)
    occ = np.zeros((rows, cols), bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    band = int(round(1.0 / resolution_m))
    # Specks on a lattice two cells apart near the walls, so each is its own rectangle.
    lattice = [
        (i, j)
        for i in range(3, rows - 3, 2)
        for j in range(3, cols - 3, 2)
        if min(i, rows - 1 - i) < band or min(j, cols - 1 - j) < band
    ]
    order = rng.permutation(len(lattice))
    need = max(pieces - len(merge_rectangles(occ)), 0)
    for k in order[:need]:
        occ[lattice[k]] = True
    return OccupancyGrid(occ, resolution_m, (0.0, 0.0))


def _map_scenario(folder: Path, grid: OccupancyGrid, *, resolution_m: float, task: str = "") -> Path:
    save_ros_map(grid, folder / "map.yaml")
    (folder / "s.toml").write_text(
        f'name = "pieces"\n[scene]\nmap = "map.yaml"\nwall_height_m = 0.8\n'
        f"[grid]\nresolution_m = {resolution_m!r}\n{task}"
    )
    return folder / "s.toml"


def bench_static_pieces(quick: bool, rng: np.random.Generator, say) -> list[dict]:
    """Physics steps, rays and a logged episode against the number of static pieces, with the
    pieces joined into one body and, side by side in the same run, one body per piece."""
    from hfnav.planner.field import solve_field
    from hfnav.sim.chair import Chair
    from hfnav.sim.episode import run_episode
    from hfnav.sim.planning import build_problem
    from hfnav.sim.rerun_log import RunLog
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.world import World

    rows = []
    task = "[task]\nstart_xy_m = [1.5, 5.0]\ngoal_xy_m = [22.5, 5.0]\ntimeout_s = 60.0\n"
    for pieces in (10, 1000) if quick else (10, 100, 1000, 5000):
        with tempfile.TemporaryDirectory() as tmp:
            grid = slam_like_map(rng, pieces)
            sc = load_scenario(_map_scenario(Path(tmp), grid, resolution_m=0.1, task=task))
            row = {"pieces": 0}
            for label, join_above in (("joined", 0), ("per_piece", 10**9)):
                with World(sc, join_above=join_above) as world:
                    row["pieces"] = len(world.boxes)
                    row[f"bodies_{label}"] = len(world.static_bodies)
                    n_cells = int(np.prod(world.grid_frame()[1]))
                    centre = replace(sc.grid, occupancy="centre")
                    t_ray, _ = _median_time(lambda w=world, c=centre: w.measure_occupancy(c), 3)
                    problem = build_problem(sc, world=world)
                    Chair(world.client, sc.chair, problem.start_xy_m, 0.0)
                    t_steps, _ = _median_time(lambda w=world: [w.step() for _ in range(1200)], 3)
                row[f"rays_per_second_{label}"] = round(n_cells / t_ray, 1)
                row[f"physics_steps_per_second_{label}"] = round(1200 / t_steps, 1)
            row["steps_ratio_joined_to_per_piece"] = round(
                row["physics_steps_per_second_joined"] / row["physics_steps_per_second_per_piece"], 2
            )
            field = solve_field(problem.cspace.occupied, problem.goal)

            def logged_episode(problem=problem, field=field, folder=Path(tmp), chair=sc.chair):
                ep = run_episode(problem, field, label="generic", start_xy_m=problem.start_xy_m, start_yaw_rad=0.0)
                with RunLog(folder / "b.rrd") as log:
                    log.log_episode("generic", ep, chair)
                return ep

            wall, ep = _median_time(logged_episode, 3)
            row |= {
                "end_reason": ep.end_reason,
                "collisions": ep.collisions,
                "realtime_factor_with_logging": round(ep.time_s / wall, 2),
            }
            rows.append(row)
            say(
                f"  {row['pieces']:>5} pieces: steps/s {row['physics_steps_per_second_joined']:.0f} joined vs "
                f"{row['physics_steps_per_second_per_piece']:.0f} per piece, real-time factor "
                f"{row['realtime_factor_with_logging']:.1f} ({ep.end_reason})"
            )
    return rows


def _lost_cells(world, spec, truth: np.ndarray) -> tuple[int, float]:
    t0 = time.perf_counter()
    grid = world.measure_occupancy(spec)
    return int((truth & ~grid.occupied).sum()), time.perf_counter() - t0


def bench_occupancy(quick: bool, rng: np.random.Generator, say) -> dict:
    """Obstacle cells lost by each occupancy method at 1x to 3x the map's cell size, against a
    conservative downsample of the map; the shipped sandbox driven at each resolution; and the
    IoU of the two methods on the shipped scenes."""
    from hfnav.planner.field import solve_field
    from hfnav.sim.episode import run_episode
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.world import World

    out: dict = {"lost": [], "driven": [], "iou": []}
    with tempfile.TemporaryDirectory() as tmp:
        synthetic = slam_like_map(rng, 1500)
        save_ros_map(synthetic, Path(tmp) / "synthetic.yaml")
        maps = [SCENARIOS / m for m in SLAM_MAPS] + [Path(tmp) / "synthetic.yaml"]
        for yaml_path in maps[:2] if quick else maps:
            ros = read_ros_map(yaml_path)
            source = ros.grid(unknown_is_obstacle=False)
            for factor in (1, 2, 3):
                res = ros.resolution_m * factor
                folder = Path(tmp) / f"{yaml_path.stem}_{factor}"
                folder.mkdir()
                # A grid origin off the map's cell corners, as a user's bounds_xy_m would give.
                (x0, y0), (w, h) = (
                    (float(v) for v in np.add(source.origin_xy_m, 0.37 * ros.resolution_m)),
                    source.size_xy_m,
                )
                (folder / "s.toml").write_text(
                    f'name = "m"\n[scene]\nmap = "{yaml_path}"\nunknown = "free"\n[grid]\nresolution_m = {res!r}\n'
                    f"bounds_xy_m = [[{x0!r}, {y0!r}], [{x0 + w!r}, {y0 + h!r}]]\n"
                )
                sc = load_scenario(folder / "s.toml")
                with World(sc) as world:
                    origin, shape, _ = world.grid_frame()
                    template = OccupancyGrid(np.zeros(shape, bool), res, origin)
                    truth = downsample_any(source.occupied, source, template)
                    row = {"map": yaml_path.name, "resolution_m": res, "obstacle_cells": int(truth.sum())}
                    for method in ("centre", "conservative"):
                        lost, seconds = _lost_cells(world, replace(sc.grid, occupancy=method), truth)
                        row[f"lost_{method}"] = lost
                        row[f"ms_per_10k_cells_{method}"] = round(1e7 * seconds / truth.size, 3)
                out["lost"].append(row)
                say(
                    f"  {yaml_path.name:<20} {res:.2f} m: lost {row['lost_centre']} of {row['obstacle_cells']} "
                    f"cells (centre rays), {row['lost_conservative']} (conservative)"
                )
    sandbox = load_scenario(SCENARIOS / "sandbox.toml")
    for factor in (1,) if quick else (1, 2, 3):
        res = sandbox.grid.resolution_m * factor
        problem = build_problem(sandbox, resolution_m=res)
        field = solve_field(problem.cspace.occupied, problem.goal)
        ep = run_episode(problem, field, label="generic", start_xy_m=problem.start_xy_m, start_yaw_rad=0.0)
        out["driven"].append(
            {
                "scenario": "sandbox",
                "resolution_m": res,
                "end_reason": ep.end_reason,
                "collisions": ep.collisions,
                "min_clearance_m": round(ep.min_clearance_m, 3),
            }
        )
        say(f"  sandbox at {res:.2f} m: {ep.end_reason}, {ep.collisions} collisions")
    for name in INDOOR[:2] if quick else (*INDOOR, "sandbox", "ward"):
        sc = load_scenario(SCENARIOS / f"{name}.toml")
        with World(sc) as world:
            old = world.measure_occupancy(replace(sc.grid, occupancy="centre")).occupied
            new = world.measure_occupancy(replace(sc.grid, occupancy="conservative")).occupied
        out["iou"].append(
            {
                "scenario": name,
                "iou": round(float((old & new).sum() / (old | new).sum()), 4),
                "lost": int((old & ~new).sum()),
            }
        )
    return out


def markdown(result: dict) -> list[str]:
    """The README's tables of these two sections (empty where a section is absent)."""
    lines: list[str] = []
    occ = result.get("occupancy")
    if occ:
        lines += [
            "",
            "**Occupancy at coarser resolutions** (obstacle cells of a conservative downsample of the map that"
            " each method lost; ms per 10,000 cells)",
            "",
            "| map | cell m | obstacle cells | lost, centre rays | lost, conservative | ms, centre | ms, conservative |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in occ["lost"]:
            lines.append(
                f"| {r['map']} | {r['resolution_m']:.2f} | {r['obstacle_cells']} | {r['lost_centre']} | "
                f"{r['lost_conservative']} | {r['ms_per_10k_cells_centre']:.2f} | {r['ms_per_10k_cells_conservative']:.2f} |"
            )
        lines += ["", "| driven | cell m | end | collisions | min clearance m |", "|---|---:|---|---:|---:|"]
        for r in occ["driven"]:
            lines.append(
                f"| {r['scenario']} | {r['resolution_m']:.2f} | {r['end_reason']} | {r['collisions']} | {r['min_clearance_m']:.3f} |"
            )
        lines += ["", "| shipped scene | IoU, conservative vs centre rays | cells only the centre rays marked |"]
        lines += ["|---|---:|---:|"] + [f"| {r['scenario']} | {r['iou']:.3f} | {r['lost']} |" for r in occ["iou"]]
    pieces = result.get("static_pieces")
    if pieces:
        lines += [
            "",
            "**Static pieces** (a synthetic SLAM-like map; physics steps/s with the pieces joined vs a body per"
            " piece, side by side; rays per second of one ray per cell; a logged episode across the map)",
            "",
            "| pieces | bodies | steps/s joined | steps/s per piece | ratio | rays/s joined | real-time factor | end |",
            "|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for r in pieces:
            lines.append(
                f"| {r['pieces']} | {r['bodies_joined']} | {r['physics_steps_per_second_joined']:.0f} | "
                f"{r['physics_steps_per_second_per_piece']:.0f} | {r['steps_ratio_joined_to_per_piece']:.1f} | "
                f"{r['rays_per_second_joined']:.0f} | {r['realtime_factor_with_logging']:.1f}x | {r['end_reason']} |"
            )
    return lines
