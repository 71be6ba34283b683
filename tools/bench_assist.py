"""Bench section ``assist``: shared control with simulated impaired drivers on the shipped scenes.

Every shipped scene x user model x two severities, 20 starts each (the scenario's own and 19
random), under every condition of :mod:`hfnav.sim.assist_eval`; ``blend-learned`` uses the
per-cell profile learned from the scene's demonstration. Cells run on two worker processes
(``spawn``), each cell's drivers seeded from the section's generator. ``--quick``: the gallery,
tremor at severity 1, two starts.
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np

from hfnav.tools.bench_sections import SCENARIOS

__all__ = ["SCENES", "assist_figure", "bench_assist", "markdown"]

SCENES = ("apartment", "office", "lounge", "gallery", "sandbox", "ward_keep_right")
MODELS = ("tremor", "delay", "switch", "drift")
SEVERITIES = (0.5, 1.0)


def _cell(task: tuple) -> list[dict]:
    scene, model, severity, n_starts, seed = task
    from hfnav.sim.assist_eval import evaluate_users
    from hfnav.sim.episode import random_starts
    from hfnav.sim.learning import learn_profile, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    problem = build_problem(load_scenario(SCENARIOS / f"{scene}.toml"))
    demos = load_demos(problem, "train")
    profile = learn_profile([(problem, demos)], "cells").profile
    rng = np.random.default_rng(seed)
    starts = [(problem.start_xy_m, problem.start_yaw_rad)] + random_starts(problem, n_starts - 1, rng)
    rows = evaluate_users(
        problem, user=model, severity=severity, starts=starts, seed=seed, profile=profile, demo_xy_m=demos[0].xy_m
    )
    return [{"scene": scene, **r} for r in rows]


def bench_assist(quick: bool, rng: np.random.Generator, say) -> dict:
    """Episode rows and, per (scene, model, severity, condition), the summary."""
    from hfnav.sim.assist_eval import summarize

    cells = [("gallery", "tremor", 1.0)] if quick else [(s, m, v) for s in SCENES for m in MODELS for v in SEVERITIES]
    seeds = rng.integers(0, 2**31, len(cells))
    tasks = [(s, m, v, 2 if quick else 20, int(seed)) for (s, m, v), seed in zip(cells, seeds, strict=True)]
    rows: list[dict] = []
    if quick:
        results = map(_cell, tasks)
    else:
        pool = mp.get_context("spawn").Pool(2)
        results = pool.imap(_cell, tasks)
    try:
        for (scene, model, severity), cell in zip(cells, results, strict=True):
            rows += cell
            summary = summarize(cell)
            say(
                f"  {scene:<10} {model:<7} {severity:.1f}: "
                + ", ".join(f"{c} {s['success_rate']:.0%}" for c, s in summary.items())
            )
    finally:
        if not quick:
            pool.terminate()
    summaries = []
    for scene, model, severity in cells:
        cell = [r for r in rows if (r["scene"], r["user"], r["severity"]) == (scene, model, severity)]
        for cond, s in summarize(cell).items():
            summaries.append({"scene": scene, "user": model, "severity": severity, "condition": cond, **s})
    return {"episodes": rows, "summary": summaries}


def markdown(result: dict) -> list[str]:
    """The README's shared-control table: per user model and severity, over the scenes."""
    section = result.get("assist")
    if not section:
        return []
    conditions = ("unassisted", "safety", "blend-generic", "blend-learned")
    lines = [
        "",
        "**Shared control** (simulated drivers, 20 starts per scene on every shipped scene; success = reached the"
        " goal with 0 collisions; time = median ratio to the ideal driver from the same start)",
        "",
        "| driver | severity | " + " | ".join(conditions) + " |",
        "|---|---:|" + "---:|" * len(conditions),
    ]
    summary = section["summary"]
    keys = dict.fromkeys((s["user"], s["severity"]) for s in summary)
    for user, severity in keys:
        cells = []
        for cond in conditions:
            rows = [s for s in summary if (s["user"], s["severity"], s["condition"]) == (user, severity, cond)]
            n = sum(r["episodes"] for r in rows)
            success = sum(r["success_rate"] * r["episodes"] for r in rows) / n if n else float("nan")
            times = [r["median_time_ratio_to_ideal"] for r in rows if r["median_time_ratio_to_ideal"] is not None]
            cells.append(f"{success:.0%}, {np.median(times):.2f}x" if times else f"{success:.0%}")
        lines.append(f"| {user} | {severity:g} | " + " | ".join(cells) + " |")
    return lines


def assist_figure(path, scene: str = "apartment", model: str = "switch", severity: float = 1.0, seed: int = 0) -> None:
    """The README's shared-control figure: one simulated driver from the scene's start under each
    condition, beside the scene's demonstration."""
    from hfnav.sim.assist_eval import evaluate_users
    from hfnav.sim.learning import learn_profile, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario
    from hfnav.tools.figures import drives_figure

    problem = build_problem(load_scenario(SCENARIOS / f"{scene}.toml"))
    demos = load_demos(problem, "train")
    profile = learn_profile([(problem, demos)], "cells").profile
    rows = evaluate_users(
        problem, user=model, severity=severity, starts=[(problem.start_xy_m, problem.start_yaw_rad)], seed=seed,
        profile=profile, conditions=("unassisted", "safety", "blend-generic", "blend-learned"), keep_paths=True,
    )  # fmt: skip
    notes = {
        r[
            "condition"
        ]: f" ({'goal' if r['reached'] else 'not reached'}, {r['collisions']} collisions, {r['time_s']:.0f} s)"
        for r in rows
    }
    panel = {
        "title": f"{scene}: a {model} driver at severity {severity:g}",
        "problem": problem,
        "demo": demos[0].xy_m,
        "demo_label": "the user's demonstration (learned profile)",
        "drives": {r["condition"]: r["xy_m"] for r in rows},
        "notes": notes,
    }
    drives_figure(path, [panel])
