"""The implementations of ``hfnav field``, ``learn``, ``run`` and ``scenarios``."""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hfnav.planner.demos import SupervisionSettings
from hfnav.planner.field import SorSettings, solve_field
from hfnav.planner.grid import MapFormatError, OccupancyGrid, load_epic_png, load_ros_map
from hfnav.planner.learn import LearnResult, LearnSettings
from hfnav.planner.policy import validity
from hfnav.planner.profile import Profile, load_profile, save_profile
from hfnav.tools.common import InputError, Progress, check_writable_dir, check_writable_file, write_json_atomic

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


# -- field --------------------------------------------------------------------------------------
def _load_map(path: Path) -> tuple[OccupancyGrid, np.ndarray]:
    if not path.exists():
        raise MapFormatError(f"{path}: map file not found")
    if path.suffix.lower() in (".yaml", ".yml"):
        return load_ros_map(path), None
    if path.suffix.lower() == ".png":
        return load_epic_png(path)
    raise MapFormatError(f"{path}: expected a ROS map YAML (.yaml) or an epic PNG (.png)")


def cmd_field(args) -> int:
    path = Path(args.map)
    if args.out:
        check_writable_file(args.out)
    grid, png_goal = _load_map(path)
    goal = np.zeros(grid.shape, bool) if png_goal is None else png_goal.copy()
    if args.goal_xy_m is not None:
        ij = grid.xy_m_to_ij(np.array(args.goal_xy_m))
        if not grid.contains_ij(ij):
            raise InputError(f"{path}: goal ({args.goal_xy_m[0]}, {args.goal_xy_m[1]}) m is off the map")
        goal[:] = False
        goal[tuple(ij)] = True
    if not goal.any():
        raise InputError(f"{path}: no goal: the map has no goal pixels (255); give --goal-xy-m X Y")
    cspace = grid.inflate(args.inflate_m) if args.inflate_m else grid
    if (goal & cspace.occupied).any():
        raise InputError(f"{path}: the goal lies inside an obstacle (after inflation by {args.inflate_m or 0} m)")
    params = None
    if args.params:
        params = load_profile(args.params).params_for(grid.shape, str(args.params))
    sor = SorSettings(relaxation=args.sor_relaxation, residual=args.sor_residual, max_sweeps=args.sor_max_sweeps)
    f = solve_field(cspace.occupied, goal, params, method=args.solver, sor=sor)
    report = validity(f)
    out = {
        "map": str(path),
        "rows": grid.shape[0],
        "cols": grid.shape[1],
        "resolution_m": grid.resolution_m,
        "free_cells": report.free_cells,
        "reachable_cells": report.reachable_cells,
        "valid_cells": report.valid_cells,
        "valid_fraction": report.valid_fraction,
        "solver": args.solver,
        "solve_seconds": round(f.solve_seconds, 6),
        "solves": f.rounds if args.solver != "sor" else None,
        "sweeps": f.rounds if args.solver == "sor" else None,
        "converged": f.converged,
        "min_log10_u": float(np.min(f.log_u[f.reachable]) / np.log(10)) if f.reachable.any() else None,
    }
    if args.out:
        fd, tmp = tempfile.mkstemp(prefix=".field.", suffix=".npz", dir=Path(args.out).parent)
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(
                fh, log_u=f.log_u, occupied=cspace.occupied, goal=goal, reachable=f.reachable,
                resolution_m=grid.resolution_m, origin_xy_m=np.array(grid.origin_xy_m),
            )  # fmt: skip
        os.chmod(tmp, 0o644)
        os.replace(tmp, args.out)
        out["out"] = str(args.out)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>16}: {v}")
    return 0


# -- scenarios ----------------------------------------------------------------------------------
def cmd_scenarios(args) -> int:
    from hfnav.sim.scenario import ScenarioError, load_scenario

    folder = Path(args.dir) if args.dir else SCENARIO_DIR
    files = sorted(folder.glob("*.toml"))
    if not files:
        raise InputError(f"{folder}: no scenario files (*.toml)")
    width = max(len(f.stem) for f in files)
    for f in files:
        try:
            sc = load_scenario(f)
            kind = "grid" if sc.grid_only else "scene"
            n, h = len(sc.train_demos), len(sc.heldout_demos)
            demos = f"{n} demo" + ("s" if n != 1 else "") + (f" + {h} held out" if h else "")
            print(f"{f.stem:<{width}}  {kind:<5}  {demos:<20}  {sc.description}")
        except ScenarioError as exc:
            print(f"{f.stem:<{width}}  INVALID  {exc}")
    return 0


