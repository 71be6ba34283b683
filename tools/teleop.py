"""``hfnav teleop``: drive the chair yourself and record a demonstration CSV (and DEMO.rrd beside it).

With ``--assist safety`` or ``--assist blend`` the chair helps (shared control, see
``hfnav.sim.assist``): every tick then also records the user's and the assist's commands and
the arbitration weight, and the header says ``assist: MODE``. ``hfnav learn`` refuses such a
recording as a demonstration unless given ``--accept-assisted``: it shows the assist's way of
driving as much as the user's.

The recording is written tick by tick under a temporary name and moved into place, with its
``.rrd``, when it ends: by ``q``, the script's end, the duration limit, or an interrupt
(Ctrl-C, SIGTERM, SIGHUP), which ends the recording and keeps what was driven.
"""

from __future__ import annotations

import math
import os
import sys
import urllib.parse
from pathlib import Path

import numpy as np

from hfnav.sim.assist import ASSIST_MODES, AssistSettings
from hfnav.sim.demo_csv import ASSIST_COLUMNS, COLUMNS, DemoWriter
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario, scenario_files
from hfnav.tools.common import InputError, lag_seconds, positive_float, seed, tcp_answers
from hfnav.tools.output import OutputSet

LIVE_DEFAULT = "rerun+http://127.0.0.1:9876/proxy"


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "teleop", help="drive the chair yourself and record a demonstration CSV (and .rrd)", description=__doc__, **kw
    )
    p.add_argument("scenario", type=Path, help="scenario TOML file (its [task] start is where you start)")
    p.add_argument("--out", type=Path, required=True, metavar="DEMO.csv", help="demonstration; DEMO.rrd goes beside it")
    p.add_argument("--input", default="terminal", metavar="SOURCE", help="terminal, gui, gamepad, or script:FILE")
    p.add_argument("--live", nargs="?", const=LIVE_DEFAULT, metavar="URL", help=f"stream to a viewer ({LIVE_DEFAULT})")
    p.add_argument("--force", action="store_true", help="overwrite an existing DEMO.csv and DEMO.rrd")
    p.add_argument("--seed", type=seed, default=0, help="recorded in the header (the simulation is deterministic)")
    p.add_argument("--max-duration-s", type=positive_float, default=600.0, metavar="S", help="end after this long")
    p.add_argument("--stop-at-goal", action="store_true", help="end when the chair is within the goal radius")
    p.add_argument(
        "--assist", choices=ASSIST_MODES, default="off",
        help="shared control: off (you drive), safety (a footprint filter on your command), or blend "
        "(your command blended with the field-tracking controller toward the goal you seem to head for)",
    )  # fmt: skip
    p.add_argument(
        "--profile", type=Path, metavar="P.npz", help="--assist blend: steer by this learned profile (default: generic)"
    )
    add_assist_options(p)


def add_assist_options(p) -> None:
    """The blend's settings a clinician may adjust for one driver."""
    d = AssistSettings()
    p.add_argument(
        "--assist-release-s", type=positive_float, default=d.agreement_time_s, metavar="S",
        help="blend: how long the driver must steer elsewhere before the help lets go (a time constant; longer "
        "helps drivers with slow reactions)",
    )  # fmt: skip
    p.add_argument(
        "--assist-tolerance-rad", type=positive_float, default=d.agreement_rad, metavar="RAD",
        help="blend: disagreement about the heading a second ahead that the help tolerates",
    )  # fmt: skip
    p.add_argument(
        "--assist-max-lag-s", type=lag_seconds, default=d.lag_max_s, metavar="S",
        help="blend: the longest reaction time the help estimates and allows for (0: none; at most 1.2, the "
        "longest for which taking the command back within about a second is tested)",
    )  # fmt: skip
    p.add_argument(
        "--assist-turn-range-radps", type=positive_float, default=None, metavar="RADPS",
        help="blend: the fastest turn the driver's input gives, for a switch, sip-and-puff or head-array "
        "interface with a few fixed commands (the driver is compared with the assist as the input could give "
        "it); default: no limit, as for a joystick or the keys",
    )  # fmt: skip


