"""Exact learning in a region of a large map, at a cost that scales with the region.

A demonstration teaches the field only near itself: the learner's parameters differ from the
base field (the generic one, or a given profile) only in a region ``R`` around the supervised
cells. Rows of the field's system ``A x = b`` (``A = I - W``, :func:`planner.field.assemble`)
belong to cells, and a cell's row depends on that cell's own weights only, so outside ``R``
the rows never change. Order the unknowns as ``R``, then ``G`` (the cells outside ``R`` that
touch it), then ``I`` (the rest)::

    [ A_RR(t)  A_RG(t)   0   ] [x_R]   [b_R(t)]
    [ A_GR     A_GG     A_GI ] [x_G] = [b_G   ]
    [  0       A_IG     A_II ] [x_I]   [b_I   ]

Eliminating ``G`` and ``I`` once, at set-up, leaves an exact system on ``R``:

* ``S = A_GG - A_GI A_II^-1 A_IG``, the Schur complement of ``F = G + I`` onto ``G``, is the
  trailing block ``L_GG U_GG`` of one LU factorisation of ``A_FF`` ordered with ``G`` last
  (:func:`planner.ordering.nested_dissection`);
* ``Z = S^-1 (-A_GR)`` (``|G| x |dR|``, dense) says how the outside answers the region's
  boundary ``dR``, and ``g = A_FF^-1 b_F`` on ``G`` is the outside's own field with ``R`` at 0,
  so that ``x_G = g_G + Z x_R``;
* every evaluation then solves ``(A_RR - C Z) x_R = b_R + C g_G``, with ``C = -A_RG >= 0``
  from the region's weights: a sparse system of ``|R|`` unknowns and one dense ``|dR|``
  block.

The reduced matrix is a Schur complement of an M-matrix, so it is an M-matrix itself: ``Z``,
``C`` and ``g`` are non-negative, its off-diagonal entries are non-positive and its right side
is non-negative, so its solve, like the full one, adds only non-negative terms and keeps tiny
values accurate relative to themselves. ``S`` and ``Z`` are formed with ordinary round-off
(relative to their largest entries); ``g`` comes in log space from the peeled solver. The
adjoint is the same as the full learner's restricted to ``R``: ``S_R^T lambda = de/dx_R +
Z^T de/du_G`` (the second term where the loss reads cells next to the region),
``de/dt_{k,i} = lambda_i sum_n dw_n(i)/dt_{k,i} u(neighbour_n(i))``, with ``u`` on ``G`` from
``g_G + Z x_R``. So the loss and its gradient equal the full learner's (tested to 1e-9).

Because ``g_G`` is the peeled field of the map with ``R`` blocked
(:func:`planner.field.solve_field`), in log space, and the region's system is scaled so that
its largest datum is 1, maps deep enough that the field needs peeling are learned on too.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.linalg import splu

from hfnav.planner.demos import Supervision
from hfnav.planner.field import (
    assemble,
    check_problem,
    factorize,
    goal_connected,
    solve_field,
    weight_derivatives,
    weights,
)
from hfnav.planner.learn import LearningError, PerCellParameters, supervised_loss
from hfnav.planner.ordering import nested_dissection

__all__ = ["RegionObjective", "learning_region", "schur_complement"]

_FOUR = ndimage.generate_binary_structure(2, 1)
_TINY_U = 1e-250


def learning_region(unknown: np.ndarray, supervised_cells: np.ndarray, *, margin_cell: int) -> np.ndarray:
    """Bool (rows, cols): the unknown cells within ``margin_cell`` steps (4-connected) of a supervised cell.

    ``margin_cell >= 1`` keeps every supervised cell's four neighbours inside the region (or
    off the unknowns), so the loss reads ``u`` only where the region's solve gives it.
    """
    if margin_cell < 1:
        raise ValueError(f"margin_cell must be >= 1, got {margin_cell}")
    seed = np.zeros(unknown.shape, bool)
    seed.flat[np.asarray(supervised_cells)] = True
    grown = ndimage.binary_dilation(seed & unknown, _FOUR, iterations=int(margin_cell), mask=unknown)
    return grown & unknown


def _split_line(rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
    """The line (row or column) across the longer side, in the middle third, with the fewest cells.

    Returns the key (column or row of every cell), the picked line, and the cells on it.
    """
    by_col = np.ptp(cols) >= np.ptp(rows)
    key = cols if by_col else rows
    lo, hi = int(key.min()), int(key.max())
    span = hi - lo
    counts = np.bincount(key - lo, minlength=span + 1)
    cand = np.arange(max(span // 3, 1), max(span - span // 3, 2))
    cand = cand[cand < span]
    pick = int(cand[np.lexsort((np.abs(2 * cand - span), counts[cand]))[0]]) + lo
    return key, pick, key == pick


def schur_complement(
    A: sp.csc_matrix, cells: np.ndarray, cols: int, keep: np.ndarray, chunk_cells: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Dense Schur complement of the M-matrix ``A`` onto the cells ``keep`` (and separators).

    ``A`` is a five-point system on grid cells ``cells`` (flat, row-major with ``cols``
    columns). Every other cell is eliminated: by one LU ordered with the kept cells last, whose
    trailing blocks give the complement ``L_KK U_KK``; or, above ``chunk_cells`` cells, in two
    halves split by a grid line whose cells are kept too, ``S = T_1 + T_2 - A_KK`` (each half's
    complement counts ``A_KK`` once), so only one half's factor is in memory at a time.

    Returns
    -------
    S : ndarray, shape (k, k)
        The complement, rows and columns in the order of ``kept``.
    kept : ndarray of int, shape (k,)
        Positions in ``cells`` of the kept cells, increasing.
    factor_nnz : int
        The largest factor's entries.
    """
    r, c = np.divmod(cells, cols)
    keep = np.asarray(keep, dtype=bool).copy()
    if cells.size > chunk_cells and max(np.ptp(r), np.ptp(c)) >= 3:
        key, pick, line = _split_line(r, c)
        keep |= line
        parts = [(key < pick) & ~keep, (key > pick) & ~keep]
    else:
        parts = [~keep]
    kept = np.flatnonzero(keep)
    k = kept.size
    S = np.zeros((k, k))
    if k == 0:
        return S, kept, 0
    nnz = 0
    for part in parts:
        idx = np.flatnonzero(part | keep)
        order = idx[nested_dissection(r[idx], c[idx], leaf_cells=32, last=keep[idx])]
        B = A[order][:, order].tocsc()
        n = B.shape[0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
            lu = splu(
                B, permc_spec="NATURAL", diag_pivot_thresh=0.0, relax=1, panel_size=2, options={"SymmetricMode": True}
            )
        del B
        nnz = max(nnz, int(lu.nnz))
        # SuperLU: row i of B sits at perm_r[i] of the factor, column j at perm_c[j].
        tail = np.arange(n - k, n)
        pr, pc = lu.perm_r[tail] - (n - k), lu.perm_c[tail] - (n - k)
        if pr.min() < 0 or pc.min() < 0:
            raise RuntimeError("the factorisation moved the kept cells out of its trailing block")
        L = lu.L[:, n - k :][n - k :].toarray()
        U = lu.U[:, n - k :][n - k :].toarray()
        del lu
        S += (L @ U)[np.ix_(pr, pc)]
        del L, U
    if len(parts) > 1:
        S -= A[kept][:, kept].toarray() * (len(parts) - 1)
    return S, kept, nnz


class _DenseNoPivot:
    """LU of a dense M-matrix without pivoting (SuperLU with its ordering and pivoting off)."""

    def __init__(self, S: np.ndarray):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
            self.lu = splu(
                sp.csc_matrix(S), permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
            )

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.lu.solve(np.asarray(b, dtype=float))


class RegionObjective(PerCellParameters):
    """Eq. 3 and its exact gradient, with parameters free only in a region, solved on the region.

    The interface is :class:`planner.learn.FieldObjective`'s: ``theta`` has shape ``(3 * n,)``
    for the ``n`` region cells (row-major), ``t0`` then ``t1`` then ``t2``; other cells keep
    ``base_params``.

    Parameters
    ----------
    occupied, goal : ndarray of bool, shape (rows, cols)
    supervision : Supervision
        Every supervised cell connected to a goal must lie in ``region``.
    region : ndarray of bool, shape (rows, cols)
        Cells whose parameters are learned (:func:`learning_region`).
    power, l2 : float
    base_params : ndarray, shape (3, rows, cols), optional
    chunk_cells : int
        An outside of more cells is eliminated in two halves, one factorisation at a time
        (:func:`schur_complement`), which about halves the set-up's peak memory.
    """

    def __init__(
        self,
        occupied,
        goal,
        supervision: Supervision,
        region,
        *,
        power=3.0,
        l2=0.0,
        base_params=None,
        chunk_cells=400_000,
    ):
        self.chunk_cells = int(chunk_cells)
        self.base_params = check_problem(occupied, goal, base_params).copy()
        self.occupied, self.goal = occupied, goal
        self.shape = occupied.shape
        rows, cols = self.shape
        self.reachable = goal_connected(occupied, goal)
        unknown = self.reachable & ~goal
        region = np.asarray(region, dtype=bool) & unknown
        keep = unknown.ravel()[supervision.cells]
        if not keep.any():
            raise LearningError("no supervised cell is connected to a goal")
        self.sup_cells = supervision.cells[keep]
        if not region.ravel()[self.sup_cells].all():
            raise ValueError("every supervised cell must lie in the region")
        self.sup_dir = supervision.direction[keep]
        self.sup_weight = supervision.weight[keep]
        self.power, self.l2 = float(power), float(l2)
        self.region = region
        self.cells = np.flatnonzero(region)
        self.param_cells = self.cells
        outside = unknown & ~region
        touching = outside & ndimage.binary_dilation(region, _FOUR)
        base_w = weights(self.base_params)
        self._setup_outside(outside, touching, base_w)
        if self.g_log_scale is None:
            raise LearningError("the field outside the region underflows next to it; grow the region or move the goal")
        # Padded-grid bookkeeping for the supervised cells' neighbours and the region's cells.
        pc = cols + 2
        r, c = np.divmod(self.sup_cells, cols)
        centre = (r + 1) * pc + (c + 1)
        self.sup_nbr = np.stack([centre - 1, centre + 1, centre - pc, centre + pc])
        r, c = np.divmod(self.cells, cols)
        self.cell_padded = (r + 1) * pc + (c + 1)
        r, c = np.divmod(self.touch_cells, cols)
        self.touch_padded = (r + 1) * pc + (c + 1)
        self.goal_padded = np.flatnonzero(np.pad(goal, 1).ravel())
        self.padded_size = (rows + 2) * pc

    # -- set-up: the outside, eliminated once --------------------------------------------------

    def _setup_outside(self, outside, touching, base_w) -> None:
        """Eliminate the outside once: keep ``Z`` and ``g_G``."""
        rows, cols = self.shape
        boundary = self.region & ndimage.binary_dilation(touching, _FOUR)
        self.boundary_cells = np.flatnonzero(boundary)
        self.touches_goal = bool((self.region & ndimage.binary_dilation(self.goal, _FOUR)).any())
        self.outside_factor_nnz = 0
        if not touching.any():
            self.touch_cells = np.zeros(0, np.int64)
            self.Z = np.zeros((0, self.boundary_cells.size))
            self.g_touch = np.zeros(0)
            self.g_log_scale = 0.0
            return
        system = assemble(outside, self.goal.astype(float), base_w)
        is_touch = touching.ravel()[system.cells]
        S, kept, self.outside_factor_nnz = schur_complement(system.A, system.cells, cols, is_touch, self.chunk_cells)
        # kept: the system's touching cells and any chunk separator, in system order.
        touch_in_kept = is_touch[kept]
        self.touch_cells = system.cells[kept[touch_in_kept]]
        # -A_GR (|G| x |dR|): each touching cell's weight toward its region neighbours.
        index_of = np.full(rows * cols, -1, np.int64)
        index_of[self.boundary_cells] = np.arange(self.boundary_cells.size)
        padded_index = np.pad(index_of.reshape(rows, cols), 1, constant_values=-1).ravel()
        r, c = np.divmod(self.touch_cells, cols)
        centre = (r + 1) * (cols + 2) + (c + 1)
        wn = base_w.reshape(4, -1)[:, self.touch_cells]
        rhs = np.zeros((kept.size, self.boundary_cells.size))
        touch_rows = np.flatnonzero(touch_in_kept)
        for n_k, (di, dj) in enumerate(((0, -1), (0, 1), (-1, 0), (1, 0))):
            col = padded_index[centre + di * (cols + 2) + dj]
            hit = np.flatnonzero(col >= 0)
            rhs[touch_rows[hit], col[hit]] += wn[n_k][hit]
        # Z = rows G of S^-1 [-A_GR; 0]: the separator rows are eliminated with the rest. An LU
        # without pivoting keeps S's M-matrix signs, so Z is non-negative and cancellation-free.
        dense = _DenseNoPivot(S)
        del S
        y = dense.solve(rhs)
        # Exact entries are >= 0 (S^-1 >= 0, -A_GR >= 0); round-off must not flip a sign.
        self.Z = np.maximum(y[touch_rows], 0.0)
        # g_G: the outside's own field with the region at 0, from the (peeled) solver, in log space.
        field = solve_field(self.occupied | self.region, self.goal, self.base_params)
        self._set_g(field.log_u.flat[self.touch_cells])

    def _set_g(self, log_g: np.ndarray) -> None:
        """Keep ``g_G`` scaled so that the larger of it and the goal (if the region touches it) is 1."""
        finite = np.isfinite(log_g)
        tops = ([float(log_g[finite].max())] if finite.any() else []) + ([0.0] if self.touches_goal else [])
        if not tops:  # nothing feeds the region: the goal is neither beside it nor around it
            self.g_log_scale = None
            return
        self.g_log_scale = max(tops)
        with np.errstate(under="ignore"):
            self.g_touch = np.exp(np.where(finite, log_g - self.g_log_scale, -np.inf))

    # -- per evaluation ------------------------------------------------------------------------

    def _region_weights(self, theta) -> np.ndarray:
        w = weights(self.base_params)
        w.reshape(4, -1)[:, self.cells] = weights(np.asarray(theta).reshape(3, -1, 1))[..., 0]
        return w

    def reduced_system(self, theta):
        """The region's exact system ``(A_RR - C Z, b_R + C g_G)`` at ``theta``, and its assembly.

        Returns ``(A, b, system)``: ``A`` CSC (|R|, |R|), ``b`` (|R|,), in the order of
        ``system.cells`` (the region's cells, row-major); the field scaled by ``exp(-g_log_scale)``.
        """
        rows, cols = self.shape
        w = self._region_weights(theta)
        system = assemble(self.region, self.goal * self.goal_value, w)
        A, b = system.A, system.b
        if self.touch_cells.size:
            # C (|R| x |G|): each region cell's weight toward its touching neighbours.
            touch_index = np.full(rows * cols, -1, np.int64)
            touch_index[self.touch_cells] = np.arange(self.touch_cells.size)
            col = np.pad(touch_index.reshape(rows, cols), 1, constant_values=-1).ravel()[system.neighbour_index]
            hit = col >= 0
            r_idx = np.broadcast_to(np.arange(system.cells.size), col.shape)[hit]
            wn = w.reshape(4, -1)[:, system.cells]
            C = sp.csr_matrix((wn[hit], (r_idx, col[hit])), shape=(system.cells.size, self.touch_cells.size))
            rows_b = np.unique(r_idx)
            block = np.asarray(C[rows_b] @ self.Z)  # (rows touching G, |dR|), >= 0
            ri, ci = np.nonzero(block)
            boundary_pos = system.index.flat[self.boundary_cells]
            n = system.cells.size
            correction = sp.csc_matrix((block[ri, ci], (rows_b[ri], boundary_pos[ci])), shape=(n, n))
            A = (A - correction).tocsc()
            b = b + C @ self.g_touch
        return A, b, system

    @property
    def goal_value(self) -> float:
        """The goal's value in the scaled field (0 when no region cell is beside a goal)."""
        return float(np.exp(-self.g_log_scale)) if self.touches_goal else 0.0

    def solve(self, theta):
        """Solve the reduced system; returns (lu, system, padded u).

        ``u`` is the field divided by ``exp(g_log_scale)``; the loss only reads directions.
        """
        A, b, system = self.reduced_system(theta)
        lu = factorize(A)
        with np.errstate(under="ignore"):
            x = lu.solve(b)
        if x.size and x.min() < _TINY_U:
            raise LearningError(
                "the field falls below 1e-250 in the learning region, beyond what exact learning supports"
            )
        u = np.zeros(self.padded_size)
        u[self.goal_padded] = self.goal_value
        u[self.cell_padded] = x
        if self.touch_cells.size:
            u[self.touch_padded] = self.g_touch + self.Z @ x[system.index.flat[self.boundary_cells]]
        return lu, system, u

    def evaluate(self, theta: np.ndarray, *, gradient: bool = True):
        """Loss, gradient (3n,) or None, and the per-cell cosines."""
        theta = np.asarray(theta, dtype=float)
        lu, system, u = self.solve(theta)
        loss, cos, dl_du = supervised_loss(u, self, gradient=gradient)
        loss = float(loss + 0.5 * self.l2 * theta @ theta)
        if not gradient:
            return loss, None, cos
        rhs = dl_du[self.cell_padded]
        if self.touch_cells.size:
            # The loss may read u next to the region, where u_G = g_G + Z x_dR.
            np.add.at(rhs, system.index.flat[self.boundary_cells], self.Z.T @ dl_du[self.touch_padded])
        lam = lu.solve(rhs, trans="T")
        dw = weight_derivatives(np.asarray(theta).reshape(3, -1))
        u_nbr = u[system.neighbour_index]
        grad = lam[None, :] * (dw * u_nbr[None]).sum(axis=1)
        return loss, grad.ravel() + self.l2 * theta, cos
