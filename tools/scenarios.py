"""``hfnav scenarios``: the scenarios in a folder (default: the shipped ones), a line each."""

from __future__ import annotations

from pathlib import Path

from hfnav.sim.scenario import ScenarioError, load_scenario
from hfnav.tools.common import InputError

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


def add_parser(sub, **kw) -> None:
    p = sub.add_parser("scenarios", help="list the shipped scenarios, a line each", description=__doc__, **kw)
    p.add_argument("dir", nargs="?", type=Path, help="folder of scenario files (default: the shipped ones)")


def main(args) -> int:
    folder = args.dir or SCENARIO_DIR
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    files = sorted(folder.glob("*.toml"))
    if not files:
        raise InputError(f"{folder}: no scenario files (*.toml)")
    width = max(len(f.stem) for f in files)
    for f in files:
        try:
            sc = load_scenario(f)
        except ScenarioError as exc:
            print(f"{f.stem:<{width}}  INVALID  {exc}")
            continue
        kind = "grid" if sc.grid_only else "scene"
        n, h = len(sc.train_demos), len(sc.heldout_demos)
        demos = f"{n} demo" + ("s" if n != 1 else "") + (f" + {h} held out" if h else "")
        print(f"{f.stem:<{width}}  {kind:<5}  {demos:<20}  {sc.description}")
    return 0
