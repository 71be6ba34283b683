"""A scenario's demonstrations and the preferences learned from them.

* :func:`load_demos` reads a problem's demonstrations (teleop CSVs or grid cells) and checks
  them against the measured grid: a demonstration may graze the inflated C-space margin, as
  real driving does, but must not pass through an obstacle or leave the map.
* :func:`check_reaches_goal` refuses a training demonstration that ends outside the goal
  region: it teaches nothing about how to arrive, and learning would report success.
* :func:`learn_profile` learns one profile of any kind from one or more scenarios' demonstrations
  (:func:`learn_cells` is eq. 2 per cell for one goal, as the paper learns it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from hfnav.planner.demos import (
    DemoError,
    Supervision,
    SupervisionSettings,
    first_crossing,
    right_side_share,
    supervision_from_demos,
)
from hfnav.planner.learn import LearningError, LearnResult, LearnSettings, learn
from hfnav.planner.paper_baseline import learn_paper
from hfnav.planner.profile import KINDS, GridFingerprint, Profile
from hfnav.planner.transfer import TRANSFER_SUPERVISION, fit_feature_model
from hfnav.planner.travel_fit import (
    CELLS_SUPERVISION,
    TRAVEL_SUPERVISION,
    TravelFitSettings,
    TravelScene,
    fit_travel_cells,
    fit_travel_model,
)
from hfnav.sim.demo_csv import DemoRecording, read_demo_csv
from hfnav.sim.planning import PlanningProblem, TaskError

__all__ = [
    "Demonstration",
    "Learned",
    "check_reaches_goal",
    "declared_hand",
    "default_supervision",
    "demo_hand",
    "disagreeing_hands",
    "recorded_hand",
    "learn_cells",
    "learn_profile",
    "load_demos",
    "supervision_for",
]


def default_supervision(model: str) -> SupervisionSettings | None:
    """The supervision a profile kind is fitted on unless told otherwise; ``None`` for
    ``cells-axis``, which uses its scenario's ``[learn]`` settings."""
    return {"features-axis": TRANSFER_SUPERVISION, "features": TRAVEL_SUPERVISION, "cells": CELLS_SUPERVISION}.get(
        model
    )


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
            if len(xy_cell) < 2:
                raise TaskError(f"{label}: the demonstration does not move (no two poses 1 cm apart)")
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
    try:
        if method == "paper":
            if settings.optimizer != "gd":
                settings = LearnSettings(**{**asdict(settings), "optimizer": "gd"})
            return learn_paper(occ, problem.goal, sup, settings, progress=progress)
        return learn(occ, problem.goal, sup, settings, progress=progress)
    except LearningError as exc:
        raise LearningError(f"{problem.scenario.path}: {exc}") from None


def declared_hand(items: list[tuple[PlanningProblem, list[Demonstration]]]) -> bool | None:
    """What the items' scenarios declare of the preference's hand (``[learn] handed``): the value
    those that say agree on, or None if none says. Refused if two say otherwise."""
    said = {}
    for p, _ in items:
        if p.scenario.learn.handed is not None:
            said.setdefault(p.scenario.learn.handed, p.scenario.path)
    if len(said) > 1:
        raise TaskError(
            f"{said[False]}: [learn] handed = false, but {said[True]} says true; one profile is one "
            "preference: learn them apart, or override with --handed"
        )
    return next(iter(said), None)


HAND_NEAR_M = 1.5  # a drive's hand counts the stretches this near an obstacle cell's centre
HAND_MIN_M = 1.0  # and has none if they come to less than this


def demo_hand(problem: PlanningProblem, xy_m: np.ndarray) -> float:
    """A drive's hand: the share (0 to 1) of its way (``xy_m``, (n, 2) world metres) along which
    the nearest obstacle of the problem's grid is on its right, over the stretches within
    ``HAND_NEAR_M`` of one (:func:`hfnav.planner.demos.right_side_share`); NaN if those come to
    less than ``HAND_MIN_M``."""
    grid = problem.grid
    return right_side_share(
        grid.occupied,
        grid.xy_m_to_xy_cell(np.asarray(xy_m, float)),
        near_cell=HAND_NEAR_M / grid.resolution_m,
        min_length_cell=HAND_MIN_M / grid.resolution_m,
    )


def recorded_hand(share: float) -> float | None:
    """A :func:`demo_hand` as reports record it: rounded to 0.001, None for NaN."""
    return None if np.isnan(share) else round(float(share), 3)


def disagreeing_hands(
    hands: list[tuple[str, float]], *, margin: float = 0.25
) -> tuple[tuple[str, float], tuple[str, float]] | None:
    """Two drives of ``hands`` (``(label, demo_hand)`` pairs, returned as given) of opposite hands:
    one with its nearest obstacle on the right for at least ``1 - margin`` of its way, the other
    for at most ``margin``; None if there are not."""
    right = [h for h in hands if h[1] >= 1.0 - margin]
    left = [h for h in hands if h[1] <= margin]
    return (right[0], left[0]) if right and left else None


def _provenance(items, model: str, fit, **extra) -> dict:
    return {
        "scenarios": [str(p.scenario.path) for p, _ in items],
        "scenario_names": [p.scenario.name for p, _ in items],
        "demonstrations": [d.label for _, demos in items for d in demos],
        "model": model,
        "inflation_m": items[0][0].inflation_m,
        "evaluations": fit.evaluations,
        "seconds": fit.seconds,
        "final_error": fit.final_error,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **extra,
    }


