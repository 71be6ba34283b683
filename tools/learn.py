"""``hfnav learn``: a preference profile from a scenario's demonstrations."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from hfnav.planner.profile import KINDS, save_profile
from hfnav.planner.travel_fit import TravelFitSettings
from hfnav.sim.learning import (
    Demonstration,
    Learned,
    check_reaches_goal,
    default_supervision,
    demo_hand,
    disagreeing_hands,
    learn_profile,
    load_demos,
    recorded_hand,
)
from hfnav.sim.planning import PlanningProblem, build_problem
from hfnav.sim.scenario import load_scenario, scenario_files
from hfnav.tools.common import InputError, Progress, memory_limit_cells, positive_float, positive_int, seed
from hfnav.tools.output import OutputSet

MODEL_HELP = (
    "cells: a per-cell drift in the frame of travel (this map, any goal); features: a direction-aware "
    "model on local features (any map, any heading); cells-axis: eq. 2 per cell as the paper learns it "
    "(this map and goal); features-axis: the axis-bound feature model (a baseline)"
)


def add_learning_options(p) -> None:
    p.add_argument("--model", choices=KINDS, default="cells", help=MODEL_HELP)
    p.add_argument(
        "--method",
        choices=("adjoint", "paper"),
        help="cells-axis only: exact adjoint + L-BFGS, or the paper's Algorithm 1",
    )
    p.add_argument("--supervision", choices=("tube", "nodes"), help="tube, or the paper's path nodes only")
    p.add_argument(
        "--handed",
        choices=("yes", "no"),
        help="cells and features: whether the preference keeps a hand whichever way the chair travels "
        "('keep right': yes) or a side of the place ('a wide berth', 'follow the wall I am beside': no); "
        "overrides the scenarios' [learn] handed",
    )
    p.add_argument(
        "--max-evaluations",
        type=positive_int,
        metavar="N",
        help="objective-evaluation budget of cells, features and cells-axis (a scenario's [learn.optimizer] and "
        "[learn.supervision] set cells-axis only: cells and features fit by their own settings, chosen on "
        "validation cases; features-axis, a fixed baseline, takes no budget)",
    )
    p.add_argument("--max-seconds", type=positive_float, metavar="S", help="wall-time budget of learning, seconds")
    p.add_argument(
        "--max-memory-gb", type=positive_float, metavar="G", help="memory a solve may use (default: what is available)"
    )
    p.add_argument(
        "--accept-incomplete",
        action="store_true",
        help="learn from demonstrations that end outside the goal region (with a warning)",
    )
    p.add_argument(
        "--accept-assisted",
        action="store_true",
        help="learn from recordings made with teleop --assist (with a warning)",
    )


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "learn", help="learn a preference profile from a scenario's demonstrations", description=__doc__, **kw
    )
    p.add_argument("scenarios", nargs="+", type=Path, help="scenario TOML files: one profile from all their demos")
    p.add_argument("--out", type=Path, required=True, metavar="PROFILE.npz", help="where to write the profile")
    p.add_argument("--rrd", type=Path, metavar="FILE.rrd", help="also log the learning session to this Rerun file")
    p.add_argument("--seed", type=seed, default=0, help="seed (learning itself is deterministic)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    add_learning_options(p)


def training_demos(problem: PlanningProblem, args) -> list[Demonstration]:
    """The scenario's training demonstrations, refused if one ends outside the goal region."""
    demos = load_demos(problem, "train")
    if not demos:
        held = sum(d.role == "heldout" for d in problem.scenario.demos)
        what = (
            f'its [[demos]] ({held}) are all role = "heldout" (scored, never learned from)'
            if held
            else "no [[demos]] to learn from"
        )
        raise InputError(f"{problem.scenario.path}: {what}")
    assisted = [d for d in demos if d.recording is not None and d.recording.assist != "off"]
    for d in assisted:
        text = (
            f"{d.label}: recorded with teleop --assist {d.recording.assist}, so it shows the assist's way of "
            "driving as much as the user's"
        )
        if not args.accept_assisted:
            raise InputError(f"{text}; pass --accept-assisted to learn from it anyway")
        print(f"hfnav: warning: {text}; learning from it anyway (--accept-assisted)", file=sys.stderr)
    problems = check_reaches_goal(problem, demos)
    if problems and not args.accept_incomplete:
        raise InputError(f"{problems[0]}; pass --accept-incomplete to learn from it anyway")
    for text in problems:
        print(f"hfnav: warning: {text}; learning from it anyway (--accept-incomplete)", file=sys.stderr)
    return demos


