"""``hfnav learn``: a preference profile from a scenario's demonstrations."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from hfnav.planner.learn import LearnResult
from hfnav.planner.profile import save_profile
from hfnav.sim.learning import Demonstration, check_reaches_goal, learn_cells, learn_features, load_demos, make_profile
from hfnav.sim.planning import PlanningProblem, build_problem
from hfnav.sim.scenario import Scenario, load_scenario
from hfnav.tools.common import InputError, Progress, positive_float, positive_int, seed
from hfnav.tools.output import OutputSet


def add_learning_options(p) -> None:
    p.add_argument("--method", choices=("adjoint", "paper"), help="exact adjoint + L-BFGS, or the paper's Algorithm 1")
    p.add_argument("--supervision", choices=("tube", "nodes"), help="tube, or the paper's path nodes only")
    p.add_argument("--max-evaluations", type=positive_int, metavar="N", help="objective-evaluation budget")
    p.add_argument("--max-seconds", type=positive_float, metavar="S", help="wall-time budget of learning, seconds")
    p.add_argument(
        "--accept-incomplete",
        action="store_true",
        help="learn from demonstrations that end outside the goal region (with a warning)",
    )


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "learn", help="learn a preference profile from a scenario's demonstrations", description=__doc__, **kw
    )
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--out", type=Path, required=True, metavar="PROFILE.npz", help="where to write the profile")
    p.add_argument("--rrd", type=Path, metavar="FILE.rrd", help="also log the learning session to this Rerun file")
    p.add_argument("--model", choices=("cells", "features"), default="cells", help="per-cell, or a transferable model")
    p.add_argument("--seed", type=seed, default=0, help="seed (learning itself is deterministic)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    add_learning_options(p)


def training_demos(problem: PlanningProblem, args) -> list[Demonstration]:
    """The scenario's training demonstrations, refused if one ends outside the goal region."""
    demos = load_demos(problem, "train")
    if not demos:
        raise InputError(f"{problem.scenario.path}: no [[demos]] to learn from")
    problems = check_reaches_goal(problem, demos)
    if problems and not args.accept_incomplete:
        raise InputError(f"{problems[0]}; pass --accept-incomplete to learn from it anyway")
    for text in problems:
        print(f"hfnav: warning: {text}; learning from it anyway (--accept-incomplete)", file=sys.stderr)
    return demos


def _settings(args, scenario: Scenario):
    spec = scenario.learn
    method = args.method or spec.method
    sup = spec.supervision if not args.supervision else replace(spec.supervision, mode=args.supervision)
    overrides = {"max_evaluations": args.max_evaluations, "max_seconds": args.max_seconds}
    settings = replace(spec.settings, **{k: v for k, v in overrides.items() if v is not None})
    if method == "paper":
        settings = replace(settings, optimizer="gd")
    return method, sup, settings


def learn_cells_with_progress(problem: PlanningProblem, demos: list[Demonstration], args) -> tuple[LearnResult, dict]:
    """Per-cell learning with a progress bar; returns the result and the settings used."""
    method, sup, settings = _settings(args, problem.scenario)
    bar = Progress(f"learning ({method})", settings.max_evaluations)
    try:
        result = learn_cells(
            problem, demos, method=method, supervision=sup, settings=settings,
            progress=lambda n, e: bar.update(n, f"error {e:.3g}"),
        )  # fmt: skip
    finally:
        bar.done()
    return result, {"method": method, "supervision": asdict(sup), "settings": asdict(settings)}


def summary(result: LearnResult) -> dict:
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


def main(args) -> int:
    scenario = load_scenario(args.scenario)
    inputs = [scenario.path, *(d.file for d in scenario.demos)]
    with OutputSet(force=args.force, inputs=inputs) as outputs:
        out = outputs.add(args.out)
        rrd = outputs.add(args.rrd) if args.rrd else None
        problem = build_problem(scenario)
        demos = training_demos(problem, args)
        if args.model == "features":
            fit = learn_features(problem, demos)
            save_profile(out, make_profile(problem, demos, fit, model="linear on local features"))
            info = {"evaluations": fit.evaluations, "seconds": round(fit.seconds, 4), "final_error": fit.final_error}
            info["mean_angle_rad"] = fit.mean_angle_rad
            result = None
        else:
            result, used = learn_cells_with_progress(problem, demos, args)
            save_profile(out, make_profile(problem, demos, result, **used))
            info = summary(result)
        if rrd is not None:
            from hfnav.sim.rerun_log import RunLog

            with RunLog(rrd, recording_name=f"learn-{scenario.name}") as log:
                log.log_map(problem.grid, problem.cspace)
                log.log_demos([d.xy_m for d in demos])
                if result is not None:
                    log.log_learning(scenario.name, result, problem.cspace)
                log.send_blueprint([], learning=[scenario.name] if result is not None else [])
    if args.json:
        print(json.dumps({"scenario": scenario.name, "profile": str(args.out), "model": args.model, **info}))
        return 0
    print(f"learned {scenario.name} ({args.model}): {info['evaluations']} evaluations in {info['seconds']:.2f} s")
    if result is not None:
        print(
            f"  error {info['final_error']:.3g} (threshold reached: {info['reached_threshold']}, {info['stop_reason']})"
        )
        print(
            f"  angle error over {info['supervised_cells']} cells: mean {info['mean_angle_rad']:.4f} rad, "
            f"max {info['max_angle_rad']:.4f} rad"
        )
    else:
        print(f"  error {info['final_error']:.3g}, mean angle error {info['mean_angle_rad']:.4f} rad")
    print(f"  profile: {args.out}")
    return 0
