"""Fitting the direction-aware preferences of :mod:`hfnav.planner.travel`, exactly.

Each training scene (a grid, its goal and the target directions of its demonstrations) has its
own travel frame ``d``. The loss is eq. 3 summed over every scene's supervised cells, divided by
their number, plus penalties. Its gradient is exact: the adjoint of each scene's field gives
``dL/dt`` (:class:`hfnav.planner.learn.FieldObjective`), :func:`hfnav.planner.travel.drift_params_vjp`
carries it to the travel-frame drift ``b``, and the chain rule to the model's weights.

* :func:`fit_travel_model` fits a :class:`~hfnav.planner.travel.TravelModel` on any scenes
  (several maps, several goals, both directions), with L2 on its weights and a stronger L2 on
  its handed part.
* :func:`fit_travel_cells` fits a per-cell profile on one grid for one or more goals: a feature
  model (which carries the preference to other goals and directions) plus a per-cell residual
  drift with L2 and a graph-Laplacian smoothness between neighbouring free cells (what is
  particular to the map's places). For a preference declared not handed, the residual's lateral
  part is a per-cell place vector instead (``TravelCells.place_xy``), under the same penalties.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from hfnav.planner.demos import Supervision, SupervisionSettings, with_background
from hfnav.planner.learn import CONVERGED_REASONS, FieldObjective, LearningError, LearnSettings, Recorder
from hfnav.planner.travel import (
    TravelCells,
    TravelModel,
    TravelSpec,
    drift_params,
    drift_params_vjp,
    travel_features,
    travel_frame,
)

__all__ = [
    "CELLS_SUPERVISION",
    "TRAVEL_SUPERVISION",
    "TravelFit",
    "TravelFitSettings",
    "TravelScene",
    "fit_travel_cells",
    "fit_travel_model",
]

# The supervision tubes, chosen on the validation pairs (scenarios/transfer/pairs.toml), never on
# the test cases: the features model's by its own sweep (sim/transfer.py's TUBE_GRID); the per-cell
# profile keeps the tube it was validated with (its sweep, CELLS_GRID, is of its penalties only).
TRAVEL_SUPERVISION = SupervisionSettings(mode="tube", radius_cell=4.0, pull=0.5)
CELLS_SUPERVISION = SupervisionSettings(mode="tube", radius_cell=4.0, pull=0.5)


@dataclass(frozen=True)
class TravelScene:
    """One training scene: a C-space grid (rows, cols), its goals, cell size and target directions."""

    occupied: np.ndarray
    goal: np.ndarray
    resolution_m: float
    supervision: Supervision


@dataclass(frozen=True)
class TravelFitSettings:
    """Tuning of the fits (chosen on validation cases; see the README's transfer section).

    Attributes
    ----------
    l2 : float
        Weight of ``l2 / 2 |w|^2`` on a model's even and odd weights.
    chiral_l2 : float
        The same for a model's handed weights: larger, so that a profile is handed only where
        the demonstrations need it.
    cell_l2 : float
        Per-cell profile: weight of ``cell_l2 / 2 sum |b_i|^2`` on its residual drift.
    smooth : float
        Per-cell profile: weight of ``smooth / 2 sum |b_i - b_j|^2`` over neighbouring free cells.
        The per-cell penalties are divided by the number of free cells, as the loss is by the
        number of supervised ones.
    background : float
        Weight, relative to a demonstration's cells, of the generic field's own direction as the
        target at every other cell (every ``background_stride``-th row and column): where the
        demonstrations say nothing, a model should drive as the generic field does. 0 turns it off.
    background_stride : int
    spec : TravelSpec
        The features model's radial bases and look-ahead lengths (chosen on the validation cases
        with the rest: ``sim/transfer.py``'s ``SPEC_GRID``).
    cells_spec : TravelSpec
        The same for the feature model inside a per-cell profile: the bases it was validated
        with (the per-cell sweep is of ``cell_l2`` and ``smooth`` only).
    power : float
        The exponent of eq. 3's ``(1 - cos)^p``. The paper's 3 stresses large errors when every
        cell has its own parameters; fitting a model, ``(1 - cos)^3 ~ angle^6 / 8`` is so flat
        near a fit that a strong penalty swamps it; the weights above are scaled to it (all four
        chosen together on the validation cases).
    learn : LearnSettings
        The features fit's optimiser, budgets and stopping rule: run to convergence (the best
        loss improving by less than 1e-7 relative over 100 evaluations, under an evaluation
        budget and a wall-time one of an hour that does not bind), so that the fit does
        not depend on rounding, and with it on the machine. A looser rule (1e-4 over 25) stopped
        the keep-right fit at 173 or about 290 evaluations on 1e-12 relative noise in its
        features, and its drive 0.3 m apart; this one ends 1e-12 noise in the targets within
        5e-7 (keep right) to 5.5e-5 (wall following) of the same weights.
    cells_learn : LearnSettings
        The per-cell fit's: the looser rule and a budget of 300 evaluations. Its wall-time
        limit of an hour only stops a runaway: a limit that a busy machine reaches changes the
        result (a limit of 120 s stopped the office's fit at 228 evaluations instead of 252 on
        a loaded machine). It has a drift per free cell, and on lounge_v it is still improving
        after 3000 evaluations, and 1e-12 noise ends it
        (by this rule, or run on, by L-BFGS's line search) at points and losses that differ, so
        its result there depends on the machine (README, "Known limitations").
    """

    l2: float = 1e-4
    chiral_l2: float = 1e-2
    cell_l2: float = 10.0
    smooth: float = 0.1
    background: float = 0.1
    background_stride: int = 2
    power: float = 3.0
    spec: TravelSpec = field(default_factory=TravelSpec)
    cells_spec: TravelSpec = field(default_factory=TravelSpec)
    learn: LearnSettings = field(
        default_factory=lambda: LearnSettings(
            threshold=0.0, max_evaluations=3000, max_seconds=3600.0, stall_window=100, stall_rtol=1e-7
        )
    )
    cells_learn: LearnSettings = field(
        default_factory=lambda: LearnSettings(
            threshold=0.0, max_evaluations=300, max_seconds=3600.0, stall_window=25, stall_rtol=1e-4
        )
    )

    def __post_init__(self) -> None:
        if min(self.l2, self.chiral_l2, self.cell_l2, self.smooth) < 0:
            raise ValueError("l2, chiral_l2, cell_l2 and smooth must be >= 0")
        if not self.power >= 1:
            raise ValueError(f"power must be >= 1, got {self.power}")
        for name in ("spec", "cells_spec"):
            if not isinstance(getattr(self, name), TravelSpec):
                raise ValueError(f"{name} must be a TravelSpec, got {type(getattr(self, name)).__name__}")


@dataclass
class TravelFit:
    """A fitted direction-aware profile and how the fit went.

    ``angle_error_rad`` lists the final angle error of every supervised cell, scene after scene,
    and ``supervised_cells`` each scene's cells (flat indices).
    """

    profile: TravelModel | TravelCells
    evaluations: int
    seconds: float
    final_error: float
    mean_angle_rad: float
    converged: bool
    stop_reason: str
    curve: dict
    angle_error_rad: np.ndarray
    supervised_cells: list


def _with_background(scene: TravelScene, settings: TravelFitSettings) -> Supervision:
    if settings.background <= 0:
        return scene.supervision
    from hfnav.planner.field import solve_field
    from hfnav.planner.policy import descent_directions

    generic = descent_directions(solve_field(scene.occupied, scene.goal))
    k = settings.background_stride
    mask = np.zeros(scene.occupied.shape, bool)
    mask[::k, ::k] = True
    cells = np.flatnonzero((mask & ~scene.occupied & ~scene.goal).ravel())
    return with_background(scene.supervision, cells, generic.reshape(2, -1)[:, cells].T, settings.background)


class _Scene:
    """One scene's field objective and its travel frame at the objective's cells."""

    def __init__(self, scene: TravelScene, settings: TravelFitSettings):
        sup = _with_background(scene, settings)
        self.objective = FieldObjective(scene.occupied, scene.goal, sup, power=settings.power)
        direction = travel_frame(scene.occupied, scene.goal)
        self.direction_grid = direction
        self.d = direction.reshape(2, -1)[:, self.objective.cells]
        o = self.objective
        size = np.array([*scene.occupied.shape, scene.resolution_m])
        parts = (size, np.packbits(scene.occupied), np.packbits(scene.goal), o.sup_cells, o.sup_dir, o.sup_weight)
        self.key = hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in parts)).hexdigest()

    def evaluate(self, b: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Loss, its gradient in ``b`` (2, n) and the cosines, for the drift ``b`` at the cells.

        A drift whose field falls below what exact learning holds is an infinitely bad point,
        so the optimiser's line search steps back from it.
        """
        t = drift_params(b, self.d)
        try:
            loss, grad_t, cos = self.objective.evaluate(t.ravel())
        except LearningError:
            return np.inf, np.zeros_like(b), np.full(self.n_supervised, -1.0)
        return loss, drift_params_vjp(b, self.d, grad_t.reshape(3, -1)), cos

    @property
    def n_supervised(self) -> int:
        return len(self.objective.sup_cells)

    @property
    def weight(self) -> float:
        """Total weight of the supervised cells (a demonstration's count 1 each)."""
        return float(self.objective.sup_weight.sum())


@dataclass
class TravelObjective:
    """The fit's objective: ``value_and_grad(theta) -> (loss, gradient, cos)`` over ``n_params``
    parameters starting from zero, and ``profile(theta)`` the profile they describe."""

    value_and_grad: Callable
    n_params: int
    profile: Callable
    supervised_cells: list


def _objective(scenes: list[_Scene], split, penalty) -> Callable:
    """The mean loss over ``scenes`` plus ``penalty(theta) -> (value, gradient)``.

    ``split(theta)`` yields, per scene, its drift (2, n) and a function taking that scene's
    gradient in the drift (2, n) to a gradient in theta.
    """
    # The scenes' terms are summed in an order fixed by their content, so that a fit does not
    # depend, through rounding, on the order its demonstrations were listed in.
    order = sorted(range(len(scenes)), key=lambda k: scenes[k].key)
    total = sum(scenes[k].weight for k in order)

    def value_and_grad(theta):
        loss, grad = penalty(theta)
        terms = [(s.evaluate(b), back) for s, (b, back) in zip(scenes, split(theta), strict=True)]
        for k in order:
            (f, g_b, _), back = terms[k]
            loss += f / total
            grad = grad + back(g_b / total)
        return loss, grad, np.concatenate([cos for (_, _, cos), _ in terms])

    return value_and_grad


def _fit(objective: TravelObjective, settings: LearnSettings, progress) -> TravelFit:
    recorder = Recorder(settings, progress)
    theta = recorder.minimize(objective.value_and_grad, np.zeros(objective.n_params))
    profile = objective.profile(theta)
    loss, _, ang = recorder.best
    return TravelFit(
        profile, len(recorder.rows), recorder.curve()["seconds"][-1], float(loss), float(np.mean(ang)),
        recorder.reason in CONVERGED_REASONS, recorder.reason, recorder.curve(), ang,
        objective.supervised_cells,
    )  # fmt: skip


class _ModelPart:
    """The feature model's share of theta: its weights, features per scene and penalty."""

    def __init__(
        self,
        scenes: list[TravelScene],
        prepared: list[_Scene],
        spec: TravelSpec,
        settings: TravelFitSettings,
        handed: bool | None,
    ):
        self.spec = spec
        self.feats = [
            travel_features(s.occupied, s.goal, s.resolution_m, p.direction_grid, spec, p.objective.cells)
            for s, p in zip(scenes, prepared, strict=True)
        ]
        self.ne, self.no = spec.n_even, spec.n_odd
        self.chiral = handed is not False
        self.n = self.ne * (1 + self.chiral) + self.no
        chiral_l2 = settings.l2 if handed else settings.chiral_l2
        self.weight = np.concatenate(
            [np.full(self.ne + self.no, settings.l2), np.full(self.n - self.ne - self.no, chiral_l2)]
        )

    def model(self, w: np.ndarray) -> TravelModel:
        ne, no = self.ne, self.no
        chiral = w[ne + no :] if self.chiral else np.zeros(ne)
        return TravelModel(w[:ne], w[ne : ne + no], chiral, self.spec)

    def drifts(self, w: np.ndarray):
        """Per scene: the drift (2, n) and the map from its gradient to a gradient in ``w``."""
        m = self.model(w)
        for f in self.feats:

            def back(g, f=f):
                return np.concatenate([g[0] @ f.even.T, g[1] @ f.odd.T] + [g[1] @ f.even.T] * self.chiral)

            yield m.drift(f), back

    def penalty(self, w: np.ndarray) -> tuple[float, np.ndarray]:
        return 0.5 * float(self.weight @ w**2), self.weight * w


def model_objective(
    scenes: list[TravelScene], *, spec: TravelSpec, settings: TravelFitSettings, handed: bool | None = None
) -> TravelObjective:
    """The objective of a :class:`TravelModel` on one or more scenes (any maps, goals, directions).

    ``handed`` is what the user declared of the preference (:func:`fit_travel_model`).
    """
    prepared = [_Scene(s, settings) for s in scenes]
    part = _ModelPart(scenes, prepared, spec, settings, handed)
    return TravelObjective(
        _objective(prepared, part.drifts, part.penalty), part.n, part.model, [p.objective.sup_cells for p in prepared]
    )


def fit_travel_model(
    scenes: list[TravelScene],
    *,
    spec: TravelSpec | None = None,
    settings: TravelFitSettings | None = None,
    handed: bool | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> TravelFit:
    """Fit a :class:`TravelModel` on one or more scenes (any maps, goals and directions), on
    the features of ``spec`` (default: the settings').

    ``handed`` is what the user declared of the preference. ``False`` (the same whichever side:
    "a wide berth", "follow the wall I am beside"): the model has no handed part, so it is
    mirror-equivariant, treating left and right alike: driven back, it keeps to the walls and
    obstacles beside it, on whichever hand they are. ``True`` ("keep
    right"): the handed part is penalised as the rest (``l2``). ``None`` (not said): the fit
    decides, with the handed part penalised more (``chiral_l2``).
    """
    settings = settings or TravelFitSettings()
    objective = model_objective(scenes, spec=spec or settings.spec, settings=settings, handed=handed)
    return _fit(objective, settings.learn, progress)


def _laplacian(free: np.ndarray) -> sp.csr_matrix:
    """Graph Laplacian (n, n) of the 4-neighbour graph of the free cells, in flat-index order."""
    index = np.full(free.shape, -1)
    index[free] = np.arange(int(free.sum()))
    across = free[:, :-1] & free[:, 1:]
    along = free[:-1, :] & free[1:, :]
    i = np.concatenate([index[:, :-1][across], index[:-1, :][along]])
    j = np.concatenate([index[:, 1:][across], index[1:, :][along]])
    n = int(free.sum())
    adj = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    adj = adj + adj.T
    return (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()


def cells_objective(
    scenes: list[TravelScene],
    *,
    settings: TravelFitSettings,
    spec: TravelSpec | None = None,
    handed: bool | None = None,
) -> TravelObjective:
    """The objective of a per-cell profile (a feature model plus a per-cell residual drift) on
    one grid, for demonstrations toward one or more goals on it.

    With ``handed`` False the residual's lateral part is a place vector (``TravelCells.place_xy``):
    the residual is ``(b_fwd, place_x, place_y)`` per free cell, and the model's lateral drift gets
    ``place . l`` added; ``cell_l2`` and ``smooth`` then penalise ``(b_fwd, place_x, place_y)``.
    """
    shape = scenes[0].occupied.shape
    if any(s.occupied.shape != shape or (s.occupied != scenes[0].occupied).any() for s in scenes):
        raise ValueError("a per-cell profile is learned on one grid: every scene must have the same occupancy")
    prepared = [_Scene(s, settings) for s in scenes]
    part = _ModelPart(scenes, prepared, spec or settings.cells_spec, settings, handed)
    free = ~scenes[0].occupied
    cells = np.flatnonzero(free)
    where = np.full(free.size, -1)
    where[cells] = np.arange(len(cells))
    slots = [where[p.objective.cells] for p in prepared]
    lap = _laplacian(free)
    n, m = len(cells), part.n
    place = handed is False
    q = 2 + place  # (b_fwd, b_lat) per cell, or (b_fwd, place_x, place_y)
    lefts = [np.stack([-p.d[1], p.d[0]]) for p in prepared]

    def split(theta):
        residual = theta[m:].reshape(q, n)
        for (b, back_w), k, left in zip(part.drifts(theta[:m]), slots, lefts, strict=True):
            if place:
                res = np.stack([residual[0, k], (residual[1:, k] * left).sum(axis=0)])
            else:
                res = residual[:, k]

            def back(g, k=k, back_w=back_w, left=left):
                out = np.zeros((q, n))
                out[0, k] = g[0]
                out[1:, k] = g[1] * left if place else g[1]
                return np.concatenate([back_w(g), out.ravel()])

            yield b + res, back

    def penalty(theta):
        value, grad_w = part.penalty(theta[:m])
        # Means over the free cells, like the loss over the supervised ones, so the weights do
        # not depend on the size of the map.
        r = theta[m:].reshape(q, n)
        lr = np.stack([lap @ row for row in r])
        value += (0.5 * settings.cell_l2 * float((r * r).sum()) + 0.5 * settings.smooth * float((r * lr).sum())) / n
        return value, np.concatenate([grad_w, (settings.cell_l2 * r + settings.smooth * lr).ravel() / n])

    def profile(theta):
        r = theta[m:].reshape(q, n)
        residual = np.zeros((2, free.size))
        residual[0, cells] = r[0]
        if not place:
            residual[1, cells] = r[1]
            return TravelCells(part.model(theta[:m]), residual.reshape(2, *shape))
        place_xy = np.zeros((2, free.size))
        place_xy[:, cells] = r[1:]
        return TravelCells(part.model(theta[:m]), residual.reshape(2, *shape), place_xy.reshape(2, *shape))

    return TravelObjective(
        _objective(prepared, split, penalty), m + q * n, profile, [p.objective.sup_cells for p in prepared]
    )


def fit_travel_cells(
    scenes: list[TravelScene],
    *,
    settings: TravelFitSettings | None = None,
    handed: bool | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> TravelFit:
    """Fit a per-cell profile on one grid, from demonstrations toward one or more goals on it.

    ``handed`` as in :func:`fit_travel_model`; declared False, the profile's pull to one side of
    a place is the same side whichever way the chair travels (``TravelCells.place_xy``).
    """
    settings = settings or TravelFitSettings()
    return _fit(cells_objective(scenes, settings=settings, handed=handed), settings.cells_learn, progress)
