"""Bench section ``assist``: shared control with simulated impaired drivers on the shipped scenes.

Every shipped scene x user model x two severities, 20 starts each (the scenario's own and 19
random), under every condition of :mod:`hfnav.sim.assist_eval`; ``blend-learned`` uses the
per-cell profile learned from the scene's demonstration (ward_keep_right's is a held-out one
of the transfer tests, learned from here as the user's own). Cells run on two worker processes
(``spawn``), each cell's drivers seeded from the section's generator. ``--quick``: the gallery,
tremor at severity 1, one start (the scenario's own), and the tick timing from one drive, not three.
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np

from hfnav.tools.bench_sections import SCENARIOS

__all__ = ["SCENES", "assist_figure", "bench_assist", "markdown"]

SCENES = ("apartment", "office", "lounge", "gallery", "sandbox", "ward_keep_right")
MODELS = ("tremor", "delay", "switch", "drift")
SEVERITIES = (0.5, 1.0)
STARTS = 20


def _cell(task: tuple) -> list[dict]:
    scene, model, severity, n_starts, seed = task
    from hfnav.sim.assist_eval import evaluate_users
    from hfnav.sim.episode import random_starts
    from hfnav.sim.learning import learn_profile, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    problem = build_problem(load_scenario(SCENARIOS / f"{scene}.toml"))
    demos = load_demos(problem, "train") or load_demos(problem, "heldout")
    profile = learn_profile([(problem, demos)], "cells").profile
    rng = np.random.default_rng(seed)
    starts = [(problem.start_xy_m, problem.start_yaw_rad)] + random_starts(problem, n_starts - 1, rng)
    rows = evaluate_users(
        problem, user=model, severity=severity, starts=starts, seed=seed, profile=profile, demo_xy_m=demos[0].xy_m
    )
    return [{"scene": scene, **r} for r in rows]


def bench_assist(quick: bool, rng: np.random.Generator, say, *, starts: int = STARTS) -> dict:
    """Episode rows and, per (scene, model, severity, condition), the summary; ``starts`` per cell."""
    from hfnav.sim.assist_eval import summarize

    cells = [("gallery", "tremor", 1.0)] if quick else [(s, m, v) for s in SCENES for m in MODELS for v in SEVERITIES]
    # The ideal driver under each assist: how often the help changes a good driver's command.
    cells += [] if quick else [(s, "ideal", 0.0) for s in SCENES]
    seeds = rng.integers(0, 2**31, len(cells))
    tasks = [(s, m, v, 1 if quick else starts, int(seed)) for (s, m, v), seed in zip(cells, seeds, strict=True)]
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
    timing = tick_timing(repeats=1 if quick else 3)
    say(f"  assisted teleop: {timing['ms_per_tick_median']:.1f} ms per 30 Hz tick (blend on the learned profile)")
    return {"episodes": rows, "summary": summaries(rows), "tick_timing": timing}


def summaries(rows: list[dict]) -> list[dict]:
    """One summary row per (scene, user model, severity, condition) of episode rows."""
    from hfnav.sim.assist_eval import summarize

    out = []
    for scene, model, severity in dict.fromkeys((r["scene"], r["user"], r["severity"]) for r in rows):
        cell = [r for r in rows if (r["scene"], r["user"], r["severity"]) == (scene, model, severity)]
        for cond, s in summarize(cell).items():
            out.append({"scene": scene, "user": model, "severity": severity, "condition": cond, **s})
    return out


def tick_timing(scene: str = "office", repeats: int = 3) -> dict:
    """Wall time per control tick of an assisted teleop drive (blend on the learned profile, the
    scripted demonstration as input), against the 33.3 ms a 30 Hz terminal session allows."""
    import statistics
    import time

    from hfnav.sim.assist import AssistSettings, build_assistant
    from hfnav.sim.demo_csv import TickRecorder
    from hfnav.sim.learning import learn_profile, load_demos
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario
    from hfnav.sim.teleop import ScriptInput, teleop
    from hfnav.sim.world import World

    sc = load_scenario(SCENARIOS / f"{scene}.toml")
    problem = build_problem(sc)
    profile = learn_profile([(problem, load_demos(problem))], "cells").profile
    per_tick = []
    for _ in range(repeats):
        assistant = build_assistant(problem, AssistSettings(mode="blend"), profile)
        with World(sc) as world:
            t0 = time.perf_counter()
            result = teleop(
                sc, ScriptInput(SCENARIOS / "demos" / f"{scene}_keep_right.script"), TickRecorder(), world=world,
                start_xy_m=problem.start_xy_m, start_yaw_rad=problem.start_yaw_rad, assistant=assistant,
            )  # fmt: skip
            per_tick.append((time.perf_counter() - t0) / result.ticks)
    ms = 1e3 * statistics.median(per_tick)
    return {"scene": scene, "ms_per_tick_median": round(ms, 3), "budget_ms": round(1e3 / 30, 3)}


def markdown(result: dict) -> list[str]:
    """The README's shared-control table: per user model and severity, over the scenes."""
    section = result.get("assist")
    if not section:
        return []
    conditions = ("unassisted", "safety", "blend-generic", "blend-learned")
    n_starts = 1 + max((r["start"] for r in section["episodes"]), default=0)
    scenes = len({r["scene"] for r in section["episodes"]})
    lines = [
        "",
        f"**Shared control** (simulated drivers, {n_starts} starts per scene on {scenes} shipped scenes; success = reached the"
        " goal with 0 collisions; time = median over scenes of the median ratio to the ideal driver from the same"
        " start, over the episodes that reached the goal, from starts the ideal driver reached; target: where"
        " unassisted drives fail 30% or more, blend-learned succeeds 95% in at most 1.3x)",
        "",
        "| driver | severity | " + " | ".join(conditions) + " | target |",
        "|---|---:|" + "---:|" * len(conditions) + ":---:|",
    ]
    summary = [s for s in section["summary"] if s["user"] != "ideal"]
    keys = dict.fromkeys((s["user"], s["severity"]) for s in summary)
    for user, severity in keys:
        cells, scores = [], {}
        for cond in conditions:
            rows = [s for s in summary if (s["user"], s["severity"], s["condition"]) == (user, severity, cond)]
            n = sum(r["episodes"] for r in rows)
            # Counted in whole episodes, so that a rate exactly at a threshold is not tipped by rounding.
            wins = sum(round(r["success_rate"] * r["episodes"]) for r in rows)
            success = wins / n if n else float("nan")
            times = [r["median_time_ratio_to_ideal"] for r in rows if r["median_time_ratio_to_ideal"] is not None]
            time_ratio = float(np.median(times)) if times else None
            scores[cond] = (wins, n, time_ratio)
            cells.append(f"{success:.0%}, {time_ratio:.2f}x" if time_ratio is not None else f"{success:.0%}")
        wins, n, time_ratio = scores["blend-learned"]
        unassisted_wins, unassisted_n, _ = scores["unassisted"]
        if 10 * (unassisted_n - unassisted_wins) < 3 * unassisted_n:  # the target is where 30% or more fail
            target = "n/a"
        else:
            target = "met" if 100 * wins >= 95 * n and time_ratio is not None and time_ratio <= 1.3 else "missed"
        lines.append(f"| {user} | {severity:g} | " + " | ".join(cells) + f" | {target} |")
    ideal = [s for s in section["summary"] if s["user"] == "ideal" and s["condition"] != "ideal"]
    if ideal:
        shares = {}
        for s in ideal:
            shares.setdefault(s["condition"], []).append((s["mean_disagreement"], s["episodes"]))
        text = ", ".join(f"{c} {sum(d * n for d, n in v) / sum(n for _, n in v):.1%}" for c, v in shares.items())
        lines += ["", f"The ideal driver: the executed command differed from theirs on {text} of ticks."]
    demo = {}
    for r in section["episodes"]:
        if r["user"] != "ideal" and r["hausdorff_to_demo_m"] is not None and r["condition"].startswith("blend"):
            demo.setdefault(r["condition"], []).append(r["hausdorff_to_demo_m"])
    if demo:
        text = ", ".join(f"{c} {np.mean(v):.2f} m" for c, v in demo.items())
        lines += ["", f"From each scene's own start, mean Hausdorff distance to its demonstration: {text}."]
    timing = section.get("tick_timing")
    if timing:
        lines += [
            "",
            f"Assisted teleop ({timing['scene']}, blend on the learned profile): {timing['ms_per_tick_median']:.1f} ms"
            f" of computation per tick, of the {timing['budget_ms']:.1f} ms a 30 Hz session allows.",
        ]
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
    demos = load_demos(problem, "train") or load_demos(problem, "heldout")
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
