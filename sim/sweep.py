"""Sweeps: many independent episodes in parallel processes, or on a Ray cluster.

Every episode runs in a fresh world from a start drawn with a seeded generator, so a sweep's
results depend only on its scenarios, ``starts`` and ``seed``: the process pool and Ray give
identical numbers, in the same order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["SweepError", "SweepTask", "aggregate", "plan_tasks", "run_sweep", "run_task"]


@dataclass(frozen=True)
class SweepTask:
    index: int
    scenario: str
    field: str
    start_xy_m: tuple[float, float]
    start_yaw_rad: float


@lru_cache(maxsize=8)
def _problem(scenario_path: str):
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario

    return build_problem(load_scenario(scenario_path))


@lru_cache(maxsize=16)
def _field(scenario_path: str, kind: str):
    from hfnav.planner.field import solve_field
    from hfnav.sim.learning import learn_profile, load_demos

    problem = _problem(scenario_path)
    params = None
    if kind == "learned":
        demos = load_demos(problem)
        if not demos:
            raise ValueError(f"{scenario_path}: no demonstrations to learn the 'learned' field from")
        params = problem.profile_params(learn_profile([(problem, demos)], "cells").profile)
    return solve_field(problem.cspace.occupied, problem.goal, params)


def plan_tasks(scenarios: list[str], starts: int, seed: int, fields: tuple[str, ...] = ("generic",)) -> list[SweepTask]:
    """The episodes of a sweep: ``starts`` random starts per scenario, each driven with every field."""
    from hfnav.sim.episode import random_starts

    tasks = []
    for k, path in enumerate(scenarios):
        rng = np.random.default_rng([seed, k])
        for xy, yaw in random_starts(_problem(str(path)), starts, rng):
            for f in fields:
                tasks.append(SweepTask(len(tasks), str(path), f, (float(xy[0]), float(xy[1])), float(yaw)))
    return tasks


def run_task(task: SweepTask) -> dict:
    """Run one episode; returns its metrics with the task's identity."""
    from hfnav.sim.episode import run_episode

    problem = _problem(task.scenario)
    ep = run_episode(
        problem, _field(task.scenario, task.field), label=task.field,
        start_xy_m=np.array(task.start_xy_m), start_yaw_rad=task.start_yaw_rad,
    )  # fmt: skip
    metrics = ep.metrics()
    metrics.update(
        index=task.index,
        scenario=problem.scenario.name,
        scenario_file=task.scenario,
        start_yaw_rad=round(task.start_yaw_rad, 6),
        mean_deviation_from_plan_m=round(ep.plan_deviation_m, 4),
    )
    return metrics


class SweepError(ValueError):
    """The sweep's backend cannot be started (a Ray address that does not answer, ...)."""


def _die_with_parent() -> None:
    """Worker initialiser: on Linux, ask the kernel to end this process when its parent dies
    (even by SIGKILL), so no worker outlives the sweep."""
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles interrupts and ends the pool


def run_sweep(tasks: list[SweepTask], *, workers: int = 1, ray_address: str | None = None, progress=None) -> list[dict]:
    """Run the tasks; results come back in task order whatever the backend.

    An interrupt (SIGINT, or SIGTERM turned into one by the command) ends every worker: the
    process pool is terminated, and a Ray instance started here (``local``) is shut down.
    """
    if ray_address is not None:
        import ray

        from hfnav.sim import quiet_c_output

        try:
            with quiet_c_output():  # Ray's C++ client logs every retry to stderr
                if ray_address == "local":
                    ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
                else:
                    ray.init(address=ray_address, log_to_driver=False)
        except Exception as exc:  # Ray raises ConnectionError, ValueError, RuntimeError, ...
            raise SweepError(f"--ray {ray_address}: cannot start or reach Ray ({type(exc).__name__}: {exc})") from None
        try:
            remote = ray.remote(run_task)
            refs = [remote.remote(t) for t in tasks]
            results = []
            for n, ref in enumerate(refs):
                results.append(ray.get(ref))
                if progress:
                    progress(n + 1)
        finally:
            ray.shutdown()
    elif workers <= 1:
        results = []
        for n, t in enumerate(tasks):
            results.append(run_task(t))
            if progress:
                progress(n + 1)
    else:
        import multiprocessing as mp

        # Pool (not ProcessPoolExecutor): leaving its block terminates the workers at once, where an
        # executor would first wait for every task already handed to it.
        with mp.get_context("spawn").Pool(workers, initializer=_die_with_parent) as pool:
            results = []
            for n, r in enumerate(pool.imap(run_task, tasks, chunksize=1)):
                results.append(r)
                if progress:
                    progress(n + 1)
    return sorted(results, key=lambda r: r["index"])


def aggregate(results: list[dict]) -> list[dict]:
    """Per scenario and field: reach rate, collisions, deviation from the planned path, times."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["scenario"], r["field"]), []).append(r)
    out = []
    for (scenario, fld), rs in sorted(groups.items()):
        dev = np.array([r["mean_deviation_from_plan_m"] for r in rs])
        reached = np.array([r["reached_goal"] for r in rs])
        out.append(
            {
                "scenario": scenario,
                "field": fld,
                "episodes": len(rs),
                "reach_rate": float(reached.mean()),
                "collisions": int(sum(r["collisions"] for r in rs)),
                "mean_deviation_from_plan_m": float(dev.mean()),
                "p95_deviation_from_plan_m": float(np.percentile(dev, 95)),
                "mean_time_s": float(np.mean([r["time_s"] for r in rs])),
                "failures": [
                    {"index": r["index"], "start_xy_m": r["start_xy_m"], "end_reason": r["end_reason"]}
                    for r in rs
                    if not (r["reached_goal"] and r["collisions"] == 0)
                ],
            }
        )
    return out
