"""From a scenario to a planning problem: the measured grid, its C-space, goals, start, demos.

This is where a scenario's metric task meets the planner's cells. Every check that can fail
on a user's input (a start inside a wall, a goal off the map, an unreachable goal, a
demonstration through an obstacle) raises :class:`TaskError` with the scenario's file name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hfnav.planner.demos import DemoError, SupervisionSettings, supervision_from_demos
from hfnav.planner.field import goal_connected
from hfnav.planner.grid import OccupancyGrid
from hfnav.planner.learn import LearnResult, LearnSettings, learn
from hfnav.planner.paper_baseline import learn_paper
from hfnav.planner.policy import segment_cells
from hfnav.sim.demo_csv import DemoRecording, read_demo_csv
from hfnav.sim.scenario import Scenario

__all__ = ["PlanningProblem", "TaskError", "learn_problem", "load_demos", "problem_for"]


class TaskError(ValueError):
    """The scenario's task cannot be posed on its grid."""


@dataclass(frozen=True)
class PlanningProblem:
    """Everything the planner needs for one scenario.

    Attributes
    ----------
    scenario : Scenario
    grid : OccupancyGrid
        As measured (ray cast) or given (grid-only).
    cspace : OccupancyGrid
        ``grid`` inflated by the chair's radius (grid-only scenarios are C-space already).
    goal : ndarray of bool, shape (rows, cols)
    goal_xy_m : ndarray, shape (g, 2)
    start_xy_m : ndarray (2,) or None
    start_yaw_rad : float
    """

    scenario: Scenario
    grid: OccupancyGrid
    cspace: OccupancyGrid
    goal: np.ndarray
    goal_xy_m: np.ndarray
    start_xy_m: np.ndarray | None
    start_yaw_rad: float

    @property
    def reachable(self) -> np.ndarray:
        return goal_connected(self.cspace.occupied, self.goal)

    def check_start(self, xy_m, what: str = "start") -> tuple[int, int]:
        """The cell of ``xy_m``; raises TaskError if it is off the map, blocked or unreachable."""
        where = self.scenario.path
        ij = self.cspace.xy_m_to_ij(np.asarray(xy_m, float))
        x, y = (float(v) for v in xy_m)
        if not self.cspace.contains_ij(ij):
            raise TaskError(f"{where}: {what} ({x:.2f}, {y:.2f}) m is off the map")
        i, j = int(ij[0]), int(ij[1])
        if self.grid.occupied[i, j]:
            raise TaskError(f"{where}: {what} ({x:.2f}, {y:.2f}) m is inside an obstacle")
        if self.cspace.occupied[i, j]:
            raise TaskError(f"{where}: {what} ({x:.2f}, {y:.2f}) m is too close to an obstacle for the chair")
        if not self.reachable[i, j]:
            raise TaskError(f"{where}: the goal is unreachable from the {what} ({x:.2f}, {y:.2f}) m")
        return i, j


def problem_for(scenario: Scenario, world=None) -> PlanningProblem:
    """Build the planning problem; ``world`` (a :class:`sim.world.World`) is needed for scenes."""
    where = scenario.path
    if scenario.grid_only:
        grid, goal = scenario.cell_grid()
        inflate = scenario.grid.inflate_m or 0.0
    else:
        if world is None:
            raise ValueError("a scene scenario needs a World to ray-cast its grid")
        grid = world.ray_cast_occupancy()
        goal = np.zeros(grid.shape, bool)
        inflate = scenario.grid.inflate_m if scenario.grid.inflate_m is not None else scenario.chair.inflation_radius_m
    cspace = grid.inflate(inflate)
    for k, gxy in enumerate(scenario.task.goal_xy_m):
        ij = grid.xy_m_to_ij(np.asarray(gxy))
        label = f"goal {k + 1} ({gxy[0]:.2f}, {gxy[1]:.2f}) m"
        if not grid.contains_ij(ij):
            raise TaskError(f"{where}: {label} is off the map")
        if grid.occupied[tuple(ij)]:
            raise TaskError(f"{where}: {label} is inside an obstacle")
        if cspace.occupied[tuple(ij)]:
            raise TaskError(f"{where}: {label} is too close to an obstacle for the chair")
        goal[tuple(ij)] = True
    if not goal.any():
        raise TaskError(f"{where}: no goal: give [task] goal_xy_m (or G cells in [grid] cells)")
    goal_xy = grid.ij_to_xy_m(np.argwhere(goal))
    start = np.asarray(scenario.task.start_xy_m, float) if scenario.task.start_xy_m is not None else None
    problem = PlanningProblem(scenario, grid, cspace, goal, goal_xy, start, scenario.task.start_yaw_rad)
    if start is not None:
        problem.check_start(start)
    return problem


def load_demos(problem: PlanningProblem, role: str = "train") -> list[tuple[np.ndarray, DemoRecording | None]]:
    """Demonstrations of ``role`` as cell-coordinate polylines, each with its recording (or None).

    A recorded demonstration must not pass through an obstacle of the measured grid; it may
    graze the inflated margin, as real driving does.
    """
    sc = problem.scenario
    out = []
    for k, d in enumerate(sc.demos):
        if d.role != role:
            continue
        if d.cells_rc is not None:
            xy_cell = np.array([[c, r] for r, c in d.cells_rc], float)
            rec = None
            label = f"demos[{k}]"
        else:
            rec = read_demo_csv(d.file)
            xy_cell = problem.grid.xy_m_to_xy_cell(rec.path_xy_m())
            label = str(d.file)
        rows, cols = problem.grid.shape
        for a, b in zip(xy_cell[:-1], xy_cell[1:], strict=True):
            ij = segment_cells(a, b)
            inside = (ij[:, 0] >= 0) & (ij[:, 0] < rows) & (ij[:, 1] >= 0) & (ij[:, 1] < cols)
            if not inside.all():
                raise TaskError(f"{label}: the demonstration leaves the map of {sc.path}")
            blocked = problem.grid.occupied[ij[:, 0], ij[:, 1]]
            if blocked.any():
                xy = problem.grid.ij_to_xy_m(ij[blocked][0])
                raise TaskError(
                    f"{label}: the demonstration passes through an obstacle at ({xy[0]:.2f}, {xy[1]:.2f}) m"
                )
        out.append((xy_cell, rec))
    return out


def learn_problem(
    problem: PlanningProblem,
    demos_xy_cell: list[np.ndarray],
    *,
    method: str | None = None,
    supervision: SupervisionSettings | None = None,
    settings: LearnSettings | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> LearnResult:
    """Learn per-cell parameters on the problem's C-space from demonstrations."""
    spec = problem.scenario.learn
    method = method or spec.method
    supervision = supervision or spec.supervision
    settings = settings or spec.settings
    occ = problem.cspace.occupied
    try:
        sup = supervision_from_demos(
            demos_xy_cell, occ, problem.goal, supervision, allow_blocked=not problem.scenario.grid_only
        )
    except DemoError as exc:
        raise TaskError(f"{problem.scenario.path}: {exc}") from None
    if method == "paper":
        if settings.optimizer != "gd":
            settings = LearnSettings(**{**settings.__dict__, "optimizer": "gd"})
        return learn_paper(occ, problem.goal, sup, settings, progress=progress)
    return learn(occ, problem.goal, sup, settings, progress=progress)
