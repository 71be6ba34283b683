"""``hfnav``: one entry point, one subcommand a verb.

Exit codes: 0 success, 1 a run that completed but failed its task, 2 bad input (one line on
stderr naming the file and the problem, no traceback).
"""

from __future__ import annotations

import argparse
import os
import sys

__all__ = ["main"]


def _add_learning_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--method", choices=("adjoint", "paper"), help="exact adjoint + L-BFGS (default) or the paper's Algorithm 1"
    )
    p.add_argument("--supervision", choices=("tube", "nodes"), help="tube (default) or the paper's path nodes only")
    p.add_argument("--max-evaluations", type=int, metavar="N", help="objective-evaluation budget (paper: iterations)")
    p.add_argument("--max-seconds", type=float, metavar="S", help="wall-time budget of learning, seconds")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hfnav", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="build a scenario, learn from its demos, drive the generic and the learned chair")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory for <name>.rrd, .json and figures")
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice (start jitter)")
    p.add_argument("--profile", metavar="PROFILE.npz", help="drive with this learned profile instead of learning")
    p.add_argument("--no-learn", action="store_true", help="drive the generic field only")
    p.add_argument(
        "--start-jitter-m", type=float, default=0.0, metavar="M", help="random offset of the start, metres (seeded)"
    )
    _add_learning_options(p)

    p = sub.add_parser("learn", help="learn a preference profile from a scenario's demonstrations")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", required=True, metavar="PROFILE.npz", help="where to write the profile")
    p.add_argument("--rrd", metavar="FILE.rrd", help="also log the learning session to this Rerun file")
    p.add_argument("--seed", type=int, default=0, help="seed (learning itself is deterministic)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    p.add_argument(
        "--model",
        choices=("cells", "features"),
        default="cells",
        help="per-cell parameters (default) or a transferable feature model",
    )
    _add_learning_options(p)

    p = sub.add_parser("field", help="compute the harmonic field of a ROS map YAML or an epic PNG")
    p.add_argument("map", help="ROS map_server YAML or epic-encoded PNG (0 obstacle, 255 goal)")
    p.add_argument(
        "--goal-xy-m", type=float, nargs=2, metavar=("X", "Y"), help="goal in world metres (else the PNG's goal pixels)"
    )
    p.add_argument("--inflate-m", type=float, default=0.0, metavar="R", help="C-space inflation radius, metres")
    p.add_argument("--params", metavar="PROFILE.npz", help="learned parameters for this grid")
    p.add_argument(
        "--solver", choices=("direct", "direct-phi", "sor"), default="direct", help="linear solver (default: direct)"
    )
    p.add_argument("--sor-relaxation", type=float, default=1.9, metavar="C", help="SOR relaxation factor in (0, 2)")
    p.add_argument("--sor-residual", type=float, default=1e-13, metavar="R", help="SOR stops below this largest update")
    p.add_argument("--sor-max-sweeps", type=int, default=20000, metavar="N", help="SOR sweep budget")
    p.add_argument("--out", metavar="FIELD.npz", help="write log u and masks to this file")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("teleop", help="drive the chair yourself and record a demonstration CSV (and .rrd)")
    p.add_argument("scenario", help="scenario TOML file (its [task] start is where you start)")
    p.add_argument(
        "--out", required=True, metavar="DEMO.csv", help="demonstration to write; DEMO.rrd is written beside it"
    )
    p.add_argument(
        "--input", default="terminal", metavar="SOURCE", help="terminal (default), gui, gamepad, or script:FILE"
    )
    p.add_argument(
        "--live",
        nargs="?",
        const="rerun+http://127.0.0.1:9876/proxy",
        metavar="URL",
        help="stream to a running Rerun viewer",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing DEMO.csv")
    p.add_argument("--seed", type=int, default=0, help="recorded in the header (the simulation is deterministic)")
    p.add_argument(
        "--max-duration-s", type=float, default=600.0, metavar="S", help="end the recording after this many seconds"
    )
    p.add_argument("--stop-at-goal", action="store_true", help="end when the chair is within the goal radius")

    p = sub.add_parser("bench", help="measure speed and quality side by side; write JSON and Markdown tables")
    p.add_argument("--quick", action="store_true", help="a smoke run of under two minutes")
    p.add_argument("--out", required=True, metavar="FILE.json", help="results; FILE.md gets the README tables")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic maps and random starts")

    p = sub.add_parser("sweep", help="run many episodes in parallel (processes or Ray) and aggregate them")
    p.add_argument("scenarios", nargs="+", help="scenario TOML files")
    p.add_argument("--starts", type=int, default=20, metavar="N", help="random starts per scenario")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="K", help="parallel processes")
    p.add_argument("--field", choices=("generic", "learned", "both"), default="generic", help="which field drives")
    p.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster at ADDRESS ('local' starts one here)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="per-episode metrics and aggregates")

    p = sub.add_parser("scenarios", help="list the shipped scenarios, a line each")
    p.add_argument("dir", nargs="?", help="folder of scenario files (default: the shipped ones)")
    return parser


def _dispatch(args) -> int:
    from hfnav.tools import commands

    handlers = {
        "run": commands.cmd_run,
        "learn": commands.cmd_learn,
        "field": commands.cmd_field,
        "scenarios": commands.cmd_scenarios,
        "teleop": commands.cmd_teleop,
        "bench": commands.cmd_bench,
        "sweep": commands.cmd_sweep,
    }
    return handlers[args.command](args)


def _input_errors() -> tuple[type[BaseException], ...]:
    from hfnav.planner.demos import DemoError
    from hfnav.planner.grid import MapFormatError
    from hfnav.planner.learn import LearningError
    from hfnav.planner.policy import UnreachableError
    from hfnav.planner.profile import ProfileError
    from hfnav.sim.demo_csv import DemoCsvError
    from hfnav.sim.planning import TaskError
    from hfnav.sim.scenario import ScenarioError
    from hfnav.sim.teleop import ScriptError
    from hfnav.tools.common import InputError

    return (
        InputError, ScenarioError, TaskError, DemoCsvError, DemoError, MapFormatError,
        ProfileError, LearningError, UnreachableError, FileExistsError, ScriptError,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    errors = _input_errors()
    try:
        return _dispatch(args)
    except errors as exc:
        print(f"hfnav {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except PermissionError as exc:
        print(f"hfnav {args.command}: error: {exc.filename}: permission denied", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hfnav {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
