"""``hfnav run``: build a scenario, learn from its demonstrations, drive the generic and the learned chair.

Writes ``DIR/NAME.json``, ``DIR/NAME.rrd``, the figures ``DIR/NAME_fields.png`` (and
``DIR/NAME_learning.png`` when it learned), and the measured grids as ROS map_server maps
(``DIR/NAME_occupancy.yaml`` and ``DIR/NAME_cspace.yaml``, each with its ``.pgm``; unknown cells
as 205) for RViz or Nav2, all together or none of them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from hfnav.planner.field import solve_field
from hfnav.planner.grid import save_ros_map
from hfnav.planner.policy import descent_directions, validity
from hfnav.planner.profile import load_profile
from hfnav.sim.episode import plan_path_xy_m, run_episode
from hfnav.sim.learning import load_demos
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario, scenario_files
from hfnav.sim.world import World
from hfnav.tools.common import (
    InputError,
    Progress,
    check_writable_dir,
    memory_limit_cells,
    missing_dirs,
    non_negative_float,
    remove_empty_dirs,
    seed,
)
from hfnav.tools.learn import (
    add_learning_options,
    check_learning_options,
    learn_with_progress,
    learning_options_given,
    summary,
    training_demos,
    warn_if_cut_off,
    warn_of_opposite_hands,
)
from hfnav.tools.output import OutputSet, write_json

GRID_LAYERS = ("occupancy", "cspace")  # the measured grid and its C-space, written as ROS maps


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "run", help="build a scenario, learn from its demos, drive the generic and the learned chair",
        description=__doc__, **kw,
    )  # fmt: skip
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder for NAME.rrd, .json, figures")
    p.add_argument("--seed", type=seed, default=0, help="seed of every random choice (the start jitter)")
    p.add_argument("--profile", type=Path, metavar="PROFILE.npz", help="drive with this profile instead of learning")
    p.add_argument("--no-learn", action="store_true", help="drive the generic field only")
    p.add_argument(
        "--start-jitter-m", type=non_negative_float, default=0.0, metavar="M", help="random offset of the start, metres"
    )
    p.add_argument("--force", action="store_true", help="replace this scenario's earlier outputs in DIR")
    add_learning_options(p)


def _start(problem, demos) -> tuple[np.ndarray, float]:
    if demos:
        return demos[0].xy_m[0], demos[0].start_yaw_rad
    if problem.start_xy_m is not None:
        return problem.start_xy_m, problem.start_yaw_rad
    raise InputError(f"{problem.scenario.path}: no start: give [task] start_xy_m or a demonstration")


def main(args) -> int:
    created = missing_dirs(args.out)
    try:
        return _main(args)
    except BaseException:
        remove_empty_dirs(created)  # a failed run leaves no empty folders behind
        raise


def check_run_options(args) -> None:
    """Refuse, before anything is loaded, options that a run which does not learn would ignore."""
    if args.profile and args.no_learn:
        raise InputError("--profile drives that profile, --no-learn the generic field alone: give one of them")
    given = learning_options_given(args)
    if given and (args.profile or args.no_learn):
        why = "--profile drives a profile learned before" if args.profile else "--no-learn learns nothing"
        raise InputError(f"{given[0]} sets how to learn, and {why}")
    check_learning_options(args)


def _main(args) -> int:
    from hfnav.sim.rerun_log import RunLog
    from hfnav.tools.figures import fields_figure, learning_figure

    check_run_options(args)
    scenario = load_scenario(args.scenario)
    if not scenario.train_demos and (given := learning_options_given(args)):
        raise InputError(f"{given[0]} sets how to learn, and {scenario.path} has no demonstration to learn from")
    out_dir = check_writable_dir(args.out)
    name = scenario.name
    learns = not args.profile and not args.no_learn and bool(scenario.train_demos)
    inputs = [*scenario_files(scenario), args.profile]
    with OutputSet(force=args.force, inputs=inputs, inside=out_dir) as outputs:
        paths = {"json": out_dir / f"{name}.json", "rrd": out_dir / f"{name}.rrd"}
        paths["fields"] = out_dir / f"{name}_fields.png"
        for layer in GRID_LAYERS:
            paths[f"{layer}_yaml"] = out_dir / f"{name}_{layer}.yaml"
            paths[f"{layer}_pgm"] = out_dir / f"{name}_{layer}.pgm"
        if learns:
            paths["learning"] = out_dir / f"{name}_learning.png"
        tmp = {key: outputs.add(path) for key, path in paths.items()}
        with World(scenario) as world:
            problem = build_problem(scenario, world=world, max_cells=memory_limit_cells(args.max_memory_gb))
            boxes = world.boxes
        rng = np.random.default_rng(args.seed)
        generic = solve_field(problem.cspace.occupied, problem.goal)
        fields = {"generic": generic}
        learned, profile, learn_info, scored_role = None, None, None, "train"
        if learns:
            demos = training_demos(problem, args)
            learned = learn_with_progress([(problem, demos)], args)
            learn_info = summary(learned, [(problem, demos)])
            warn_if_cut_off(learn_info)
            warn_of_opposite_hands(learn_info, args.model)
            profile = learned.profile
        else:
            # Score against the scenario's demonstrations; a held-out one where there is no other.
            demos = load_demos(problem, "train")
            if not demos:
                demos, scored_role = load_demos(problem, "heldout"), "heldout"
            profile = load_profile(args.profile) if args.profile else None
            warn_if_for_another_goal(args.profile, profile, problem)
        if profile is not None:
            params = problem.profile_params(profile, source=str(args.profile or scenario.path))
            fields[_profile_label(args.profile, profile)] = solve_field(problem.cspace.occupied, problem.goal, params)
        start_xy, start_yaw = _start(problem, demos)
        jitter = float(args.start_jitter_m)
        if jitter > 0:
            start_xy = np.asarray(start_xy) + rng.uniform(-jitter, jitter, 2)
        problem.check_start(start_xy)

        demo_xy = demos[0].xy_m if demos else None
        bar = Progress("driving", len(fields), unit=" episodes")
        episodes = []
        try:
            for k, (label, f) in enumerate(fields.items()):
                ep = run_episode(
                    problem, f, label=label, start_xy_m=start_xy, start_yaw_rad=start_yaw, demo_xy_m=demo_xy,
                    progress=lambda frac, k=k, lab=label: bar.update(k + frac, lab),
                )  # fmt: skip
                episodes.append(ep)
        finally:
            bar.done()

        with RunLog(tmp["rrd"], recording_name=f"run-{name}") as log:
            log.log_map(problem.grid, problem.cspace)
            log.log_scene(boxes)
            log.log_demos([d.xy_m for d in demos])
            for label, f in fields.items():
                log.log_field(label, problem.cspace, f, descent_directions(f))
                log.log_plan(label, plan_path_xy_m(problem, f, start_xy))
            for ep in episodes:
                log.log_episode(ep.field, ep, scenario.chair)
            if learned is not None:
                log.log_learning(name, learned, problem.cspace)
            log.send_blueprint(list(fields), learning=[name] if learned is not None else [])
        panels = [
            {"label": f"{label} field", "field": f, "demos": [d.xy_m for d in demos], "driven": ep.xy_m}
            for (label, f), ep in zip(fields.items(), episodes, strict=True)
        ]
        fields_figure(tmp["fields"], problem.cspace, panels, title=name)
        for layer, grid in zip(GRID_LAYERS, (problem.grid, problem.cspace), strict=True):
            save_ros_map(grid, tmp[f"{layer}_yaml"], tmp[f"{layer}_pgm"], image_name=paths[f"{layer}_pgm"].name)
        if learned is not None:
            learning_figure(tmp["learning"], {name: learned.curve}, title=f"{name}: learning")
        report = {
            "scenario": name,
            "scenario_file": str(scenario.path),
            "seed": args.seed,
            "grid": {
                "rows": problem.grid.shape[0],
                "cols": problem.grid.shape[1],
                "resolution_m": problem.resolution_m,
                "origin_xy_m": list(problem.grid.origin_xy_m),
                "inflation_m": problem.inflation_m,
                "valid_fraction": {label: validity(f).valid_fraction for label, f in fields.items()},
            },
            "learn": learn_info,
            "scored_against": {"demo": demos[0].label, "role": scored_role} if demos else None,
            "profile": {"file": str(args.profile), "kind": profile.kind, "label": _profile_label(args.profile, profile)}
            if args.profile
            else None,
            "episodes": [{**ep.metrics(), "realtime_factor": round(ep.realtime_factor, 2)} for ep in episodes],
            "outputs": {key: str(path) for key, path in paths.items()},
        }
        write_json(tmp["json"], report)
    _print_summary(report, paths)
    return 0 if all(ep.reached_goal and ep.collisions == 0 for ep in episodes) else 1


def warn_if_for_another_goal(path, profile, problem) -> None:
    """Warn when a ``cells-axis`` profile, eq. 2's weights for the goal it was learned for, is
    driven to another goal (where it may do worse than the generic field)."""
    learned_for = None if profile is None else profile.provenance.get("goal_cells")
    if profile is None or profile.kind != "cells-axis" or learned_for is None:
        return
    if sorted(learned_for) != [int(c) for c in np.flatnonzero(problem.goal)]:
        print(
            f"hfnav: warning: {path} is a 'cells-axis' profile learned for another goal; its weights hold for "
            "that goal only (the kinds 'cells' and 'features' hold for any goal)",
            file=sys.stderr,
        )


def _profile_label(path, profile) -> str:
    """The row of a profile's drive: ``learned`` (learned here, or a per-cell profile of this map)
    or ``transfer`` (a features profile brought from elsewhere)."""
    return "transfer" if path and profile.kind.startswith("features") else "learned"


def _print_summary(report: dict, paths: dict) -> None:
    grid, lr, prof = report["grid"], report["learn"], report["profile"]
    print(f"scenario {report['scenario']}: grid {grid['rows']}x{grid['cols']} at {grid['resolution_m']} m")
    if prof:
        print(f"profile {prof['file']}: a '{prof['kind']}' profile, driven as '{prof['label']}'")
    if lr:
        print(
            f"learned: {lr['evaluations']} evaluations, {lr['seconds']:.2f} s, error {lr['final_error']:.3g}, "
            f"mean angle error {lr['mean_angle_rad']:.3f} rad"
        )
    print(
        f"{'field':<9} {'reached':>7} {'end':>9} {'collisions':>10} {'time_s':>7} {'length_m':>8} "
        f"{'clearance_m':>11} {'hausdorff_m':>11}"
    )
    for ep in report["episodes"]:
        h = ep["hausdorff_to_demo_m"]
        print(
            f"{ep['field']:<9} {str(ep['reached_goal']):>7} {ep['end_reason']:>9} {ep['collisions']:>10} "
            f"{ep['time_s']:>7.1f} {ep['path_length_m']:>8.2f} {ep['min_clearance_m']:>11.2f} "
            f"{('-' if h is None else f'{h:.3f}'):>11}"
        )
    if report["scored_against"]:
        held = " (held out: never learned from)" if report["scored_against"]["role"] == "heldout" else ""
        print(f"hausdorff_m: the largest distance between the drive and {report['scored_against']['demo']}{held}")
    rerun = Path(sys.executable).parent / "rerun"
    for key, path in paths.items():
        hint = f"  (review: {rerun if rerun.exists() else 'rerun'} {path})" if key == "rrd" else ""
        print(f"wrote {path}{hint}")
    sys.stdout.flush()
