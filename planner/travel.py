"""Preferences in the frame of travel: eq. 2's parameters from a drift that turns with the route.

A user's preference ("keep right", "a wide berth on my left", "follow the wall") is relative to
the direction of travel, and that depends on the goal. This module expresses the learned part
of the field in that frame, so one profile holds on the way there and on the way back, in a
rotated room and in a new place.

The frame
    For a goal, the direction ``d(c)`` that leads on toward it from each free cell ``c`` is
    "forward" (:func:`travel_frame`: the descent of the mean time a random walk with reflecting
    walls takes to reach the goal, which runs along a corridor right up to its walls), and
    ``l(c) = (-d_y, d_x)`` is "left".

The bias is a drift
    A preference is a drift ``b = (b_fwd, b_lat)`` per cell in that frame; in the grid's axes it
    is ``beta = b_fwd d + b_lat l``. Eq. 2's parameters follow from it (:func:`drift_params`)::

        t0 = 1/2 log((1 + beta_x^2) / (1 + beta_y^2)),  t1 = -2 asinh(beta_x),  t2 = -2 asinh(beta_y)

    so that the weights' mean step, ``(w_E - w_W, w_N - w_S) = beta / (s_x + s_y)`` with
    ``s = sqrt(1 + beta^2)``, points exactly along ``beta`` at any heading. Any finite ``beta``
    gives positive weights that sum to one: the field keeps convex per-cell weights, hence the
    maximum principle, no local minima and every goal-connected cell valid.

Anisotropy of the grid
    The five-point stencil's mean steps fill the diamond ``|m_x| + |m_y| < 1``. The direction
    of the drift is exact; its magnitude ``|beta| / (s_x + s_y)`` depends on the heading, by at
    most 1.5 % for ``|beta| <= 1`` and 10 % at the largest drift the model allows, ``|beta| =
    2.83``, 11 % (:func:`drift_anisotropy`; each travel-frame component saturates smoothly at 2). The stencil cannot hold a diffusion
    tensor rotated off the grid's axes (that needs diagonal neighbours), so the model is a drift
    only. Features are measured by ray marching at the cell's own heading, not along the axes.

Features, and handedness
    :func:`travel_features` gives each free cell features that are the same at any heading:
    distances to the C-space boundary ahead, behind, left and right (ray marched), to the
    nearest obstacle, to the goal; the lateral position between the sides; the turn ahead. They
    come in two parts under the mirror image (left and right swapped): ``even`` (unchanged) and
    ``odd`` (negated). A mirror-equivariant model has ``b_fwd`` even and ``b_lat`` odd; a
    *handed* preference such as "keep right" also needs ``b_lat`` to have an even part, which
    :class:`TravelModel` keeps as separate weights (``chiral``) that fitting penalises more
    than the rest, so that a profile is handed only where its demonstrations are.

    One drive cannot tell a hand ("keep right") from a side of the place ("follow the wall I am
    beside"): they part only on the way back. So the user can say which
    (:func:`hfnav.planner.travel_fit.fit_travel_model`'s ``handed``): a preference declared not
    handed has no ``chiral`` part, and a per-cell profile of it pulls sideways to the same side
    of each place whichever way the chair travels (:class:`TravelCells`' ``place_xy``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.linalg import splu

from hfnav.planner.features import check_spec, stored_numbers
from hfnav.planner.grid import in_bounds, xy_cell_to_ij

__all__ = [
    "MAX_BACKWARD_DRIFT",
    "MAX_DRIFT",
    "TravelCells",
    "TravelFeatures",
    "TravelModel",
    "TravelSpec",
    "drift_anisotropy",
    "drift_params",
    "drift_params_vjp",
    "travel_features",
    "travel_frame",
]


def travel_frame(occupied: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Unit forward directions (2, rows, cols) ``(dx, dy)`` toward ``goal``: the frame of travel.

    The descent of the mean first-passage time ``T`` to the goal of a random walk on the free
    cells whose walls reflect (``L T = -1`` with ``L`` the graph Laplacian of the free cells,
    ``T = 0`` at goals). Walls carry no flux, so ``T`` has no gradient across a corridor: the
    direction runs along it right up to the walls, and round corners and obstacles toward the
    goal elsewhere. (The generic field's own descent is not a frame of travel: its walls absorb,
    so near a wall it points away from the wall.) Zero at obstacles, goals and cells not
    connected to a goal.
    """
    from hfnav.planner.field import NEIGHBOUR_OFFSETS_IJ, goal_connected

    reach = goal_connected(occupied, goal)
    unknown = reach & ~goal
    out = np.zeros((2, *occupied.shape))
    n = int(unknown.sum())
    if n == 0:
        return out
    rows, cols = occupied.shape
    index = np.full(occupied.shape, -1)
    index[unknown] = np.arange(n)
    pad_reach = np.pad(reach, 1)
    pad_index = np.pad(index, 1, constant_values=-1)
    r, c = np.nonzero(unknown)
    i_all, j_all, degree = [], [], np.zeros(n)
    for di, dj in NEIGHBOUR_OFFSETS_IJ:
        nb_reach = pad_reach[r + 1 + di, c + 1 + dj]
        nb_index = pad_index[r + 1 + di, c + 1 + dj]
        degree += nb_reach  # an edge to a goal cell counts (the goal is held at 0), one to a wall not
        inner = nb_index >= 0
        i_all.append(index[r, c][inner])
        j_all.append(nb_index[inner])
    i, j = np.concatenate(i_all), np.concatenate(j_all)
    lap = sp.csc_matrix((np.concatenate([degree, -np.ones(len(i))]), (np.concatenate([np.arange(n), i]),
                         np.concatenate([np.arange(n), j]))), shape=(n, n))  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
        t = splu(lap, permc_spec="MMD_AT_PLUS_A").solve(np.ones(n))
    time_to_goal = np.full((rows + 2, cols + 2), np.nan)
    time_to_goal[1:-1, 1:-1][unknown] = t
    time_to_goal[1:-1, 1:-1][goal] = 0.0
    grad = []
    for lo, hi in (((0, -1), (0, 1)), ((-1, 0), (1, 0))):  # x: west, east; y: south, north
        a = time_to_goal[1 + lo[0] : rows + 1 + lo[0], 1 + lo[1] : cols + 1 + lo[1]]
        b = time_to_goal[1 + hi[0] : rows + 1 + hi[0], 1 + hi[1] : cols + 1 + hi[1]]
        centre = time_to_goal[1:-1, 1:-1]
        both = 0.5 * (b - a)
        grad.append(np.where(np.isnan(a), b - centre, np.where(np.isnan(b), centre - a, both)))
    gx, gy = (np.nan_to_num(g) for g in grad)
    norm = np.hypot(gx, gy)
    ok = unknown & (norm > 0)
    out[0][ok], out[1][ok] = -gx[ok] / norm[ok], -gy[ok] / norm[ok]
    return out


