"""``hfnav sweep``: many episodes from seeded random starts, in parallel processes or on Ray."""

from __future__ import annotations

import os
import time
from pathlib import Path

from hfnav.sim.scenario import load_scenario, scenario_files
from hfnav.tools.common import InputError, Progress, positive_int, seed, tcp_answers
from hfnav.tools.output import OutputSet, write_json


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "sweep", help="run many episodes in parallel (processes or Ray) and aggregate them", description=__doc__, **kw
    )
    p.add_argument("scenarios", nargs="+", type=Path, help="scenario TOML files")
    p.add_argument("--starts", type=positive_int, default=20, metavar="N", help="random starts per scenario")
    p.add_argument("--seed", type=seed, default=0, help="seed of the random starts")
    p.add_argument(
        "--workers", type=positive_int, default=os.cpu_count() or 1, metavar="K", help="parallel processes (<= cores)"
    )
    p.add_argument("--oversubscribe", action="store_true", help="allow more workers than cores")
    p.add_argument("--field", choices=("generic", "learned", "both"), default="generic", help="which field drives")
    p.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster at ADDRESS ('local' starts one here)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.json", help="per-episode metrics and aggregates")
    p.add_argument("--force", action="store_true", help="overwrite an existing FILE.json")


def main(args) -> int:
    from hfnav.sim.sweep import aggregate, plan_tasks, run_sweep

    cores = os.cpu_count() or 1
    if args.workers > cores and not args.oversubscribe:
        raise InputError(f"--workers {args.workers} is more than this machine's {cores} cores; pass --oversubscribe")
    scenarios = [load_scenario(p) for p in args.scenarios]  # validate every file before any work
    paths = [str(sc.path.resolve()) for sc in scenarios]
    if args.ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise InputError("--ray needs Ray: pip install 'hfnav[ray]'") from None
        if args.ray != "local":
            host, sep, port = args.ray.removeprefix("ray://").rpartition(":")
            if not sep or not host or not port.isdigit():
                raise InputError(f"--ray: '{args.ray}' is not an address (HOST:PORT, ray://HOST:PORT or local)")
            reason = tcp_answers(host.strip("[]"), int(port))
            if reason is not None:
                raise InputError(f"--ray: nothing answers at {args.ray} ({reason})")
    with OutputSet(force=args.force, inputs=[f for sc in scenarios for f in scenario_files(sc)]) as outputs:
        out = outputs.add(args.out)
        fields = ("generic", "learned") if args.field == "both" else (args.field,)
        tasks = plan_tasks(paths, args.starts, args.seed, fields)
        bar = Progress("episodes", len(tasks))
        t0 = time.perf_counter()
        try:
            results = run_sweep(tasks, workers=args.workers, ray_address=args.ray, progress=bar.update)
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
        write_json(out, report)
    print(f"{'scenario':<14} {'field':<8} {'episodes':>8} {'reach_rate':>10} {'collisions':>10} {'deviation_m':>11}")
    for a in agg:
        print(
            f"{a['scenario']:<14} {a['field']:<8} {a['episodes']:>8} {a['reach_rate']:>10.3f} {a['collisions']:>10} "
            f"{a['mean_deviation_from_plan_m']:>11.3f}"
        )
    print(f"{len(results)} episodes in {wall:.1f} s; wrote {args.out}")
    return 0 if all(a["reach_rate"] == 1.0 and a["collisions"] == 0 for a in agg) else 1
