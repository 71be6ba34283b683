"""The parametric harmonic field of Hussein et al., "Encoding User Motion Preferences in
Harmonic Function Path Planning", section II.

Every free cell's potential is a weighted mean of its four neighbours (eq. 1) with weights
from three sigmoid parameters per cell (eq. 2). Obstacles and the grid border are held at
the high Dirichlet value, goal cells at the low one. The field has no local minima, so
descending it from any goal-connected cell reaches a goal.

The module is built from pure stages, as a boundary-value problem: parameters -> weights
(:func:`weights`) -> the Dirichlet-split linear system on the unknown cells
(:func:`assemble`) -> a solve. Three solvers are offered (:func:`solve_field`):

``direct`` (default)
    Solves for ``u = 1 - phi`` (goal 1, obstacles 0) with a sparse LU factorisation that
    keeps the M-matrix structure (symmetric ordering, no pivoting). Forward and backward
    substitution then only add non-negative terms, so every value is accurate to a few
    ulps *relative to itself*, however small. Where ``u`` would underflow float64 (long
    mazes decay by about ``exp(-pi / width)`` per cell), the field is *peeled*: each solve
    scales its Dirichlet data so that the largest is ``1e300``, accepts the cells above
    ``1e-280``, and solves the rest again with the accepted cells around them as Dirichlet
    data, and so on: 580 decades a round. After the first round, each round solves only a
    band of the pending cells next to the accepted ones, with a computed bound on what the
    cells beyond it could change (:func:`_solve_direct_u`). Nothing overflows: the solution is at most its
    largest Dirichlet value, and the substitutions' partial sums at most the solution (the
    factors of an M-matrix have ``u_ii <= 1``). Values flushed below ``1e-308`` change an
    accepted one by under ``1e-308 / 1e-280`` relative, far under round-off. The field is
    stored as ``log u``, which has no floor.
``direct-phi``
    The paper's convention (obstacles 1, goal 0) with the same direct solve, kept to show
    why the default exists: far from the goal ``phi`` rounds to 1.0 and descent is lost.
``sor``
    The paper's successive over-relaxation in its own convention, with relaxation factor
    ``c`` in (0, 2), stopping when the largest update falls below ``residual``.

Neighbour order, used for every ``(4, rows, cols)`` array here: ``x-1`` (west, column - 1),
``x+1`` (east, column + 1), ``y-1`` (south, row - 1), ``y+1`` (north, row + 1).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.linalg import splu
from scipy.special import expit

__all__ = [
    "NEIGHBOUR_OFFSETS_IJ",
    "HarmonicField",
    "LinearSystem",
    "SorSettings",
    "assemble",
    "check_problem",
    "relax_sor",
    "goal_connected",
    "solve_field",
    "weight_derivatives",
    "weights",
]

# (d_row, d_col) for x-1, x+1, y-1, y+1.
NEIGHBOUR_OFFSETS_IJ = ((0, -1), (0, 1), (-1, 0), (1, 0))
SOLVERS = ("direct", "direct-phi", "sor")

_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)
_PEEL_TOP = 1e300
_PEEL_ACCEPT = 1e-280
# A later round's band: twice as deep as the previous round reached, at least 64 steps.
_PEEL_DEPTH_FACTOR = 2.0
_PEEL_MIN_DEPTH = 64


def weights(params: np.ndarray) -> np.ndarray:
    """Eq. 2's four neighbour weights from the unconstrained parameters.

    Parameters
    ----------
    params : ndarray, shape (3, rows, cols)
        ``t = (t0, t1, t2)`` per cell; ``g = sigmoid(t)``.

    Returns
    -------
    ndarray, shape (4, rows, cols)
        ``(g0*g1, g0*(1-g1), (1-g0)*g2, (1-g0)*(1-g2))`` for x-1, x+1, y-1, y+1. They sum to 1.
    """
    if not params.any():  # the generic field: every weight is exactly 1/4
        return np.full((4, *params.shape[1:]), 0.25)
    g0, g1, g2 = expit(params)
    # 1 - sigmoid(t) == sigmoid(-t) exactly, and keeps precision for large t.
    h0, h1, h2 = expit(-params)
    return np.stack([g0 * g1, g0 * h1, h0 * g2, h0 * h2])


def weight_derivatives(params: np.ndarray) -> np.ndarray:
    """Derivatives of the four weights with respect to the three parameters.

    Returns
    -------
    ndarray, shape (3, 4, rows, cols)
        Entry ``[k, n]`` is ``d w_n / d t_k``.
    """
    g0, g1, g2 = expit(params)
    h0, h1, h2 = expit(-params)
    s0, s1, s2 = g0 * h0, g1 * h1, g2 * h2
    zero = np.zeros_like(g0)
    return np.stack(
        [
            np.stack([s0 * g1, s0 * h1, -s0 * g2, -s0 * h2]),
            np.stack([g0 * s1, -g0 * s1, zero, zero]),
            np.stack([zero, zero, h0 * s2, -h0 * s2]),
        ]
    )


def check_problem(occupied: np.ndarray, goal: np.ndarray, params: np.ndarray | None) -> np.ndarray:
    """Validate a field problem up front; returns ``params`` as a (3, rows, cols) float array."""
    occupied = np.asarray(occupied)
    goal = np.asarray(goal)
    if occupied.ndim != 2 or occupied.dtype != bool:
        raise ValueError(f"occupied must be a 2D bool array, got {occupied.dtype} {occupied.shape}")
    if goal.shape != occupied.shape or goal.dtype != bool:
        raise ValueError(f"goal must be a bool array of shape {occupied.shape}, got {goal.dtype} {goal.shape}")
    if not goal.any():
        raise ValueError("no goal cell given")
    if (goal & occupied).any():
        n = int((goal & occupied).sum())
        raise ValueError(f"{n} goal cell(s) lie inside obstacles")
    if params is None:
        return np.zeros((3, *occupied.shape))
    params = np.asarray(params, dtype=float)
    if params.shape != (3, *occupied.shape):
        raise ValueError(f"params must have shape {(3, *occupied.shape)}, got {params.shape}")
    if not np.isfinite(params[:, ~occupied]).all():
        raise ValueError("params contain NaN or infinite values at free cells")
    return params


def goal_connected(occupied: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Bool (rows, cols): free cells 4-connected to at least one goal cell (goals included)."""
    labels, _ = ndimage.label(~occupied, structure=_FOUR_CONNECTED)
    goal_labels = np.unique(labels[goal])
    goal_labels = goal_labels[goal_labels > 0]
    return np.isin(labels, goal_labels) & ~occupied


