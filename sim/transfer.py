"""Transfer evaluation: learn a preference in one scenario, drive with it on return trips, in rotated
rooms and in new places.

``scenarios/transfer/pairs.toml`` lists, per preference, its training scenario and its cases. A
case is a scenario with a held-out demonstration (``role = "heldout"``, never learned from),
optionally rotated with it by ``rotate_deg`` about the origin (:mod:`hfnav.sim.transform`), and
a split: ``validation`` cases choose the hyperparameters, ``test`` cases are reported. Every
method drives the same chair from the held-out demonstration's start, and the symmetric
Hausdorff distance of the driven path to that demonstration is measured.

Methods (``METHODS``):

``generic``        the symmetric field
``transfer``       the direction-aware feature model (:mod:`hfnav.planner.travel`) fitted on the training scenario
``transfer_axis``  the axis-bound feature model (:mod:`hfnav.planner.transfer`), the old one
``maxent_irl``     MaxEnt IRL on the same direction-aware features, its greedy path tracked by the same chair
``cells``          the direction-aware per-cell profile (cases on the training scenario's own map)
``cells_axis``     eq. 2 per cell as the paper learns it (cases on the training scenario's own map)
``transfer_2demos`` the direction-aware model from two drives: the training demonstration and the
                   preference's validation demonstration (``second``), which shows the other
                   handedness or direction; scored on test cases only
"""

from __future__ import annotations

import math
import tempfile
import time
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hfnav.planner.field import solve_field
from hfnav.planner.maxent_irl import fit_maxent_irl, irl_path_xy_cell
from hfnav.planner.policy import validity
from hfnav.planner.profile import GridFingerprint
from hfnav.planner.travel import TravelSpec, travel_frame
from hfnav.planner.travel_fit import TRAVEL_SUPERVISION, TravelFitSettings
from hfnav.sim.learning import default_supervision
from hfnav.sim.profile_safety import clearance_floor_m, footprint_clearance_m

__all__ = [
    "METHODS",
    "FIT_RTOL",
    "NO_REGRESSION_M",
    "OWN_DEMO_SCENES",
    "Case",
    "Pair",
    "admissible",
    "bench_transfer",
    "choose_setting",
    "evaluate_pair",
    "fit_settings",
    "load_pairs",
    "fit_change_under_noise",
    "own_demo_distances",
    "passes_gates",
    "random_pair_drives",
    "spec_variant",
]

PAIRS = Path(__file__).resolve().parent.parent / "scenarios" / "transfer" / "pairs.toml"
METHODS = ("generic", "transfer", "transfer_axis", "maxent_irl", "cells", "cells_axis", "transfer_2demos")
_PROFILE_OF = {"transfer": "features", "transfer_axis": "features-axis", "cells": "cells", "cells_axis": "cells-axis"}


@dataclass(frozen=True)
class Case:
    variant: str
    scenario: Path
    split: str
    rotate_deg: float = 0.0


@dataclass(frozen=True)
class Pair:
    name: str
    train: Path
    cases: tuple[Case, ...]
    train_role: str = "train"  # validation pairs may learn from a validation scene's held-out demo
    second: Path | None = None  # a second drive (its held-out demonstration), for transfer_2demos


def load_pairs(path: str | Path = PAIRS) -> list[Pair]:
    path = Path(path)
    data = tomllib.loads(path.read_text())
    pairs = []
    for p in data["pairs"]:
        cases = tuple(
            Case(c["variant"], (path.parent / c["scenario"]).resolve(), c["split"], float(c.get("rotate_deg", 0.0)))
            for c in p["cases"]
        )
        second = (path.parent / p["second"]).resolve() if "second" in p else None
        pairs.append(Pair(p["name"], (path.parent / p["train"]).resolve(), cases, p.get("train_role", "train"), second))
    return pairs


def irl_planner(model, problem):
    """A planner (world xy (2,) -> path (n, 2) m) following MaxEnt IRL's greedy path on ``problem``."""

    def planner(xy):
        ij = problem.cspace.xy_m_to_ij(np.asarray(xy, float))
        start = (int(ij[0]), int(ij[1]))
        cells = irl_path_xy_cell(model, problem.cspace.occupied, problem.goal, problem.resolution_m, start)
        path = problem.cspace.xy_cell_to_xy_m(cells)
        path[0] = xy
        return path

    return planner


