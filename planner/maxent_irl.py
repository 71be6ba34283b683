"""Maximum-entropy inverse reinforcement learning (Ziebart et al., AAAI 2008), the baseline.

On the same C-space grid and with the same local features as the preference models (the
axis-bound ones of :mod:`planner.features`, or the direction-aware ones of :mod:`planner.travel`,
given the goal's frame of travel, so that the comparison with :mod:`planner.travel` is fair): states
are free goal-connected cells, actions the 8-neighbour moves (diagonals only where both
orthogonal cells are free, so no corner is cut), and entering a cell ``s`` costs its length in
cells times ``log 8 + 0.5 + exp(theta . phi(s))`` (the floor keeps soft value iteration finite
on a graph with cycles).
Goals are absorbing with value 0.

* Soft value iteration: ``V(s) = log sum_a exp(r(s, a) + V(s'))``.
* Policy: ``pi(a | s) = exp(r(s, a) + V(s') - V(s))``.
* Learning maximises the demonstrations' log-likelihood, each of the path it takes from its
  first cell to its last, ``-cost(path) + V(last) - V(first)`` (a drive stops within the goal
  radius, so its last cell need not be a goal); the gradient is the demonstrated minus the
  expected feature counts (the forward pass of expected state visitations, from the first cell
  less those from the last), with an L2 penalty. L-BFGS on the exact gradient. A step between
  cells that the moves do not join (a diagonal past a corner) takes the two moves round it, or
  splits the path where there are none; a path ends at its first goal cell.
* Paths: greedy on ``r + V``, which strictly increases ``V`` and so always ends in a goal.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize
from scipy.sparse.linalg import spsolve
from scipy.special import logsumexp

from hfnav.planner.features import FeatureSpec, cell_features
from hfnav.planner.field import goal_connected
from hfnav.planner.grid import in_bounds, xy_cell_to_ij
from hfnav.planner.travel import TravelSpec, travel_features, travel_frame

__all__ = ["IrlModel", "IrlResult", "MaxEntGrid", "MaxEntObjective", "cells_from_polyline", "fit_maxent_irl"]

_BASE_COST = np.log(8.0) + 0.5
_MOVES = ((0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1))


def cells_from_polyline(xy_cell: np.ndarray, usable: np.ndarray) -> list[tuple[int, int]]:
    """An 8-connected chain of usable cells along a polyline in cell coordinates."""
    from hfnav.planner.demos import densify

    pts, _ = densify(np.asarray(xy_cell, float), 0.1)
    ij = xy_cell_to_ij(pts)
    ij = ij[in_bounds(ij, usable.shape)]
    chain: list[tuple[int, int]] = []
    for i, j in ij:
        if not usable[i, j]:
            continue
        if chain and (i, j) == chain[-1]:
            continue
        if chain:
            pi, pj = chain[-1]
            while max(abs(i - pi), abs(j - pj)) > 1:  # fill a gap left by a skipped cell
                pi += int(np.sign(i - pi))
                pj += int(np.sign(j - pj))
                if usable[pi, pj]:
                    chain.append((pi, pj))
        chain.append((int(i), int(j)))
    return chain


def n_features(spec: FeatureSpec | TravelSpec) -> int:
    return spec.n_even + spec.n_odd if isinstance(spec, TravelSpec) else spec.n_features


def state_features(spec: FeatureSpec | TravelSpec, occupied, goal, resolution_m: float, states) -> np.ndarray:
    """Features (F, n) of the states: the axis-bound ones (:class:`FeatureSpec`), or the
    direction-aware ones of the frame of travel toward ``goal`` (:class:`TravelSpec`, even and odd)."""
    if isinstance(spec, TravelSpec):
        f = travel_features(occupied, goal, resolution_m, travel_frame(occupied, goal), spec, states)
        return np.concatenate([f.even, f.odd])
    return cell_features(occupied, resolution_m, spec, goal).reshape(spec.n_features, -1)[:, states]


class MaxEntGrid:
    """The MDP of one grid: transitions, features, and the soft-VI machinery."""

    def __init__(self, occupied: np.ndarray, goal: np.ndarray, resolution_m: float, spec: FeatureSpec | TravelSpec):
        self.shape = occupied.shape
        self.goal = goal
        self.usable = goal_connected(occupied, goal)
        rows, cols = self.shape
        self.states = np.flatnonzero(self.usable)
        self.index = np.full(rows * cols, -1)
        self.index[self.states] = np.arange(len(self.states))
        self.phi = state_features(spec, occupied, goal, resolution_m, self.states)
        self.is_goal = goal.ravel()[self.states]
        r, c = np.divmod(self.states, cols)
        nxt, length = [], []
        for di, dj in _MOVES:
            a, b = r + di, c + dj
            ok = in_bounds(np.stack([a, b], axis=-1), self.shape)
            flat = np.where(ok, a * cols + b, 0)
            ok &= self.usable.ravel()[flat]
            if di and dj:  # no corner cutting
                ok &= self.usable.ravel()[np.clip(r + di, 0, rows - 1) * cols + c]
                ok &= self.usable.ravel()[r * cols + np.clip(c + dj, 0, cols - 1)]
            nxt.append(np.where(ok, self.index[flat], -1))
            length.append(np.hypot(di, dj) * resolution_m)
        self.next = np.stack(nxt)  # (8, n), -1 where the move is not allowed
        self.length_cells = np.array(length) / resolution_m

    def path_segments(self, states: list[int], *, max_detour: int = 2) -> list[list[tuple[int, int]]]:
        """The moves ``(action, state)`` of a path through ``states`` (state indices, each next to
        the one before in the 8-neighbourhood), in segments, up to its first goal state (the
        goals absorb). Where no move joins two of them (a diagonal that would cut a corner), the
        fewest moves that do, at most ``max_detour`` and not through a goal, are put in, so that the
        likelihood is of a path the MDP can take and no cost can be pushed onto a detour the
        demonstration seems to skip; where none does (a squeeze between two obstacles), the path is
        split there, and each segment's likelihood runs from its first state to its last."""
        segments: list[list[tuple[int, int]]] = [[]]
        for a, b in zip(states[:-1], states[1:], strict=True):
            if self.is_goal[a]:
                break
            if a == b:
                continue
            k = np.flatnonzero(self.next[:, a] == b)
            if len(k):
                segments[-1].append((int(k[0]), a))
                continue
            detour = self._detour(a, b, max_detour)
            if detour is None:
                segments.append([])
            else:
                segments[-1] += detour
        return [seg for seg in segments if seg]

    def _detour(self, a: int, b: int, depth: int) -> list[tuple[int, int]] | None:
        """The fewest moves (at most ``depth``) from state ``a`` to state ``b``, breadth first,
        passing through no goal on the way."""
        came: dict[int, tuple[int, int] | None] = {a: None}
        frontier = [a]
        for _ in range(depth):
            reached = []
            for s in frontier:
                for k, t in enumerate(self.next[:, s]):
                    if t >= 0 and int(t) not in came:
                        came[int(t)] = (k, s)
                        if not self.is_goal[t]:
                            reached.append(int(t))
            if b in came:
                out = []
                s = b
                while (step := came[s]) is not None:
                    out.append(step)
                    s = step[1]
                return out[::-1]
            frontier = reached
        return None

    def costs(self, theta: np.ndarray) -> np.ndarray:
        """Cost (8, n) of each move: its length in cells times ``BASE + exp(theta . phi(next))``.

        The base cost above log 8 makes the soft Bellman operator a contraction on a graph with
        cycles (eight moves a cell each weigh less than one in total), so the soft values converge.
        """
        c = _BASE_COST + np.exp(np.clip(theta @ self.phi, -30, 30))
        return np.where(self.next >= 0, self.length_cells[:, None] * c[np.maximum(self.next, 0)], np.inf)

    def cost_gradient_factor(self, cost: np.ndarray) -> np.ndarray:
        """d cost / d (theta . phi(next)) for each move: the exponential part only."""
        return np.where(self.next >= 0, cost - self.length_cells[:, None] * _BASE_COST, 0.0)

    def soft_values(self, cost: np.ndarray, *, tol: float = 1e-10, max_iter: int | None = None) -> np.ndarray:
        """Soft values (n,) by value iteration from below: every non-goal state starts at -inf, so
        iterate ``k`` is the log-sum over the paths of at most ``k`` moves, rising to the fixed
        point whatever the scale of the costs. Stops when every change is below ``tol`` relative
        to the value, or warns after ``max_iter`` (by default the number of states, after which
        every state has a path, plus 20 times the grid's rows and columns)."""
        v = np.where(self.is_goal, 0.0, -np.inf)
        max_iter = max_iter or len(self.states) + 20 * (self.shape[0] + self.shape[1])
        for _ in range(max_iter):
            q = -cost + v[np.maximum(self.next, 0)]
            new = np.where(self.is_goal, 0.0, logsumexp(q, axis=0))
            done = np.isfinite(new).all() and np.all(np.abs(new - v) <= tol * (1.0 + np.abs(new)))
            v = new
            if done:
                return v
        warnings.warn(
            f"soft value iteration stopped unconverged after {max_iter} iterations", RuntimeWarning, stacklevel=2
        )
        return v

    def policy(self, cost: np.ndarray, v: np.ndarray) -> np.ndarray:
        q = -cost + v[np.maximum(self.next, 0)]
        # Normalised per state, which equals exp(q - v) once soft value iteration has converged
        # and keeps the visitation pass a proper distribution if it has not quite.
        pi = np.exp(q - logsumexp(q, axis=0)[None, :]) * (self.next >= 0)
        pi[:, self.is_goal] = 0.0
        return pi

    def visitation(self, pi: np.ndarray, start: int, end: int | None = None) -> np.ndarray:
        """Expected visits (n,) of each state from ``start`` until a goal absorbs the walk, less
        the expected visits of a walk from ``end`` when given (both in one solve, by linearity:
        what the gradient of ``V(start) - V(end)`` needs).

        Exact: ``mu = (I - P^T)^-1 (e_start - e_end)`` with ``P`` the policy's transitions between
        non-goal states (every usable state reaches a goal, so ``I - P^T`` is invertible).
        """
        n = len(self.states)
        ok = (self.next >= 0) & ~self.is_goal[None, :]
        src = np.broadcast_to(np.arange(n), self.next.shape)[ok]
        p_t = sp.csc_matrix((pi[ok], (self.next[ok], src)), shape=(n, n))
        rhs = np.zeros(n)
        rhs[start] = 1.0
        if end is not None and not self.is_goal[end]:
            rhs[end] -= 1.0
        return spsolve((sp.identity(n, format="csc") - p_t).tocsc(), rhs)

    def greedy_path(self, cost: np.ndarray, v: np.ndarray, start: int) -> list[int]:
        q = -cost + v[np.maximum(self.next, 0)]
        path = [start]
        s = start
        for _ in range(len(self.states)):
            if self.is_goal[s]:
                break
            a = int(np.argmax(q[:, s]))
            s = int(self.next[a, s])
            path.append(s)
        return path


