"""``hfnav assist-eval``: shared control evaluated with a simulated impaired driver.

From each start, the driver (``--user``: tremor, delay, switch or drift, at ``--severity`` 0 to
1; see ``hfnav.sim.users``) drives the scenario's goal once per condition: the ideal driver
(the reference time), unassisted, ``safety``, ``blend`` on the generic field, and ``blend`` on
the learned profile (``--profile``, or a per-cell profile learned from the scenario's
demonstrations; the condition is left out, with a note, when there is neither). The first start
is the scenario's own ``[task]`` start where it has one, the others random (``--seed``). Writes
FILE.json: every episode's metrics and a summary per condition.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from hfnav.sim.assist_eval import CONDITIONS
from hfnav.sim.users import USER_MODELS
from hfnav.tools.common import InputError, Progress, number_type, positive_int, seed
from hfnav.tools.output import OutputSet, write_json
from hfnav.tools.teleop import add_assist_options, assist_record, assist_settings

severity = number_type(float, lambda v: 0.0 <= v <= 1.0, "must be between 0 and 1", "severity")
MAX_STARTS = 1000


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "assist-eval", help="evaluate shared control with a simulated impaired driver", description=__doc__, **kw
    )
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--user", choices=USER_MODELS[1:], required=True, help="the driver's impairment")
    p.add_argument("--severity", type=severity, default=1.0, help="0 (the ideal driver) to 1")
    p.add_argument("--starts", type=positive_int, default=20, metavar="N", help=f"start poses (at most {MAX_STARTS})")
    p.add_argument("--seed", type=seed, default=0, help="seed of the random starts and of the drivers")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.json", help="episodes and summary")
    p.add_argument("--profile", type=Path, metavar="P.npz", help="the learned profile for blend-learned")
    p.add_argument("--force", action="store_true", help="overwrite an existing FILE.json")
    add_assist_options(p)


def main(args) -> int:
    from hfnav.planner.profile import load_profile
    from hfnav.sim.assist_eval import evaluate_users, summarize
    from hfnav.sim.episode import random_starts
    from hfnav.sim.learning import learn_profile, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario, scenario_files

    if args.starts > MAX_STARTS:
        raise InputError(f"--starts: at most {MAX_STARTS}, got {args.starts}")
    scenario = load_scenario(args.scenario)
    with OutputSet(force=args.force, inputs=[*scenario_files(scenario), args.profile]) as outputs:
        tmp = outputs.add(args.out)
        problem = build_problem(scenario)
        demos = load_demos(problem, "train")
        profile, profile_source = None, None
        if args.profile is not None:
            profile, profile_source = load_profile(args.profile), str(args.profile)
        elif demos:
            profile, profile_source = (
                learn_profile([(problem, demos)], "cells").profile,
                f"learned from {scenario.path}",
            )
        conditions = CONDITIONS if profile is not None else CONDITIONS[:-1]
        if profile is None:
            print(f"note: {scenario.path} has no demonstration and no --profile was given: no blend-learned runs")
        rng = np.random.default_rng(args.seed)
        starts = []
        if problem.start_xy_m is not None:
            starts.append((problem.start_xy_m, problem.start_yaw_rad))
        starts += random_starts(problem, args.starts - len(starts), rng) if args.starts > len(starts) else []
        bar = Progress("driving", len(starts) * len(conditions), unit=" episodes")
        try:
            rows = evaluate_users(
                problem, user=args.user, severity=args.severity, starts=starts, seed=args.seed, profile=profile,
                demo_xy_m=demos[0].xy_m if demos and problem.start_xy_m is not None else None,
                conditions=conditions, progress=lambda k, n: bar.update(k), settings=assist_settings(args, "off"),
            )  # fmt: skip
        finally:
            bar.done()
        summary = summarize(rows)
        write_json(
            tmp,
            {
                "scenario": scenario.name,
                "scenario_file": str(scenario.path),
                "user": args.user,
                "severity": args.severity,
                "seed": args.seed,
                "starts": [{"xy_m": list(map(float, xy)), "yaw_rad": float(yaw)} for xy, yaw in starts],
                "profile": profile_source,
                **assist_record(args),
                "summary": summary,
                "episodes": rows,
            },
        )
    print(f"{scenario.name}: {args.user} driver at severity {args.severity:g}, {len(starts)} starts")
    print(
        f"{'condition':<14} {'success':>7} {'reached':>7} {'collisions':>10} {'time/ideal':>10} {'disagree':>8}"
        f" {'refused_s':>9}"
    )
    for cond, s in summary.items():
        ratio = s["median_time_ratio_to_ideal"]
        print(
            f"{cond:<14} {s['success_rate']:>7.0%} {s['reached_rate']:>7.0%} {s['mean_collisions']:>10.2f} "
            f"{('-' if ratio is None else f'{ratio:.2f}'):>10} {s['mean_disagreement']:>8.0%} {s['mean_refused_s']:>9.1f}"
        )
    print(f"wrote {args.out}")
    sys.stdout.flush()
    return 0