def _case_problem(case: Case, tmp: Path):
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.transform import Rotation, write_rotated

    scenario = load_scenario(case.scenario)
    if case.rotate_deg:
        out = tmp / f"{scenario.name}_{case.variant}.toml"
        write_rotated(scenario, Rotation(math.radians(case.rotate_deg)), out, out.stem, lambda p: p)
        scenario = load_scenario(out)
    return build_problem(scenario)


def _learn(pair: Pair, methods, travel: TravelFitSettings, supervision) -> dict:
    """Everything learned once on the pair's training scenario: method -> (profile or IRL model, seconds)."""
    from hfnav.sim.learning import declared_hand, learn_profile, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    train = build_problem(load_scenario(pair.train))
    demos = load_demos(train, pair.train_role)
    learned = {"_train": (train, None)}
    for method in methods:
        if method in _PROFILE_OF:
            kw = {"travel": travel} if method in ("transfer", "cells") else {}
            if method == "transfer":
                kw["supervision"] = supervision
            t0 = time.perf_counter()
            profile = learn_profile([(train, demos)], _PROFILE_OF[method], **kw).profile
            learned[method] = (profile, time.perf_counter() - t0)
        elif method == "transfer_2demos" and pair.second is not None:
            second = build_problem(load_scenario(pair.second))
            t0 = time.perf_counter()
            items = [(train, demos), (second, load_demos(second, "heldout"))]
            profile = learn_profile(items, "features", travel=travel, supervision=supervision).profile
            learned[method] = (profile, time.perf_counter() - t0)
        elif method == "maxent_irl":
            t0 = time.perf_counter()
            scenes = [(train.cspace.occupied, train.goal, train.resolution_m, [d.xy_cell for d in demos])]
            irl = fit_maxent_irl(scenes, spec=travel.spec, handed=declared_hand([(train, demos)]))
            learned[method] = (irl.model, time.perf_counter() - t0)
    return learned


def evaluate_pair(
    pair: Pair,
    *,
    methods=METHODS,
    splits=("test", "validation"),
    travel: TravelFitSettings | None = None,
    supervision=None,
    say=lambda s: None,
    drives: dict | None = None,
) -> list[dict]:
    """Rows of ``{pair, variant, split, method, reached_goal, collisions, hausdorff_to_heldout_m,
    min_clearance_m, demo_min_clearance_m, learn_seconds, valid_fraction, heldout_right_share,
    train_right_share}`` for the pair's cases. The two shares are the held-out and the (first)
    training drive's hands (:func:`hfnav.sim.learning.demo_hand`).

    ``drives``, if given, receives per ``(variant, method)`` the case's problem, the held-out
    demonstration (n, 2) and the driven path (m, 2), for figures.
    """
    from hfnav.sim.episode import run_episode
    from hfnav.sim.learning import demo_hand, load_demos, recorded_hand

    learned = _learn(pair, methods, travel or TravelFitSettings(), supervision)
    train = learned["_train"][0]
    train_hand = demo_hand(train, load_demos(train, pair.train_role)[0].xy_m)
    train_grid = GridFingerprint.of(train.cspace)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in pair.cases:
            if case.split not in splits:
                continue
            b = _case_problem(case, Path(tmp))
            held = load_demos(b, "heldout")
            if not held:
                raise ValueError(f"pair {pair.name}: {case.scenario} has no held-out demonstration")
            rec = held[0].recording
            demo_xy, start_yaw = rec.xy_m, float(rec.yaw_rad[0])
            demo_clearance = footprint_clearance_m(b, rec.xy_m, rec.yaw_rad)
            hands = {
                "heldout_right_share": recorded_hand(demo_hand(b, rec.xy_m)),
                "train_right_share": recorded_hand(train_hand),
            }
            generic = solve_field(b.cspace.occupied, b.goal)
            direction = travel_frame(b.cspace.occupied, b.goal)
            same_map = train_grid.difference(GridFingerprint.of(b.cspace)) is None
            for method in methods:
                if method in ("cells", "cells_axis") and not same_map:
                    continue
                if method == "transfer_2demos" and (method not in learned or case.split != "test"):
                    continue
                thing, learn_s = learned.get(method, (None, None))
                planner, field = None, generic
                if method in _PROFILE_OF or method == "transfer_2demos":
                    params = b.profile_params(thing, direction=direction)
                    field = solve_field(b.cspace.occupied, b.goal, params)
                elif method == "maxent_irl":
                    planner = irl_planner(thing, b)
                ep = run_episode(
                    b, field, label=method, start_xy_m=demo_xy[0], start_yaw_rad=start_yaw, demo_xy_m=demo_xy,
                    planner=planner,
                )  # fmt: skip
                row = {
                    "pair": pair.name,
                    "variant": case.variant,
                    "split": case.split,
                    "method": method,
                    "reached_goal": ep.reached_goal,
                    "collisions": ep.collisions,
                    "hausdorff_to_heldout_m": None
                    if ep.hausdorff_to_demo_m is None
                    else round(ep.hausdorff_to_demo_m, 4),
                    "mean_deviation_m": None if ep.mean_deviation_m is None else round(ep.mean_deviation_m, 4),
                    "min_clearance_m": round(ep.min_clearance_m, 4),
                    "demo_min_clearance_m": round(demo_clearance, 4),
                    "learn_seconds": None if learn_s is None else round(learn_s, 3),
                    "valid_fraction": None if method == "maxent_irl" else validity(field).valid_fraction,
                    **hands,
                }
                rows.append(row)
                if drives is not None:
                    drives[(case.variant, method)] = (b, demo_xy, ep.xy_m)
                say(
                    f"  {pair.name:<15} {case.variant:<10} {method:<13} reached {ep.reached_goal!s:<5} "
                    f"collisions {ep.collisions}  Hausdorff {row['hausdorff_to_heldout_m']}  clearance {row['min_clearance_m']}"
                )
    return rows


