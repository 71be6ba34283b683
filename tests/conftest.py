"""Shared fixtures: seeded random problems and paths to shipped data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
EPIC = SCENARIOS / "maps" / "epic"


def random_problem(rng: np.random.Generator, *, rows=None, cols=None, density=None, n_goals=None, t_max=6.0):
    """A random occupancy grid with goals and parameters |t| <= t_max."""
    rows = rows or int(rng.integers(6, 40))
    cols = cols or int(rng.integers(6, 40))
    density = rng.uniform(0.0, 0.4) if density is None else density
    occ = rng.random((rows, cols)) < density
    free = np.argwhere(~occ)
    if len(free) == 0:
        occ[0, 0] = False
        free = np.argwhere(~occ)
    n_goals = n_goals or int(rng.integers(1, 4))
    goal = np.zeros_like(occ)
    for k in rng.choice(len(free), size=min(n_goals, len(free)), replace=False):
        goal[tuple(free[k])] = True
    params = rng.uniform(-t_max, t_max, (3, rows, cols))
    return occ, goal, params


def split_grid() -> tuple[np.ndarray, np.ndarray]:
    """A 5x9 grid cut in two by a wall in column 4, with its goal at (2, 1) on the left."""
    occ = np.zeros((5, 9), bool)
    occ[:, 4] = True
    goal = np.zeros_like(occ)
    goal[2, 1] = True
    return occ, goal


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)