# -- learn --------------------------------------------------------------------------------------
def _supervision(args, scenario) -> SupervisionSettings:
    sup = scenario.learn.supervision
    if getattr(args, "supervision", None):
        sup = SupervisionSettings(**{**sup.__dict__, "mode": args.supervision})
    return sup


def _settings(args, scenario, method: str) -> LearnSettings:
    s = scenario.learn.settings.__dict__.copy()
    if method == "paper":
        s["optimizer"] = "gd"
    if getattr(args, "max_evaluations", None):
        s["max_evaluations"] = args.max_evaluations
    if getattr(args, "max_seconds", None):
        s["max_seconds"] = args.max_seconds
    return LearnSettings(**s)


def _problem(scenario):
    from hfnav.sim.planning import problem_for
    from hfnav.sim.world import World

    if scenario.grid_only:
        return problem_for(scenario)
    with World(scenario) as world:
        return problem_for(scenario, world)


def learn_scenario(args, scenario, problem) -> tuple[LearnResult | None, list]:
    from hfnav.sim.planning import learn_problem, load_demos

    demos = load_demos(problem, "train")
    if not demos:
        return None, []
    method = args.method or scenario.learn.method
    settings = _settings(args, scenario, method)
    bar = Progress(f"learning ({method})", settings.max_evaluations)
    try:
        result = learn_problem(
            problem, [d[0] for d in demos], method=method, supervision=_supervision(args, scenario),
            settings=settings, progress=lambda n, e: bar.update(n, f"error {e:.3g}"),
        )  # fmt: skip
    finally:
        bar.done()
    return result, demos


