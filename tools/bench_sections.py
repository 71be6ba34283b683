"""The measurements of ``hfnav bench``, one function a section (see :mod:`hfnav.tools.bench`).

Every section takes ``quick``, a seeded ``numpy.random.Generator`` for its random choices, and
``say`` for progress lines, and returns JSON-ready rows.
"""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hfnav.planner.demos import SupervisionSettings, supervision_from_demos
from hfnav.planner.field import SorSettings, solve_field
from hfnav.planner.grid import load_epic_png
from hfnav.planner.learn import LearnSettings, learn
from hfnav.planner.metrics import hausdorff
from hfnav.planner.paper_baseline import learn_paper
from hfnav.planner.policy import extract_path, validity

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
EPIC_DIR = SCENARIOS / "maps" / "epic"
EXPERIMENTS = ("wall", "hallway", "circle", "five_goals")
INDOOR = ("apartment", "office", "lounge", "gallery")


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import scipy

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }


def _median_time(fn, repeats: int, *, repeat_below_s: float = 0.0) -> tuple[float, object]:
    """Median wall time of ``repeats`` calls; a single call shorter than ``repeat_below_s``
    is repeated to three, so that one cold start or one busy moment does not make the figure."""
    times, out = [], None
    while len(times) < repeats or (len(times) < 3 and max(times) < repeat_below_s):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _experiment(name):
    from hfnav.sim.scenario import load_scenario

    sc = load_scenario(SCENARIOS / f"paper_{name}.toml")
    grid, goal = sc.cell_grid()
    demo = np.array([[c, r] for r, c in sc.demos[0].cells_rc], float)
    return grid.occupied, goal, demo


def bench_learner(quick: bool, rng: np.random.Generator, say) -> list[dict]:
    rows = []
    # The smoke run checks that the paper's method runs and reports, not how far it gets.
    budget_iters = 300 if quick else 20_000
    budget_s = 2.0 if quick else 120.0
    for name in EXPERIMENTS:
        occ, goal, demo = _experiment(name)
        sup = supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="nodes"))
        res = learn(occ, goal, sup, LearnSettings(threshold=1e-8, max_evaluations=500))
        rows.append(_learn_row(name, "adjoint", "nodes", res))
        say(f"  {name:<11} adjoint  {res.evaluations:>6} evals {res.seconds:8.3f} s  error {res.final_error:.2e}")
        paper = learn_paper(
            occ,
            goal,
            sup,
            LearnSettings(
                optimizer="gd", learning_rate=1.0, threshold=1e-8, max_evaluations=budget_iters, max_seconds=budget_s
            ),
        )
        row = _learn_row(name, "paper", "nodes", paper)
        # Where the paper's method stopped short, report what the adjoint method needed to reach its error.
        hit = np.flatnonzero(res.curve["error"] <= paper.final_error)
        row["adjoint_evaluations_to_paper_error"] = int(res.curve["evaluation"][hit[0]]) if len(hit) else None
        row["adjoint_seconds_to_paper_error"] = float(res.curve["seconds"][hit[0]]) if len(hit) else None
        rows.append(row)
        say(f"  {name:<11} paper    {paper.evaluations:>6} iters {paper.seconds:8.3f} s  error {paper.final_error:.2e}")
        tube = learn(
            occ,
            goal,
            supervision_from_demos([demo], occ, goal, SupervisionSettings(mode="tube")),
            LearnSettings(max_evaluations=300),
        )
        f = solve_field(occ, goal, tube.params)
        path = extract_path(f, demo[0])
        row = _learn_row(name, "adjoint", "tube", tube)
        row["reaches_goal"] = bool(path.reached_goal)
        row["hausdorff_cells"] = round(hausdorff(path.xy_cell, demo, spacing=0.02), 4)
        rows.append(row)
    return rows


def _learn_row(name, method, supervision, res) -> dict:
    return {
        "experiment": name,
        "method": method,
        "supervision": supervision,
        "evaluations": res.evaluations,
        "seconds": round(res.seconds, 4),
        "final_error": res.final_error,
        "reached_threshold": res.reached_threshold,
        "mean_angle_rad": round(float(np.mean(res.angle_error_rad)), 5),
        "max_angle_rad": round(float(np.max(res.angle_error_rad)), 5),
    }