MAX_DRIFT = 2.0  # the lateral and forward components saturate smoothly here: |beta| <= 2.83
MAX_BACKWARD_DRIFT = 0.5  # and a drift away from the goal here


def _bound(b: np.ndarray, neg: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``B tanh(b / B)`` with ``B = MAX_DRIFT`` above zero and ``neg`` below, and its slope."""
    scale = np.where(b >= 0, MAX_DRIFT, neg)
    th = np.tanh(b / scale)
    return scale * th, 1.0 - th * th


def _saturate(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f, df = _bound(b[0], MAX_BACKWARD_DRIFT)
    lat, dlat = _bound(b[1], MAX_DRIFT)
    return np.stack([f, lat]), np.stack([df, dlat])


def _world_drift(b: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``beta = f(b_fwd) d + g(b_lat) l`` (2, ...) from the travel-frame drift ``b`` (2, ...).

    ``f`` and ``g`` saturate smoothly (slope 1 at zero): at ``MAX_DRIFT``, and a drift away from
    the goal already at ``MAX_BACKWARD_DRIFT``. That keeps every field's weights away from 0 and 1,
    and its values, which decay along a route by the ratio of its backward and forward weights,
    within what float64 and exact learning can hold, whatever the optimiser tries.
    """
    (f, lat), _ = _saturate(b)
    return np.stack([f * d[0] - lat * d[1], f * d[1] + lat * d[0]])


def drift_params(b: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Eq. 2's parameters (3, ...) from a travel-frame drift ``b`` (2, ...) and frame ``d`` (2, ...)."""
    bx, by = _world_drift(b, d)
    return np.stack([0.5 * (np.log1p(bx * bx) - np.log1p(by * by)), -2.0 * np.arcsinh(bx), -2.0 * np.arcsinh(by)])


def drift_params_vjp(b: np.ndarray, d: np.ndarray, grad_t: np.ndarray) -> np.ndarray:
    """The gradient with respect to ``b`` (2, ...) of a loss whose gradient in ``t`` is ``grad_t`` (3, ...)."""
    bx, by = _world_drift(b, d)
    gx = grad_t[0] * bx / (1 + bx * bx) - 2.0 * grad_t[1] / np.sqrt(1 + bx * bx)
    gy = -grad_t[0] * by / (1 + by * by) - 2.0 * grad_t[2] / np.sqrt(1 + by * by)
    _, squash = _saturate(b)
    return np.stack([(gx * d[0] + gy * d[1]) * squash[0], (-gx * d[1] + gy * d[0]) * squash[1]])


def drift_anisotropy(magnitude: float, n_headings: int = 181) -> float:
    """Largest relative spread, over headings, of the mean step's length for a drift ``|beta|``."""
    theta = np.linspace(0.0, np.pi / 2, n_headings)
    bx, by = magnitude * np.cos(theta), magnitude * np.sin(theta)
    step = magnitude / (np.sqrt(1 + bx * bx) + np.sqrt(1 + by * by))
    return float((step.max() - step.min()) / step.max())


# -- features ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TravelSpec:
    """The features' radial bases (metres) and the lengths they look over."""

    centres_m: tuple[float, ...] = (0.0, 0.2, 0.45, 0.8, 1.3, 2.0)
    width_m: float = 0.25
    max_distance_m: float = 3.0
    turn_horizon_m: float = 1.0
    goal_centres_m: tuple[float, ...] = (0.5, 1.5, 3.0, 5.0)

    def __post_init__(self) -> None:
        check_spec(self.centres_m, self.goal_centres_m, self.width_m, self.max_distance_m, self.turn_horizon_m)

    @property
    def n_even(self) -> int:
        return 2 + 4 * len(self.centres_m) + len(self.goal_centres_m)

    @property
    def n_odd(self) -> int:
        return 2 + len(self.centres_m)

    def names(self) -> tuple[list[str], list[str]]:
        """Names of the even and the odd features."""
        c = [f"{v:g}m" for v in self.centres_m]
        even = ["bias", *(f"ahead@{v}" for v in c), *(f"behind@{v}" for v in c), *(f"nearest@{v}" for v in c)]
        even += [*(f"sides@{v}" for v in c), "abs_turn", *(f"goal@{v:g}m" for v in self.goal_centres_m)]
        odd = [*(f"left-right@{v}" for v in c), "turn", "lateral"]
        return even, odd


@dataclass(frozen=True)
class TravelFeatures:
    """Features of the free cells of one grid for one goal.

    Attributes
    ----------
    cells : ndarray of int, shape (n,)
        Flat indices of the cells described.
    direction : ndarray, shape (2, n)
        The travel frame ``d`` there.
    even, odd : ndarray, shape (E, n) and (O, n)
    """

    cells: np.ndarray
    direction: np.ndarray
    even: np.ndarray
    odd: np.ndarray


def _march(blocked: np.ndarray, start: np.ndarray, step: np.ndarray, n_steps: int) -> np.ndarray:
    """Distance in steps (n,) from ``start`` (n, 2, cell coordinates) along ``step`` (n, 2) to the
    first blocked or off-grid sample; ``n_steps`` where none is met.

    Samples lie at ``(k - 1/2) step``, never on a cell boundary when the ray runs along an axis,
    so a ray and its rotation by 90 degrees meet the same cells.
    """
    hit = np.full(len(start), float(n_steps))
    open_ = np.ones(len(start), bool)
    for k in range(1, n_steps + 1):
        ij = xy_cell_to_ij(start + (k - 0.5) * step)
        ok = in_bounds(ij, blocked.shape)
        stop = ~ok
        stop[ok] = blocked[ij[ok, 0], ij[ok, 1]]
        stop &= open_
        hit[stop] = k - 1  # the boundary lies between this sample and the one before
        open_ &= ~stop
        if not open_.any():
            break
    return hit


def _rbf(x: np.ndarray, centres, width: float) -> np.ndarray:
    return np.exp(-0.5 * ((x[None] - np.asarray(centres)[:, None]) / width) ** 2)


def travel_features(
    occupied: np.ndarray, goal: np.ndarray, resolution_m: float, direction: np.ndarray, spec: TravelSpec, cells=None
) -> TravelFeatures:
    """Features of ``cells`` (default: every free cell with a travel direction) of a C-space grid.

    Parameters
    ----------
    occupied, goal : ndarray of bool, shape (rows, cols)
    resolution_m : float
    direction : ndarray, shape (2, rows, cols)
        The travel frame (:func:`travel_frame`).
    spec : TravelSpec
    cells : ndarray of int, optional
        Flat indices to describe.
    """
    rows, cols = occupied.shape
    if cells is None:
        cells = np.flatnonzero(~occupied.ravel() & (np.abs(direction).sum(axis=0).ravel() > 0))
    cells = np.asarray(cells)
    r, c = np.divmod(cells, cols)
    centre = np.column_stack([c, r]).astype(float)
    d = direction.reshape(2, -1)[:, cells]
    left = np.stack([-d[1], d[0]])
    h = 0.5  # ray-marching step, cells
    n_steps = int(np.ceil(spec.max_distance_m / resolution_m / h))

    def distance(vec: np.ndarray) -> np.ndarray:
        steps = _march(occupied, centre, h * vec.T, n_steps)
        return np.clip(steps * h * resolution_m, 0.0, spec.max_distance_m)

    ahead, behind, dl, dr = distance(d), distance(-d), distance(left), distance(-left)
    padded = np.pad(occupied, 1, constant_values=True)
    nearest = (ndimage.distance_transform_edt(~padded)[1:-1, 1:-1].ravel()[cells] - 0.5) * resolution_m
    nearest = np.clip(nearest, 0.0, spec.max_distance_m)
    if goal.any():
        goal_m = ndimage.distance_transform_edt(~goal).ravel()[cells] * resolution_m
    else:
        goal_m = np.full(len(cells), np.inf)
    # The turn ahead: the signed angle from d here to d one horizon along the generic route. The
    # first step is half as long, so that a route along an axis never samples a cell boundary.
    p = centre.copy()
    flat_d = direction.reshape(2, -1)
    for n in range(int(np.ceil(spec.turn_horizon_m / resolution_m / h))):
        ij = xy_cell_to_ij(p)
        ok = in_bounds(ij, occupied.shape)
        k = np.where(ok, ij[:, 0] * cols + ij[:, 1], 0)
        p = p + np.where(ok[:, None], (h if n else 0.5 * h) * flat_d[:, k].T, 0.0)
    ij = xy_cell_to_ij(p)
    ok = in_bounds(ij, occupied.shape)
    far = flat_d[:, np.where(ok, ij[:, 0] * cols + ij[:, 1], 0)] * ok
    turn = np.arctan2(d[0] * far[1] - d[1] * far[0], (d * far).sum(axis=0)) / (np.pi / 2)
    rbf_l, rbf_r = _rbf(dl, spec.centres_m, spec.width_m), _rbf(dr, spec.centres_m, spec.width_m)
    even = np.concatenate(
        [
            np.ones((1, len(cells))),
            _rbf(ahead, spec.centres_m, spec.width_m),
            _rbf(behind, spec.centres_m, spec.width_m),
            _rbf(nearest, spec.centres_m, spec.width_m),
            rbf_l + rbf_r,
            np.abs(turn)[None],
            np.exp(
                -0.5
                * (
                    (goal_m[None] - np.asarray(spec.goal_centres_m)[:, None])
                    / (0.5 * np.asarray(spec.goal_centres_m)[:, None])
                )
                ** 2
            ),
        ]
    )
    lateral = (dl - dr) / np.maximum(dl + dr, 1e-9)
    odd = np.concatenate([rbf_l - rbf_r, turn[None], lateral[None]])
    return TravelFeatures(cells, d, even, odd)


# -- the two kinds of direction-aware profile ---------------------------------------------------


def _apply(occupied: np.ndarray, b_at: callable, goal: np.ndarray, direction: np.ndarray | None) -> np.ndarray:
    direction = travel_frame(occupied, goal) if direction is None else direction
    flat_d = direction.reshape(2, -1)
    cells = np.flatnonzero(~occupied.ravel() & (np.abs(flat_d).sum(axis=0) > 0))
    params = np.zeros((3, occupied.size))
    params[:, cells] = drift_params(b_at(cells, direction), flat_d[:, cells])
    return params.reshape(3, *occupied.shape)


@dataclass(frozen=True)
class TravelModel:
    """``b_fwd = fwd . even``, ``b_lat = lat . odd + chiral . even`` on :func:`travel_features`.

    ``chiral`` is the handed part (a "keep right"); with it zero the model is mirror-equivariant.
    """

    fwd: np.ndarray
    lat: np.ndarray
    chiral: np.ndarray
    spec: TravelSpec = field(default_factory=TravelSpec)

    def __post_init__(self) -> None:
        spec = self.spec
        shapes = {"fwd": spec.n_even, "lat": spec.n_odd, "chiral": spec.n_even}
        for name, n in shapes.items():
            w = np.asarray(getattr(self, name), float)
            if w.shape != (n,) or not np.isfinite(w).all():
                raise ValueError(f"{name} weights must be {n} finite numbers, got shape {w.shape}")

    def drift(self, feats: TravelFeatures) -> np.ndarray:
        """Travel-frame drift (2, n) at the described cells."""
        return np.stack([self.fwd @ feats.even, self.lat @ feats.odd + self.chiral @ feats.even])

    def params(
        self, occupied: np.ndarray, resolution_m: float, goal: np.ndarray, direction: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. 2's parameters (3, rows, cols) for a C-space grid and its goals."""

        def b_at(cells, d):
            return self.drift(travel_features(occupied, goal, resolution_m, d, self.spec, cells))

        return _apply(occupied, b_at, goal, direction)

    def handedness(self, feats: TravelFeatures) -> float:
        """Share of the lateral drift's magnitude that is handed, over the described cells (0 to 1)."""
        odd = np.abs(self.lat @ feats.odd).mean()
        even = np.abs(self.chiral @ feats.even).mean()
        return float(even / (odd + even)) if odd + even > 0 else 0.0

    def to_arrays(self) -> dict:
        s = self.spec
        return {
            "fwd": self.fwd, "lat": self.lat, "chiral": self.chiral, "centres_m": np.array(s.centres_m),
            "width_m": np.array(s.width_m), "max_distance_m": np.array(s.max_distance_m),
            "turn_horizon_m": np.array(s.turn_horizon_m), "goal_centres_m": np.array(s.goal_centres_m),
        }  # fmt: skip

    @classmethod
    def from_arrays(cls, arrays: dict, prefix: str = "") -> TravelModel:
        arrays = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
        spec = TravelSpec(
            stored_numbers(arrays, "centres_m"),
            stored_numbers(arrays, "width_m", scalar=True),
            stored_numbers(arrays, "max_distance_m", scalar=True),
            stored_numbers(arrays, "turn_horizon_m", scalar=True),
            stored_numbers(arrays, "goal_centres_m"),
        )
        return cls(*(np.asarray(stored_numbers(arrays, k)) for k in ("fwd", "lat", "chiral")), spec)


@dataclass(frozen=True)
class TravelCells:
    """A per-cell profile for one grid and any goal on it: a :class:`TravelModel` (the preference,
    which turns with every route) plus a per-cell residual drift ``(2, rows, cols)`` in the frame
    of travel (what is particular to this map's places).

    ``place_xy`` (2, rows, cols), optional, is a per-cell vector in the grid's axes ``(x, y)``
    whose lateral part is added to the lateral drift: ``b_lat += place . l``. Its pull is to the
    same side of the place whichever way the chair travels (a return trip keeps by the same
    wall), where the residual's lateral drift keeps the same hand (a return trip keeps right, on
    the other side). A profile of a preference declared not handed has it, and a residual
    lateral drift of zero.
    """

    model: TravelModel
    residual: np.ndarray
    place_xy: np.ndarray | None = None

    def params(
        self, occupied: np.ndarray, resolution_m: float, goal: np.ndarray, direction: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. 2's parameters (3, rows, cols) toward ``goal``."""
        for name in ("residual", "place_xy"):
            got = getattr(self, name)
            if got is not None and got.shape != (2, *occupied.shape):
                raise ValueError(f"the {name} has shape {got.shape[1:]}, the grid {occupied.shape}")
        flat = self.residual.reshape(2, -1)
        place = None if self.place_xy is None else self.place_xy.reshape(2, -1)

        def b_at(cells, d):
            feats = travel_features(occupied, goal, resolution_m, d, self.model.spec, cells)
            b = self.model.drift(feats) + flat[:, cells]
            if place is not None:
                fd = d.reshape(2, -1)[:, cells]
                b[1] += place[1, cells] * fd[0] - place[0, cells] * fd[1]  # place . (-d_y, d_x)
            return b

        return _apply(occupied, b_at, goal, direction)

    def to_arrays(self) -> dict:
        extra = {} if self.place_xy is None else {"place_xy": self.place_xy}
        return {"residual": self.residual, **extra, **{f"model_{k}": v for k, v in self.model.to_arrays().items()}}

    @classmethod
    def from_arrays(cls, arrays: dict) -> TravelCells:
        def grid_array(name):
            a = np.asarray(arrays[name])
            if a.dtype.kind not in "iuf" or a.ndim != 3 or len(a) != 2:
                raise ValueError(f"the {name} must be numbers of shape (2, rows, cols), got {a.shape}")
            return a.astype(float)

        residual = grid_array("residual")
        place = grid_array("place_xy") if "place_xy" in arrays else None
        if place is not None and place.shape != residual.shape:
            raise ValueError(f"place_xy has shape {place.shape}, the residual {residual.shape}")
        return cls(TravelModel.from_arrays(arrays, "model_"), residual, place)
