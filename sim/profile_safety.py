"""Safety of learned profiles away from their demonstrations: random start and goal pairs.

A profile is learned for one route and then used for every route a user drives. For each
shipped scene, :func:`profile_safety` draws seeded random start and goal pairs (goals and starts
where the chair has room to turn, at least 3 m apart, connected) and drives each pair with the
generic field and with every profile: the scene's own per-cell profile and each shipped
preference's feature model. A learned field must reach the goal without collision, and must not
bring the chair closer than ``CLEARANCE_FLOOR_M`` of footprint clearance where the generic chair
on the same pair keeps more, unless the profile's own demonstration went closer.
"""

from __future__ import annotations

import numpy as np

from hfnav.planner.field import solve_field
from hfnav.planner.travel import travel_frame

__all__ = [
    "CLEARANCE_FLOOR_M",
    "clearance_floor_m",
    "footprint_clearance_m",
    "profile_safety",
    "random_pairs",
]

CLEARANCE_FLOOR_M = 0.10


def clearance_floor_m(demo_min_clearance_m: float) -> float:
    """The footprint clearance (m) a learned field must keep: ``CLEARANCE_FLOOR_M``, or the
    demonstration's own minimum if that is lower."""
    return min(CLEARANCE_FLOOR_M, demo_min_clearance_m)


def footprint_clearance_m(problem, xy_m: np.ndarray, yaw_rad: np.ndarray) -> float:
    """Smallest footprint clearance (m) of the chair along poses (n, 2), (n,) on a problem's grid."""
    from hfnav.sim.controller import footprint_offsets_m, obstacle_clearance

    chair = problem.scenario.chair
    clearance = obstacle_clearance(problem.grid, border=problem.scenario.grid_only, geometry=problem.obstacles)
    offsets = footprint_offsets_m(chair.length_m, chair.width_m)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    pts = xy_m[:, None, :] + np.stack(
        [c[:, None] * offsets[None, :, 0] - s[:, None] * offsets[None, :, 1],
         s[:, None] * offsets[None, :, 0] + c[:, None] * offsets[None, :, 1]], axis=-1,
    )  # fmt: skip
    return float(clearance(pts.reshape(-1, 2)).min())


def random_pairs(problem, n: int, rng: np.random.Generator, *, min_separation_m: float = 3.0):
    """``n`` seeded (goal problem, start xy, start yaw) triples on ``problem``'s map."""
    from hfnav.sim.episode import random_starts

    chair = problem.scenario.chair
    room = 0.5 * float(np.hypot(chair.length_m, chair.width_m)) + chair.inflation_margin_m
    clearance = problem.cell_clearance_m()
    cells = np.argwhere(problem.reachable & (clearance >= room))
    out = []
    while len(out) < n:
        goal_xy = problem.cspace.ij_to_xy_m(cells[rng.integers(len(cells))])
        target = problem.with_goal(goal_xy)
        far = [(xy, yaw) for xy, yaw in random_starts(target, 8, rng) if np.hypot(*(xy - goal_xy)) >= min_separation_m]
        if far:
            out.append((target, *far[0]))
    return out


def profile_safety(
    scenes: dict, profiles: dict, *, pairs: int, rng: np.random.Generator, say=lambda s: None, generic: bool = True
) -> list[dict]:
    """Rows ``{scene, profile, episodes, reached, collisions, min_clearance_m, clearance_violations}``.

    ``scenes`` maps a name to a planning problem; ``profiles`` maps a label to ``(profile, scene
    name or None, demo_min_clearance_m)``: a per-cell profile applies only on its own scene.
    With ``generic`` False the generic field is not driven: no row of its own, and no clearance
    violations (they compare with its drive).
    """
    from hfnav.sim.episode import run_episode

    rows = []
    for name, problem in scenes.items():
        applicable = {k: v for k, v in profiles.items() if v[1] in (None, name)}
        labels = ("generic", *applicable) if generic else tuple(applicable)
        stats = {k: {"reached": 0, "collisions": 0, "min": np.inf, "violations": 0} for k in labels}
        for target, xy, yaw in random_pairs(problem, pairs, rng):
            frame = travel_frame(target.cspace.occupied, target.goal)
            base, results = None, {}
            if generic:
                field = solve_field(target.cspace.occupied, target.goal)
                base = results["generic"] = run_episode(
                    target, field, label="generic", start_xy_m=xy, start_yaw_rad=yaw
                )
            for label, (profile, _, _) in applicable.items():
                params = target.profile_params(profile, direction=frame)
                field = solve_field(target.cspace.occupied, target.goal, params)
                results[label] = run_episode(target, field, label=label, start_xy_m=xy, start_yaw_rad=yaw)
            for label, ep in results.items():
                s = stats[label]
                s["reached"] += int(ep.reached_goal and ep.collisions == 0)
                s["collisions"] += ep.collisions
                s["min"] = min(s["min"], ep.min_clearance_m)
                floor = clearance_floor_m(applicable[label][2]) if label in applicable else 0.0
                if base is not None and label != "generic" and floor > ep.min_clearance_m < base.min_clearance_m:
                    s["violations"] += 1
        for label, s in stats.items():
            row = {
                "scene": name, "profile": label, "episodes": pairs, "reached": s["reached"], "collisions": s["collisions"],
                "min_clearance_m": round(float(s["min"]), 4), "clearance_violations": s["violations"],
            }  # fmt: skip
            rows.append(row)
            say(f"  {name:<10} {label:<16} {s['reached']}/{pairs} reached, {s['collisions']} collisions, "
                f"min clearance {row['min_clearance_m']:.3f} m, {s['violations']} below the floor")  # fmt: skip
    return rows
