"""hfnav transform: a scenario rotated with its demonstrations (and its map), as a new scenario.

Rotation keeps handedness: a rotated keep-right demonstration is still keep-right. The new
NEW.toml is written with the rotated demonstrations beside it (NEW_<demo>.csv) and, for a
scene on a ROS map, the rotated map (NEW_map.yaml and .pgm), all together or none of them.
"""

from __future__ import annotations

import math
from pathlib import Path

from hfnav.sim.scenario import NAME_PATTERN, load_scenario, scenario_files
from hfnav.sim.transform import Rotation, TransformError, write_rotated
from hfnav.tools.common import InputError, finite_float
from hfnav.tools.output import OutputSet


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "transform", help="rotate a scenario with its demonstrations into a new scenario", description=__doc__, **kw
    )
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--rotate-deg", type=finite_float, required=True, metavar="D", help="counter-clockwise, degrees")
    p.add_argument("--about", type=finite_float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"), help="pivot, metres")
    p.add_argument("--out", type=Path, required=True, metavar="NEW.toml", help="the new scenario")
    p.add_argument("--name", help="the new scenario's name (default: NEW's file name)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")


# No building needs a pivot further out; a 1e20 m one rounded a room's walls to nothing.
MAX_PIVOT_M = 1e6


def main(args) -> int:
    scenario = load_scenario(args.scenario)  # validated first
    name = args.name or args.out.stem
    if not NAME_PATTERN.fullmatch(name):
        what = "--name" if args.name else f"the file name of --out, {args.out.name!r}, is not one: give --name; it"
        raise InputError(f"{what} must be a plain name of letters, digits, '_', '.' and '-', got {name[:120]!r}")
    if max(abs(v) for v in args.about) > MAX_PIVOT_M:
        raise InputError(
            f"--about {args.about[0]:.6g} {args.about[1]:.6g}: the pivot must be within {MAX_PIVOT_M:.0e} m of the origin"
        )
    rot = Rotation(math.radians(args.rotate_deg), tuple(args.about))
    inputs = scenario_files(scenario)
    try:
        with OutputSet(force=args.force, inputs=inputs) as outputs:
            written = write_rotated(scenario, rot, args.out, name, outputs.add)
    except TransformError as exc:
        raise InputError(str(exc)) from None
    load_scenario(args.out)
    print(f"wrote {args.out} ({name}: {scenario.name} rotated by {args.rotate_deg:g} degrees)")
    for path in written[1:]:
        print(f"  and {path}")
    return 0