def assist_settings(args, mode: str) -> AssistSettings:
    """The :class:`AssistSettings` of the command line, in ``mode``."""
    return AssistSettings(
        mode=mode, agreement_time_s=args.assist_release_s, agreement_rad=args.assist_tolerance_rad,
        lag_max_s=args.assist_max_lag_s,
        turn_range_radps=math.inf if args.assist_turn_range_radps is None else args.assist_turn_range_radps,
    )  # fmt: skip


def assist_record(args) -> dict:
    """The blend's settings of the command line, as a recording or a result file states them."""
    return {
        "assist_release_s": args.assist_release_s,
        "assist_tolerance_rad": args.assist_tolerance_rad,
        "assist_max_lag_s": args.assist_max_lag_s,
        **({} if args.assist_turn_range_radps is None else {"assist_turn_range_radps": args.assist_turn_range_radps}),
    }


def live_address(url: str | None) -> str | None:
    """``url`` if a Rerun viewer answers there within 2 s; otherwise one warning and None."""
    if url is None:
        return None
    parsed = urllib.parse.urlparse(url.removeprefix("rerun+"))
    try:
        host, port = parsed.hostname, parsed.port
    except ValueError:
        host = port = None
    if parsed.scheme not in ("http", "https") or not host or not port:
        raise InputError(f"--live: '{url}' is not a Rerun viewer address (expected rerun+http://HOST:PORT/proxy)")
    reason = tcp_answers(host, port)
    if reason is not None:
        print(
            f"hfnav teleop: warning: no Rerun viewer answers at {url} ({reason}); recording to disk only",
            file=sys.stderr,
        )
        return None
    return url


def _source(kind: str, scenario, world):
    from hfnav.sim import import_pybullet
    from hfnav.sim.teleop import GamepadInput, GuiInput, ScriptInput, TerminalInput

    if kind.startswith("script:"):
        return ScriptInput(Path(kind[len("script:") :]))
    if kind == "terminal":
        return TerminalInput()
    if kind == "gui":
        return GuiInput(import_pybullet(), world.client)
    try:
        return GamepadInput(scenario.chair.max_speed_mps, scenario.chair.max_yaw_rate_radps)
    except OSError as exc:
        raise InputError(str(exc)) from None