def bench_transfer(quick: bool, say=print, *, splits=("test", "validation"), drives: dict | None = None) -> list[dict]:
    """Every pair, case and method. ``quick`` (a smoke run) keeps the first preference's return
    trip, with the new model, the per-cell profile and the generic field.

    ``drives`` (optional) receives each pair's driven paths: ``drives[pair][(variant, method)]``.
    """
    methods = ("generic", "transfer", "cells") if quick else METHODS
    pairs = load_pairs()
    if quick:
        first = next(p for p in pairs if p.train_role == "train")
        pairs = [replace(first, cases=tuple(c for c in first.cases if c.variant == "reverse"))]
    rows = []
    for pair in pairs:
        keep = drives.setdefault(pair.name, {}) if drives is not None else None
        rows += evaluate_pair(pair, methods=methods, splits=splits, say=say, drives=keep)
    return rows


# -- choosing the hyperparameters, on validation cases only --------------------------------------

# The last of the two sweeps that chose the shipped weights (README "Transfer"): an earlier sweep
# over l2 (1e-4 to 1e-2), chiral_l2 (1e-4 to 1e-1), power (1, 3) and the tube (2, 4 cells) picked
# power 3; this one adds the background weight. The tube has its own sweep (TUBE_GRID).
FEATURE_GRID = tuple(
    {"l2": l2, "chiral_l2": c, "background": bg, "power": 3.0}
    for bg in (0.0, 0.1, 0.3, 1.0)
    for l2, c in ((1e-4, 1e-2), (1e-3, 1e-2), (1e-4, 1e-1), (1e-3, 1e-1))
)
CELLS_GRID = tuple({"cell_l2": a, "smooth": b} for a in (1e-2, 1e-1, 1.0, 10.0) for b in (1e-2, 1e-1, 1.0, 10.0))
# The features' bases (TravelSpec), swept after the fit's weights above, with those at the shipped
# values: each variant changes one aspect of the shipped bases (the first), the distance bases with
# the width or the reach that goes with them.
SPEC_VARIANTS = {
    "6 centres to 2 m, turn over 1 m": {},
    "turn over 0.5 m": {"turn_horizon_m": 0.5},
    "turn over 2 m": {"turn_horizon_m": 2.0},
    "8 narrower centres": {"centres_m": (0.0, 0.15, 0.3, 0.45, 0.65, 0.9, 1.3, 2.0), "width_m": 0.18},
    "4 wider centres": {"centres_m": (0.0, 0.4, 1.0, 2.0), "width_m": 0.4},
    "looking 4 m": {"max_distance_m": 4.0, "centres_m": (0.0, 0.2, 0.45, 0.8, 1.3, 2.0, 3.0)},
    "goal centres from 0.3 m": {"goal_centres_m": (0.3, 0.8, 1.5, 3.0, 5.0)},
}