@dataclass(frozen=True)
class LinearSystem:
    """The Dirichlet-split system ``A x = b`` on the unknown cells.

    Attributes
    ----------
    cells : ndarray of int, shape (n,)
        Flat (row-major) indices of the unknown cells, in the order of ``x``.
    index : ndarray of int, shape (rows, cols)
        Position of each cell in ``x``, or -1 where the cell is not an unknown.
    A : scipy.sparse.csc_matrix, shape (n, n)
        ``I - W``, with W the weights between unknown cells. A non-singular M-matrix.
    b : ndarray, shape (n,)
        Weighted Dirichlet values of the known neighbours.
    neighbour_index : ndarray of int, shape (4, n)
        Flat index (into the grid padded by one cell) of each unknown's four neighbours.
    """

    cells: np.ndarray
    index: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    neighbour_index: np.ndarray


def _padded_neighbour_index(shape: tuple[int, int], cells: np.ndarray) -> np.ndarray:
    rows, cols = shape
    r, c = np.divmod(cells, cols)
    padded_cols = cols + 2
    centre = (r + 1) * padded_cols + (c + 1)
    return np.stack([centre + di * padded_cols + dj for di, dj in NEIGHBOUR_OFFSETS_IJ])


def _dirichlet_rhs(unknown, nbr, wn, dirichlet) -> np.ndarray:
    """``b``: each unknown's weighted Dirichlet values of its known neighbours (the border is 0)."""
    padded_value = np.pad(np.where(unknown, 0.0, dirichlet), 1).ravel()
    b = np.zeros(nbr.shape[1])
    for k in range(4):
        b += wn[k] * padded_value[nbr[k]]
    return b


