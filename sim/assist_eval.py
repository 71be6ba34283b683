"""Evaluating shared control with simulated drivers (``hfnav assist-eval`` and the bench).

For each start, one simulated driver (:mod:`hfnav.sim.users`, seeded per start so every
condition meets the same tremor, the same bias) drives the same scene under each condition. The
driver drives their own way: along the field of their learned profile when there is one (the
model of how this user drives), else the generic field.

``ideal``          the ideal driver, unassisted: the reference time
``unassisted``     the impaired driver, assist off
``safety``         the impaired driver through the safety filter
``blend-generic``  blended with the field-tracking controller on the generic field
``blend-learned``  blended with it on the user's learned profile

Each drive is a teleop session (:func:`hfnav.sim.teleop.teleop`, the chair loop of every other
drive) in a fresh world, ending at the goal radius, or after the scenario's ``timeout_s`` or four
times the ideal driver's time from that start plus 10 s, whichever is sooner (the ideal drive
comes first); a collision does not end it (each new contact counts), as a person would back
off and go on.

Metrics per episode: ``reached``, ``collisions``, ``time_s``, ``path_length_m``,
``min_clearance_m`` (the footprint's, from the grid), ``user_effort`` (the integrated change of
the user's command, ``sum |dv| + (track/2) |domega|``, metres per second), ``disagreement``
(the share of ticks where the executed command differs from the user's by more than 0.05 m/s
or 0.1 rad/s), ``refused_s`` (the time the footprint check stopped the chair while the user
asked it to move: a deadlock shows as a long refusal) and ``hausdorff_to_demo_m`` from the
scenario's own start where it has a demonstration.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hfnav.planner.metrics import hausdorff
from hfnav.sim.assist import AssistSettings, build_assistant
from hfnav.sim.demo_csv import TickRecorder
from hfnav.sim.profile_safety import footprint_clearance_m
from hfnav.sim.teleop import teleop
from hfnav.sim.users import make_user

__all__ = ["CONDITIONS", "drive_simulated", "evaluate_users", "summarize"]

CONDITIONS = ("ideal", "unassisted", "safety", "blend-generic", "blend-learned")
IDEAL_TIME_FACTOR = 4.0


def drive_simulated(problem, user, start, *, assistant=None, timeout_s: float, demo_xy_m=None) -> dict:
    """One drive of ``user`` from ``start`` ``(xy_m, yaw_rad)`` through ``assistant`` (one in
    mode "off" for an unassisted drive, so the user's command is recorded alike); its metrics,
    and its path as ``xy_m`` (n, 2)."""
    from hfnav.sim.world import World

    sc = problem.scenario
    rec = TickRecorder()
    with World(sc) as world:
        result = teleop(
            sc, user, rec, world=world, start_xy_m=np.asarray(start[0], float), start_yaw_rad=float(start[1]),
            max_duration_s=timeout_s, stop_at_goal=True, assistant=assistant,
        )  # fmt: skip
    tr = rec.arrays()
    xy = np.column_stack([tr["x_m"], tr["y_m"]])
    executed_v, executed_w = tr["v_executed_mps"], tr["omega_executed_radps"]
    half_track = 0.5 * sc.chair.track_m
    effort = float(np.abs(np.diff(tr["v_user_mps"])).sum() + half_track * np.abs(np.diff(tr["omega_user_radps"])).sum())
    differs = (np.abs(executed_v - tr["v_user_mps"]) > 0.05) | (np.abs(executed_w - tr["omega_user_radps"]) > 0.1)
    return {
        "reached": bool(result.reached_goal),
        "collisions": int(result.collisions),
        "time_s": round(float(result.time_s), 3),
        "path_length_m": round(float(np.hypot(*np.diff(xy, axis=0).T).sum()), 3),
        "min_clearance_m": round(footprint_clearance_m(problem, xy, tr["yaw_rad"]), 4),
        "user_effort": round(effort, 3),
        "disagreement": round(float(differs.mean()), 4),
        "hausdorff_to_demo_m": None if demo_xy_m is None else round(hausdorff(xy, demo_xy_m, spacing=0.02), 4),
        "mean_weight": round(float(tr["assist_weight"].mean()), 4),
        "refused_s": round(float(result.refused_s), 3),
        "xy_m": xy,
    }


def evaluate_users(
    problem,
    *,
    user: str,
    severity: float,
    starts: list,
    seed: int,
    profile=None,
    demo_xy_m=None,
    conditions=CONDITIONS,
    settings: AssistSettings | None = None,
    timeout_s: float | None = None,
    progress=None,
    keep_paths: bool = False,
) -> list[dict]:
    """Every condition of the module docstring from every start ``(xy_m, yaw_rad)``; one row per
    episode. Start ``k``'s driver draws from ``numpy.random.default_rng([seed, k])``. The first
    start is scored against ``demo_xy_m`` when given. ``blend-learned`` needs ``profile``.
    ``keep_paths`` keeps each driven path (n, 2) in its row as ``xy_m``."""
    from hfnav.planner.field import solve_field

    base = settings or AssistSettings()
    occ, goal = problem.cspace.occupied, problem.goal
    # The driver drives their own way: their learned profile's field where there is one.
    way = solve_field(occ, goal)
    if profile is not None:
        way = solve_field(occ, goal, problem.profile_params(profile, goal))
    timeout_s = float(timeout_s or problem.scenario.task.timeout_s)
    assisted = {"ideal": ("off", None), "unassisted": ("off", None)}
    for cond in conditions:
        if cond == "safety":
            assisted[cond] = ("safety", None)
        elif cond == "blend-generic":
            assisted[cond] = ("blend", None)
        elif cond == "blend-learned":
            if profile is None:
                raise ValueError("blend-learned needs a profile")
            assisted[cond] = ("blend", profile)
    rows = []
    for k, start in enumerate(starts):
        limit_s = timeout_s
        for cond in conditions:
            model = "ideal" if cond == "ideal" else user
            driver = make_user(problem, way, model, severity, np.random.default_rng([seed, k]))
            mode, prof = assisted[cond]
            # The chair knows its driver's input: a switch turns no faster than its fastest command.
            reach = min(base.turn_range_radps, driver.turn_range_radps)
            assistant = build_assistant(problem, replace(base, mode=mode, turn_range_radps=reach), prof)
            row = drive_simulated(
                problem, driver, start, assistant=assistant, timeout_s=limit_s,
                demo_xy_m=demo_xy_m if k == 0 else None,
            )  # fmt: skip
            if cond == "ideal" and row["reached"]:
                limit_s = min(timeout_s, IDEAL_TIME_FACTOR * row["time_s"] + 10.0)
            xy = row.pop("xy_m")
            rows.append({"start": k, "condition": cond, "user": user, "severity": severity, **row})
            if keep_paths:
                rows[-1]["xy_m"] = xy
            if progress is not None:
                progress(len(rows), len(starts) * len(conditions))
    return rows


def summarize(rows: list[dict]) -> dict:
    """Per condition: reach rate, collision-free rate, mean collisions, the median ratio of
    time to the ideal driver's from the same start (reached episodes only), and the means of
    disagreement, user effort and refused time."""
    ideal = {r["start"]: r["time_s"] for r in rows if r["condition"] == "ideal" and r["reached"]}
    out = {}
    for cond in dict.fromkeys(r["condition"] for r in rows):
        rs = [r for r in rows if r["condition"] == cond]
        ratios = [r["time_s"] / ideal[r["start"]] for r in rs if r["reached"] and r["start"] in ideal]
        out[cond] = {
            "episodes": len(rs),
            "reached_rate": round(float(np.mean([r["reached"] for r in rs])), 4),
            "collision_free_rate": round(float(np.mean([r["collisions"] == 0 for r in rs])), 4),
            "success_rate": round(float(np.mean([r["reached"] and r["collisions"] == 0 for r in rs])), 4),
            "mean_collisions": round(float(np.mean([r["collisions"] for r in rs])), 3),
            "median_time_ratio_to_ideal": round(float(np.median(ratios)), 3) if ratios else None,
            "mean_disagreement": round(float(np.mean([r["disagreement"] for r in rs])), 4),
            "mean_user_effort": round(float(np.mean([r["user_effort"] for r in rs])), 3),
            "mean_refused_s": round(float(np.mean([r["refused_s"] for r in rs])), 3),
        }
    return out