def main(args) -> int:
    from hfnav.sim.rerun_log import RunLog
    from hfnav.sim.teleop import ScriptInput, teleop
    from hfnav.sim.world import World

    scenario = load_scenario(args.scenario)
    kind = args.input
    if kind == "terminal" and not sys.stdin.isatty():
        raise InputError("--input terminal needs a terminal on standard input; use --input script:FILE when scripted")
    if not (kind.startswith("script:") or kind in ("terminal", "gui", "gamepad")):
        raise InputError(f"--input must be terminal, gui, gamepad or script:FILE, got '{kind}'")
    if kind == "gui" and not os.environ.get("DISPLAY"):
        raise InputError("--input gui needs a display (DISPLAY is not set); use --input terminal over ssh")
    if scenario.task.start_xy_m is None:
        raise InputError(f"{scenario.path}: teleop needs [task] start_xy_m")
    if args.profile is not None and args.assist != "blend":
        raise InputError(f"--profile steers the blend: it needs --assist blend, not --assist {args.assist}")
    profile = None
    if args.profile is not None:
        from hfnav.planner.profile import load_profile

        profile = load_profile(args.profile)
    live = live_address(args.live)
    script = ScriptInput(Path(kind[len("script:") :])) if kind.startswith("script:") else None
    inputs = [*scenario_files(scenario), script.path if script else None, args.profile]
    interrupted = None
    with OutputSet(force=args.force, inputs=inputs) as outputs:
        csv_tmp = outputs.add(args.out)
        rrd_path = args.out.with_suffix(".rrd")
        rrd_tmp = outputs.add(rrd_path)
        with World(scenario, gui=(kind == "gui")) as world:
            # A scene without goals can be driven anywhere; its places are what the assist infers among.
            problem = build_problem(scenario, world=world, places_as_goals=True)
            source = script or _source(kind, scenario, world)
            assistant = None
            if args.assist != "off":
                from hfnav.sim.assist import build_assistant

                assistant = build_assistant(
                    problem, assist_settings(args, args.assist), profile, source=str(args.profile)
                )
            header = {
                "scenario": scenario.name,
                "scenario_file": str(scenario.path),
                "resolution_m": problem.resolution_m,
                "control_rate_hz": scenario.controller.control_rate_hz,
                "physics_rate_hz": 240,
                "seed": args.seed,
                "input": source.describe(),
                "assist": args.assist,
                **(assist_record(args) if args.assist == "blend" else {}),
                **({"assist_field": str(args.profile or "generic")} if args.assist == "blend" else {}),
                **(
                    {
                        "assist_goals": "; ".join(
                            f"{k} ({x:.2f}, {y:.2f})"
                            for k, (x, y) in zip(problem.place_kinds, problem.goal_xy_m, strict=True)
                        )
                    }
                    if problem.place_kinds and args.assist != "off"
                    else {}
                ),
                "units": "t_s seconds; x_m y_m metres (world, axle midpoint, ground truth); yaw_rad radians; "
                "v_mps m/s; omega_radps rad/s",
            }
            interactive = script is None and sys.stderr.isatty()

            margin_m = scenario.controller.footprint_margin_m

            def status(t_s, st, latch, collisions, refused):
                if interactive and int(t_s * 30) % 6 == 0:
                    # While the check holds the chair, why and what gets it out, in place of the
                    # position (the line stays within 80 columns).
                    where = (
                        f"STOPPED: within {margin_m:.2f} m; back up"
                        if refused
                        else f"at ({st.xy_m[0]:.2f}, {st.xy_m[1]:.2f})  collisions {collisions}"
                    )
                    sys.stderr.write(
                        f"\rt {t_s:6.1f} s  v {latch.v_mps:+.2f} m/s  omega {latch.omega_radps:+.2f} rad/s  {where}\x1b[K"
                    )
                    sys.stderr.flush()

            if interactive:
                sys.stderr.write(
                    "keys: w/up faster, s/down slower (below 0, back up), a/left d/right turn, space stop, q quit\n"
                )
            result = None
            with RunLog(rrd_tmp, recording_name=f"teleop-{scenario.name}", live_url=live) as log:
                log.log_map(problem.grid, problem.cspace)
                log.log_scene(world.boxes)
                log.log_chair_shape("teleop", scenario.chair)
                log.send_blueprint(["teleop"], assist=assistant is not None)
                columns = COLUMNS + (ASSIST_COLUMNS if assistant is not None else ())
                try:
                    with DemoWriter(csv_tmp, header, columns) as writer:
                        result = teleop(
                            scenario, source, writer, world=world, start_xy_m=np.array(scenario.task.start_xy_m),
                            start_yaw_rad=scenario.task.start_yaw_rad, log=log, max_duration_s=args.max_duration_s,
                            stop_at_goal=args.stop_at_goal, status=status, assistant=assistant,
                        )  # fmt: skip
                except KeyboardInterrupt as exc:
                    interrupted = exc  # ends the recording; what was driven is kept
                finally:
                    source.close()
                    if interactive:
                        sys.stderr.write("\n")
    if result is None:
        print(f"recording interrupted: {args.out} holds every tick up to the interruption (and {rrd_path})")
        return 128 + getattr(interrupted, "signum", 2)
    print(f"recorded {result.ticks} ticks, {result.time_s:.1f} s, to {args.out} (and {rrd_path})")
    print(f"  collisions {result.collisions}, reached goal {result.reached_goal}, ended by {result.end_reason}")
    if result.refused_s > 0:
        print(
            f"  the footprint check stopped the chair for {result.refused_s:.1f} s in all, where no command near"
            f" yours kept its footprint {margin_m:.2f} m from obstacles"
        )
    if result.ticks < 2:
        print("  note: fewer than two poses; learning needs a longer demonstration")
    return 0