def assemble(unknown: np.ndarray, dirichlet: np.ndarray, w: np.ndarray) -> LinearSystem:
    """Build ``A x = b`` for the cells in ``unknown``.

    Parameters
    ----------
    unknown : ndarray of bool, shape (rows, cols)
        Cells whose value is solved for.
    dirichlet : ndarray of float, shape (rows, cols)
        Values of every other cell; the grid border counts as 0. Ignored on ``unknown``.
    w : ndarray, shape (4, rows, cols)
        Neighbour weights (:func:`weights`).
    """
    shape = unknown.shape
    cells = np.flatnonzero(unknown)
    n = cells.size
    padded = np.full((shape[0] + 2, shape[1] + 2), -1, np.int64)
    padded[1:-1, 1:-1][unknown] = np.arange(n)
    index = padded[1:-1, 1:-1].copy()
    padded = padded.ravel()
    nbr = _padded_neighbour_index(shape, cells)
    wn = w.reshape(4, -1)[:, cells]
    col = padded[nbr]
    b = _dirichlet_rhs(unknown, nbr, wn, dirichlet)
    # CSC column by column, built directly (a COO or CSR conversion would sort millions of
    # entries). Column j holds A[i, j] = -w_{i -> j} for each unknown neighbour i of j, where
    # i -> j is the direction opposite to j -> i; rows in increasing order: the neighbour
    # above (y-1), left (x-1), the diagonal, right (x+1), below (y+1).
    order = (2, 0, None, 1, 3)
    rows_idx = np.empty((n, 5), np.int32)
    vals = np.empty((n, 5))
    keep = np.empty((n, 5), bool)
    for slot, k in enumerate(order):
        if k is None:
            rows_idx[:, slot], vals[:, slot], keep[:, slot] = np.arange(n), 1.0, True
            continue
        inner = col[k] >= 0
        i = np.where(inner, col[k], 0)
        rows_idx[:, slot], keep[:, slot] = i, inner
        vals[:, slot] = np.where(inner, -wn[k ^ 1][i], 0.0)
    indptr = np.zeros(n + 1, np.int32)
    np.cumsum(keep.sum(axis=1), out=indptr[1:])
    keep = keep.ravel()
    A = sp.csc_matrix((vals.ravel()[keep], rows_idx.ravel()[keep], indptr), shape=(n, n))
    A.has_sorted_indices = True
    return LinearSystem(cells, index, A, b, nbr)


class _PermutedLU:
    """SuperLU of ``A[p][:, p]``, solving with ``A`` (or its transpose) in the original order."""

    def __init__(self, lu, order: np.ndarray):
        self.lu, self.order = lu, order
        self.nnz = lu.nnz

    def solve(self, b: np.ndarray, trans: str = "N") -> np.ndarray:
        x = np.empty_like(b, dtype=float)
        x[self.order] = self.lu.solve(np.ascontiguousarray(b[self.order]), trans=trans)
        return x


ORDERINGS = ("mmd", "nd")


def factorize_system(system: LinearSystem, shape: tuple[int, int], *, ordering: str = "mmd"):
    """:func:`factorize` of ``system.A`` in a chosen elimination order.

    ``ordering``: ``mmd`` (SuperLU's minimum degree on ``A + A^T``, the default) or ``nd``
    (:func:`planner.ordering.nested_dissection` of the cells). On willow_garage ``nd``
    factors 1.5x faster but its ordering costs as long in numpy as it saves, so end to end
    the two are equal there and on the open 1024^2 map (measured side by side; see the
    bench's solver table). Returns an object with ``solve(b, trans="N")`` in the system's own
    order, as SuperLU's.
    """
    if ordering not in ORDERINGS:
        raise ValueError(f"ordering must be one of {ORDERINGS}, got {ordering!r}")
    if ordering == "mmd":
        return factorize(system.A)
    from hfnav.planner.ordering import nested_dissection

    r, c = np.divmod(system.cells, shape[1])
    order = nested_dissection(r, c, leaf_cells=32)
    return _PermutedLU(factorize(system.A[order][:, order].tocsc(), permc_spec="NATURAL"), order)


