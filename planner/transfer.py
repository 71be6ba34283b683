"""A preference model that transfers: per-cell parameters as a linear function of local features.

``t(c) = W phi(c)`` with ``phi`` from :mod:`planner.features` and ``W`` of shape (3, F). Its
weights are fitted on one or more scenes at once through the exact adjoint gradient of
:class:`planner.learn.FieldObjective`, by the chain rule ``dL/dW = sum_c dL/dt(c) phi(c)^T``,
with an L2 penalty on ``W``. Applied to a new scene, ``W phi`` gives that scene's parameters;
the result is a harmonic field like any other, so every guarantee (no local minima, every
goal-connected cell valid) holds there too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from hfnav.planner.demos import Supervision, SupervisionSettings
from hfnav.planner.features import FeatureSpec, cell_features, stored_numbers
from hfnav.planner.learn import FieldObjective, angle_errors

__all__ = ["TRANSFER_SUPERVISION", "FeatureModel", "TransferResult", "fit_feature_model"]

# A wider tube with a weaker pull gives the model smoother, more plentiful targets than the
# per-cell default. These settings (and l2 = 1e-2) were chosen over a small grid on the shipped
# transfer pairs, so their scores are optimistic until checked on pairs not used to choose them.
TRANSFER_SUPERVISION = SupervisionSettings(mode="tube", radius_cell=3.0, pull=0.5)


@dataclass(frozen=True)
class FeatureModel:
    """Weights (3, F) of the linear model and the feature spec they were learned with."""

    weights: np.ndarray
    spec: FeatureSpec = field(default_factory=FeatureSpec)

    def params(self, occupied: np.ndarray, resolution_m: float, goal: np.ndarray | None = None) -> np.ndarray:
        """Parameters (3, rows, cols) for a grid with its goal cells."""
        phi = cell_features(occupied, resolution_m, self.spec, goal)
        return np.einsum("kf,fij->kij", self.weights, phi)

    def to_arrays(self) -> dict:
        return {
            "weights": self.weights,
            "goal_centres_m": np.array(self.spec.goal_centres_m),
            "centres_m": np.array(self.spec.centres_m),
            "width_m": np.array(self.spec.width_m),
            "max_distance_m": np.array(self.spec.max_distance_m),
        }

    @classmethod
    def from_arrays(cls, arrays: dict) -> FeatureModel:
        spec = FeatureSpec(
            stored_numbers(arrays, "centres_m"),
            stored_numbers(arrays, "width_m", scalar=True),
            stored_numbers(arrays, "max_distance_m", scalar=True),
            stored_numbers(arrays, "goal_centres_m"),
        )
        w = np.asarray(arrays["weights"])
        if w.dtype.kind not in "iuf" or w.shape != (3, spec.n_features) or not np.isfinite(w).all():
            raise ValueError(f"feature weights must be finite with shape (3, {spec.n_features})")
        return cls(w.astype(float), spec)


@dataclass
class TransferResult:
    model: FeatureModel
    evaluations: int
    seconds: float
    final_error: float
    mean_angle_rad: float
    curve: dict
    converged: bool = True
    stop_reason: str = "levelled_off"
    angle_error_rad: np.ndarray | None = None  # (K,) at every scene's supervised cells, scene after scene
    supervised_cells: list | None = None  # each scene's supervised cells (flat indices)


def fit_feature_model(
    scenes: list[tuple[np.ndarray, np.ndarray, float, Supervision]],
    *,
    spec: FeatureSpec | None = None,
    l2: float = 1e-2,
    power: float = 3.0,
    max_evaluations: int = 300,
) -> TransferResult:
    """Fit ``W`` on several scenes.

    Parameters
    ----------
    scenes : list of (occupied, goal, resolution_m, supervision)
        C-space grids (rows, cols) with their goals and target directions.
    l2 : float
        Weight of ``l2 / 2 * |W|^2``, relative to the mean loss per supervised cell.
    """
    spec = spec or FeatureSpec()
    prepared = []
    total_cells = 0
    for occ, goal, res, sup in scenes:
        obj = FieldObjective(occ, goal, sup, power=power)
        phi = cell_features(occ, res, spec, goal).reshape(spec.n_features, -1)[:, obj.cells]
        prepared.append((obj, phi))
        total_cells += len(obj.sup_cells)
    rows = []
    start = time.perf_counter()

    def terms(w_flat):
        w = w_flat.reshape(3, spec.n_features)
        loss, grad = 0.5 * l2 * float(w_flat @ w_flat), l2 * w.copy()
        angles = []
        for obj, phi in prepared:
            theta = (w @ phi).ravel()
            f, g, cos = obj.evaluate(theta)
            loss += f / total_cells
            grad += g.reshape(3, -1) @ phi.T / total_cells
            angles.append(angle_errors(cos))
        return loss, grad.ravel(), np.concatenate(angles)

    def fun(w_flat):
        loss, grad, ang = terms(w_flat)
        rows.append((len(rows) + 1, loss, float(ang.mean()), float(ang.max()), time.perf_counter() - start))
        return loss, grad

    res = minimize(
        fun, np.zeros(3 * spec.n_features), jac=True, method="L-BFGS-B",
        options={"maxfun": max_evaluations, "maxiter": max_evaluations, "ftol": 1e-10, "gtol": 1e-9},
    )  # fmt: skip
    arr = np.array(rows)
    curve = {k: arr[:, n] for n, k in enumerate(("evaluation", "error", "mean_angle_rad", "max_angle_rad", "seconds"))}
    # L-BFGS's own end: its tolerances met, its budget spent, or its line search failing.
    reason = "levelled_off" if res.success else ("evaluations" if len(rows) >= max_evaluations else "no_descent")
    return TransferResult(
        FeatureModel(res.x.reshape(3, spec.n_features), spec),
        evaluations=len(rows),
        seconds=time.perf_counter() - start,
        final_error=float(res.fun),
        mean_angle_rad=float(arr[-1, 2]),
        curve=curve,
        converged=reason != "evaluations",
        stop_reason=reason,
        angle_error_rad=terms(res.x)[2],
        supervised_cells=[obj.sup_cells for obj, _ in prepared],
    )
