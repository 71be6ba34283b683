"""The paper's Algorithm 1 as written, kept as the faithful baseline.

Hussein et al., section IV.A. Each iteration:

1. relax the field by SOR in the paper's convention (obstacles 1, goal 0), warm-started from
   the previous iteration's potential;
2. compute ``de/dphi`` at the nodes next to the path exactly (eq. 6), then propagate it
   outward one Manhattan-distance label at a time (IV.A.2):
   ``de/dphi_i = sum_{j in M(i)} eta_j * d phi_j / d phi_i`` with ``M(i)`` the neighbours one
   label closer to the path and ``d phi_j / d phi_i = w_{j -> i}``;
3. turn it into a parameter gradient with the two-step template of Fig. 3 (IV.A.1, eq. 5):
   ``de/dt_q = sum_{p within 2 steps of q} eta_p * (d phi_p / d phi_q) * d phi_q / d t_q``,
   where ``d phi_p / d phi_q`` is summed over the walks of at most two steps from p to q,
   i.e. the entries of ``I + W + W^2``, and ``d phi_q / d t_q`` holds the neighbours fixed;
4. take a fixed step.

Where the paper is ambiguous, and what this module chooses:

* *The sign.* Algorithm 1 prints ``t <- t + alpha * grad e``; taken literally with ``grad e
  = de/dt`` that ascends. We apply ``t <- t - alpha * de/dt``, which is what makes the error
  fall as the paper reports.
* *Which nodes get label 1.* The text says the neighbours of path nodes; the path nodes
  themselves also move the directions at neighbouring path nodes. We give every node that
  enters a path node's central difference its exact eq. 6 derivative, path nodes included.
* *Double counting.* The propagated ``eta`` already carries the influence of distant
  potentials, and the template adds up to two more steps of it. The text applies both, so we
  do too; the result is an approximation of the exact gradient, whose exact form is the
  Neumann series ``eta^T (I + W + W^2 + ...)``.
* *SOR settings.* The paper gives no values; we use ``c = 1`` (Gauss-Seidel, convergent
  for every weight setting, where over-relaxation can diverge with asymmetric weights) and a
  residual of ``1e-12``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy import ndimage

from hfnav.planner.demos import Supervision
from hfnav.planner.field import (
    NEIGHBOUR_OFFSETS_IJ,
    SorSettings,
    check_problem,
    goal_connected,
    relax_sor,
    weight_derivatives,
    weights,
)
from hfnav.planner.learn import LearnResult, LearnSettings, Recorder

__all__ = ["PaperBaseline", "learn_paper"]


class PaperBaseline:
    """Error and approximate gradient of Algorithm 1, in the paper's ``phi`` convention."""

    def __init__(self, occupied, goal, supervision: Supervision, *, power=3.0, sor: SorSettings | None = None):
        check_problem(occupied, goal, None)
        self.occupied, self.goal = occupied, goal
        self.shape = occupied.shape
        self.power = float(power)
        self.sor = sor or SorSettings(relaxation=1.0, residual=1e-12)
        reachable = goal_connected(occupied, goal)
        self.unknown = reachable & ~goal
        self.cells = np.flatnonzero(self.unknown)
        keep = self.unknown.ravel()[supervision.cells]
        self.sup_cells = supervision.cells[keep]
        self.sup_dir = supervision.direction[keep]
        self.sup_weight = supervision.weight[keep]
        self.labels = self._manhattan_labels()
        self.phi = None

    def _manhattan_labels(self) -> np.ndarray:
        """Manhattan distance (4-connected, through free non-goal cells) from the path."""
        path = np.zeros(self.shape, bool)
        path.flat[self.sup_cells] = True
        labels = np.full(self.shape, -1, dtype=np.int64)
        labels[path] = 0
        frontier = path
        cross = ndimage.generate_binary_structure(2, 1)
        level = 0
        while frontier.any():
            level += 1
            grown = ndimage.binary_dilation(frontier, cross) & self.unknown & (labels < 0)
            labels[grown] = level
            frontier = grown
        return labels

    def initial_theta(self) -> np.ndarray:
        return np.zeros(3 * self.cells.size)

    def params(self, theta: np.ndarray) -> np.ndarray:
        full = np.zeros((3, *self.shape))
        full.reshape(3, -1)[:, self.cells] = theta.reshape(3, -1)
        return full

    def _relax(self, w: np.ndarray) -> np.ndarray:
        if self.phi is None:
            phi, _, _ = relax_sor(self.occupied, self.goal, w, self.sor)
        else:
            phi, _, _ = relax_sor(self.occupied, self.goal, w, self.sor, initial=self.phi)
        self.phi = phi
        return phi

    def evaluate(self, theta: np.ndarray):
        params = self.params(theta)
        w = weights(params)
        phi = self._relax(w)
        rows, cols = self.shape
        padded = np.pad(phi, 1, constant_values=1.0)
        pc = cols + 2
        r, c = np.divmod(self.sup_cells, cols)
        centre = (r + 1) * pc + (c + 1)
        nb = np.stack([centre - 1, centre + 1, centre - pc, centre + pc])
        flat = padded.ravel()
        pi = np.stack([flat[nb[0]] - flat[nb[1]], flat[nb[2]] - flat[nb[3]]], axis=1)  # -grad phi
        norm = np.maximum(np.hypot(pi[:, 0], pi[:, 1]), np.finfo(float).tiny)
        cos = (pi * self.sup_dir).sum(axis=1) / norm
        one_minus = np.maximum(1.0 - cos, 0.0)
        p = self.power
        loss = float((self.sup_weight * one_minus**p).sum())

        # Eq. 6: exact de/dphi for the nodes in the path nodes' central differences.
        dl_dcos = -p * self.sup_weight * one_minus ** (p - 1)
        g_pi = dl_dcos[:, None] * (self.sup_dir / norm[:, None] - (cos / norm**2)[:, None] * pi)
        eta_padded = np.zeros(padded.size)
        np.add.at(eta_padded, nb[0], g_pi[:, 0])
        np.add.at(eta_padded, nb[1], -g_pi[:, 0])
        np.add.at(eta_padded, nb[2], g_pi[:, 1])
        np.add.at(eta_padded, nb[3], -g_pi[:, 1])
        eta = eta_padded.reshape(rows + 2, cols + 2)[1:-1, 1:-1] * self.unknown

        # IV.A.2: propagate outward, label by label, through d phi_j / d phi_i = w_{j -> i}.
        labels = self.labels
        for level in range(2, labels.max() + 1):
            inner = np.zeros(self.shape)
            src = np.where(labels == level - 1, eta, 0.0)
            for n, (di, dj) in enumerate(NEIGHBOUR_OFFSETS_IJ):
                # cell i receives from its neighbour j = i + (di, dj), whose weight toward i is
                # the opposite direction's weight at j.
                opposite = n ^ 1
                contrib = src * w[opposite]
                inner += _shift_from(contrib, di, dj)
            at_level = labels == level
            eta = np.where(at_level, inner, eta)

        # IV.A.1: the two-step template, I + W + W^2, applied as eta^T (I + W + W^2).
        W = self._neighbour_matrix(w)
        e = eta.ravel()[self.cells]
        e1 = W.T @ e
        e_template = e + e1 + W.T @ e1
        dw = weight_derivatives(params).reshape(3, 4, -1)[:, :, self.cells]
        rr, cc = np.divmod(self.cells, cols)
        nbr_val = np.stack([padded[rr + 1 + di, cc + 1 + dj] for di, dj in NEIGHBOUR_OFFSETS_IJ])
        local = (dw * nbr_val[None]).sum(axis=1)  # d phi_q / d t_q, neighbours held fixed
        grad = (e_template[None, :] * local).ravel()
        return loss, grad, cos

    def _neighbour_matrix(self, w: np.ndarray) -> sp.csr_matrix:
        rows, cols = self.shape
        index = np.full(self.shape, -1, dtype=np.int64)
        index.flat[self.cells] = np.arange(self.cells.size)
        padded_index = np.pad(index, 1, constant_values=-1)
        rr, cc = np.divmod(self.cells, cols)
        data, ri, ci = [], [], []
        for n, (di, dj) in enumerate(NEIGHBOUR_OFFSETS_IJ):
            col = padded_index[rr + 1 + di, cc + 1 + dj]
            ok = col >= 0
            data.append(w[n].ravel()[self.cells][ok])
            ri.append(np.flatnonzero(ok))
            ci.append(col[ok])
        m = self.cells.size
        return sp.csr_matrix((np.concatenate(data), (np.concatenate(ri), np.concatenate(ci))), shape=(m, m))