def factorize(A: sp.csc_matrix, *, permc_spec: str = "MMD_AT_PLUS_A"):
    """LU of an M-matrix that keeps its structure: symmetric ordering and no pivoting.

    Supernodes of a five-point stencil are tiny, so SuperLU's default panels (10 columns,
    relaxed supernodes of 5) only add padding work: panels of 2 and no relaxation factored
    25-40% faster from 10^4 to 10^6 unknowns, with the same fill (measured side by side:
    willow_garage 4.8 -> 3.1 s, umass 0.25 -> 0.18 s).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
        return splu(
            A,
            permc_spec=permc_spec,
            diag_pivot_thresh=0.0,
            relax=1,
            panel_size=2,
            options={"SymmetricMode": True},
        )


@dataclass(frozen=True)
class SorSettings:
    """Tuning of the paper's successive over-relaxation.

    Attributes
    ----------
    relaxation : float
        The factor ``c`` in (0, 2).
    residual : float
        Stop when the largest update of a sweep falls below this.
    max_sweeps : int
        Stop after this many sweeps even if not converged.
    max_seconds : float
        Stop after this wall time even if not converged.
    """

    relaxation: float = 1.9
    residual: float = 1e-13
    max_sweeps: int = 200_000
    max_seconds: float = float("inf")

    def __post_init__(self) -> None:
        if not 0.0 < self.relaxation < 2.0:
            raise ValueError(f"relaxation must be in (0, 2), got {self.relaxation}")
        if not self.residual > 0:
            raise ValueError(f"residual must be > 0, got {self.residual}")
        if self.max_sweeps < 1:
            raise ValueError(f"max_sweeps must be >= 1, got {self.max_sweeps}")


@dataclass(frozen=True)
class HarmonicField:
    """A solved field.

    Attributes
    ----------
    log_u : ndarray, shape (rows, cols)
        Natural log of ``u = 1 - phi``: 0 at goals, ``-inf`` at obstacles and at cells not
        connected to a goal. Finite at every goal-connected cell for the ``direct`` solver.
    occupied, goal, reachable : ndarray of bool, shape (rows, cols)
        The problem, and the free cells 4-connected to a goal (goals included).
    params : ndarray, shape (3, rows, cols)
    method : str
    solve_seconds : float
    rounds : int
        Linear solves (direct: 1, or more where the field was peeled) or sweeps (sor).
    converged : bool
        False only for an SOR run stopped by its sweep or time budget.
    phi : ndarray or None
        The paper's potential as the ``direct-phi`` and ``sor`` solvers computed it.
    """

    log_u: np.ndarray
    occupied: np.ndarray
    goal: np.ndarray
    reachable: np.ndarray
    params: np.ndarray
    method: str
    solve_seconds: float
    rounds: int = 1
    converged: bool = True
    phi: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.log_u.shape

    @property
    def u(self) -> np.ndarray:
        """``1 - phi`` (goal 1, obstacles 0); underflows to 0 where ``log_u < -745``."""
        return np.exp(self.log_u)

    @property
    def potential(self) -> np.ndarray:
        """The paper's ``phi`` (obstacles 1, goal 0), as the solver computed it."""
        return self.phi if self.phi is not None else -np.expm1(self.log_u)


def _steps_from(sources: np.ndarray, through: np.ndarray, limit: int) -> np.ndarray:
    """4-connected steps from the ``sources`` cells to each ``through`` cell, within ``through``;
    ``inf`` beyond ``limit`` steps or where not reached. Shape (rows, cols)."""
    from scipy.sparse.csgraph import dijkstra

    rows, cols = through.shape
    cells = np.flatnonzero(through)
    index = np.full(through.size, -1, np.int64)
    index[cells] = np.arange(cells.size)
    index = index.reshape(through.shape)
    heads, tails = [], []
    for di, dj in ((0, 1), (1, 0)):
        both = through[: rows - di, : cols - dj] & through[di:, dj:]
        i, j = np.nonzero(both)
        heads.append(index[i, j])
        tails.append(index[i + di, j + dj])
    # A virtual source one step before every cell beside a source.
    start = index[through & ndimage.binary_dilation(sources, _FOUR_CONNECTED)]
    root = cells.size
    heads.append(np.full(start.size, root))
    tails.append(start)
    h, t = np.concatenate(heads), np.concatenate(tails)
    graph = sp.csr_matrix((np.ones(h.size), (h, t)), shape=(root + 1, root + 1))
    dist = dijkstra(graph, directed=False, indices=root, limit=float(limit))
    out = np.full(through.shape, np.inf)
    out.flat[cells] = dist[:root]
    return out


