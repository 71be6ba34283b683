"""Learning per-cell parameters from demonstrations (section IV of the paper), exactly.

The loss is eq. 3, ``e = sum_k w_k (1 - cos(pi_k, d_k))^p`` over supervised cells ``k``,
with ``pi = grad u`` the field's central-difference descent direction and ``d`` the target
direction from the demonstrations (:mod:`planner.demos`). ``p`` is 3 by default.

The gradient is exact, by the adjoint of the field's linear system ``A(t) x = b(t)``: with
``A^T lambda = de/dx`` (one transposed solve that reuses the LU factorisation of the forward
solve),

    de/dt_{k,i} = lambda_i * sum_n (d w_n(i) / d t_{k,i}) * u(neighbour_n(i)).

Two optimisers: L-BFGS (default) and the paper's fixed-step gradient descent. The paper's own
approximate gradient (Manhattan-label error propagation and the two-step template) lives in
:mod:`planner.paper_baseline` and plugs into the same descent loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.optimize import minimize

from hfnav.planner.demos import Supervision
from hfnav.planner.field import assemble, check_problem, factorize_system, goal_connected, weight_derivatives, weights

__all__ = [
    "CONVERGED_REASONS",
    "FieldObjective",
    "Recorder",
    "LearnResult",
    "LearnSettings",
    "LearningError",
    "angle_errors",
    "learn",
    "make_objective",
]

_TINY_U = 1e-250
# The stop reasons of a fit that converged, as against one a budget cut off.
CONVERGED_REASONS = ("threshold", "levelled_off", "no_descent")
# Cells around a learning region held in its dense coupling: 6000 cells are 0.9 GB in three copies.
REGION_MAX_COUPLED = 6000
_FOUR = ndimage.generate_binary_structure(2, 1)


class LearningError(ValueError):
    """The learning problem cannot be posed (no supervised cell reachable, underflow, ...)."""


@dataclass(frozen=True)
class LearnSettings:
    """Tuning of the learner.

    Attributes
    ----------
    optimizer : {"lbfgs", "gd"}
        L-BFGS, or the paper's fixed-step gradient descent.
    power : float
        Exponent of eq. 3 (the paper's 3).
    threshold : float
        Stop once the loss falls below this (the paper's epsilon).
    max_evaluations : int
        Budget of objective evaluations (gd: iterations).
    max_seconds : float
        Wall-time budget.
    learning_rate : float
        Step of gradient descent (the paper's alpha).
    l2 : float
        Weight of ``l2 / 2 * |t|^2`` added to the loss, a pull toward the generic field.
    lbfgs_memory : int
        Correction pairs kept by L-BFGS.
    stall_window : int
        If > 0, also stop (converged) when the best loss improved by less than
        ``stall_rtol`` relative over the last ``stall_window`` evaluations: tube targets are
        not all reachable, so their loss levels off above any fixed threshold.
    stall_rtol : float
    region : {"auto", "map", "demos"}
        Where parameters are learned. ``map``: every goal-connected cell, each evaluation
        solving the whole map. ``demos``: the cells within ``region_margin_cell`` of a
        supervised cell, the rest kept at the base field, each evaluation solving an exact
        reduced system on that region (:mod:`planner.region`): its cost scales with the
        region, and it learns on maps whose field needs peeling. ``auto``: ``map`` up to
        ``region_auto_cells`` unknown cells, ``demos`` above.
    region_margin_cell : int
        Growth of the ``demos`` region around the supervised cells, in 4-connected steps.
    region_auto_cells : int
    """

    optimizer: str = "lbfgs"
    power: float = 3.0
    threshold: float = 1e-8
    max_evaluations: int = 500
    max_seconds: float = 120.0
    learning_rate: float = 1.0
    l2: float = 0.0
    lbfgs_memory: int = 20
    stall_window: int = 0
    stall_rtol: float = 1e-3
    region: str = "auto"
    region_margin_cell: int = 3
    region_auto_cells: int = 250_000

    def __post_init__(self) -> None:
        if self.region not in ("auto", "map", "demos"):
            raise ValueError(f"region must be 'auto', 'map' or 'demos', got {self.region!r}")
        if not 1 <= self.region_margin_cell <= 10_000 or self.region_auto_cells < 0:
            raise ValueError("region_margin_cell must be in 1..10000 and region_auto_cells >= 0")
        if self.optimizer not in ("lbfgs", "gd"):
            raise ValueError(f"optimizer must be 'lbfgs' or 'gd', got {self.optimizer!r}")
        if not self.power >= 1:
            raise ValueError(f"power must be >= 1, got {self.power}")
        if self.threshold < 0 or self.max_evaluations < 1 or self.max_seconds <= 0:
            raise ValueError("threshold must be >= 0, max_evaluations >= 1, max_seconds > 0")
        if not self.learning_rate > 0 or self.l2 < 0:
            raise ValueError("learning_rate must be > 0 and l2 >= 0")


def angle_errors(cos: np.ndarray) -> np.ndarray:
    """Angles in radians from cosines, clipped to [-1, 1]."""
    return np.arccos(np.clip(cos, -1.0, 1.0))


def descent_cosines(u: np.ndarray, nbr: np.ndarray, direction: np.ndarray):
    """The field's central-difference descent ``pi`` (k, 2), ``|pi|`` (k,, never 0) and its cosine
    with the target ``direction`` (k, 2) at supervised cells whose W, E, S, N neighbours in the
    padded flat ``u`` are ``nbr`` (4, k)."""
    pi = np.stack([u[nbr[1]] - u[nbr[0]], u[nbr[3]] - u[nbr[2]]], axis=1)
    norm = np.hypot(pi[:, 0], pi[:, 1])
    safe = np.where(norm > 0, norm, np.finfo(float).tiny)
    return pi, safe, (pi * direction).sum(axis=1) / safe


def supervised_loss(u: np.ndarray, objective, *, gradient: bool):
    """Eq. 3 without the L2 term, the cosines, and ``de/du`` on the padded grid (or None).

    ``objective`` supplies ``sup_nbr``, ``sup_dir``, ``sup_weight``, ``power`` and ``padded_size``.
    """
    pi, norm, cos = descent_cosines(u, objective.sup_nbr, objective.sup_dir)
    one_minus = np.maximum(1.0 - cos, 0.0)
    p = objective.power
    loss = float((objective.sup_weight * one_minus**p).sum())
    if not gradient:
        return loss, cos, None
    dl_dcos = -p * objective.sup_weight * one_minus ** (p - 1)
    # (d - cos pi/|pi|) / |pi|, in this order so that a deep field's tiny |pi| cannot overflow.
    dcos_dpi = (objective.sup_dir - cos[:, None] * (pi / norm[:, None])) / norm[:, None]
    g_pi = dl_dcos[:, None] * dcos_dpi
    dl_du = np.zeros(objective.padded_size)
    nb = objective.sup_nbr
    np.add.at(dl_du, nb[1], g_pi[:, 0])
    np.add.at(dl_du, nb[0], -g_pi[:, 0])
    np.add.at(dl_du, nb[3], g_pi[:, 1])
    np.add.at(dl_du, nb[2], -g_pi[:, 1])
    return loss, cos, dl_du


class PerCellParameters:
    """``theta`` (3 n,) of the learned cells ``param_cells`` (flat, n), ``t0`` then ``t1`` then
    ``t2``; every other cell keeps ``base_params`` (3, rows, cols)."""

    param_cells: np.ndarray
    base_params: np.ndarray

    @property
    def n_params(self) -> int:
        return 3 * self.param_cells.size

    def initial_theta(self) -> np.ndarray:
        return self.base_params.reshape(3, -1)[:, self.param_cells].ravel()

    def params(self, theta: np.ndarray) -> np.ndarray:
        """``theta`` -> full (3, rows, cols) parameter array."""
        full = self.base_params.copy()
        full.reshape(3, -1)[:, self.param_cells] = np.asarray(theta).reshape(3, -1)
        return full


class FieldObjective(PerCellParameters):
    """Eq. 3 and its exact gradient as a function of the free cells' parameters.

    The parameter vector ``theta`` has shape ``(3 * n,)``: ``t0`` of the ``n`` learned cells
    (goal-connected, non-goal, in ``region`` if given, row-major order), then ``t1``, then
    ``t2``. Other cells keep the values of ``base_params``. Every evaluation solves the whole
    map; :class:`planner.region.RegionObjective` gives the same loss and gradient for a
    region at the region's cost.

    Parameters
    ----------
    occupied, goal : ndarray of bool, shape (rows, cols)
    supervision : Supervision
    power : float
    l2 : float
    base_params : ndarray, shape (3, rows, cols), optional
    region : ndarray of bool, shape (rows, cols), optional
        Cells whose parameters are learned; all unknown cells when omitted.
    """

    def __init__(self, occupied, goal, supervision: Supervision, *, power=3.0, l2=0.0, base_params=None, region=None):
        self.base_params = check_problem(occupied, goal, base_params).copy()
        self.occupied, self.goal = occupied, goal
        self.shape = occupied.shape
        self.reachable = goal_connected(occupied, goal)
        self.unknown = self.reachable & ~goal
        self.cells = np.flatnonzero(self.unknown)
        learned = self.unknown if region is None else self.unknown & np.asarray(region, dtype=bool)
        self.param_cells = np.flatnonzero(learned)
        # Position of each learned cell among the system's unknowns.
        self._param_pos = np.searchsorted(self.cells, self.param_cells)
        self.power, self.l2 = float(power), float(l2)
        rows, cols = self.shape
        keep = self.unknown.ravel()[supervision.cells]
        if not keep.any():
            raise LearningError("no supervised cell is connected to a goal")
        self.sup_cells = supervision.cells[keep]
        self.sup_dir = supervision.direction[keep]
        self.sup_weight = supervision.weight[keep]
        pc = cols + 2
        r, c = np.divmod(self.sup_cells, cols)
        centre = (r + 1) * pc + (c + 1)
        self.sup_nbr = np.stack([centre - 1, centre + 1, centre - pc, centre + pc])  # W, E, S, N
        r, c = np.divmod(self.cells, cols)
        self.cell_padded = (r + 1) * pc + (c + 1)
        self.goal_padded = np.flatnonzero(np.pad(goal, 1).ravel())
        self.padded_size = (rows + 2) * pc
        self.last = None

    def solve(self, params: np.ndarray):
        """Forward solve; returns (lu, system, padded u)."""
        w = weights(params)
        system = assemble(self.unknown, self.goal.astype(float), w)
        lu = factorize_system(system, self.shape)
        with np.errstate(under="ignore"):
            x = lu.solve(system.b)
        if x.size and x.min() < _TINY_U:
            raise LearningError(
                "the field falls below 1e-250 on this map, beyond what exact learning supports; "
                "learn on a smaller or better-connected region"
            )
        u = np.zeros(self.padded_size)
        u[self.goal_padded] = 1.0
        u[self.cell_padded] = x
        return lu, system, u

    def directions(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """pi (k, 2), |pi| (k,), cos (k,) at the supervised cells."""
        return descent_cosines(u, self.sup_nbr, self.sup_dir)

    def evaluate(self, theta: np.ndarray, *, gradient: bool = True):
        """Loss, gradient (3n,) or None, and the per-cell cosines."""
        theta = np.asarray(theta, dtype=float)
        params = self.params(theta)
        lu, system, u = self.solve(params)
        loss, cos, dl_du = supervised_loss(u, self, gradient=gradient)
        loss = float(loss + 0.5 * self.l2 * theta @ theta)
        if not gradient:
            return loss, None, cos
        lam = lu.solve(dl_du[self.cell_padded], trans="T")[self._param_pos]
        dw = weight_derivatives(params).reshape(3, 4, -1)[:, :, self.param_cells]
        u_nbr = u[system.neighbour_index[:, self._param_pos]]
        grad = lam[None, :] * (dw * u_nbr[None]).sum(axis=1)
        grad = grad.ravel() + self.l2 * theta
        return loss, grad, cos


@dataclass
class LearnResult:
    """Outcome of :func:`learn`.

    Attributes
    ----------
    params : ndarray, shape (3, rows, cols)
    evaluations : int
        Objective evaluations (gd: iterations, each one evaluation).
    seconds : float
    final_error : float
    reached_threshold : bool
    angle_error_rad : ndarray, shape (k,)
        Per supervised cell, at the final parameters.
    supervised_cells : ndarray of int, shape (k,)
        Flat indices of those cells.
    converged : bool
        Stopped by the threshold or because the loss levelled off (not by a budget).
    curve : dict of str -> ndarray
        ``evaluation``, ``error``, ``mean_angle_rad``, ``max_angle_rad``, ``seconds``.
    stop_reason : str
        ``threshold`` (the loss fell below it), ``levelled_off`` (the best loss improved by less
        than ``stall_rtol`` relative over the last ``stall_window`` evaluations: converged),
        ``no_descent`` (L-BFGS, restarted at the best point with no curvature memory, found no
        lower loss: converged to rounding), ``evaluations`` or ``seconds`` (a budget ran out), or
        ``no_finite_loss`` (no evaluation was finite).
    """

    params: np.ndarray
    evaluations: int
    seconds: float
    final_error: float
    reached_threshold: bool
    converged: bool
    angle_error_rad: np.ndarray
    supervised_cells: np.ndarray
    curve: dict = field(default_factory=dict)
    stop_reason: str = ""


class _Stop(Exception):
    pass


class Recorder:
    """Runs an optimiser on ``value_and_grad`` and records its learning curve and its best point.

    ``value_and_grad(theta) -> (loss, gradient, cos)``, with ``cos`` the cosines at the
    supervised cells. :meth:`minimize` stops at ``settings.threshold``, on a stall, at the
    budgets, or when L-BFGS restarted at the best point finds no lower loss, and keeps the best
    evaluation.
    """

    def __init__(self, settings: LearnSettings, progress: Callable[[int, float], None] | None = None):
        self.settings = settings
        self.progress = progress
        self.start = time.perf_counter()
        self.rows: list[tuple[int, float, float, float, float]] = []
        self.best = (np.inf, None, None)
        self.best_history: list[float] = []
        self.reason = "budget"

    def record(self, theta, loss, cos) -> None:
        ang = angle_errors(cos)
        elapsed = time.perf_counter() - self.start
        self.rows.append((len(self.rows) + 1, loss, float(ang.mean()), float(ang.max()), elapsed))
        if loss < self.best[0]:
            self.best = (loss, np.array(theta, copy=True), ang)
        if self.progress is not None:
            self.progress(len(self.rows), loss)
        if loss < self.settings.threshold:
            self.reason = "threshold"
            raise _Stop
        w = self.settings.stall_window
        if w > 0:
            self.best_history.append(self.best[0])
            if (
                len(self.best_history) > w
                and self.best_history[-w - 1] - self.best[0] < self.settings.stall_rtol * self.best[0]
            ):
                self.reason = "levelled_off"
                raise _Stop
        if len(self.rows) >= self.settings.max_evaluations:
            self.reason = "evaluations"
            raise _Stop
        if elapsed > self.settings.max_seconds:
            self.reason = "seconds"
            raise _Stop

    def minimize(self, value_and_grad: Callable, theta0: np.ndarray) -> np.ndarray:
        """Run L-BFGS, or the paper's fixed-step descent (``t <- t - alpha de/dt``); returns the best theta."""
        s = self.settings
        try:
            if s.optimizer == "gd":
                theta = np.array(theta0, dtype=float)
                while True:
                    loss, grad, cos = value_and_grad(theta)
                    self.record(theta, loss, cos)
                    theta = theta - s.learning_rate * grad

            def fun(theta):
                loss, grad, cos = value_and_grad(theta)
                self.record(theta, loss, cos)
                return loss, grad

            options = {"maxfun": s.max_evaluations + 1, "maxiter": s.max_evaluations + 1, "maxcor": s.lbfgs_memory}
            # L-BFGS ends by itself only when its line search finds no decrease, which a stale
            # curvature memory can cause far from a minimum: restart at the best point with none,
            # until a restart finds nothing lower.
            theta, before = theta0, None
            while before is None or self.best[0] < before:
                before = self.best[0]
                minimize(fun, theta, jac=True, method="L-BFGS-B", options={**options, "ftol": 0.0, "gtol": 0.0})
                theta = self.best[1]
            self.reason = "no_descent" if self.best[1] is not None else "no_finite_loss"
        except _Stop:
            pass
        return self.best[1]

    def result(self, params_of: Callable[[np.ndarray], np.ndarray], supervised_cells: np.ndarray) -> LearnResult:
        """The best evaluation so far as a :class:`LearnResult`; ``params_of`` maps theta to params."""
        loss, theta, ang = self.best
        return LearnResult(
            params=params_of(theta),
            evaluations=len(self.rows),
            seconds=time.perf_counter() - self.start,
            final_error=float(loss),
            reached_threshold=bool(loss < self.settings.threshold),
            converged=self.reason in CONVERGED_REASONS,
            angle_error_rad=ang,
            supervised_cells=supervised_cells,
            curve=self.curve(),
            stop_reason=self.reason,
        )

    def curve(self) -> dict:
        arr = np.array(self.rows, dtype=float).reshape(-1, 5)
        keys = ("evaluation", "error", "mean_angle_rad", "max_angle_rad", "seconds")
        return {k: arr[:, n] for n, k in enumerate(keys)}


def make_objective(occupied, goal, supervision: Supervision, settings: LearnSettings, *, base_params=None):
    """The objective :func:`learn` minimises: a :class:`FieldObjective` on the whole map, or a
    :class:`planner.region.RegionObjective` on the demonstrations' region (``settings.region``)."""
    from hfnav.planner.region import RegionObjective, learning_region

    kw = {"power": settings.power, "l2": settings.l2, "base_params": base_params}
    mode = settings.region
    unknown = goal_connected(occupied, goal) & ~goal
    if mode == "auto":
        mode = "map" if int(unknown.sum()) <= settings.region_auto_cells else "demos"
    if mode == "map":
        return FieldObjective(occupied, goal, supervision, **kw)
    region = learning_region(unknown, supervision.cells, margin_cell=settings.region_margin_cell)
    if not region.any():
        raise LearningError("no supervised cell is connected to a goal")
    # The outside is coupled to the region through a dense block over the cells around it
    # (and, on large maps, a grid line that splits the outside): bound its size.
    coupled = int((unknown & ~region & ndimage.binary_dilation(region, _FOUR)).sum()) + max(occupied.shape)
    if coupled > REGION_MAX_COUPLED:
        if settings.region == "auto":
            return FieldObjective(occupied, goal, supervision, **kw)
        raise LearningError(
            f"the learning region is bordered by {coupled:,} cells, more than the {REGION_MAX_COUPLED:,} its dense "
            f'coupling can hold ({coupled**2 * 8 * 3 / 1e9:.1f} GB); use region = "map" or a smaller region_margin_cell'
        )
    return RegionObjective(occupied, goal, supervision, region, **kw)


def learn(
    occupied: np.ndarray,
    goal: np.ndarray,
    supervision: Supervision,
    settings: LearnSettings | None = None,
    *,
    base_params: np.ndarray | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> LearnResult:
    """Fit per-cell parameters so the field's descent follows the demonstrations.

    Parameters
    ----------
    occupied, goal : ndarray of bool, shape (rows, cols)
    supervision : Supervision
        From :func:`planner.demos.supervision_from_demos`.
    settings : LearnSettings, optional
    base_params : ndarray, shape (3, rows, cols), optional
        Starting parameters (zeros: the generic field).
    progress : callable(evaluation, error), optional
    """
    settings = settings or LearnSettings()
    objective = make_objective(occupied, goal, supervision, settings, base_params=base_params)
    recorder = Recorder(settings, progress)
    recorder.minimize(objective.evaluate, objective.initial_theta())
    return recorder.result(objective.params, objective.sup_cells)
