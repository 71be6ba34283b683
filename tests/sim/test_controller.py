"""The tracker's clearance lookups: exact against brute force, saturation that decides alike."""

from __future__ import annotations

import numpy as np
import pytest

from hfnav.planner.grid import OccupancyGrid
from hfnav.sim.controller import (
    ControllerSettings,
    PathTracker,
    check_clearance,
    footprint_offsets_m,
    obstacle_clearance,
)


def _random_grid(rng: np.random.Generator) -> OccupancyGrid:
    occ = rng.random((30, 40)) < rng.uniform(0.01, 0.08)
    return OccupancyGrid(occ, float(rng.uniform(0.03, 0.12)), tuple(rng.uniform(-2, 2, 2)))


def _brute_force(grid: OccupancyGrid, pts: np.ndarray, *, border: bool) -> np.ndarray:
    occ = np.pad(grid.occupied, 1, constant_values=True) if border else grid.occupied
    centres = grid.ij_to_xy_m(np.argwhere(occ) - (1 if border else 0))
    d = np.abs(pts[:, None, :] - centres[None]) - 0.5 * grid.resolution_m
    return np.hypot(np.maximum(d[..., 0], 0), np.maximum(d[..., 1], 0)).min(axis=1)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("border", [False, True])
def test_clearance_is_the_exact_distance_to_the_occupied_squares(seed, border):
    rng = np.random.default_rng(seed)
    grid = _random_grid(rng)
    (x0, y0), (w, h) = grid.origin_xy_m, grid.size_xy_m
    pts = np.column_stack([rng.uniform(x0 - 0.3, x0 + w + 0.3, 500), rng.uniform(y0 - 0.3, y0 + h + 0.3, 500)])
    # Points far off the grid, and on the cell boundaries, where the lookups' windows end.
    far = np.array([[x0 - 50.0, y0], [x0 + w + 1e6, y0 + h / 2], [x0 + w / 2, y0 - 1e9]])
    edges = grid.origin_xy_m + grid.resolution_m * rng.integers(-3, 45, (100, 2)).astype(float)
    pts = np.vstack([pts, far, edges])
    res = grid.resolution_m
    for cap in (res, 2 * res):  # and a cap away from the boundaries by exactly the cap
        pts = np.vstack([pts, edges + [cap, 0.0], edges - [0.0, cap], edges + [1e-12, -1e-12]])
    exact = _brute_force(grid, pts, border=border)
    np.testing.assert_allclose(obstacle_clearance(grid, border=border)(pts), exact, rtol=0, atol=1e-12)
    for cap in (0.02, 0.1, 0.37, 5.0, res, 2 * res, 3 * res, np.inf):
        saturated = obstacle_clearance(grid, border=border, saturate_m=cap)(pts)
        # The same formula as the brute force, over the squares that can be nearer: equal bits.
        np.testing.assert_array_equal(saturated, np.minimum(exact, cap))
    with pytest.raises(ValueError):  # a point that is not finite is refused, not passed as clear
        obstacle_clearance(grid, border=border, saturate_m=0.1)(np.array([[np.nan, y0], [x0, y0]]))


def test_clearance_of_an_empty_grid():
    grid = OccupancyGrid(np.zeros((5, 5), bool), 0.1, (0.0, 0.0))
    pts = np.zeros((3, 2))
    assert np.all(np.isinf(obstacle_clearance(grid, border=False)(pts)))
    assert np.all(obstacle_clearance(grid, border=False, saturate_m=0.1)(pts) == 0.1)


@pytest.mark.parametrize("seed", range(4))
def test_the_saturated_check_decides_as_the_exact_one(seed):
    """Random poses near walls: the footprint check commands the same with either lookup."""
    rng = np.random.default_rng(seed)
    res = 0.05
    occ = np.zeros((60, 80), bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    for _ in range(12):
        i, j = rng.integers(4, 56), rng.integers(4, 76)
        occ[i : i + rng.integers(1, 6), j : j + rng.integers(1, 6)] = True
    grid = OccupancyGrid(occ, res, (0.0, 0.0))
    settings = ControllerSettings()
    exact = obstacle_clearance(grid, border=False)
    saturated = check_clearance(grid, settings, border=False)
    fp = footprint_offsets_m(1.0, 0.6)
    free = grid.ij_to_xy_m(np.argwhere(~occ))
    decided = 0
    for _ in range(150):
        xy = free[rng.integers(len(free))]
        yaw = float(rng.uniform(-np.pi, np.pi))
        path = xy + np.outer(np.linspace(0, 2, 30), [np.cos(rng.uniform(-np.pi, np.pi)), 1.0])
        c, s = np.cos(yaw), np.sin(yaw)
        now = float(exact(xy + fp @ np.array([[c, s], [-s, c]])).min())
        current = (float(rng.uniform(-0.2, 1.0)), float(rng.uniform(-1, 1)))
        commands = []
        for fn in (exact, saturated):
            tracker = PathTracker(path, settings, max_speed_mps=1.0, goal_radius_m=0.2, accel_limits=(0.8, 2.0))
            commands.append(tracker.command(xy, yaw, now, fn, fp, current=current))
        assert commands[0] == commands[1]
        decided += commands[0] != (0.0, 0.0)
    assert decided > 30  # the poses exercise the check, not only standing still