def spec_variant(name: str) -> TravelSpec:
    """The bases of ``SPEC_VARIANTS[name]``: the shipped features bases with that change."""
    return replace(TravelFitSettings().spec, **SPEC_VARIANTS[name])


SPEC_GRID = tuple({"spec": name} for name in SPEC_VARIANTS)
# The supervision tube the features model is fitted on: its radius (cells) and its pull back onto
# the demonstration (per cell of offset), with the fit's weights and bases shipped.
TUBE_GRID = tuple({"radius_cell": r, "pull": p} for r in (2.0, 3.0, 4.0, 6.0) for p in (0.25, 0.5, 1.0))


def fit_settings(cfg: dict):
    """The fit and supervision settings of one grid setting: the shipped ones with ``cfg``'s
    values (``radius_cell`` and ``pull`` are the features model's tube, ``None`` for the shipped
    one when ``cfg`` names neither; ``spec`` names one of ``SPEC_VARIANTS``)."""
    tube = {k: cfg[k] for k in ("radius_cell", "pull") if k in cfg}
    fit = {k: v for k, v in cfg.items() if k not in (*tube, "spec")}
    if "spec" in cfg:
        fit["spec"] = spec_variant(cfg["spec"])
    return replace(TravelFitSettings(), **fit), replace(TRAVEL_SUPERVISION, **tube) if tube else None


def _shipped_value(key: str):
    shipped = TravelFitSettings()
    if key in ("radius_cell", "pull"):
        return getattr(TRAVEL_SUPERVISION, key)
    if key == "spec":
        return next((n for n in SPEC_VARIANTS if spec_variant(n) == shipped.spec), "other")
    return getattr(shipped, key)


def admissible(row: dict) -> bool:
    """Whether a sweep's row may be chosen: every validation drive reached its goal without a
    collision and kept the clearance floor, with a finite score (a row from before the floor was
    recorded has no ``floor_kept``), and, where they were asked, it passed the gates
    (:func:`passes_gates`: ``gate_failed`` is None)."""
    return bool(
        row["all_reached"]
        and row.get("floor_kept", True)
        and row.get("gate_failed") is None
        and math.isfinite(row["mean_ratio"])
    )


def choose_setting(rows: list[dict], shipped: dict, *, margin: float, check=None) -> tuple[dict | None, dict | None]:
    """The best row (lowest ``mean_ratio`` among the :func:`admissible`) and the chosen one: the
    ``shipped`` setting's row if it is admissible and its mean ratio is at most ``1 + margin``
    times the best's, else the best. ``(None, None)`` if no row is admissible (and passes
    ``check``): the rule then chooses nothing, and the shipped setting stays as it is.

    ``check(row)``, if given, is a costly further condition (it may record its result in the row,
    as :func:`passes_gates` does): it is asked of the rows in order of their score until one
    passes, and of the shipped row before it is kept.
    """
    check = check or (lambda row: True)
    ranked = sorted((r for r in rows if admissible(r)), key=lambda r: r["mean_ratio"])
    best = next((r for r in ranked if check(r)), None)
    if best is None:
        return None, None
    incumbent = next((r for r in ranked if r["settings"] == shipped), None)
    keep = incumbent is not None and incumbent["mean_ratio"] <= (1.0 + margin) * best["mean_ratio"]
    return best, incumbent if keep and check(incumbent) else best