def bench_learner_scale(quick: bool, rng: np.random.Generator, say) -> list[dict]:
    from hfnav.sim.learning import learn_cells, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    rows = []
    resolutions = (0.2, 0.1) if quick else (0.2, 0.1, 0.05)
    sc = load_scenario(SCENARIOS / "apartment.toml")
    for res_m in resolutions:
        problem = build_problem(sc, resolution_m=res_m)
        demos = load_demos(problem)
        settings = LearnSettings(threshold=1e-6, max_evaluations=500, stall_window=25, stall_rtol=1e-3)
        result = learn_cells(problem, demos, settings=settings)
        rows.append(
            {
                "scene": "apartment",
                "rows": problem.grid.shape[0],
                "cols": problem.grid.shape[1],
                "cells": int(problem.grid.occupied.size),
                "demos": len(demos),
                "supervision": "tube",
                "evaluations": result.evaluations,
                "seconds": round(result.seconds, 3),
                "final_error": result.final_error,
                "reached_threshold": result.reached_threshold,
            }
        )
        say(
            f"  apartment {problem.grid.shape[0]}x{problem.grid.shape[1]}: {result.evaluations} evals, {result.seconds:.2f} s"
        )
    from hfnav.tools.bench_scale import room_learning

    name = "umass" if quick else "willow_garage"
    row = room_learning(EPIC_DIR / f"{name}.png", rng, length_m=10.0 if quick else 19.0, repeats=1 if quick else 3)
    rows.append(row)
    say(
        f"  {row['scene']} room: {row['evaluations']} evals, {row['seconds']:.2f} s = {row['ratio_to_one_solve']:.2f} solves, "
        f"peak {row['peak_rss_gb']:.2f} GB"
    )
    return rows