@dataclass(frozen=True)
class IrlModel:
    theta: np.ndarray
    spec: FeatureSpec | TravelSpec


@dataclass
class IrlResult:
    model: IrlModel
    evaluations: int
    seconds: float
    neg_log_likelihood: float


class MaxEntObjective:
    """The demonstrations' negative log-likelihood and its exact gradient in ``theta`` (F,).

    Parameters
    ----------
    scenes : list of (occupied, goal, resolution_m, demos)
        Grids with their demonstrations as cell-coordinate polylines (n, 2).
    spec : FeatureSpec
    l2 : float
        Weight of ``l2 / 2 * |theta|^2``.
    """

    def __init__(self, scenes, spec: FeatureSpec | TravelSpec, l2: float):
        self.spec, self.l2 = spec, l2
        self.data = []
        for occ, goal, res, demos in scenes:
            grid = MaxEntGrid(occ, goal, res, spec)
            for demo in demos:
                chain = cells_from_polyline(demo, grid.usable)
                idx = [int(grid.index[i * occ.shape[1] + j]) for i, j in chain]
                for moves in grid.path_segments(idx):
                    a, s = moves[-1]
                    self.data.append((grid, moves[0][1], int(grid.next[a, s]), np.array(moves)))
        if not self.data:
            raise ValueError("no usable demonstration for MaxEnt IRL")
        self.evaluations = 0

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        self.evaluations += 1
        nll, grad = 0.5 * self.l2 * float(theta @ theta), self.l2 * theta.copy()
        for grid, s0, s_end, moves in self.data:
            cost = grid.costs(theta)
            v = grid.soft_values(cost)
            pi = grid.policy(cost, v)
            a, s = moves[:, 0], moves[:, 1]
            # log P(path from s0 to s_end) = -cost(path) + V(s_end) - V(s0); V is 0 at a goal,
            # and a demonstration that stops within the goal radius ends short of the goal cells.
            nll -= float(np.sum(-cost[a, s])) + v[s_end] - v[s0]
            # d(-cost)/dtheta = -cost * phi(next): demonstrated minus expected.
            nxt = grid.next[a, s]
            dcost = grid.cost_gradient_factor(cost)
            demo_grad = -(dcost[a, s][None, :] * grid.phi[:, nxt]).sum(axis=1)
            mu = grid.visitation(pi, s0, s_end)
            flow = pi * mu[None, :]
            flow[:, grid.is_goal] = 0.0
            w = flow * dcost
            exp_grad = -(grid.phi[:, np.maximum(grid.next, 0)] * w[None]).sum(axis=(1, 2))
            grad -= demo_grad - exp_grad
        return nll, grad