@dataclass
class Learned:
    """A learned profile and how learning went.

    Attributes
    ----------
    profile : Profile
    evaluations, seconds, final_error, converged, stop_reason
    curve : dict of str -> ndarray
        The learning curve (``evaluation``, ``error``, ``mean_angle_rad``, ``max_angle_rad``, ``seconds``).
    angle_error_rad : ndarray (k,)
        Final angle errors at the first problem's supervised cells.
    supervised_cells : ndarray of int (k,)
        Those cells (flat indices).
    all_angle_error_rad : ndarray (K,), optional
        The final angle errors at every problem's supervised cells (K >= k); None when there is
        one problem (then they are ``angle_error_rad``).
    """

    profile: Profile
    evaluations: int
    seconds: float
    final_error: float
    converged: bool
    stop_reason: str
    curve: dict
    angle_error_rad: np.ndarray
    supervised_cells: np.ndarray
    all_angle_error_rad: np.ndarray | None = None

    @property
    def n_supervised(self) -> int:
        """Supervised cells over every problem."""
        return len(self._all_angles)

    @property
    def mean_angle_rad(self) -> float:
        """Mean final angle error over every problem's supervised cells."""
        return float(np.mean(self._all_angles)) if len(self._all_angles) else 0.0

    @property
    def _all_angles(self) -> np.ndarray:
        return self.angle_error_rad if self.all_angle_error_rad is None else self.all_angle_error_rad


def learn_profile(
    items: list[tuple[PlanningProblem, list[Demonstration]]],
    model: str = "cells",
    *,
    method: str | None = None,
    supervision: SupervisionSettings | None = None,
    settings: LearnSettings | None = None,
    travel: TravelFitSettings | None = None,
    handed: bool | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> Learned:
    """Learn one profile of kind ``model`` (:data:`hfnav.planner.profile.KINDS`) from demonstrations.

    ``items`` pairs each problem with its demonstrations: several scenarios, goals and directions
    for the direction-aware kinds (``cells`` needs them all on one grid), one problem for
    ``cells-axis`` (eq. 2 learned for one goal, as in the paper). ``handed`` overrides what the
    scenarios' ``[learn] handed`` declare of the preference (:func:`declared_hand`); it applies
    to the direction-aware kinds.
    """
    if model not in KINDS:
        raise ValueError(f"model must be one of {KINDS}, got {model!r}")
    first = items[0][0]
    common = {"grid": GridFingerprint.of(first.cspace)}
    if model == "cells-axis":
        if len(items) != 1:
            raise TaskError(
                f"{first.scenario.path}: 'cells-axis' learns for one scenario's goal; use 'cells' for several"
            )
        r = learn_cells(
            first, items[0][1], method=method, supervision=supervision, settings=settings, progress=progress
        )
        extra = {
            "method": method or first.scenario.learn.method,
            "reached_threshold": r.reached_threshold,
            "goal_cells": [int(c) for c in np.flatnonzero(first.goal)],  # what its weights hold for
        }
        profile = Profile(
            "cells-axis", data={"params": r.params}, provenance=_provenance(items, model, r, **extra), **common
        )
        return Learned(profile, r.evaluations, r.seconds, r.final_error, r.converged, r.stop_reason, r.curve,
                       r.angle_error_rad, r.supervised_cells)  # fmt: skip
    if model == "cells":
        for p, _ in items[1:]:
            diff = GridFingerprint.of(first.cspace).difference(GridFingerprint.of(p.cspace))
            if diff is not None:
                raise TaskError(
                    f"{p.scenario.path}: a per-cell profile is learned on one grid; {first.scenario.path} has {diff}"
                )
    sups = [(p, supervision_for(p, demos, supervision or default_supervision(model))) for p, demos in items]
    if model == "features-axis":
        try:
            fit = fit_feature_model([(p.cspace.occupied, p.goal, p.resolution_m, sup) for p, sup in sups])
        except LearningError as exc:
            raise LearningError(f"{', '.join(str(p.scenario.path) for p, _ in items)}: {exc}") from None
        profile = Profile(
            "features-axis", data=fit.model.to_arrays(), provenance=_provenance(items, model, fit), **common
        )
        first = fit.supervised_cells[0]
        return Learned(profile, fit.evaluations, fit.seconds, fit.final_error, fit.converged, fit.stop_reason,
                       fit.curve, fit.angle_error_rad[: len(first)], first, fit.angle_error_rad)  # fmt: skip
    scenes = [TravelScene(p.cspace.occupied, p.goal, p.resolution_m, sup) for p, sup in sups]
    travel = travel or TravelFitSettings()
    hand = declared_hand(items) if handed is None else handed
    try:
        fit = (fit_travel_model if model == "features" else fit_travel_cells)(
            scenes, settings=travel, handed=hand, progress=progress
        )
    except LearningError as exc:
        names = ", ".join(str(p.scenario.path) for p, _ in items)
        raise LearningError(f"{names}: {exc}") from None
    data = fit.profile.to_arrays()
    extra = {
        "fit_settings": asdict(travel),
        "supervision": asdict(supervision or default_supervision(model)),
        "handed": hand,
    }
    profile = Profile(model, data=data, provenance=_provenance(items, model, fit, **extra), **common)
    k = len(fit.supervised_cells[0])
    return Learned(profile, fit.evaluations, fit.seconds, fit.final_error, fit.converged, fit.stop_reason, fit.curve,
                   fit.angle_error_rad[:k], fit.supervised_cells[0], fit.angle_error_rad)  # fmt: skip