def _solve_direct_u(occupied, goal, reachable, w, ordering="mmd") -> tuple[np.ndarray, int]:
    """Peeling (module docstring), each round on a band of the pending cells.

    The first round solves every pending cell. Later rounds solve only the pending cells within
    ``depth`` steps of the accepted ones, ``depth`` twice the deepest cell the previous round
    accepted, with the cells beyond held at 0. That is exact where accepted: the field beyond
    the band is at most the largest Dirichlet value, so the band's error is at most ``H``, the
    band's field with the cells beyond it at that value and the accepted cells at 0 (one more
    solve with the same factors). A cell is accepted only where ``H`` is below ``1e-16`` of its
    value; if none is, the band is doubled.
    """
    log_u = np.full(occupied.shape, -np.inf)
    log_u[goal] = 0.0
    pending = reachable & ~goal
    rounds = 0
    depth = None  # the whole pending set
    while pending.any():
        known = reachable & ~pending
        interface = known & ndimage.binary_dilation(pending, _FOUR_CONNECTED)
        band, beyond, steps = pending, None, None
        if depth is not None:
            steps = _steps_from(interface, pending, depth)
            band = pending & (steps <= depth)
            if band.sum() < pending.sum():
                beyond = pending & ~band & ndimage.binary_dilation(band, _FOUR_CONNECTED)
        log_scale = log_u[interface].max() - np.log(_PEEL_TOP)
        dirichlet = np.zeros(occupied.shape)
        with np.errstate(under="ignore"):
            dirichlet[interface] = np.exp(log_u[interface] - log_scale)
        system = assemble(band, dirichlet, w)
        lu = factorize_system(system, occupied.shape, ordering=ordering)
        with np.errstate(under="ignore"):
            v = lu.solve(system.b)
        rounds += 1
        accept = v > _PEEL_ACCEPT
        if beyond is not None:
            cap = np.where(beyond, _PEEL_TOP, 0.0)
            wn = w.reshape(4, -1)[:, system.cells]
            with np.errstate(under="ignore"):
                bound = lu.solve(_dirichlet_rhs(band, system.neighbour_index, wn, cap))
            accept &= bound < 1e-16 * v
            if not accept.any():
                depth *= 2
                continue
        if not accept.any():
            # Pathologically small weights: take the largest values and go on peeling.
            accept = v >= v.max() if v.max() > 0 else np.zeros_like(accept)
            if not accept.any():
                raise FloatingPointError("harmonic field underflowed in every unknown cell")
        cells = system.cells[accept]
        log_u.flat[cells] = np.log(v[accept]) + log_scale
        pending.flat[cells] = False
        if pending.any():
            if steps is None:  # steps within the accepted cells: at least those through any
                accepted = np.zeros(occupied.shape, bool)
                accepted.flat[cells] = True
                steps = _steps_from(interface, accepted, np.inf)
            reached = steps.flat[cells]
            deepest = np.max(reached[np.isfinite(reached)], initial=0)
            depth = int(max(_PEEL_MIN_DEPTH, _PEEL_DEPTH_FACTOR * deepest))
    return log_u, rounds


def _solve_direct_phi(occupied, goal, w, ordering="mmd") -> np.ndarray:
    unknown = ~occupied & ~goal
    dirichlet = occupied.astype(float)
    phi = np.where(occupied, 1.0, 0.0)
    if unknown.any():
        system = assemble(unknown, dirichlet, w)
        # The border is an obstacle at phi = 1: add its weight to b.
        border = np.pad(np.zeros(occupied.shape, bool), 1, constant_values=True).ravel()
        wn = w.reshape(4, -1)[:, system.cells]
        b = system.b + (wn * border[system.neighbour_index]).sum(axis=0)
        phi.flat[system.cells] = factorize_system(system, occupied.shape, ordering=ordering).solve(b)
    return phi


