"""The project's UKFE functions (ukjax.udwadia_kalaba, udwadia_kalaba_full_rank, constraint_force,
paper eq. 15) against Gauss's principle solved independently in NumPy/SciPy, and the
Moore-Penrose identities (16)-(19) checked on the generalised inverse that the project's
functions actually apply (recovered from their outputs), not on a library pinv.

Gauss's principle: the constrained acceleration minimises (x - a)^T M (x - a), a = M^-1 Q, over
{x : A x = b}. Two independent solves: the KKT system (A of full row rank) and a null-space
parametrisation x = x_p + N z (any rank, b consistent), with N from scipy.linalg.null_space.
"""
import numpy as np
import pytest
import scipy.linalg

import ukjax

SHAPES = [(3, 1), (3, 2), (3, 3), (5, 3), (6, 2)]  # (n, m)


def _spd(rng, n):
    B = rng.normal(size=(n, n))
    return B @ B.T + 0.5 * n * np.eye(n)  # full, non-diagonal, condition number ~10-100


def _case(seed, n, m, rank=None):
    """Random M (SPD), Q, A (m x n, of the given rank), and a consistent b."""
    rng = np.random.default_rng(seed)
    M, Q = _spd(rng, n), rng.normal(size=n)
    rank = m if rank is None else rank
    A = rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))
    b = A @ rng.normal(size=n)  # in the range of A: a feasible set exists
    return M, Q, A, b


def _np(f, *args):
    return np.asarray(f(*(np.asarray(a) for a in args)))