def learning_options_given(args) -> list[str]:
    """The options of :func:`add_learning_options` given other than at their defaults, as ``--name``."""
    parser = argparse.ArgumentParser(add_help=False)
    add_learning_options(parser)
    defaults = vars(parser.parse_args([]))
    defaults.pop("max_memory_gb")  # a limit on every solve, learning or not
    return [f"--{key.replace('_', '-')}" for key, value in defaults.items() if getattr(args, key) != value]


def check_learning_options(args) -> None:
    """Refuse options that do not apply to ``--model``, before anything is loaded or built."""
    if args.method and args.model != "cells-axis":
        raise InputError(f"--method {args.method} applies to --model cells-axis only")
    if args.handed and args.model not in ("cells", "features"):
        raise InputError(f"--handed applies to --model cells and features only, not {args.model}")


def _overrides(args, problem: PlanningProblem) -> dict:
    """Keyword arguments of :func:`learn_profile` from the command line and the first scenario."""
    spec = problem.scenario.learn
    check_learning_options(args)
    method = args.method or spec.method
    base = spec.supervision if args.model == "cells-axis" else default_supervision(args.model)
    sup = replace(base, mode=args.supervision) if args.supervision else None
    budgets = {
        k: v
        for k, v in {"max_evaluations": args.max_evaluations, "max_seconds": args.max_seconds}.items()
        if v is not None
    }
    if budgets and args.model == "features-axis":
        raise InputError("--max-evaluations and --max-seconds do not apply to --model features-axis (a fixed baseline)")
    settings = replace(spec.settings, **budgets)
    if method == "paper":
        settings = replace(settings, optimizer="gd")
    out = {
        "method": method,
        "supervision": sup or (spec.supervision if args.model == "cells-axis" else None),
        "settings": settings,
        "handed": {"yes": True, "no": False}.get(args.handed),
    }
    if args.model in ("features", "cells"):
        # The direction-aware fits have their own optimiser settings; the budgets apply to them.
        travel = TravelFitSettings()
        name = _FIT_SETTINGS[args.model]
        out["travel"] = replace(travel, **{name: replace(getattr(travel, name), **budgets)})
    return out


_FIT_SETTINGS = {"features": "learn", "cells": "cells_learn"}  # the TravelFitSettings field of each kind


def _budget(kw: dict, model: str) -> int:
    """The evaluation budget the fit of ``model`` runs under, for the progress bar."""
    if "travel" in kw:
        return getattr(kw["travel"], _FIT_SETTINGS[model]).max_evaluations
    return kw["settings"].max_evaluations


def learn_with_progress(items: list[tuple[PlanningProblem, list[Demonstration]]], args) -> Learned:
    """:func:`learn_profile` with a progress bar and the command line's settings."""
    kw = _overrides(args, items[0][0])
    bar = Progress(f"learning ({args.model})", _budget(kw, args.model))
    try:
        return learn_profile(items, args.model, progress=lambda n, e: bar.update(n, f"error {e:.3g}"), **kw)
    finally:
        bar.done()


def summary(learned: Learned, items: list[tuple[PlanningProblem, list[Demonstration]]]) -> dict:
    """What ``hfnav learn`` reports: how the fit went, and each demonstration's hand (the share of
    its way with the nearest obstacle on its right, :func:`demo_hand`; None near no obstacle)."""
    hands = [(d.label, demo_hand(p, d.xy_m)) for p, demos in items for d in demos]
    return {
        "model": learned.profile.kind,
        "evaluations": learned.evaluations,
        "seconds": round(learned.seconds, 4),
        "final_error": learned.final_error,
        "converged": learned.converged,
        "mean_angle_rad": learned.mean_angle_rad,
        "supervised_cells": learned.n_supervised,
        "stop_reason": learned.stop_reason,
        "handed": learned.profile.provenance.get("handed"),
        "hands": [{"demo": k, "right_share": recorded_hand(v)} for k, v in hands],
    }