def relax_sor(occupied, goal, w, settings: SorSettings, initial=None) -> tuple[np.ndarray, int, bool]:
    """The paper's red-black SOR in its convention (obstacles and border 1, goals 0).

    ``w`` (4, rows, cols) are the weights; ``initial`` (rows, cols) warm-starts the free cells.
    Returns the potential phi (rows, cols), the sweeps run and whether it converged.
    """
    rows, cols = occupied.shape
    phi = np.ones((rows + 2, cols + 2))
    inner = phi[1:-1, 1:-1]
    # The paper starts free cells at 0; a warm start reuses a previous potential.
    inner[~occupied] = 0.0 if initial is None else np.asarray(initial)[~occupied]
    inner[goal] = 0.0
    ii, jj = np.indices((rows, cols))
    relax = ~occupied & ~goal
    colours = [relax & ((ii + jj) % 2 == k) for k in (0, 1)]
    ww, we, ws, wn = w
    c = settings.relaxation
    deadline = time.perf_counter() + settings.max_seconds
    for sweep in range(1, settings.max_sweeps + 1):
        largest = 0.0
        for mask in colours:
            mean = ww * phi[1:-1, :-2] + we * phi[1:-1, 2:] + ws * phi[:-2, 1:-1] + wn * phi[2:, 1:-1]
            update = np.where(mask, c * (mean - inner), 0.0)
            inner += update
            largest = max(largest, float(np.abs(update).max()))
        if not largest <= 1e3:
            # Over-relaxation can diverge for strongly asymmetric weights. The solution lies in
            # [0, 1]; transient overshoot is bounded, so updates this large mean divergence.
            raise FloatingPointError(f"SOR diverged at sweep {sweep} with relaxation {c}; use a relaxation closer to 1")
        if largest < settings.residual:
            return inner.copy(), sweep, True
        if time.perf_counter() > deadline:
            break
    return inner.copy(), sweep, False


def solve_field(
    occupied: np.ndarray,
    goal: np.ndarray,
    params: np.ndarray | None = None,
    *,
    method: str = "direct",
    sor: SorSettings | None = None,
    ordering: str = "mmd",
) -> HarmonicField:
    """Solve the parametric harmonic field.

    Parameters
    ----------
    occupied : ndarray of bool, shape (rows, cols)
        Obstacles. The border beyond the grid is an obstacle too.
    goal : ndarray of bool, shape (rows, cols)
        Goal cells (one or many), all free.
    params : ndarray, shape (3, rows, cols), optional
        Sigmoid parameters ``t``; zeros (the symmetric Laplace field) when omitted.
    method : {"direct", "direct-phi", "sor"}
        See the module docstring.
    sor : SorSettings, optional
        Settings of the ``sor`` method.
    ordering : {"mmd", "nd"}
        Elimination order of the direct solvers (:func:`factorize_system`).

    Returns
    -------
    HarmonicField
    """
    if method not in SOLVERS:
        raise ValueError(f"method must be one of {SOLVERS}, got {method!r}")
    if ordering not in ORDERINGS:
        raise ValueError(f"ordering must be one of {ORDERINGS}, got {ordering!r}")
    params = check_problem(occupied, goal, params)
    start = time.perf_counter()
    w = weights(params)
    reachable = goal_connected(occupied, goal)
    phi = None
    rounds, converged = 1, True
    if method == "direct":
        log_u, rounds = _solve_direct_u(occupied, goal, reachable, w, ordering)
    else:
        if method == "direct-phi":
            phi = _solve_direct_phi(occupied, goal, w, ordering)
        else:
            phi, rounds, converged = relax_sor(occupied, goal, w, sor or SorSettings())
        with np.errstate(divide="ignore"):
            log_u = np.where(reachable, np.log1p(-np.minimum(phi, 1.0)), -np.inf)
    seconds = time.perf_counter() - start
    return HarmonicField(log_u, occupied, goal, reachable, params, method, seconds, rounds, converged, phi)
