"""Transfer evaluation: learn a preference in scene A, drive with it in scene B.

Pairs are listed in ``scenarios/transfer/pairs.toml``. For each pair the chair drives scene B
from the start of B's held-out demonstration (never learned from) with three planners, and the
symmetric Hausdorff distance of its driven path to that demonstration is measured:

``generic``     the symmetric harmonic field of B;
``transfer``    B's harmonic field with parameters from the feature model fitted on A;
``maxent_irl``  MaxEnt IRL fitted on A with the same features; its greedy path in B is tracked.
"""

from __future__ import annotations

import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hfnav.planner.demos import supervision_from_demos
from hfnav.planner.field import solve_field
from hfnav.planner.maxent_irl import fit_maxent_irl, irl_path_xy_cell
from hfnav.planner.policy import validity
from hfnav.planner.transfer import TRANSFER_SUPERVISION, fit_feature_model

__all__ = ["Pair", "bench_transfer", "evaluate_pair", "load_pairs"]

PAIRS = Path(__file__).resolve().parent.parent / "scenarios" / "transfer" / "pairs.toml"


@dataclass(frozen=True)
class Pair:
    name: str
    train: Path
    test: Path


def load_pairs(path: str | Path = PAIRS) -> list[Pair]:
    path = Path(path)
    data = tomllib.loads(path.read_text())
    return [
        Pair(p["name"], (path.parent / p["train"]).resolve(), (path.parent / p["test"]).resolve())
        for p in data["pairs"]
    ]


def evaluate_pair(pair: Pair, *, methods=("generic", "transfer", "maxent_irl"), say=lambda s: None) -> list[dict]:
    from hfnav.sim.episode import run_episode
    from hfnav.sim.learning import load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    a, b = build_problem(load_scenario(pair.train)), build_problem(load_scenario(pair.test))
    train = [d.xy_cell for d in load_demos(a, "train")]
    held = load_demos(b, "heldout")
    if not train or not held:
        raise ValueError(f"pair {pair.name}: needs train demos in {pair.train} and a held-out demo in {pair.test}")
    rec = held[0].recording
    start_xy, start_yaw, demo_xy = rec.xy_m[0], float(rec.yaw_rad[0]), rec.xy_m
    rows = []
    for method in methods:
        learn_s, planner, field = None, None, None
        if method == "generic":
            field = solve_field(b.cspace.occupied, b.goal)
        elif method == "transfer":
            sup = supervision_from_demos(train, a.cspace.occupied, a.goal, TRANSFER_SUPERVISION, allow_blocked=True)
            t0 = time.perf_counter()
            fit = fit_feature_model([(a.cspace.occupied, a.goal, a.cspace.resolution_m, sup)])
            learn_s = time.perf_counter() - t0
            field = solve_field(
                b.cspace.occupied, b.goal, fit.model.params(b.cspace.occupied, b.cspace.resolution_m, b.goal)
            )
        elif method == "maxent_irl":
            t0 = time.perf_counter()
            irl = fit_maxent_irl([(a.cspace.occupied, a.goal, a.cspace.resolution_m, train)])
            learn_s = time.perf_counter() - t0
            field = solve_field(b.cspace.occupied, b.goal)  # unused by the IRL planner, kept for the episode's API

            def planner(xy, model=irl.model):
                ij = b.cspace.xy_m_to_ij(np.asarray(xy, float))
                cells = irl_path_xy_cell(
                    model, b.cspace.occupied, b.goal, b.cspace.resolution_m, (int(ij[0]), int(ij[1]))
                )
                path = b.cspace.xy_cell_to_xy_m(cells)
                path[0] = xy
                return path
        else:
            raise ValueError(f"unknown method {method!r}")
        ep = run_episode(
            b, field, label=method, start_xy_m=start_xy, start_yaw_rad=start_yaw, demo_xy_m=demo_xy, planner=planner
        )
        row = {
            "pair": pair.name,
            "method": method,
            "reached_goal": ep.reached_goal,
            "collisions": ep.collisions,
            "hausdorff_to_heldout_m": None if ep.hausdorff_to_demo_m is None else round(ep.hausdorff_to_demo_m, 4),
            "mean_deviation_m": None if ep.mean_deviation_m is None else round(ep.mean_deviation_m, 4),
            "learn_seconds": None if learn_s is None else round(learn_s, 3),
            "valid_fraction": validity(field).valid_fraction if method != "maxent_irl" else None,
        }
        rows.append(row)
        say(
            f"  {pair.name:<15} {method:<11} reached {ep.reached_goal}  collisions {ep.collisions}  Hausdorff {row['hausdorff_to_heldout_m']}"
        )
    return rows


def bench_transfer(quick: bool, say=print) -> list[dict]:
    """Every pair and method; ``quick`` drops the (slow) MaxEnt IRL baseline."""
    methods = ("generic", "transfer") if quick else ("generic", "transfer", "maxent_irl")
    rows = []
    for pair in load_pairs():
        rows += evaluate_pair(pair, methods=methods, say=say)
    return rows