def _gauss_kkt(M, Q, A, b):
    n, m = M.shape[0], A.shape[0]
    K = np.block([[M, A.T], [A, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate([Q, b]))[:n]  # M x + A^T l = Q, A x = b


def _gauss_nullspace(M, Q, A, b):
    a = np.linalg.solve(M, Q)
    xp = np.linalg.lstsq(A, b, rcond=None)[0]
    N = scipy.linalg.null_space(A)
    if N.shape[1] == 0:
        return xp
    z = np.linalg.solve(N.T @ M @ N, N.T @ M @ (a - xp))
    return xp + N @ z


def _cost(M, Q, x):
    d = x - np.linalg.solve(M, Q)
    return d @ M @ d


def test_gauss_solves_agree_with_each_other():
    """The two independent solves are the same minimiser (checks the test's own oracle)."""
    for seed, (n, m) in enumerate(SHAPES):
        M, Q, A, b = _case(seed, n, m)
        np.testing.assert_allclose(_gauss_nullspace(M, Q, A, b), _gauss_kkt(M, Q, A, b),
                                   rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n,m", SHAPES)
def test_both_forms_equal_gauss_full_rank(n, m, seed):
    M, Q, A, b = _case(100 * seed + n * 10 + m, n, m)
    g = _gauss_kkt(M, Q, A, b)
    mp = _np(ukjax.udwadia_kalaba, M, Q, A, b)
    fr = _np(ukjax.udwadia_kalaba_full_rank, M, Q, A, b)
    np.testing.assert_allclose(mp, g, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(fr, g, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(A @ mp, b, atol=1e-9)
    np.testing.assert_allclose(A @ fr, b, atol=1e-9)


@pytest.mark.parametrize("n,m,rank", [(3, 2, 1), (3, 3, 2), (5, 4, 2), (5, 3, 1)])
def test_moore_penrose_form_equals_gauss_rank_deficient(n, m, rank):
    """Rank-deficient A with consistent b: the MP form still gives Gauss's minimiser, satisfies
    the constraint, and no feasible point nearby does better."""
    M, Q, A, b = _case(7 + n + m + rank, n, m, rank)
    assert np.linalg.matrix_rank(A) == rank
    g = _gauss_nullspace(M, Q, A, b)
    mp = _np(ukjax.udwadia_kalaba, M, Q, A, b)
    np.testing.assert_allclose(mp, g, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(A @ mp, b, atol=1e-9)
    N = scipy.linalg.null_space(A)
    rng = np.random.default_rng(rank)
    for _ in range(5):
        d = N @ rng.normal(size=N.shape[1])
        for s in (1e-3, -0.1, 1.0):
            assert _cost(M, Q, mp + s * d) > _cost(M, Q, mp)


def test_repeated_row_equals_the_reduced_constraint():
    """A with a repeated (scaled) row and matching b: the same as dropping that row."""
    M, Q, A1, b1 = _case(11, 3, 2)
    A = np.vstack([A1, 2 * A1[:1]])
    b = np.concatenate([b1, 2 * b1[:1]])
    np.testing.assert_allclose(_np(ukjax.udwadia_kalaba, M, Q, A, b), _gauss_kkt(M, Q, A1, b1),
                               rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("n,m,rank", [(3, 2, 2), (5, 3, 3), (3, 3, 2), (5, 4, 2)])
def test_constraint_force_is_ideal(n, m, rank):
    """M q_ddot = Q + Q_c, and Q_c does no work on any displacement v with A v = 0
    (d'Alembert's principle, which is what makes Q_c the ideal constraint force)."""
    M, Q, A, b = _case(21 + n + m + rank, n, m, rank)
    qdd = _np(ukjax.udwadia_kalaba, M, Q, A, b)
    Qc = _np(ukjax.constraint_force, M, Q, A, b)
    np.testing.assert_allclose(M @ qdd, Q + Qc, rtol=1e-9, atol=1e-10)
    N = scipy.linalg.null_space(A)
    np.testing.assert_allclose(N.T @ Qc, 0.0, atol=1e-9)
    np.testing.assert_allclose(Qc, M @ _gauss_nullspace(M, Q, A, b) - Q, rtol=1e-8, atol=1e-9)


def _applied_inverse(M, A):
    """The generalised inverse G of B = A M^-1/2 that the project applies, recovered from its
    outputs: with Q = 0, q_ddot = M^-1/2 G b and Q_c = M^1/2 G b, so the columns for b = e_i give
    G twice over. M^1/2 is taken independently (scipy.linalg.sqrtm)."""
    m, n = A.shape
    Ms = np.real(scipy.linalg.sqrtm(M))
    E, zero = np.eye(m), np.zeros(n)
    from_qdd = Ms @ np.column_stack([_np(ukjax.udwadia_kalaba, M, zero, A, E[i]) for i in range(m)])
    from_Qc = np.linalg.solve(Ms, np.column_stack([_np(ukjax.constraint_force, M, zero, A, E[i])
                                                   for i in range(m)]))
    return np.linalg.solve(Ms, A.T).T, from_qdd, from_Qc  # B = A M^-1/2 (M^-1/2 symmetric)


@pytest.mark.parametrize("n,m,rank", [(3, 2, 2), (3, 3, 3), (5, 3, 3), (3, 3, 2), (5, 4, 2)])
def test_moore_penrose_identities_16_19_on_the_projects_inverse(n, m, rank):
    """(16) G B G = G, (17) B G B = B, (18) G B and (19) B G symmetric, for the G that
    udwadia_kalaba and constraint_force apply. With rank-deficient A only the MP inverse passes
    all four (any generalised inverse passes (17))."""
    M, _, A, _ = _case(31 + n + m + rank, n, m, rank)
    B, G, G2 = _applied_inverse(M, A)
    np.testing.assert_allclose(G2, G, rtol=1e-8, atol=1e-9)
    scale = np.linalg.norm(G)
    np.testing.assert_allclose(G @ B @ G, G, atol=1e-9 * scale)       # (16)
    np.testing.assert_allclose(B @ G @ B, B, atol=1e-9)               # (17)
    np.testing.assert_allclose(G @ B, (G @ B).T, atol=1e-9)           # (18)
    np.testing.assert_allclose(B @ G, (B @ G).T, atol=1e-9)           # (19)


def test_identities_reject_a_non_moore_penrose_inverse():
    """The check above can fail: a generalised inverse that is not MP (G + (I - G B) Z) passes (17)
    but breaks (18), on a rank-deficient B."""
    M, _, A, _ = _case(5, 3, 3, 2)
    B, G, _ = _applied_inverse(M, A)
    Z = np.random.default_rng(0).normal(size=G.shape)
    Gbad = G + (np.eye(3) - G @ B) @ Z
    np.testing.assert_allclose(B @ Gbad @ B, B, atol=1e-9)
    assert np.max(np.abs(Gbad @ B - (Gbad @ B).T)) > 1e-3
