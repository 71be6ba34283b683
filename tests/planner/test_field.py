import numpy as np
import pytest

from hfnav.planner.field import (
    NEIGHBOUR_OFFSETS_IJ,
    SorSettings,
    assemble,
    factorize,
    goal_connected,
    solve_field,
    weight_derivatives,
    weights,
)
from tests.conftest import random_problem, split_grid


def test_weights_are_eq2_and_sum_to_one(rng):
    t = rng.normal(0, 3, (3, 5, 7))
    g0, g1, g2 = 1 / (1 + np.exp(-t))
    w = weights(t)
    np.testing.assert_allclose(w[0], g0 * g1, rtol=1e-14)
    np.testing.assert_allclose(w[1], g0 * (1 - g1), rtol=1e-12)
    np.testing.assert_allclose(w[2], (1 - g0) * g2, rtol=1e-12)
    np.testing.assert_allclose(w[3], (1 - g0) * (1 - g2), rtol=1e-12)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, rtol=1e-14)
    np.testing.assert_allclose(weights(np.zeros((3, 2, 2))), 0.25)


def test_weight_derivatives_match_finite_differences(rng):
    t = rng.normal(0, 2, (3, 4, 4))
    dw = weight_derivatives(t)
    h = 1e-6
    for k in range(3):
        e = np.zeros_like(t)
        e[k] = h
        fd = (weights(t + e) - weights(t - e)) / (2 * h)
        np.testing.assert_allclose(dw[k], fd, atol=1e-9)


def test_sor_agrees_with_direct_solve_in_paper_convention(rng):
    for _ in range(12):
        occ, goal, params = random_problem(rng, rows=int(rng.integers(5, 18)), cols=int(rng.integers(5, 18)), t_max=2.0)
        direct = solve_field(occ, goal, params, method="direct-phi")
        sor = solve_field(
            occ, goal, params, method="sor", sor=SorSettings(relaxation=1.0, residual=1e-15, max_sweeps=200_000)
        )
        assert sor.converged
        free = ~occ
        assert np.abs(sor.phi[free] - direct.phi[free]).max() < 1e-8


def test_u_form_agrees_with_phi_form_where_representable(rng):
    for _ in range(12):
        occ, goal, params = random_problem(rng, t_max=3.0)
        fu = solve_field(occ, goal, params)
        fp = solve_field(occ, goal, params, method="direct-phi")
        reach = fu.reachable
        np.testing.assert_allclose(fu.u[reach], 1 - fp.phi[reach], atol=1e-12)


def test_assemble_matches_the_definition(rng):
    for _ in range(10):
        occ, goal, params = random_problem(rng, rows=int(rng.integers(3, 12)), cols=int(rng.integers(3, 12)))
        unknown = ~occ & ~goal
        dirichlet = rng.uniform(0.0, 1.0, occ.shape)
        w = weights(params)
        system = assemble(unknown, dirichlet, w)
        cells = [tuple(ij) for ij in np.argwhere(unknown)]
        where = {ij: k for k, ij in enumerate(cells)}
        A = np.eye(len(cells))
        b = np.zeros(len(cells))
        for p, (i, j) in enumerate(cells):
            for k, (di, dj) in enumerate(NEIGHBOUR_OFFSETS_IJ):
                q = (i + di, j + dj)
                if q in where:
                    A[p, where[q]] -= w[k, i, j]
                elif 0 <= q[0] < occ.shape[0] and 0 <= q[1] < occ.shape[1]:
                    b[p] += w[k, i, j] * dirichlet[q]
        np.testing.assert_array_equal(system.A.toarray(), A)
        np.testing.assert_allclose(system.b, b, rtol=1e-14, atol=1e-300)
        reference = system.A.copy()
        reference.has_sorted_indices = False
        reference.sort_indices()
        np.testing.assert_array_equal(reference.indices, system.A.indices)
        assert system.index[unknown].tolist() == list(range(len(cells)))


def test_factorisation_keeps_the_m_matrix_signs(rng):
    # No cancellation in the triangular solves needs L and U with non-positive off-diagonals,
    # positive pivots and one symmetric permutation (no row interchanges).
    for _ in range(20):
        occ, goal, params = random_problem(rng, rows=int(rng.integers(10, 60)), cols=int(rng.integers(10, 60)))
        unknown = goal_connected(occ, goal) & ~goal
        if unknown.sum() < 2:
            continue
        dirichlet = goal.astype(float)
        lu = factorize(assemble(unknown, dirichlet, weights(params)).A)
        np.testing.assert_array_equal(lu.perm_r, lu.perm_c)
        L, U = lu.L.tocoo(), lu.U.tocoo()
        assert (L.data[L.row != L.col] <= 0).all()
        assert (U.data[U.row != U.col] <= 0).all()
        assert (U.diagonal() > 0).all()
        np.testing.assert_allclose(L.diagonal(), 1.0)


