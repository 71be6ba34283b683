"""``hfnav field``: the harmonic field of a map (a ROS map_server YAML or an epic PNG)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hfnav.planner.field import SorSettings, solve_field
from hfnav.planner.grid import MapFormatError, OccupancyGrid, load_epic_png, load_ros_map, ros_map_image_path
from hfnav.planner.policy import validity
from hfnav.planner.profile import load_profile
from hfnav.tools.common import (
    InputError,
    check_memory,
    finite_float,
    non_negative_float,
    number_type,
    positive_float,
    positive_int,
)
from hfnav.tools.output import OutputSet

_relaxation = number_type(float, lambda v: 0 < v < 2, "must be in (0, 2)", "relaxation")


def add_parser(sub, **kw) -> None:
    p = sub.add_parser(
        "field", help="compute the harmonic field of a ROS map YAML or an epic PNG", description=__doc__, **kw
    )
    p.add_argument("map", type=Path, help="ROS map_server YAML or epic-encoded PNG (0 obstacle, 255 goal)")
    p.add_argument(
        "--goal-xy-m",
        type=finite_float,
        nargs=2,
        metavar=("X", "Y"),
        help="goal in world metres (else the PNG's goals)",
    )
    p.add_argument("--inflate-m", type=non_negative_float, default=0.0, metavar="R", help="C-space inflation, metres")
    p.add_argument("--params", type=Path, metavar="PROFILE.npz", help="a learned profile for this grid")
    p.add_argument("--solver", choices=("direct", "direct-phi", "sor"), default="direct", help="linear solver")
    p.add_argument("--sor-relaxation", type=_relaxation, default=1.9, metavar="C", help="SOR factor in (0, 2)")
    p.add_argument("--sor-residual", type=positive_float, default=1e-13, metavar="R", help="SOR stops below this")
    p.add_argument("--sor-max-sweeps", type=positive_int, default=20000, metavar="N", help="SOR sweep budget")
    p.add_argument("--out", type=Path, metavar="FIELD.npz", help="write log u and the masks to this file")
    p.add_argument("--png", type=Path, metavar="FIELD.png", help="draw the field, its descent and the goals")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--max-memory-gb",
        type=positive_float,
        metavar="G",
        help="memory the solve may use (default: what is available)",
    )


def load_map(path: Path) -> tuple[OccupancyGrid, np.ndarray | None]:
    """A ROS map (no goals) or an epic PNG (its goal pixels)."""
    if not path.is_file():
        raise MapFormatError(f"{path}: map file not found" if not path.exists() else f"{path}: not a regular file")
    if path.suffix.lower() in (".yaml", ".yml"):
        return load_ros_map(path), None
    if path.suffix.lower() == ".png":
        return load_epic_png(path)
    raise MapFormatError(f"{path}: expected a ROS map YAML (.yaml) or an epic PNG (.png)")


def main(args) -> int:
    path = args.map
    image = ros_map_image_path(path) if path.suffix.lower() in (".yaml", ".yml") else None
    with OutputSet(force=args.force, inputs=[path, image, args.params]) as outputs:
        npz = outputs.add(args.out) if args.out else None
        png = outputs.add(args.png) if args.png else None
        grid, png_goal = load_map(path)
        goal = np.zeros(grid.shape, bool) if png_goal is None else png_goal.copy()
        if args.goal_xy_m is not None:
            ij = grid.xy_m_to_ij(np.array(args.goal_xy_m))
            if not grid.contains_ij(ij):
                raise InputError(f"{path}: goal ({args.goal_xy_m[0]}, {args.goal_xy_m[1]}) m is off the map")
            goal[:] = False
            goal[tuple(ij)] = True
        if not goal.any():
            raise InputError(f"{path}: no goal: the map has no goal pixels (255); give --goal-xy-m X Y")
        check_memory(int((~grid.occupied).sum()), path, args.max_memory_gb)
        cspace = grid.inflate(args.inflate_m)
        if (goal & cspace.occupied).any():
            raise InputError(f"{path}: the goal lies inside an obstacle (after inflation by {args.inflate_m} m)")
        params = None
        if args.params:
            params = load_profile(args.params).params_for(cspace, goal, source=str(args.params))
        sor = SorSettings(relaxation=args.sor_relaxation, residual=args.sor_residual, max_sweeps=args.sor_max_sweeps)
        f = solve_field(cspace.occupied, goal, params, method=args.solver, sor=sor)
        report = validity(f)
        out = {
            "map": str(path),
            "rows": grid.shape[0],
            "cols": grid.shape[1],
            "resolution_m": grid.resolution_m,
            "free_cells": report.free_cells,
            "reachable_cells": report.reachable_cells,
            "valid_cells": report.valid_cells,
            "valid_fraction": report.valid_fraction,
            "solver": args.solver,
            "solve_seconds": round(f.solve_seconds, 6),
            "solves": f.rounds if args.solver != "sor" else None,
            "sweeps": f.rounds if args.solver == "sor" else None,
            "converged": f.converged,
            "min_log10_u": float(np.min(f.log_u[f.reachable]) / np.log(10)) if f.reachable.any() else None,
        }
        if npz is not None:
            with open(npz, "wb") as fh:
                np.savez_compressed(
                    fh, log_u=f.log_u, occupied=cspace.occupied, goal=goal, reachable=f.reachable,
                    resolution_m=grid.resolution_m, origin_xy_m=np.array(grid.origin_xy_m),
                )  # fmt: skip
            out["out"] = str(args.out)
        if png is not None:
            from hfnav.tools.figures import fields_figure

            fields_figure(png, cspace, [{"label": f"{args.solver} field", "field": f}], title=path.name)
            out["png"] = str(args.png)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>16}: {v}")
    return 0