def _shift_from(a: np.ndarray, di: int, dj: int) -> np.ndarray:
    """out[i, j] = a[i + di, j + dj], zero where that falls off the grid."""
    out = np.zeros_like(a)
    rows, cols = a.shape
    src_r = slice(max(di, 0), rows + min(di, 0))
    dst_r = slice(max(-di, 0), rows + min(-di, 0))
    src_c = slice(max(dj, 0), cols + min(dj, 0))
    dst_c = slice(max(-dj, 0), cols + min(-dj, 0))
    out[dst_r, dst_c] = a[src_r, src_c]
    return out


def learn_paper(
    occupied: np.ndarray,
    goal: np.ndarray,
    supervision: Supervision,
    settings: LearnSettings | None = None,
    *,
    progress=None,
) -> LearnResult:
    """Algorithm 1: SOR, propagated error, two-step template, fixed-step gradient descent.

    ``settings.learning_rate`` is alpha; ``settings.max_evaluations`` bounds the iterations.
    """
    settings = settings or LearnSettings(optimizer="gd")
    baseline = PaperBaseline(occupied, goal, supervision, power=settings.power)
    recorder = Recorder(replace(settings, optimizer="gd"), progress)
    recorder.minimize(baseline.evaluate, baseline.initial_theta())
    return recorder.result(baseline.params, baseline.sup_cells)