# The gates a features setting must pass before it is chosen, on training scenes and seeded random
# pairs only (never a test case), asked of the best-scoring settings until one passes:
# - the no-regression target: each of the shipped scenes with a demonstration of their own
#   (OWN_DEMO_SCENES) drives, on the features profile learned on it, within NO_REGRESSION_M of it;
# - the fit does not depend on rounding: 1e-12 relative noise on the three preferences' training
#   targets (GATE_SEEDS) moves no weight by more than FIT_RTOL of the largest;
# - every drive on GATE_PAIRS seeded random start and goal pairs per shipped scene, with each
#   preference's profile, arrives without a collision (the safety target; other pairs than the
#   bench's learned-profile table).
OWN_DEMO_SCENES = ("apartment", "office", "lounge", "gallery", "sandbox")
NO_REGRESSION_M = 0.25
FIT_RTOL = 1e-3
GATE_SEEDS = (1, 2, 3)
GATE_PAIRS = 20


def _features_profile(problem, demos, travel, supervision):
    from hfnav.sim.learning import learn_profile

    return learn_profile([(problem, demos)], "features", travel=travel, supervision=supervision).profile


def gate_profiles(travel: TravelFitSettings, supervision=None, *, scenes: tuple[str, ...] = OWN_DEMO_SCENES) -> dict:
    """``{scene: features profile}`` learned with these settings on each of ``scenes`` (default
    ``OWN_DEMO_SCENES``) from its own demonstration: the fits every gate shares (the preferences'
    training scenes are among them)."""
    from hfnav.sim.learning import load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    out = {}
    for name in scenes:
        problem = build_problem(load_scenario(PAIRS.parent.parent / f"{name}.toml"))
        out[name] = _features_profile(problem, load_demos(problem), travel, supervision)
    return out


def own_demo_distances(
    travel: TravelFitSettings, supervision=None, *, profiles: dict | None = None
) -> dict[str, float]:
    """Per scene of ``OWN_DEMO_SCENES``: the Hausdorff distance (m) to its demonstration of the
    drive, from the demonstration's start, on the features profile learned from it with these
    settings (``profiles``, from :func:`gate_profiles`, if already learned); infinite for a drive
    that did not reach its goal or touched something."""
    from hfnav.sim.episode import run_episode
    from hfnav.sim.learning import load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    profiles = gate_profiles(travel, supervision) if profiles is None else profiles
    out = {}
    for name in OWN_DEMO_SCENES:
        problem = build_problem(load_scenario(PAIRS.parent.parent / f"{name}.toml"))
        demos = load_demos(problem)
        profile = profiles[name]
        field = solve_field(problem.cspace.occupied, problem.goal, problem.profile_params(profile))
        rec = demos[0].recording
        ep = run_episode(
            problem, field, label="features", start_xy_m=rec.xy_m[0], start_yaw_rad=float(rec.yaw_rad[0]),
            demo_xy_m=rec.xy_m,
        )  # fmt: skip
        ok = ep.reached_goal and ep.collisions == 0 and ep.hausdorff_to_demo_m is not None
        out[name] = round(float(ep.hausdorff_to_demo_m), 4) if ok else float("inf")
    return out


def fit_change_under_noise(
    travel: TravelFitSettings,
    supervision=None,
    *,
    noise: float = 1e-12,
    scenes: tuple[str, ...] | None = None,
    profiles: dict,
) -> dict[str, float]:
    """Per preference's training scene (or those of them named in ``scenes``): the largest change
    of a features fit's weight, over its largest weight, when its target directions carry
    ``noise`` relative noise (one fit per seed of ``GATE_SEEDS``), against the noiseless fit in
    ``profiles`` (:func:`gate_profiles`, which must hold the scene)."""
    from hfnav.planner.travel_fit import TravelScene, fit_travel_model
    from hfnav.sim.learning import declared_hand, load_demos, supervision_for
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    out = {}
    for pair in (p for p in load_pairs() if p.train_role == "train"):
        if scenes is not None and pair.train.stem not in scenes:
            continue
        problem = build_problem(load_scenario(pair.train))
        demos = load_demos(problem)
        sup = supervision_for(problem, demos, supervision or default_supervision("features"))
        hand = declared_hand([(problem, demos)])
        d = profiles[pair.train.stem].data
        weights = [np.concatenate([d["fwd"], d["lat"], d["chiral"]])]
        for seed in GATE_SEEDS:
            noisy = 1.0 + noise * np.random.default_rng(seed).standard_normal(sup.direction.shape)
            direction = sup.direction * noisy
            scene = TravelScene(
                problem.cspace.occupied, problem.goal, problem.resolution_m, replace(sup, direction=direction)
            )
            m = fit_travel_model([scene], settings=travel, handed=hand).profile
            weights.append(np.concatenate([m.fwd, m.lat, m.chiral]))
        scale = float(np.max(np.abs(weights[0]))) or 1.0
        out[pair.train.stem] = float(max(np.max(np.abs(w - weights[0])) for w in weights[1:]) / scale)
    return out


