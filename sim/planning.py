"""From a scenario to a planning problem: the measured grid, its C-space, goals and start.

:func:`build_problem` is the one place where a scenario's metric task meets the planner's
cells. It takes the resolution and the inflation radius explicitly (defaults: the scenario's)
and records what it used on the :class:`PlanningProblem`. Every check that can fail on a user's
input (a start inside a wall, a goal off the map, an unreachable goal) raises
:class:`TaskError` with the scenario's file name.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hfnav.planner.field import goal_connected
from hfnav.planner.grid import OccupancyGrid
from hfnav.planner.raster import ObstacleGeometry
from hfnav.sim.scenario import Scenario

__all__ = ["PlanningProblem", "TaskError", "build_problem", "inflation_radius_m"]


class TaskError(ValueError):
    """The scenario's task cannot be posed on its grid."""


@dataclass(frozen=True)
class PlanningProblem:
    """Everything the planner needs for one scenario.

    Attributes
    ----------
    scenario : Scenario
        As loaded, with ``[grid] resolution_m`` set to the resolution used.
    grid : OccupancyGrid
        As measured (ray cast) or given (grid-only).
    cspace : OccupancyGrid
        ``grid`` inflated by ``inflation_m``.
    goal : ndarray of bool, shape (rows, cols)
    goal_xy_m : ndarray, shape (g, 2)
        Centres of the goal cells, world metres.
    start_xy_m : ndarray (2,) or None
    start_yaw_rad : float
    inflation_m : float
        The C-space inflation radius used, metres.
    place_kinds : tuple of str
        Empty when the goals are the scenario's; for a scenario without goals built with
        ``places_as_goals``, ``"room"`` or ``"door"`` per goal cell (in ``goal_xy_m`` order).
    obstacles : ObstacleGeometry or None
        The measured obstacles' geometry (boxes exactly, the rest as cells), which the footprint
        check and the clearance figures measure against and the C-space is inflated from (a
        centre-ray grid's from its own cells too); None for grid-only scenarios, whose cells are
        the obstacles.
    """

    scenario: Scenario
    grid: OccupancyGrid
    cspace: OccupancyGrid
    goal: np.ndarray
    goal_xy_m: np.ndarray
    start_xy_m: np.ndarray | None
    start_yaw_rad: float
    inflation_m: float
    place_kinds: tuple[str, ...] = ()
    obstacles: ObstacleGeometry | None = None

    def cell_clearance_m(self) -> np.ndarray:
        """Metres (rows, cols) from each cell centre to the nearest obstacle: measured from the
        geometry (:attr:`obstacles`) where there is one, else from the grid's cells' squares (and
        the border, for grid-only scenarios)."""
        if self.obstacles is None:
            return self.grid.obstacle_distance_m(border_is_obstacle=self.scenario.grid_only)
        reach = 2.0 * float(np.hypot(self.scenario.chair.length_m, self.scenario.chair.width_m))
        return self.obstacles.cell_distance_m(self.grid, max_distance_m=reach)

    def profile_params(
        self, profile, goal: np.ndarray | None = None, *, source: str = "profile", direction: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. 2's parameters (3, rows, cols) that ``profile`` (:class:`hfnav.planner.profile.Profile`)
        gives this problem's C-space toward ``goal`` (rows, cols) bool, its own goals by default.
        ``direction`` (2, rows, cols) is the travel frame toward that goal when the caller has it
        (:func:`hfnav.planner.travel.travel_frame`; computed only for the kinds that use one
        otherwise). Raises ProfileError naming ``source`` for a profile that does not fit."""
        goal = self.goal if goal is None else goal
        return profile.params_for(self.cspace, goal, source=source, direction=direction)

    @property
    def resolution_m(self) -> float:
        return self.grid.resolution_m

    @property
    def reachable(self) -> np.ndarray:
        return goal_connected(self.cspace.occupied, self.goal)

    def check_start(self, xy_m, what: str = "start") -> tuple[int, int]:
        """The cell of ``xy_m``; raises TaskError if it is off the map, blocked or unreachable."""
        where = self.scenario.path
        xy = np.asarray(xy_m, float)
        x, y = (float(v) for v in xy)
        if not np.isfinite(xy).all():
            raise TaskError(f"{where}: {what} must be finite, got ({x}, {y})")
        ij = self.cspace.xy_m_to_ij(xy)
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

    def with_goal(self, xy_m) -> PlanningProblem:
        """The same problem with one goal at ``xy_m`` instead (checked like the scenario's goals)."""
        ij = self.cspace.xy_m_to_ij(np.asarray(xy_m, float))
        x, y = (float(v) for v in xy_m)
        if not self.cspace.contains_ij(ij) or self.cspace.occupied[tuple(ij)]:
            raise TaskError(f"{self.scenario.path}: goal ({x:.2f}, {y:.2f}) m is off the map or blocked for the chair")
        goal = np.zeros(self.grid.shape, bool)
        goal[tuple(ij)] = True
        return replace(self, goal=goal, goal_xy_m=self.grid.ij_to_xy_m(np.argwhere(goal)), start_xy_m=None)

    def distance_to_goal_m(self, xy_m) -> float:
        """Metres from ``xy_m`` (2,) to the nearest goal cell's centre."""
        return float(np.hypot(*(self.goal_xy_m - np.asarray(xy_m, float)).T).min())


def inflation_radius_m(scenario: Scenario) -> float:
    """The C-space inflation radius a scenario asks for: ``[grid] inflate_m`` when given, else
    the chair's half width plus its margin for scenes, and 0 for grid-only scenarios (whose
    cells are C-space already)."""
    if scenario.grid.inflate_m is not None:
        return scenario.grid.inflate_m
    return 0.0 if scenario.grid_only else scenario.chair.inflation_radius_m


def _check_size(shape, resolution_m: float, max_cells: int | None, where) -> None:
    rows, cols = shape
    if max_cells is not None and rows * cols > max_cells:
        raise TaskError(
            f"{where}: a {rows}x{cols} grid at {resolution_m:g} m ({rows * cols:,} cells) is more than the "
            f"{max_cells:,} cells a solve can have in the memory allowed (what is available, or --max-memory-gb); "
            "use a coarser resolution_m or tighter bounds"
        )


def _measure(world, scenario: Scenario, max_cells: int | None, inflation_m: float):
    """Measure the scenario's grid, refusing one too large to solve or with nothing measured.
    Returns the grid, its obstacles' geometry, and the distance (rows, cols) from each cell
    centre to the obstacles to inflate it by (None without inflation): for a conservative grid,
    to the geometry; for a centre-ray grid, to the nearer of the geometry and the grid's own
    cells' squares. The C-space then blocks every cell either puts within the inflation radius:
    the cells can leave out the end of a wall at an angle, and the geometry alone (not the
    cells, on which the transfer hyperparameters were chosen) frees cells beside walls that cut
    a cell, which cost the transfer test rows turned by 30 degrees their lead.
    """
    _, shape, res = world.grid_frame(scenario.grid)
    _check_size(shape, res, max_cells, scenario.path)
    grid = world.measure_occupancy(scenario.grid)
    if not grid.occupied.any() and world.static_bodies:
        top = float(world.static_aabb()[1][2])
        raise TaskError(
            f"{scenario.path}: no obstacle was measured: [grid] floor_threshold_m = "
            f"{scenario.grid.floor_threshold_m:g} m is above every obstacle (the tallest reaches {top:.2f} m)"
        )
    geometry = world.obstacle_geometry(grid, scenario.grid)
    distance = None
    if inflation_m > 0:
        distance = world.obstacle_distance_m(grid, scenario.grid, max_distance_m=inflation_m + res, geometry=geometry)
        if grid.meta.get("occupancy") != "conservative":
            distance = np.minimum(distance, grid.obstacle_distance_m())
    return grid, geometry, distance


def _places_as_goals(cspace: OccupancyGrid, start, where) -> tuple[np.ndarray, tuple[str, ...]]:
    """Goal cells at the C-space's room centres and doorways, those the start reaches."""
    from scipy import ndimage

    from hfnav.planner.places import find_places

    places = find_places(cspace.occupied, cspace.resolution_m)
    ij, kinds = places.ij, places.kind
    if start is not None:
        s_ij = cspace.xy_m_to_ij(start)
        if cspace.contains_ij(s_ij) and not cspace.occupied[tuple(s_ij)]:
            labels, _ = ndimage.label(~cspace.occupied, structure=ndimage.generate_binary_structure(2, 1))
            mine = labels == labels[tuple(s_ij)]
            keep = mine[ij[:, 0], ij[:, 1]]
            ij, kinds = ij[keep], tuple(k for k, kept in zip(kinds, keep, strict=True) if kept)
            if not len(ij):
                # No room or doorway reachable (a closet, a corridor): the most open cell the start reaches.
                clearance = ndimage.distance_transform_edt(np.pad(mine, 1))[1:-1, 1:-1]
                ij, kinds = np.array([np.unravel_index(np.argmax(clearance), clearance.shape)]), ("open",)
    if not len(ij):
        raise TaskError(f"{where}: no goal given, and no room or doorway found for shared control to aim at")
    goal = np.zeros(cspace.shape, bool)
    goal[ij[:, 0], ij[:, 1]] = True
    # Goal cells are read back in row-major order: the kinds follow that order.
    order = np.lexsort((ij[:, 1], ij[:, 0]))
    return goal, tuple(np.array(kinds, dtype=object)[order])


def build_problem(
    scenario: Scenario,
    *,
    resolution_m: float | None = None,
    inflate_m: float | None = None,
    world=None,
    max_cells: int | None = None,
    places_as_goals: bool = False,
) -> PlanningProblem:
    """Build the planning problem of a scenario.

    Parameters
    ----------
    scenario : Scenario
    resolution_m : float, optional
        Cell size of the measured grid (default: ``[grid] resolution_m``). Grid-only scenarios
        fix their own.
    inflate_m : float, optional
        C-space inflation radius (default: :func:`inflation_radius_m`).
    world : sim.world.World, optional
        An open world of this scenario to measure in; one is built (and closed) when omitted.
    max_cells : int, optional
        Refuse a grid with more cells (checked before it is ray cast), naming its size.
    places_as_goals : bool
        For a scenario that names no goal: take the room centres and doorways of its C-space
        (:func:`hfnav.planner.places.find_places`) that the start reaches as its goals, for
        shared control to infer among, or, where it reaches none, its most open cell
        (``"open"``). A scenario's own goals always win.
    """
    where = scenario.path
    if resolution_m is not None and resolution_m != scenario.grid.resolution_m:
        if scenario.grid_only:
            raise TaskError(f"{where}: a grid-only scenario's cells fix its resolution")
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise TaskError(f"{where}: resolution must be a positive number of metres, got {resolution_m}")
        scenario = replace(scenario, grid=replace(scenario.grid, resolution_m=float(resolution_m)))
    inflation = inflation_radius_m(scenario) if inflate_m is None else float(inflate_m)
    if not (np.isfinite(inflation) and inflation >= 0):
        raise TaskError(f"{where}: the inflation radius must be >= 0 metres, got {inflation}")
    distance = geometry = None
    if scenario.grid_only:
        grid, goal = scenario.cell_grid()
        _check_size(grid.shape, grid.resolution_m, max_cells, where)
    else:
        if world is None:
            from hfnav.sim.world import World

            with World(scenario) as w:
                grid, geometry, distance = _measure(w, scenario, max_cells, inflation)
        else:
            grid, geometry, distance = _measure(world, scenario, max_cells, inflation)
        goal = np.zeros(grid.shape, bool)
    cspace = grid.inflate(inflation, distance_m=distance)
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
    task = scenario.task
    start = np.asarray(task.start_xy_m, float) if task.start_xy_m is not None else None
    kinds: tuple[str, ...] = ()
    if not goal.any() and places_as_goals:
        goal, kinds = _places_as_goals(cspace, start, where)
    if not goal.any():
        raise TaskError(f"{where}: no goal: give [task] goal_xy_m (or G cells in [grid] cells)")
    goal_xy = grid.ij_to_xy_m(np.argwhere(goal))
    problem = PlanningProblem(
        scenario, grid, cspace, goal, goal_xy, start, task.start_yaw_rad, inflation, kinds, geometry
    )
    if start is not None:
        problem.check_start(start)
    return problem