def _profile(scenario, problem, result: LearnResult, args, demos) -> Profile:
    method = args.method or scenario.learn.method
    return Profile(
        kind="cells",
        shape=problem.cspace.shape,
        resolution_m=problem.cspace.resolution_m,
        origin_xy_m=problem.cspace.origin_xy_m,
        params=result.params,
        provenance={
            "scenario": str(scenario.path),
            "scenario_name": scenario.name,
            "demonstrations": [str(d.file) if d.file else "cells_rc" for d in scenario.train_demos],
            "method": method,
            "supervision": _supervision(args, scenario).__dict__,
            "settings": _settings(args, scenario, method).__dict__,
            "evaluations": result.evaluations,
            "seconds": result.seconds,
            "final_error": result.final_error,
            "reached_threshold": result.reached_threshold,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
    )


def _learn_summary(result: LearnResult) -> dict:
    return {
        "evaluations": result.evaluations,
        "seconds": round(result.seconds, 4),
        "final_error": result.final_error,
        "reached_threshold": result.reached_threshold,
        "converged": result.converged,
        "mean_angle_rad": float(np.mean(result.angle_error_rad)),
        "max_angle_rad": float(np.max(result.angle_error_rad)),
        "supervised_cells": int(len(result.supervised_cells)),
        "stop_reason": result.stop_reason,
    }


def cmd_learn(args) -> int:
    from hfnav.sim.scenario import load_scenario

    out = check_writable_file(args.out)
    if args.rrd:
        check_writable_file(args.rrd)
    scenario = load_scenario(args.scenario)
    problem = _problem(scenario)
    if args.model == "features":
        return _learn_features(args, scenario, problem, out)
    result, demos = learn_scenario(args, scenario, problem)
    if result is None:
        raise InputError(f"{scenario.path}: no [[demos]] to learn from")
    save_profile(out, _profile(scenario, problem, result, args, demos))
    summary = _learn_summary(result)
    if args.rrd:
        from hfnav.sim.rerun_log import RunLog

        log = RunLog(args.rrd, recording_name=f"learn-{scenario.name}")
        try:
            log.log_map(problem.grid, problem.cspace)
            log.log_learning(scenario.name, result, problem.cspace)
            log.send_blueprint([], learning=[scenario.name])
        except BaseException:
            log.abort()
            raise
        log.close()
    if args.json:
        print(json.dumps({"scenario": scenario.name, "profile": str(out), **summary}))
    else:
        print(f"learned {scenario.name}: {summary['evaluations']} evaluations in {summary['seconds']:.2f} s")
        print(f"  error {summary['final_error']:.3g} (threshold reached: {summary['reached_threshold']})")
        print(
            f"  angle error over {summary['supervised_cells']} cells: mean {summary['mean_angle_rad']:.4f} rad, max {summary['max_angle_rad']:.4f} rad"
        )
        print(f"  profile: {out}")
    return 0


def _learn_features(args, scenario, problem, out) -> int:
    from hfnav.planner.demos import supervision_from_demos
    from hfnav.planner.transfer import TRANSFER_SUPERVISION, fit_feature_model
    from hfnav.sim.planning import load_demos

    demos = load_demos(problem, "train")
    if not demos:
        raise InputError(f"{scenario.path}: no [[demos]] to learn from")
    settings = TRANSFER_SUPERVISION if args.supervision is None else _supervision(args, scenario)
    sup = supervision_from_demos(
        [d[0] for d in demos], problem.cspace.occupied, problem.goal, settings, allow_blocked=not scenario.grid_only
    )
    fit = fit_feature_model([(problem.cspace.occupied, problem.goal, problem.cspace.resolution_m, sup)])
    prof = Profile(
        kind="features",
        shape=problem.cspace.shape,
        resolution_m=problem.cspace.resolution_m,
        origin_xy_m=problem.cspace.origin_xy_m,
        model=fit.model.to_arrays(),
        provenance={
            "scenario": str(scenario.path),
            "scenario_name": scenario.name,
            "demonstrations": [str(d.file) if d.file else "cells_rc" for d in scenario.train_demos],
            "model": "linear on local features (planner/features.py)",
            "features": fit.model.spec.names(),
            "evaluations": fit.evaluations,
            "seconds": fit.seconds,
            "final_error": fit.final_error,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
    )
    save_profile(out, prof)
    summary = {
        "evaluations": fit.evaluations,
        "seconds": round(fit.seconds, 4),
        "final_error": fit.final_error,
        "mean_angle_rad": fit.mean_angle_rad,
    }
    if args.json:
        print(json.dumps({"scenario": scenario.name, "profile": str(out), "model": "features", **summary}))
    else:
        print(f"learned a feature model on {scenario.name}: {fit.evaluations} evaluations in {fit.seconds:.2f} s")
        print(f"  error {fit.final_error:.3g}, mean angle error {fit.mean_angle_rad:.4f} rad; profile: {out}")
    return 0


def _profile_params(path, problem) -> tuple[np.ndarray, str]:
    """Parameters for this problem's grid from a profile: per-cell (same shape) or a feature model."""
    from hfnav.planner.transfer import FeatureModel

    prof = load_profile(path)
    if prof.kind == "features":
        try:
            model = FeatureModel.from_arrays(prof.model)
        except (KeyError, ValueError) as exc:
            raise InputError(f"{path}: bad feature model ({exc})") from None
        return model.params(problem.cspace.occupied, problem.cspace.resolution_m, problem.goal), "transfer"
    return prof.params_for(problem.cspace.shape, str(path)), "learned"


# -- run ----------------------------------------------------------------------------------------
def cmd_run(args) -> int:
    from hfnav.sim.episode import plan_path_xy_m, run_episode
    from hfnav.sim.planning import load_demos
    from hfnav.sim.rerun_log import RunLog
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.world import World
    from hfnav.tools.figures import fields_figure, learning_figure

    scenario = load_scenario(args.scenario)
    out_dir = check_writable_dir(args.out)
    problem = _problem(scenario)
    rng = np.random.default_rng(args.seed)
    generic = solve_field(problem.cspace.occupied, problem.goal)
    learned_result, demos, learned_params = None, [], None
    learned_label = "learned"
    if args.profile:
        learned_params, learned_label = _profile_params(args.profile, problem)
        # Score against the scenario's demonstrations; a held-out one where there is no other.
        demos = load_demos(problem, "train") or load_demos(problem, "heldout")
    elif not args.no_learn:
        learned_result, demos = learn_scenario(args, scenario, problem)
        if learned_result is not None:
            learned_params = learned_result.params
    fields = {"generic": generic}
    if learned_params is not None:
        fields[learned_label] = solve_field(problem.cspace.occupied, problem.goal, learned_params)

    demos_xy_m = [problem.cspace.xy_cell_to_xy_m(d[0]) for d in demos]
    if demos:
        xy_cell, rec = demos[0]
        start_xy = problem.cspace.xy_cell_to_xy_m(xy_cell[0])
        if rec is not None:
            start_yaw = float(rec.yaw_rad[0])
        else:
            d = xy_cell[1] - xy_cell[0]
            start_yaw = float(np.arctan2(d[1], d[0]))
    elif problem.start_xy_m is not None:
        start_xy, start_yaw = problem.start_xy_m, problem.start_yaw_rad
    else:
        raise InputError(f"{scenario.path}: no start: give [task] start_xy_m or a demonstration")
    jitter = float(args.start_jitter_m)
    if jitter > 0:
        start_xy = np.asarray(start_xy) + rng.uniform(-jitter, jitter, 2)
    problem.check_start(start_xy)

    episodes = []
    bar = Progress("driving", len(fields) * scenario.task.timeout_s, unit=" s")
    offset = 0.0
    try:
        for label, f in fields.items():
            ep = run_episode(
                problem, f, label=label, start_xy_m=start_xy, start_yaw_rad=start_yaw,
                demo_xy_m=demos_xy_m[0] if demos_xy_m else None,
                progress=lambda t, o=offset, lab=label: bar.update(o + t, lab),
            )  # fmt: skip
            offset += scenario.task.timeout_s
            episodes.append(ep)
    finally:
        bar.done()

    name = scenario.name
    rrd_path = out_dir / f"{name}.rrd"
    log = RunLog(rrd_path, recording_name=f"run-{name}")
    try:
        log.log_map(problem.grid, problem.cspace)
        with World(scenario) as world:
            log.log_scene(world.boxes)
        log.log_demos(demos_xy_m)
        for label, f in fields.items():
            from hfnav.planner.policy import descent_directions

            log.log_field(label, problem.cspace, f, descent_directions(f))
            log.log_plan(label, plan_path_xy_m(problem, f, start_xy))
        for ep in episodes:
            log.log_episode(ep.field, ep, scenario.chair)
        if learned_result is not None:
            log.log_learning(name, learned_result, problem.cspace)
        log.send_blueprint(list(fields), learning=[name] if learned_result is not None else [])
    except BaseException:
        log.abort()
        raise
    log.close()

    figures = []
    panels = [
        {"label": f"{label} field", "field": f, "demos": demos_xy_m, "driven": ep.xy_m}
        for (label, f), ep in zip(fields.items(), episodes, strict=True)
    ]
    figures.append(fields_figure(out_dir / f"{name}_fields.png", problem.cspace, panels, title=name))
    if learned_result is not None:
        figures.append(
            learning_figure(out_dir / f"{name}_learning.png", {name: learned_result.curve}, title=f"{name}: learning")
        )

    report = {
        "scenario": name,
        "scenario_file": str(scenario.path),
        "seed": args.seed,
        "grid": {
            "rows": problem.grid.shape[0],
            "cols": problem.grid.shape[1],
            "resolution_m": problem.grid.resolution_m,
            "origin_xy_m": list(problem.grid.origin_xy_m),
            "inflation_m": scenario.grid.inflate_m
            if scenario.grid_only
            else (scenario.grid.inflate_m or scenario.chair.inflation_radius_m),
            "valid_fraction": {label: validity(f).valid_fraction for label, f in fields.items()},
        },
        "learn": _learn_summary(learned_result) if learned_result is not None else None,
        "profile": str(args.profile) if args.profile else None,
        "episodes": [{**ep.metrics(), "realtime_factor": round(ep.realtime_factor, 2)} for ep in episodes],
        "outputs": {"rrd": str(rrd_path), "figures": [str(p) for p in figures]},
    }
    json_path = write_json_atomic(out_dir / f"{name}.json", report)
    _print_run_summary(report, json_path, rrd_path, figures)
    ok = all(ep.reached_goal and ep.collisions == 0 for ep in episodes)
    return 0 if ok else 1


def _print_run_summary(report, json_path, rrd_path, figures) -> None:
    lr = report["learn"]
    print(
        f"scenario {report['scenario']}: grid {report['grid']['rows']}x{report['grid']['cols']} at {report['grid']['resolution_m']} m"
    )
    if lr:
        print(
            f"learned: {lr['evaluations']} evaluations, {lr['seconds']:.2f} s, error {lr['final_error']:.3g}, mean angle error {lr['mean_angle_rad']:.3f} rad"
        )
    head = f"{'field':<9} {'reached':>7} {'collisions':>10} {'time_s':>7} {'length_m':>8} {'clearance_m':>11} {'hausdorff_m':>11}"
    print(head)
    for ep in report["episodes"]:
        h = ep["hausdorff_to_demo_m"]
        print(
            f"{ep['field']:<9} {str(ep['reached_goal']):>7} {ep['collisions']:>10} {ep['time_s']:>7.1f} "
            f"{ep['path_length_m']:>8.2f} {ep['min_clearance_m']:>11.2f} {('-' if h is None else f'{h:.3f}'):>11}"
        )
    print(f"wrote {json_path}")
    print(f"wrote {rrd_path}  (review: rerun {rrd_path})")
    for f in figures:
        print(f"wrote {f}")
    sys.stdout.flush()


# -- teleop -------------------------------------------------------------------------------------
def cmd_teleop(args) -> int:
    import signal

    from hfnav.sim import import_pybullet
    from hfnav.sim.demo_csv import DemoWriter
    from hfnav.sim.planning import problem_for
    from hfnav.sim.rerun_log import RunLog
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.teleop import GamepadInput, GuiInput, ScriptInput, TerminalInput, teleop
    from hfnav.sim.world import World

    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    rrd = out.with_suffix(".rrd")
    check_writable_file(out, force=args.force)
    check_writable_file(rrd, force=True)
    kind = args.input
    source = None
    if kind.startswith("script:"):
        source = ScriptInput(Path(kind[len("script:") :]))
    elif kind == "terminal":
        if not sys.stdin.isatty():
            raise InputError(
                "--input terminal needs a terminal on standard input; use --input script:FILE when scripted"
            )
    elif kind not in ("gui", "gamepad"):
        raise InputError(f"--input must be terminal, gui, gamepad or script:FILE, got '{kind}'")
    if scenario.task.start_xy_m is None:
        raise InputError(f"{scenario.path}: teleop needs [task] start_xy_m")

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    pb = import_pybullet()
    with World(scenario, gui=(kind == "gui")) as world:
        problem = problem_for(scenario, None if scenario.grid_only else world)
        if kind == "terminal":
            source = TerminalInput()
        elif kind == "gui":
            source = GuiInput(pb, world.client)
        elif kind == "gamepad":
            try:
                source = GamepadInput(scenario.chair.max_speed_mps, scenario.chair.max_yaw_rate_radps)
            except OSError as exc:
                raise InputError(str(exc)) from None
        header = {
            "scenario": scenario.name,
            "scenario_file": str(scenario.path),
            "resolution_m": problem.grid.resolution_m,
            "control_rate_hz": scenario.controller.control_rate_hz,
            "physics_rate_hz": 240,
            "seed": args.seed,
            "input": source.describe(),
            "units": "t_s seconds; x_m y_m metres (world, axle midpoint, ground truth); yaw_rad radians; v_mps m/s; omega_radps rad/s",
        }
        log = RunLog(rrd, recording_name=f"teleop-{scenario.name}", live_url=args.live)
        log.log_map(problem.grid, problem.cspace)
        log.log_scene(world.boxes)
        log.log_chair_shape("teleop", scenario.chair)
        log.send_blueprint(["teleop"])
        interactive = kind != "script" and sys.stderr.isatty()

        def status(t_s, st, latch, collisions):
            if interactive and int(t_s * 30) % 6 == 0:
                sys.stderr.write(
                    f"\rt {t_s:6.1f} s  v {latch.v_mps:+.2f} m/s  omega {latch.omega_radps:+.2f} rad/s"
                    f"  at ({st.xy_m[0]:.2f}, {st.xy_m[1]:.2f})  collisions {collisions}   "
                )
                sys.stderr.flush()

        if interactive:
            sys.stderr.write(
                "keys: w/up faster, s/down slower, a/left turn left, d/right turn right, space stop, q quit\n"
            )
        result = None
        try:
            with DemoWriter(out, header, force=args.force) as writer:
                result = teleop(
                    scenario, source, writer, world=world, start_xy_m=np.array(scenario.task.start_xy_m),
                    start_yaw_rad=scenario.task.start_yaw_rad, log=log, max_duration_s=args.max_duration_s,
                    stop_at_goal=args.stop_at_goal, status=status,
                )  # fmt: skip
        except KeyboardInterrupt:
            pass
        finally:
            source.close()
            if interactive:
                sys.stderr.write("\n")
            log.close()
    if result is None:
        print(f"recording interrupted: {out} holds every tick up to the interruption (and {rrd})")
    else:
        print(f"recorded {result.ticks} ticks, {result.time_s:.1f} s, to {out} (and {rrd})")
        print(f"  collisions {result.collisions}, reached goal {result.reached_goal}, ended by {result.end_reason}")
        if result.ticks < 2:
            print("  note: fewer than two poses; learning needs a longer demonstration")
    return 0


# -- bench and sweep ----------------------------------------------------------------------------
def cmd_bench(args) -> int:
    from hfnav.tools.bench import markdown, run_bench

    out = check_writable_file(args.out)
    result = run_bench(args.quick, say=lambda msg: print(msg, flush=True))
    result["seed"] = args.seed
    write_json_atomic(out, result)
    md = out.with_suffix(".md")
    text = markdown(result)
    tmp = md.with_name(f".{md.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, md)
    print(text)
    print(f"wrote {out} and {md}")
    return 0


def cmd_sweep(args) -> int:
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.sweep import aggregate, plan_tasks, run_sweep

    out = check_writable_file(args.out)
    if args.starts < 1 or args.workers < 1:
        raise InputError("--starts and --workers must be at least 1")
    paths = []
    for p in args.scenarios:
        load_scenario(p)  # validate every file before any work
        paths.append(str(Path(p).resolve()))
    if args.ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise InputError("--ray needs Ray: pip install 'hfnav[ray]'") from None
    fields = ("generic", "learned") if args.field == "both" else (args.field,)
    tasks = plan_tasks(paths, args.starts, args.seed, fields)
    bar = Progress("episodes", len(tasks))
    t0 = time.perf_counter()
    try:
        results = run_sweep(tasks, workers=args.workers, ray_address=args.ray, progress=lambda n: bar.update(n))
    finally:
        bar.done()
    wall = time.perf_counter() - t0
    agg = aggregate(results)
    report = {
        "scenarios": paths,
        "starts": args.starts,
        "seed": args.seed,
        "backend": f"ray:{args.ray}" if args.ray else f"processes:{args.workers}",
        "wall_seconds": round(wall, 3),
        "episodes": results,
        "aggregates": agg,
    }
    write_json_atomic(out, report)
    print(f"{'scenario':<14} {'field':<8} {'episodes':>8} {'reach_rate':>10} {'collisions':>10} {'deviation_m':>11}")
    for a in agg:
        print(
            f"{a['scenario']:<14} {a['field']:<8} {a['episodes']:>8} {a['reach_rate']:>10.3f} {a['collisions']:>10} {a['mean_deviation_from_plan_m']:>11.3f}"
        )
    print(f"{len(results)} episodes in {wall:.1f} s; wrote {out}")
    ok = all(a["reach_rate"] == 1.0 and a["collisions"] == 0 for a in agg)
    return 0 if ok else 1
