"""Building-scale measurements of ``hfnav bench``: learning in one room of an epic floor plan,
and the naive SuperLU solve every solver row is compared with.

A room-learning case is built from an epic map and a seeded generator: a wall-following
demonstration of about ``length_m`` towards the map's goal, made by a shortest path whose cell
cost grows with the distance from a preferred wall clearance. Each case runs in a fresh
process, so its peak resident memory is its own.
"""

from __future__ import annotations

import multiprocessing
import resource
import statistics
import time
import warnings
from pathlib import Path
from queue import Empty

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra
from scipy.sparse.linalg import splu

from hfnav.planner.demos import SupervisionSettings, supervision_from_demos
from hfnav.planner.field import assemble, goal_connected, solve_field, weights
from hfnav.planner.grid import load_epic_png
from hfnav.planner.learn import LearnSettings, learn
from hfnav.planner.region import learning_region

__all__ = ["naive_splu_seconds", "room_learning", "wall_following_demo"]

RESOLUTION_M = 0.05  # the epic maps' cell, as the issue's willow_garage scenario used it


def naive_splu_seconds(occupied: np.ndarray, goal: np.ndarray) -> float:
    """Seconds of ``scipy.sparse.linalg.splu`` with default options, and one solve, on the generic field."""
    reachable = goal_connected(occupied, goal)
    system = assemble(reachable & ~goal, goal.astype(float), weights(np.zeros((3, *occupied.shape))))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
        t0 = time.perf_counter()
        splu(system.A).solve(system.b)
        return time.perf_counter() - t0


def wall_following_demo(
    occupied: np.ndarray, goal: np.ndarray, rng: np.random.Generator, *, length_m: float, clearance_m: float = 0.3
) -> np.ndarray:
    """A polyline (n, 2) in cell coordinates ending at a goal cell, keeping about ``clearance_m`` from walls."""
    rows, cols = occupied.shape
    reachable = goal_connected(occupied, goal)
    cells = np.flatnonzero(reachable)
    index = np.full(occupied.size, -1, np.int64)
    index[cells] = np.arange(cells.size)
    index = index.reshape(occupied.shape)
    want = clearance_m / RESOLUTION_M
    clearance = ndimage.distance_transform_edt(~occupied)
    cost = 1.0 + 5.0 * np.abs(clearance - want) / want
    heads, tails, lengths = [], [], []
    for di, dj in ((0, 1), (1, 0)):
        both = reachable[: rows - di, : cols - dj] & reachable[di:, dj:]
        ii, jj = np.nonzero(both)
        heads.append(index[ii, jj])
        tails.append(index[ii + di, jj + dj])
        lengths.append(0.5 * (cost[ii, jj] + cost[ii + di, jj + dj]))
    graph = sp.csr_matrix(
        (np.concatenate(lengths), (np.concatenate(heads), np.concatenate(tails))), shape=(cells.size,) * 2
    )
    goal_node = index.flat[np.flatnonzero(goal)[0]]
    _, pred = dijkstra(graph, directed=False, indices=goal_node, return_predecessors=True)
    hops = np.full(cells.size, -1, np.int64)
    hops[goal_node] = 0
    # Hop counts along the tree, level by level from the goal.
    frontier = np.array([goal_node])
    children = sp.csr_matrix(
        (np.ones(int((pred >= 0).sum())), (pred[pred >= 0], np.flatnonzero(pred >= 0))), shape=(cells.size,) * 2
    )
    depth = 0
    while frontier.size:
        depth += 1
        frontier = children[frontier].indices
        hops[frontier] = depth
    want_hops = length_m / RESOLUTION_M
    near_wall = np.abs(clearance.flat[cells] - want) < 0.5
    candidates = np.flatnonzero(near_wall & (np.abs(hops - want_hops) < 0.05 * want_hops))
    if not candidates.size:
        raise ValueError(f"no start {length_m} m from the goal at {clearance_m} m from a wall")
    node = int(rng.choice(candidates))
    path = [node]
    while path[-1] != goal_node:
        path.append(int(pred[path[-1]]))
    r, c = np.divmod(cells[np.array(path)], cols)
    return np.stack([c, r], axis=1).astype(float)


def _room_learning_child(map_path: str, seed: int, length_m: float, queue) -> None:
    grid, goal = load_epic_png(map_path)
    occ = grid.occupied
    demo = wall_following_demo(occ, goal, np.random.default_rng(seed), length_m=length_m)
    sup = supervision_from_demos([demo], occ, goal, SupervisionSettings())
    settings = LearnSettings(threshold=1e-6, max_evaluations=500, stall_window=25, stall_rtol=1e-3, region="demos")
    t0 = time.perf_counter()
    res = learn(occ, goal, sup, settings)
    seconds = time.perf_counter() - t0
    region = learning_region(goal_connected(occ, goal) & ~goal, sup.cells, margin_cell=settings.region_margin_cell)
    queue.put(
        {
            "seconds": seconds,
            "evaluations": res.evaluations,
            "final_error": res.final_error,
            "converged": res.converged,
            "stop_reason": res.stop_reason,
            "demo_length_m": float(np.hypot(*np.diff(demo, axis=0).T).sum() * RESOLUTION_M),
            "region_cells": int(region.sum()),
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        }
    )


def room_learning(map_path: Path, rng: np.random.Generator, *, length_m: float = 19.0, repeats: int = 3) -> dict:
    """Learn one wall-following room demonstration on an epic map by region learning.

    Each repeat runs in a fresh process with the same demonstration; returns the median
    seconds and the largest peak RSS, and the naive splu solve of the same map, timed here.
    """
    seed = int(rng.integers(2**31))
    ctx = multiprocessing.get_context("spawn")
    runs = []
    for _ in range(repeats):
        queue = ctx.Queue()
        proc = ctx.Process(target=_room_learning_child, args=(str(map_path), seed, length_m, queue))
        proc.start()
        while True:
            try:
                runs.append(queue.get(timeout=5.0))
                break
            except Empty:
                if not proc.is_alive():
                    raise RuntimeError(
                        f"room learning on {map_path.name} ended without a result (exit code {proc.exitcode})"
                    ) from None
        proc.join()
    grid, goal = load_epic_png(map_path)
    naive = statistics.median(naive_splu_seconds(grid.occupied, goal) for _ in range(repeats))
    one_solve = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        solve_field(grid.occupied, goal)
        one_solve.append(time.perf_counter() - t0)
    solve_s = statistics.median(one_solve)
    seconds = statistics.median(r["seconds"] for r in runs)
    first = runs[0]
    return {
        "scene": f"epic/{map_path.stem}",
        "rows": grid.occupied.shape[0],
        "cols": grid.occupied.shape[1],
        "cells": int(grid.occupied.size),
        "demos": 1,
        "supervision": "tube",
        "region": "demos",
        "demo_length_m": round(first["demo_length_m"], 2),
        "region_cells": first["region_cells"],
        "evaluations": first["evaluations"],
        "seconds": round(seconds, 3),
        "seconds_runs": [round(r["seconds"], 3) for r in runs],
        "final_error": first["final_error"],
        "converged": first["converged"],
        "reached_threshold": first["final_error"] < 1e-6,
        "stop_reason": first["stop_reason"],
        "peak_rss_gb": round(max(r["peak_rss_gb"] for r in runs), 3),
        "naive_splu_seconds": round(naive, 3),
        "ratio_to_naive_splu": round(seconds / naive, 3),
        "one_solve_seconds": round(solve_s, 3),
        "ratio_to_one_solve": round(seconds / solve_s, 3),
    }