def random_pair_drives(
    travel: TravelFitSettings, supervision=None, *, rng: np.random.Generator, profiles: dict | None = None
) -> dict:
    """``{episodes, reached, collisions}`` over ``GATE_PAIRS`` random pairs per scene of
    ``OWN_DEMO_SCENES``, each driven with every preference's features profile (learned on its
    training scene with these settings; taken from ``profiles``, :func:`gate_profiles`, if given)."""
    from hfnav.sim.planning import build_problem
    from hfnav.sim.profile_safety import profile_safety
    from hfnav.sim.scenario import load_scenario

    scenes = {n: build_problem(load_scenario(PAIRS.parent.parent / f"{n}.toml")) for n in OWN_DEMO_SCENES}
    fits = gate_profiles(travel, supervision) if profiles is None else profiles
    # Any scene, and no clearance floor: this gate counts arrivals and collisions only.
    chosen = {p.name: (fits[p.train.stem], None, 0.0) for p in load_pairs() if p.train_role == "train"}
    rows = profile_safety(scenes, chosen, pairs=GATE_PAIRS, rng=rng, generic=False)
    return {k: int(sum(r[k] for r in rows)) for k in ("episodes", "reached", "collisions")}


def passes_gates(row: dict, *, rng: np.random.Generator, say=lambda s: None, cache: dict | None = None) -> bool:
    """Whether a features sweep's row passes the gates above (asked once: the answer, its measures
    and the first gate failed, if any, are kept in the row as ``gates`` and ``gate_failed``, and in
    ``cache`` under the fit settings, for the same setting in another sweep)."""
    travel, sup = fit_settings(row["settings"])
    key = repr((travel, sup or default_supervision("features"), rng.bit_generator.state))
    if "gate_failed" not in row and cache is not None and key in cache:
        row.update(cache[key])
    if "gate_failed" in row:
        return row["gate_failed"] is None
    gates = row["gates"] = {}
    row["gate_failed"] = None
    fits = gate_profiles(travel, sup)
    gates["own_demo_m"] = own_demo_distances(travel, sup, profiles=fits)
    if max(gates["own_demo_m"].values()) > NO_REGRESSION_M:
        row["gate_failed"] = "own demonstration"
    else:
        gates["fit_change"] = fit_change_under_noise(travel, sup, profiles=fits)
        if max(gates["fit_change"].values()) > FIT_RTOL:
            row["gate_failed"] = "rounding"
        else:
            gates["random_pairs"] = random_pair_drives(travel, sup, rng=rng, profiles=fits)
            d = gates["random_pairs"]
            if d["reached"] < d["episodes"] or d["collisions"]:
                row["gate_failed"] = "random pairs"
    say(f"  gates {row['settings']}: {gates}" + (f" (failed: {row['gate_failed']})" if row["gate_failed"] else ""))
    if cache is not None:
        cache[key] = {"gates": gates, "gate_failed": row["gate_failed"]}
    return row["gate_failed"] is None


def _distance(row: dict) -> float:
    """A row's Hausdorff distance; infinite for a drive that never left its start (no path)."""
    d = row["hausdorff_to_heldout_m"]
    return float("inf") if d is None else float(d)


