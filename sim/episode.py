"""Headless episodes: the chair tracks a harmonic field through the physics simulation.

An episode spawns the chair in a fresh :class:`sim.world.World` (so episodes are independent
and reproducible), extracts the field's path from the chair's pose, and runs the tracker at
the control rate over 240 Hz physics. It ends when the goal is reached (stopped within the
goal radius of a path that ends in a goal cell), at the end of a path that does not (``path_end``:
a field with a local minimum), on a collision (contact with the static scene), when stuck, or at
a timeout.

Control uses the ground-truth axle-midpoint pose (perfect localisation); wheel odometry is
integrated beside it and recorded, so its drift can be reviewed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hfnav.planner.field import HarmonicField
from hfnav.planner.metrics import hausdorff, mean_deviation
from hfnav.planner.policy import PathSettings, descent_directions, extract_path
from hfnav.sim.controller import (
    PathTracker,
    check_clearance,
    footprint_offsets_m,
    footprint_points_m,
    obstacle_clearance,
)
from hfnav.sim.drive import ChairLoop, LoopSettings
from hfnav.sim.planning import PlanningProblem
from hfnav.sim.world import World

__all__ = ["EpisodeResult", "plan_path_xy_m", "random_starts", "run_episode"]

TRACE_KEYS = (
    "t_s", "x_m", "y_m", "yaw_rad", "odom_x_m", "odom_y_m", "odom_yaw_rad",
    "v_cmd_mps", "omega_cmd_radps", "v_mps", "omega_radps",
    "wheel_cmd_left_radps", "wheel_cmd_right_radps", "wheel_left_radps", "wheel_right_radps",
    "clearance_m", "tilt_rad",
)  # fmt: skip


@dataclass
class EpisodeResult:
    """Metrics and the recorded trace of one episode.

    ``trace`` maps each of ``TRACE_KEYS`` to an array with one entry per control tick.
    ``plans`` holds each extracted path (n, 2) in world metres with the tick it was made at.
    ``collision_events`` lists ``(t_s, body_id)``.
    """

    field: str
    reached_goal: bool
    collisions: int
    time_s: float
    path_length_m: float
    min_clearance_m: float
    end_reason: str
    hausdorff_to_demo_m: float | None = None
    mean_deviation_m: float | None = None
    wall_seconds: float = 0.0
    start_xy_m: tuple = ()
    trace: dict = field(default_factory=dict)
    plans: list = field(default_factory=list)
    collision_events: list = field(default_factory=list)

    @property
    def xy_m(self) -> np.ndarray:
        return np.column_stack([self.trace["x_m"], self.trace["y_m"]])

    @property
    def plan_deviation_m(self) -> float:
        """Mean distance of the driven path from the path planned at the start (tracking error)."""
        if not self.plans or len(self.trace.get("t_s", ())) < 2:
            return 0.0
        return mean_deviation(self.xy_m, self.plans[0][1], spacing=0.02)

    @property
    def realtime_factor(self) -> float:
        return self.time_s / self.wall_seconds if self.wall_seconds > 0 else float("inf")

    def metrics(self) -> dict:
        return {
            "field": self.field,
            "reached_goal": self.reached_goal,
            "collisions": self.collisions,
            "time_s": round(self.time_s, 4),
            "path_length_m": round(self.path_length_m, 4),
            "min_clearance_m": round(self.min_clearance_m, 4),
            "hausdorff_to_demo_m": None if self.hausdorff_to_demo_m is None else round(self.hausdorff_to_demo_m, 4),
            "mean_deviation_m": None if self.mean_deviation_m is None else round(self.mean_deviation_m, 4),
            "end_reason": self.end_reason,
            "start_xy_m": [round(float(v), 4) for v in self.start_xy_m],
            "control_ticks": len(self.trace.get("t_s", ())),
        }


def plan_path_xy_m(problem: PlanningProblem, hfield: HarmonicField, xy_m, directions=None) -> np.ndarray:
    """The field's path from ``xy_m`` to a goal, in world metres (n, 2), running straight in over
    the scenario's ``[controller] final_approach_m``."""
    grid = problem.cspace
    settings = PathSettings(final_approach_cell=problem.scenario.controller.final_approach_m / grid.resolution_m)
    res = extract_path(hfield, grid.xy_m_to_xy_cell(np.asarray(xy_m, float)), settings=settings, directions=directions)
    path = grid.xy_cell_to_xy_m(res.xy_cell)
    path[0] = xy_m
    return path


def _ends_in_goal(problem: PlanningProblem, xy_m: np.ndarray) -> bool:
    """Whether world point ``xy_m`` lies in a goal cell of the problem's C-space."""
    i, j = problem.cspace.xy_m_to_ij(np.asarray(xy_m, float))
    rows, cols = problem.goal.shape
    return bool(0 <= i < rows and 0 <= j < cols and problem.goal[i, j])


