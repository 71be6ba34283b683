"""A scenario's demonstrations and the preferences learned from them.

* :func:`load_demos` reads a problem's demonstrations (teleop CSVs or grid cells) and checks
  them against the measured grid: a demonstration may graze the inflated C-space margin, as
  real driving does, but must not pass through an obstacle or leave the map.
* :func:`check_reaches_goal` refuses a training demonstration that ends outside the goal
  region: it teaches nothing about how to arrive, and learning would report success.
* :func:`learn_cells` and :func:`learn_features` fit the two kinds of profile;
  :func:`make_profile` wraps either result with its grid and provenance.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from hfnav.planner.demos import DemoError, Supervision, SupervisionSettings, first_crossing, supervision_from_demos
from hfnav.planner.learn import LearnResult, LearnSettings, learn
from hfnav.planner.paper_baseline import learn_paper
from hfnav.planner.profile import Profile
from hfnav.planner.transfer import TRANSFER_SUPERVISION, TransferResult, fit_feature_model
from hfnav.sim.demo_csv import DemoRecording, read_demo_csv
from hfnav.sim.planning import PlanningProblem, TaskError

__all__ = [
    "Demonstration",
    "check_reaches_goal",
    "learn_cells",
    "learn_features",
    "load_demos",
    "make_profile",
    "supervision_for",
]


@dataclass(frozen=True)
class Demonstration:
    """One demonstration on a problem's grid.

    Attributes
    ----------
    label : str
        Its file, or ``demos[k]`` for cells given in the scenario.
    xy_cell : ndarray, shape (n, 2)
        The path in continuous cell coordinates.
    xy_m : ndarray, shape (n, 2)
        The same in world metres.
    start_yaw_rad : float
        Heading at the first pose (recorded, or that of the first segment).
    recording : DemoRecording or None
    """

    label: str
    xy_cell: np.ndarray
    xy_m: np.ndarray
    start_yaw_rad: float
    recording: DemoRecording | None = None


def load_demos(problem: PlanningProblem, role: str = "train") -> list[Demonstration]:
    """The scenario's demonstrations of ``role`` ("train" or "heldout"), checked against the grid."""
    sc = problem.scenario
    grid = problem.grid
    out = []
    for k, d in enumerate(sc.demos):
        if d.role != role:
            continue
        if d.cells_rc is not None:
            xy_cell = np.array([[c, r] for r, c in d.cells_rc], float)
            rec, label = None, f"{sc.path}: demos[{k}]"
            step = xy_cell[1] - xy_cell[0]
            yaw = float(np.arctan2(step[1], step[0]))
        else:
            rec = read_demo_csv(d.file)
            xy_cell = grid.xy_m_to_xy_cell(rec.path_xy_m())
            label, yaw = str(d.file), float(rec.yaw_rad[0])
        crossing = first_crossing(xy_cell, grid.occupied)
        if crossing is not None:
            kind, ij = crossing
            if kind == "off":
                raise TaskError(f"{label}: the demonstration leaves the map of {sc.path}")
            x, y = grid.ij_to_xy_m(np.array(ij))
            raise TaskError(f"{label}: the demonstration passes through an obstacle at ({x:.2f}, {y:.2f}) m")
        out.append(Demonstration(label, xy_cell, grid.xy_cell_to_xy_m(xy_cell), yaw, rec))
    return out


def check_reaches_goal(problem: PlanningProblem, demos: list[Demonstration]) -> list[str]:
    """Problems of demonstrations that end outside the goal region (its radius plus a cell).

    Returns one message per such demonstration, naming how far from the goal it ended.
    """
    limit = problem.scenario.task.goal_radius_m + problem.resolution_m
    out = []
    for d in demos:
        dist = problem.distance_to_goal_m(d.xy_m[-1])
        if dist > limit:
            out.append(
                f"{d.label}: the demonstration ends {dist:.2f} m from the nearest goal of {problem.scenario.path} "
                f"(it must end within {limit:.2f} m)"
            )
    return out


def supervision_for(problem: PlanningProblem, demos: list[Demonstration], settings: SupervisionSettings) -> Supervision:
    """Target directions of ``demos`` on the problem's C-space."""
    try:
        return supervision_from_demos(
            [d.xy_cell for d in demos],
            problem.cspace.occupied,
            problem.goal,
            settings,
            allow_blocked=not problem.scenario.grid_only,
        )
    except DemoError as exc:
        raise TaskError(f"{problem.scenario.path}: {exc}") from None


def learn_cells(
    problem: PlanningProblem,
    demos: list[Demonstration],
    *,
    method: str | None = None,
    supervision: SupervisionSettings | None = None,
    settings: LearnSettings | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> LearnResult:
    """Per-cell parameters on the problem's C-space, by the adjoint (default) or the paper's method."""
    spec = problem.scenario.learn
    method = method or spec.method
    settings = settings or spec.settings
    sup = supervision_for(problem, demos, supervision or spec.supervision)
    occ = problem.cspace.occupied
    if method == "paper":
        if settings.optimizer != "gd":
            settings = LearnSettings(**{**asdict(settings), "optimizer": "gd"})
        return learn_paper(occ, problem.goal, sup, settings, progress=progress)
    return learn(occ, problem.goal, sup, settings, progress=progress)


def learn_features(
    problem: PlanningProblem, demos: list[Demonstration], *, supervision: SupervisionSettings | None = None
) -> TransferResult:
    """A transferable feature model fitted on the problem's demonstrations."""
    sup = supervision_for(problem, demos, supervision or TRANSFER_SUPERVISION)
    return fit_feature_model([(problem.cspace.occupied, problem.goal, problem.resolution_m, sup)])


def make_profile(problem: PlanningProblem, demos: list[Demonstration], result, **provenance) -> Profile:
    """A profile of a per-cell :class:`LearnResult` or a :class:`TransferResult`, with its grid."""
    sc = problem.scenario
    base = {
        "scenario": str(sc.path),
        "scenario_name": sc.name,
        "demonstrations": [d.label for d in demos],
        "inflation_m": problem.inflation_m,
        "evaluations": result.evaluations,
        "seconds": result.seconds,
        "final_error": result.final_error,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    grid = problem.cspace
    common = {"shape": grid.shape, "resolution_m": grid.resolution_m, "origin_xy_m": grid.origin_xy_m}
    if isinstance(result, TransferResult):
        base["features"] = result.model.spec.names()
        return Profile(kind="features", model=result.model.to_arrays(), provenance={**base, **provenance}, **common)
    base["reached_threshold"] = result.reached_threshold
    return Profile(kind="cells", params=result.params, provenance={**base, **provenance}, **common)