def _synthetic(n: int, rng: np.random.Generator):
    occ = rng.random((n, n)) < 0.2
    occ[n // 2, n // 2] = False
    goal = np.zeros_like(occ)
    goal[n // 2, n // 2] = True
    return occ, goal


def bench_solver(quick: bool, rng: np.random.Generator, say) -> list[dict]:
    maps = [(f"random_{n}", *_synthetic(n, rng)) for n in ((32, 128) if quick else (32, 128, 512, 1024))]
    names = sorted(p.stem for p in EPIC_DIR.glob("*.png"))
    if quick:
        names = ["umass"]
    epic = [(f"epic/{n}", *load_epic_png(EPIC_DIR / f"{n}.png")) for n in names]
    rows = []
    sor_budget = 2.0 if quick else 60.0
    from hfnav.tools.bench_scale import naive_splu_seconds

    for name, occ, goal in maps + [(n, g.occupied, goal) for n, g, goal in epic]:
        cells = int(occ.size)
        naive_s = statistics.median(naive_splu_seconds(occ, goal) for _ in range(5 if cells <= 20_000 else 3))
        # A linear solve only, not a field: no peeling, no validity.
        rows.append(
            {"map": name, "cells": cells, "method": "splu-naive", "seconds": round(naive_s, 5), "valid_fraction": None}
        )
        for method in ("direct", "direct-nd", "direct-phi", "sor"):
            repeats = 5 if cells <= 20_000 and method != "sor" else 1
            settings = SorSettings(relaxation=1.9, residual=1e-12, max_sweeps=100_000, max_seconds=sor_budget)
            solver, ordering = ("direct", "nd") if method == "direct-nd" else (method, "mmd")
            seconds, f = _median_time(
                lambda m=solver, o=occ, g=goal, st=settings, od=ordering: solve_field(
                    o, g, method=m, sor=st, ordering=od
                ),
                repeats,
                repeat_below_s=0.0 if method == "sor" else 15.0,
            )
            report = validity(f)
            rows.append(
                {
                    "map": name,
                    "cells": cells,
                    "free_cells": report.free_cells,
                    "reachable_cells": report.reachable_cells,
                    "method": method,
                    "seconds": round(seconds, 5),
                    "ratio_to_naive_splu": round(seconds / naive_s, 3),
                    "valid_fraction": report.valid_fraction,
                    "solves_or_sweeps": f.rounds,
                    "converged": f.converged,
                    "min_log10_u": float(f.log_u[f.reachable].min() / np.log(10)) if f.reachable.any() else None,
                }
            )
            say(f"  {name:<22} {method:<10} {seconds:9.4f} s  valid {report.valid_fraction:.4f}")
    return rows


def bench_sim(quick: bool, rng: np.random.Generator, say) -> dict:
    from hfnav.planner.field import solve_field as solve
    from hfnav.sim.chair import Chair
    from hfnav.sim.controller import PathTracker, check_clearance, footprint_offsets_m
    from hfnav.sim.episode import plan_path_xy_m, random_starts, run_episode
    from hfnav.sim.planning import build_problem
    from hfnav.sim.rerun_log import RunLog
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.world import World

    out: dict = {}
    sc = load_scenario(SCENARIOS / "office.toml")
    with World(sc) as world:
        centre = replace(sc.grid, occupancy="centre")  # one ray per cell: the rays' own speed
        world.measure_occupancy(centre)
        n_rays = int(np.prod(world.grid_frame()[1]))
        t_ray, _ = _median_time(lambda: world.measure_occupancy(centre), 5)
        conservative = replace(sc.grid, occupancy="conservative")
        t_grid, _ = _median_time(lambda: world.measure_occupancy(conservative), 5)
        problem = build_problem(sc, world=world)
        Chair(world.client, sc.chair, problem.start_xy_m, 0.0)
        t_steps, _ = _median_time(lambda: [world.step() for _ in range(2400)], 3)
    out["rays_per_second"] = round(n_rays / t_ray, 1)
    out["seconds_per_10k_rays"] = round(t_ray * 10_000 / n_rays, 5)
    out["seconds_per_10k_cells_conservative"] = round(t_grid * 10_000 / n_rays, 5)
    out["physics_steps_per_second"] = round(2400 / t_steps, 1)

    field = solve(problem.cspace.occupied, problem.goal)
    t0 = time.perf_counter()
    ep = run_episode(problem, field, label="generic", start_xy_m=problem.start_xy_m, start_yaw_rad=0.0)
    with tempfile.TemporaryDirectory() as tmp:
        log = RunLog(Path(tmp) / "b.rrd")
        log.log_episode("generic", ep, sc.chair)
        log.send_blueprint(["generic"])
        log.close()
        rrd_bytes = (Path(tmp) / "b.rrd").stat().st_size
    wall = time.perf_counter() - t0
    out["episode_sim_seconds"] = round(ep.time_s, 3)
    out["episode_wall_seconds_with_logging"] = round(wall, 3)
    out["realtime_factor"] = round(ep.time_s / wall, 2)
    out["episode_rrd_bytes"] = rrd_bytes

    tracker = PathTracker(
        plan_path_xy_m(problem, field, problem.start_xy_m),
        sc.controller,
        max_speed_mps=1.0,
        goal_radius_m=0.2,
        accel_limits=(0.8, 2.0),
    )
    clear = check_clearance(problem.grid, sc.controller, border=False, geometry=problem.obstacles)
    fp = footprint_offsets_m(sc.chair.length_m, sc.chair.width_m)
    tr = ep.trace
    ticks = []
    for k in range(0, len(tr["t_s"]), 3):
        xy = np.array([tr["x_m"][k], tr["y_m"][k]])
        t0 = time.perf_counter()
        tracker.command(
            xy,
            tr["yaw_rad"][k],
            tr["clearance_m"][k],
            clear,
            fp,
            current=(tr["v_cmd_mps"][k], tr["omega_cmd_radps"][k]),
        )
        ticks.append(time.perf_counter() - t0)
    out["controller_ms_per_tick_median"] = round(1e3 * statistics.median(ticks), 4)
    out["controller_ms_per_tick_p95"] = round(1e3 * float(np.percentile(ticks, 95)), 4)
    say(
        f"  rays/s {out['rays_per_second']:.0f}, real-time factor {out['realtime_factor']:.1f} with logging, controller {out['controller_ms_per_tick_median']:.3f} ms/tick"
    )

    starts = 3 if quick else 20
    reach = []
    for name in INDOOR:
        problem = build_problem(load_scenario(SCENARIOS / f"{name}.toml"))
        field = solve(problem.cspace.occupied, problem.goal)
        eps = [
            run_episode(problem, field, label="generic", start_xy_m=xy, start_yaw_rad=yaw)
            for xy, yaw in random_starts(problem, starts, rng)
        ]
        reach.append(
            {
                "scene": name,
                "starts": starts,
                "reached": int(sum(e.reached_goal for e in eps)),
                "collisions": int(sum(e.collisions for e in eps)),
                "median_realtime_factor": round(statistics.median(e.realtime_factor for e in eps), 1),
            }
        )
        say(f"  {name:<10} {reach[-1]['reached']}/{starts} reached, {reach[-1]['collisions']} collisions")
    out["random_starts"] = reach
    return out


def bench_profile_safety(quick: bool, rng: np.random.Generator, say) -> list[dict]:
    """Every shipped profile on seeded random start and goal pairs of every shipped scene."""
    from hfnav.sim.learning import learn_profile, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.profile_safety import footprint_clearance_m, profile_safety
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.transfer import OWN_DEMO_SCENES

    names = ("office",) if quick else OWN_DEMO_SCENES
    scenes, profiles = {}, {}
    for name in names:
        problem = build_problem(load_scenario(SCENARIOS / f"{name}.toml"))
        demos = load_demos(problem)
        scenes[name] = problem
        demo_clearance = min(footprint_clearance_m(problem, d.recording.xy_m, d.recording.yaw_rad) for d in demos)
        profiles[f"{name}/cells"] = (learn_profile([(problem, demos)], "cells").profile, name, demo_clearance)
        if name in ("office", "lounge", "gallery"):
            profiles[f"{name}/features"] = (learn_profile([(problem, demos)], "features").profile, None, demo_clearance)
    return profile_safety(scenes, profiles, pairs=1 if quick else 20, rng=rng, say=say)


DRIVES: dict = {}  # the last transfer section's driven paths, for figures


def bench_transfer(quick: bool, rng: np.random.Generator, say) -> list[dict]:
    """Every pair, case and method of ``scenarios/transfer/pairs.toml`` (deterministic: no random choice)."""
    from hfnav.sim.transfer import bench_transfer as run

    DRIVES.clear()
    return run(quick, say, drives=DRIVES)


def transfer_figure(path, pair: str = "keep_right", variants=("reverse", "rot30")) -> bool:
    """Draw the README's transfer figure from the last transfer section; False if it has not run."""
    from hfnav.tools.figures import drives_figure

    drives = DRIVES.get(pair, {})
    panels = []
    for variant in variants:
        got = {m: drives[(variant, m)] for m in ("generic", "transfer_axis", "transfer") if (variant, m) in drives}
        if not got:
            return False
        problem, demo, _ = next(iter(got.values()))
        title = {"reverse": "driven back (return trip)", "rot30": "the test building rotated by 30 degrees"}.get(
            variant, variant
        )
        panels.append(
            {"title": f"{pair}: {title}", "problem": problem, "demo": demo, "drives": {m: v[2] for m, v in got.items()}}
        )
    drives_figure(path, panels)
    return True


def bench_transfer_selection(quick: bool, rng: np.random.Generator, say) -> list[dict]:
    """How the shipped transfer hyperparameters were chosen, re-run: every setting of the grids in
    ``sim/transfer.py`` on the validation cases only: the features model's weights, its bases and
    its supervision tube, with the gates of the settings they would choose, and the per-cell
    profile's (full bench only: its four sweeps took 50 min in all on 2026-12-24, run on two
    processes, 26 min of wall time)."""
    if quick:
        return []
    from hfnav.sim.transfer import SPEC_GRID, TUBE_GRID, select_hyperparameters

    gates = {"gate_seed": int(rng.integers(2**63)), "gate_cache": {}}
    return [
        select_hyperparameters("features", say=say, **gates),
        select_hyperparameters("features", SPEC_GRID, say=say, **gates),
        select_hyperparameters("features", TUBE_GRID, say=say, **gates),
        select_hyperparameters("cells", say=say),
    ]