def fit_maxent_irl(
    scenes: list[tuple[np.ndarray, np.ndarray, float, list[np.ndarray]]],
    *,
    spec: FeatureSpec | TravelSpec | None = None,
    l2: float = 1e-2,
    max_evaluations: int = 60,
    handed: bool | None = None,
) -> IrlResult:
    """Fit ``theta`` on scenes of (occupied, goal, resolution_m, demos as cell-coordinate polylines).

    ``handed`` False (a preference declared the same whichever side, as the frame-of-travel
    fits take it) holds the direction-aware features' odd weights at zero: a cost on a signed
    lateral position is a handed cost.
    """
    spec = spec or FeatureSpec()
    objective = MaxEntObjective(scenes, spec, l2)
    start = time.perf_counter()
    n = n_features(spec)
    bounds = None
    if handed is False and isinstance(spec, TravelSpec):
        bounds = [(None, None)] * spec.n_even + [(0.0, 0.0)] * spec.n_odd
    res = minimize(
        objective,
        np.zeros(n),
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"maxfun": max_evaluations, "maxiter": max_evaluations},
    )
    return IrlResult(IrlModel(res.x, spec), objective.evaluations, time.perf_counter() - start, float(res.fun))


def irl_path_xy_cell(
    model: IrlModel, occupied: np.ndarray, goal: np.ndarray, resolution_m: float, start_ij
) -> np.ndarray:
    """The greedy path (n, 2) in cell coordinates from ``start_ij`` under the learned cost."""
    grid = MaxEntGrid(occupied, goal, resolution_m, model.spec)
    s = int(grid.index[start_ij[0] * occupied.shape[1] + start_ij[1]])
    if s < 0:
        raise ValueError(f"start cell {tuple(start_ij)} is not connected to a goal")
    cost = grid.costs(model.theta)
    v = grid.soft_values(cost)
    path = grid.greedy_path(cost, v, s)
    rr, cc = np.divmod(grid.states[path], occupied.shape[1])
    return np.column_stack([cc, rr]).astype(float)