def warn_if_cut_off(info: dict) -> None:
    """Warn on standard error when a budget, not convergence, ended the fit."""
    if info["converged"] or info["stop_reason"] not in ("evaluations", "seconds"):
        return
    budget = f"{info['evaluations']} evaluations" if info["stop_reason"] == "evaluations" else "its time budget"
    print(
        f"hfnav: warning: learning stopped at {budget} before it converged (error {info['final_error']:.3g}); "
        "--max-evaluations or --max-seconds gives it more",
        file=sys.stderr,
    )


def warn_of_opposite_hands(info: dict, model: str) -> None:
    """Warn on standard error when a direction-aware profile is learned from drives of opposite
    hands, unless it is declared not handed (a mirror-equivariant model keeps either): a handed
    fit cannot keep both, so it averages them."""
    hands = [(h["demo"], h["right_share"]) for h in info["hands"] if h["right_share"] is not None]
    pair = disagreeing_hands(hands)
    if model not in ("cells", "features") or info["handed"] is False or pair is None:
        return
    (right, r), (left, q) = pair
    if info["handed"] is None:
        advice = (
            "if the preference is a side of the place (a wall followed, a berth given), say so with --handed no "
            "or [learn] handed = false; if it is a hand (keep right), check the drive that reads the other way"
        )
    else:
        advice = "it is declared handed: check the drive that reads the other way, or learn the two apart"
    print(
        f"hfnav: warning: {right} keeps its nearest obstacle on its right for {r:.0%} of the way, "
        f"{left} for {q:.0%}: one handed profile cannot keep both; {advice}",
        file=sys.stderr,
    )


def main(args) -> int:
    check_learning_options(args)
    scenarios = [load_scenario(p) for p in args.scenarios]
    inputs = [p for sc in scenarios for p in scenario_files(sc)]
    with OutputSet(force=args.force, inputs=inputs) as outputs:
        out = outputs.add(args.out)
        rrd = outputs.add(args.rrd) if args.rrd else None
        items = []
        for sc in scenarios:
            problem = build_problem(sc, max_cells=memory_limit_cells(args.max_memory_gb))
            items.append((problem, training_demos(problem, args)))
        learned = learn_with_progress(items, args)
        save_profile(out, learned.profile)
        info = summary(learned, items)
        if rrd is not None:
            from hfnav.sim.rerun_log import RunLog

            problem, demos = items[0]
            name = problem.scenario.name
            with RunLog(rrd, recording_name=f"learn-{name}") as log:
                log.log_map(problem.grid, problem.cspace)
                log.log_demos([d.xy_m for _, demos in items[:1] for d in demos])
                log.log_learning(name, learned, problem.cspace)
                log.send_blueprint([], learning=[name])
    names = ", ".join(sc.name for sc in scenarios)
    warn_if_cut_off(info)
    warn_of_opposite_hands(info, args.model)
    if args.json:
        print(json.dumps({"scenarios": [sc.name for sc in scenarios], "profile": str(args.out), **info}))
        return 0
    print(
        f"learned a '{args.model}' profile from {names}: {info['evaluations']} evaluations in {info['seconds']:.2f} s"
    )
    print(
        f"  error {info['final_error']:.3g} ({info['stop_reason'].replace('_', ' ')}), mean angle error {info['mean_angle_rad']:.4f} rad"
    )
    said = {True: "; declared handed", False: "; declared not handed"}.get(info["handed"], "")
    where = " (about the demonstrations, and the background)" if args.model in ("cells", "features") else ""
    print(f"  over {info['supervised_cells']} supervised cells{where}{said}; profile: {args.out}")
    if args.rrd:
        print(f"  Rerun log: {args.rrd}")
    shares = ", ".join(
        f"{h['demo']} {'-' if h['right_share'] is None else format(h['right_share'], '.0%')}" for h in info["hands"]
    )
    print(f"  nearest obstacle on the right for: {shares} of the way")
    return 0