def test_maximum_principle(rng):
    for _ in range(30):
        occ, goal, params = random_problem(rng)
        f = solve_field(occ, goal, params)
        w = weights(params)
        u = np.pad(f.u, 1)
        rows, cols = occ.shape
        nb = np.stack([u[1:-1, :-2], u[1:-1, 2:], u[:-2, 1:-1], u[2:, 1:-1]])
        inner = f.reachable & ~goal
        mean = (w * nb).sum(axis=0)
        # Each free cell is the weighted mean of its neighbours, to round-off relative to itself.
        np.testing.assert_allclose(f.u[inner], mean[inner], rtol=1e-10)
        assert (f.u[inner] <= nb.max(axis=0)[inner] * (1 + 1e-12)).all()
        assert (f.u[inner] >= nb.min(axis=0)[inner] * (1 - 1e-12)).all()
        assert (f.u[goal] == 1.0).all() and (f.u[occ] == 0.0).all()
        assert (f.log_u[~f.reachable] == -np.inf).all()
        # The SOR baseline holds its Dirichlet values exactly too.
        s = solve_field(occ, goal, params, method="direct-phi")
        assert (s.phi[occ] == 1.0).all() and (s.phi[goal] == 0.0).all()


def _corridor_exact_log_u(n: int) -> np.ndarray:
    """1-cell-wide corridor, goal at cell 0, wall after cell n: u_i = sinh((n+1-i) a) / sinh((n+1) a)
    with cosh(a) = 2 (u_i = (u_{i-1} + u_{i+1}) / 4, the side walls at 0)."""
    a = np.arccosh(2.0)
    i = np.arange(n + 1)
    m = n + 1 - i

    def log_sinh(x):
        return x + np.log1p(-np.exp(-2 * x)) - np.log(2)

    return np.where(m > 0, log_sinh(np.maximum(m, 1) * a), -np.inf) - log_sinh((n + 1) * a)


@pytest.mark.parametrize("n", [1500, 6000])
def test_peeling_stays_exact_far_below_float64(n):
    # u falls to about 10^-858 (two rounds) or 10^-3431 (seven, the later ones on bands)
    occ = np.ones((3, n + 3), bool)
    occ[1, 1 : n + 2] = False
    goal = np.zeros_like(occ)
    goal[1, 1] = True
    f = solve_field(occ, goal)
    assert f.rounds > 1
    exact = _corridor_exact_log_u(n)
    got = f.log_u[1, 1 : n + 2]
    np.testing.assert_allclose(got[:-1], exact[:-1], rtol=1e-10)
    assert got.min() < -1900 * n / 1500  # natural log
    assert f.rounds >= n // 1000
    assert (np.diff(got) < 0).all()


def test_peeling_on_too_short_bands_stays_exact(monkeypatch):
    """Bands shorter than a round's reach: the bound keeps the cells near the cut out, and the
    field is still exact."""
    import hfnav.planner.field as field_module

    monkeypatch.setattr(field_module, "_PEEL_DEPTH_FACTOR", 0.4)
    monkeypatch.setattr(field_module, "_PEEL_MIN_DEPTH", 8)
    n = 2500
    occ = np.ones((3, n + 3), bool)
    occ[1, 1 : n + 2] = False
    goal = np.zeros_like(occ)
    goal[1, 1] = True
    f = solve_field(occ, goal)
    exact = _corridor_exact_log_u(n)
    np.testing.assert_allclose(f.log_u[1, 1 : n + 1], exact[:-1], rtol=1e-10)
    assert f.rounds > 5  # many short bands


def test_unreachable_cells_are_marked():
    occ, goal = split_grid()
    reach = goal_connected(occ, goal)
    assert reach[:, :4].all() and not reach[:, 5:].any()
    f = solve_field(occ, goal)
    assert np.isneginf(f.log_u[:, 5:]).all()


def test_bad_problems_raise_value_error():
    occ = np.zeros((4, 4), bool)
    goal = np.zeros_like(occ)
    with pytest.raises(ValueError, match="no goal"):
        solve_field(occ, goal)
    goal[1, 1] = True
    occ[1, 1] = True
    with pytest.raises(ValueError, match="inside obstacles"):
        solve_field(occ, goal)
    occ[1, 1] = False
    with pytest.raises(ValueError, match="shape"):
        solve_field(occ, goal, np.zeros((3, 2, 2)))
    bad = np.zeros((3, 4, 4))
    bad[0, 2, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        solve_field(occ, goal, bad)
    with pytest.raises(ValueError, match="relaxation"):
        SorSettings(relaxation=2.0)


def test_over_relaxation_divergence_is_reported(rng):
    occ, goal, params = random_problem(rng, rows=24, cols=24, density=0.1, t_max=6.0)
    with pytest.raises(FloatingPointError, match="diverged"):
        for _ in range(5):
            solve_field(
                occ,
                goal,
                rng.uniform(-6, 6, params.shape),
                method="sor",
                sor=SorSettings(relaxation=1.95, max_sweeps=20000),
            )