def select_hyperparameters(
    kind: str,
    grid=None,
    say=lambda s: None,
    *,
    margin: float = 0.02,
    gate_seed: int = 0,
    gate_cache: dict | None = None,
) -> dict:
    """Score every setting of ``grid`` on the validation cases and pick the one with the lowest
    mean ratio of its Hausdorff distance to the generic field's, among those that reach every goal
    without collision; the shipped setting, if it is in the grid, is kept unless its mean ratio
    exceeds the best's by more than ``margin`` (relative): a sweep's best among many settings on a
    few cases beats the incumbent by small amounts by chance alone. ``kind`` is "features" (the transfer
    model, on the preferences' validation cases; default grid ``FEATURE_GRID``, or ``SPEC_GRID``
    for its bases, ``TUBE_GRID`` for its supervision tube) or "cells" (the per-cell profile, on its own validation pair).
    A features setting must also pass :func:`passes_gates` (asked of the best rows until one
    passes; ``gate_seed`` seeds its random pairs, ``gate_cache`` keeps its answers across sweeps):
    no regression on the shipped scenes' own demonstrations, a fit that does not depend on
    rounding, every random-pair drive arriving. None of them uses a test case. Where no setting
    meets every condition, ``selected`` is None: the rule chooses nothing, and each row's
    ``failed_cases`` and ``gate_failed`` say why."""
    grid = grid or (FEATURE_GRID if kind == "features" else CELLS_GRID)
    if len({frozenset(cfg) for cfg in grid}) != 1:
        raise ValueError("every setting of a grid must name the same hyperparameters")
    method = "transfer" if kind == "features" else "cells"
    pairs = [p for p in load_pairs() if (p.train_role != "train") == (kind == "cells")]
    # The generic field's drives do not depend on the setting: driven once.
    generic = {
        (r["pair"], r["variant"]): r
        for pair in pairs
        for r in evaluate_pair(pair, methods=("generic",), splits=("validation",))
    }
    rows = []
    for cfg in grid:
        travel, sup = fit_settings(cfg)
        cases = {key: {"generic": r} for key, r in generic.items()}
        for pair in pairs:
            for r in evaluate_pair(pair, methods=(method,), splits=("validation",), travel=travel, supervision=sup):
                cases[(r["pair"], r["variant"])][method] = r
        if any(c["generic"]["hausdorff_to_heldout_m"] is None for c in cases.values()):
            raise ValueError("a validation case's generic drive did not move: nothing to compare with")
        ratios = [_distance(c[method]) / _distance(c["generic"]) for c in cases.values()]
        arrived = {k: c[method]["reached_goal"] and c[method]["collisions"] == 0 for k, c in cases.items()}
        kept = {
            k: c[method]["min_clearance_m"] >= clearance_floor_m(c[method]["demo_min_clearance_m"])
            for k, c in cases.items()
        }
        ok, floor = all(arrived.values()), all(kept.values())
        rows.append(
            {
                "settings": cfg,
                "mean_ratio": round(float(np.mean(ratios)), 4),
                "ratios": [round(x, 3) for x in ratios],
                "all_reached": ok,
                "floor_kept": floor,
                # "pair variant" of each case that did not arrive cleanly, or came under the floor.
                "failed_cases": [" ".join(k) for k in cases if not (arrived[k] and kept[k])],
            }
        )
        say(f"  {kind} {cfg}: mean ratio {rows[-1]['mean_ratio']}{'' if ok else ' (a case failed)'}"
            f"{'' if floor else ' (under the clearance floor)'}")  # fmt: skip
    shipped_cfg = {k: _shipped_value(k) for k in rows[0]["settings"]}

    def check(row):  # every gated setting is driven on the same random pairs
        return passes_gates(row, rng=np.random.default_rng(gate_seed), say=say, cache=gate_cache)

    check = check if kind == "features" else None
    best, chosen = choose_setting(rows, shipped_cfg, margin=margin, check=check)
    return {
        "kind": kind,
        "rows": rows,
        # None where no setting met every condition: nothing is chosen, the shipped setting stays.
        "best": None if best is None else best["settings"],
        "selected": None if chosen is None else chosen["settings"],
        "selected_mean_ratio": None if chosen is None else chosen["mean_ratio"],
        "margin": margin,
        "shipped": shipped_cfg,
        "agrees": chosen is not None and chosen["settings"] == shipped_cfg,
    }