def run_episode(
    problem: PlanningProblem,
    hfield: HarmonicField,
    *,
    label: str,
    start_xy_m,
    start_yaw_rad: float,
    demo_xy_m: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
    planner: Callable[[np.ndarray], np.ndarray] | None = None,
) -> EpisodeResult:
    """Drive the chair with ``hfield`` from a start pose; see the module docstring.

    ``planner`` (world xy (2,) -> path (n, 2) in metres) replaces the field's path extraction,
    so that other planners (the MaxEnt IRL baseline) are driven by the same chair and tracker.
    ``progress`` is called with the share (0 to 1) of the planned path covered so far.
    """
    sc = problem.scenario
    params, ctl = sc.chair, sc.controller
    wall_start = time.perf_counter()
    start_xy_m = np.asarray(start_xy_m, float)
    problem.check_start(start_xy_m)
    if planner is None:
        directions = descent_directions(hfield)

        def planner(xy):
            return plan_path_xy_m(problem, hfield, xy, directions)

    footprint = footprint_offsets_m(params.length_m, params.width_m)
    clearance_at = obstacle_clearance(problem.grid, border=sc.grid_only, geometry=problem.obstacles)
    check_clearance_at = check_clearance(problem.grid, ctl, border=sc.grid_only, geometry=problem.obstacles)
    loop_settings = LoopSettings(control_rate_hz=ctl.control_rate_hz)
    trace = {k: [] for k in TRACE_KEYS}
    plans, events = [], []
    with World(sc) as world:
        loop = ChairLoop(world, params, start_xy_m, start_yaw_rad, loop_settings)
        path = planner(start_xy_m)
        plans.append((0, path))
        tracker = PathTracker(
            path, ctl, max_speed_mps=params.max_speed_mps, goal_radius_m=sc.task.goal_radius_m,
            accel_limits=(params.max_accel_mps2, params.max_yaw_accel_radps2), creep=True,
        )  # fmt: skip
        n_ticks = int(math.ceil(sc.task.timeout_s / loop.dt_s))
        reason, collisions = "timeout", 0
        progress_ref = (start_xy_m.copy(), 0.0)
        for tick in range(n_ticks):
            t_s = loop.t_s
            st = loop.state()
            pts = footprint_points_m(st.xy_m, st.yaw_rad, footprint)
            clearance = max(float(clearance_at(pts).min()), 0.0)
            if tracker.deviation_m(st.xy_m) > ctl.replan_deviation_m and not tracker.stopped:
                try:
                    path = planner(st.xy_m)
                    tracker.set_path(path)
                    plans.append((tick, path))
                except ValueError:
                    pass  # off the reachable set for a moment: keep the old path
            v_cmd, w_cmd = tracker.command(
                st.xy_m, st.yaw_rad, clearance, check_clearance_at if ctl.footprint_check else None, footprint,
                current=loop.command,
            )  # fmt: skip
            row = (
                t_s, st.xy_m[0], st.xy_m[1], st.yaw_rad, st.odom_xy_m[0], st.odom_xy_m[1], st.odom_yaw_rad,
                v_cmd, w_cmd, st.v_mps, st.omega_radps, *loop.wheel_command_radps, *st.wheel_radps,
                clearance, st.tilt_rad,
            )  # fmt: skip
            for k, v in zip(TRACE_KEYS, row, strict=True):
                trace[k].append(float(v))
            if tracker.stopped and abs(st.v_mps) < 0.02 and abs(st.omega_radps) < 0.05:
                # The goal only where the path it stopped at the end of ends in a goal cell: a field
                # with a local minimum (one not complete) gives a path that ends short of it.
                reason = "goal" if _ends_in_goal(problem, tracker.goal_xy_m) else "path_end"
                break
            touching = loop.touching()
            if touching:
                collisions += 1
                events.append((t_s, touching[0]))
                reason = "collision"
                break
            if loop.tipped(st):
                reason = "tipped"
                break
            loop.tick(v_cmd, w_cmd)
            if t_s - progress_ref[1] >= ctl.stuck_time_s:
                if np.hypot(*(st.xy_m - progress_ref[0])) < 0.1 and not tracker.stopped:
                    reason = "stuck"
                    break
                progress_ref = (st.xy_m.copy(), t_s)
            if progress is not None and tick % 30 == 0:
                progress(tracker.progress_fraction)
    if progress is not None:
        progress(1.0)
    arrays = {k: np.array(v) for k, v in trace.items()}
    xy = np.column_stack([arrays["x_m"], arrays["y_m"]])
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
    result = EpisodeResult(
        field=label,
        reached_goal=reason == "goal",
        collisions=collisions,
        time_s=float(arrays["t_s"][-1]) if len(xy) else 0.0,
        path_length_m=length,
        min_clearance_m=float(arrays["clearance_m"].min()) if len(xy) else 0.0,
        end_reason=reason,
        wall_seconds=time.perf_counter() - wall_start,
        start_xy_m=tuple(start_xy_m),
        trace=arrays,
        plans=plans,
        collision_events=events,
    )
    if demo_xy_m is not None and len(xy) > 1:
        result.hausdorff_to_demo_m = hausdorff(xy, demo_xy_m, spacing=0.02)
        result.mean_deviation_m = mean_deviation(xy, demo_xy_m, spacing=0.02)
    return result


def random_starts(problem: PlanningProblem, n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, float]]:
    """``n`` random start poses ``(xy_m, yaw_rad)`` from which the chair can reach the goal.

    A start is a goal-connected C-space cell with room to turn in place (clearance at least
    the chair's half diagonal plus its margin), at a uniformly random heading, and at least
    a metre from the goal.
    """
    p = problem.scenario.chair
    turn_radius = 0.5 * float(np.hypot(p.length_m, p.width_m)) + p.inflation_margin_m
    clearance = problem.cell_clearance_m()
    ok = problem.reachable & ~problem.goal & (clearance >= turn_radius)
    cells = np.argwhere(ok)
    xy = problem.cspace.ij_to_xy_m(cells)
    far = np.hypot(*(xy[:, None, :] - problem.goal_xy_m[None]).transpose(2, 0, 1)).min(axis=1) >= 1.0
    cells, xy = cells[far], xy[far]
    if len(cells) == 0:
        raise ValueError(f"{problem.scenario.path}: no free start with room to turn")
    picks = rng.choice(len(cells), size=n, replace=len(cells) < n)
    return [(xy[k], float(rng.uniform(-np.pi, np.pi))) for k in picks]
