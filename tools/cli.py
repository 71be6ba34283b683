"""hfnav: one entry point, one subcommand a verb (each in its own module under tools/).

Exit codes: 0 success; 1 a run that completed but failed its task; 2 bad input (one line on
stderr naming the file and the problem, no traceback, nothing written); 130, 143 or 129
interrupted by SIGINT, SIGTERM or SIGHUP (nothing half-written is left behind).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

__all__ = ["main"]

DESCRIPTION = (
    "hfnav: preference-learning harmonic-function navigation for a simulated powered wheelchair.\n"
    "Run scenarios headless, learn a user's preferences from driven demonstrations, record them by teleop."
)
COMMANDS = ("run", "learn", "field", "teleop", "assist-eval", "transform", "bench", "sweep", "scenarios")
EXIT_CODES = """exit codes:
  0    success
  1    the run completed but failed its task (a chair did not reach the goal, or collided)
  2    bad input: one line on stderr names the file and the problem; nothing is written
  130  interrupted (SIGINT); 143 SIGTERM; 129 SIGHUP: nothing half-written is left behind"""


class Interrupted(KeyboardInterrupt):
    """Raised by the SIGTERM and SIGHUP handlers, so every cleanup path of SIGINT runs."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _on_signal(signum, frame):
    raise Interrupted(signum)


def _version() -> str:
    try:
        return version("hfnav")
    except PackageNotFoundError:
        return "unknown (not installed)"


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line on stderr and exit code 2, like every other input error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Shows each option's default (where it has one worth showing) and keeps the epilog's layout."""

    def _format_text(self, text: str) -> str:
        return super()._format_text(text.replace("``", ""))  # docstrings' literal markup

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        hidden = default is None or default is False or default == argparse.SUPPRESS
        if "%(default)" in text or hidden or action.nargs == 0:
            return text
        if isinstance(default, (list, tuple)) and not default:
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hfnav", description=DESCRIPTION, epilog=EXIT_CODES, formatter_class=_Formatter)
    parser.add_argument("--version", action="version", version=f"hfnav {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        import_module(f"hfnav.tools.{name.replace('-', '_')}").add_parser(
            sub, formatter_class=_Formatter, epilog=EXIT_CODES
        )
    return parser


def input_errors() -> tuple[type[BaseException], ...]:
    """The exception types a command reports as one line and exit code 2: bad input, not bugs."""
    from hfnav.planner.demos import DemoError
    from hfnav.planner.grid import MapFormatError
    from hfnav.planner.learn import LearningError
    from hfnav.planner.policy import UnreachableError
    from hfnav.planner.profile import ProfileError
    from hfnav.sim.demo_csv import DemoCsvError
    from hfnav.sim.planning import TaskError
    from hfnav.sim.scenario import ScenarioError
    from hfnav.sim.sweep import SweepError
    from hfnav.sim.tables import TableError
    from hfnav.sim.teleop import ScriptError
    from hfnav.tools.common import InputError

    return (
        InputError, ScenarioError, TaskError, DemoCsvError, DemoError, MapFormatError,
        ProfileError, LearningError, UnreachableError, FileExistsError, ScriptError, TableError, SweepError,
    )  # fmt: skip


def _run(args) -> int:
    """The command, with input errors as one line and exit code 2."""
    errors = input_errors()
    try:
        return import_module(f"hfnav.tools.{args.command.replace('-', '_')}").main(args)
    except errors as exc:
        # Always one line, even if a message quotes text from a file that held a line break.
        message = " ".join(str(exc).split("\n")).replace("\r", " ")
        print(f"hfnav {args.command}: error: {message}", file=sys.stderr)
        return 2
    except PermissionError as exc:
        print(f"hfnav {args.command}: error: {exc.filename}: permission denied", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = {signum: signal.signal(signum, _on_signal) for signum in (signal.SIGTERM, signal.SIGHUP)}
    try:
        with warnings.catch_warnings(record=True) as held:
            # Held back so that an input error stays exactly one line; shown after a finished run.
            warnings.simplefilter("always")
            code = _run(args)
        if code != 2:
            for message, category in dict.fromkeys((str(w.message), w.category.__name__) for w in held):
                print(f"hfnav {args.command}: warning: {category}: {message}", file=sys.stderr)
        return code
    except Interrupted as exc:
        print(f"hfnav {args.command}: interrupted ({exc}); nothing was written", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(f"hfnav {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


if __name__ == "__main__":
    sys.exit(main())
