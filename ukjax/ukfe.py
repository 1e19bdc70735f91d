"""Udwadia-Kalaba fundamental equation (UKFE), paper eq. (15) and refs. [4]-[6].

For M q_ddot = Q subject to A q_ddot = b, the constrained acceleration is
    q_ddot = a + M^-1/2 (A M^-1/2)^+ (b - A a),   a = M^-1 Q,
the Moore-Penrose form (valid for any A with a consistent b). For full-row-rank A it equals
    q_ddot = a + M^-1 A^T (A M^-1 A^T)^-1 (b - A a),
an m x m solve with no pseudo-inverse: the form the controller uses in its hot path.
"""
from __future__ import annotations

import jax.numpy as jnp

from .numerics import mv, solve_small


def _sym_sqrt_and_inv_sqrt(M):
    w, V = jnp.linalg.eigh(M)
    sw = jnp.sqrt(w)
    return (V * sw) @ V.T, (V / sw) @ V.T


def udwadia_kalaba(M, Q, A, b):
    """Constrained acceleration by the UKFE in its Moore-Penrose form (works for rank-deficient A).

    Args:
      M: (n, n) symmetric positive definite mass matrix.
      Q: (n,) applied generalised force (everything except the constraint force).
      A: (m, n) constraint matrix; b: (m,) right side of A q_ddot = b.
    Returns:
      (n,) q_ddot minimising (q_ddot - a)^T M (q_ddot - a) subject to A q_ddot = b (Gauss).
    """
    _, Mis = _sym_sqrt_and_inv_sqrt(M)
    a = jnp.linalg.solve(M, Q)
    return a + Mis @ (jnp.linalg.pinv(A @ Mis) @ (b - A @ a))


def constraint_force(M, Q, A, b):
    """The ideal constraint force Q_c = M^1/2 (A M^-1/2)^+ (b - A M^-1 Q) (Moore-Penrose form)."""
    Ms, Mis = _sym_sqrt_and_inv_sqrt(M)
    a = jnp.linalg.solve(M, Q)
    return Ms @ (jnp.linalg.pinv(A @ Mis) @ (b - A @ a))


def udwadia_kalaba_full_rank(M, Q, A, b):
    """UKFE for full-row-rank A: a + M^-1 A^T (A M^-1 A^T)^-1 (b - A a), an m x m solve."""
    a = jnp.linalg.solve(M, Q)
    MiAT = jnp.linalg.solve(M, A.T)
    return a + MiAT @ jnp.linalg.solve(A @ MiAT, b - A @ a)


def nominal_constraint_force(A, b, mbar, h):
    """tau1 of eq. (15) for full-row-rank A and diagonal M_bar: an m x m solve, no pseudo-inverse.

    tau1 = A^T (A M^-1 A^T)^-1 [b + A M^-1 h], h = C_bar q_dot + G_bar: the force that makes the
    nominal plant M_bar q_ddot + h = tau satisfy A q_ddot = b (the UKFE with Q = -h).
    Args: A (m, n); b (m,); mbar (n,) diagonal of M_bar; h (n,).
    """
    AMi = A / mbar
    return mv(A.T, solve_small(mv(AMi, A), b + mv(AMi, h)))


def robust_map(A, mbar, Omega, v):
    """W v = M_bar A^T (A A^T)^-1 Omega^-1 v, the common factor of eqs. (22) and (26) (Omega scalar)."""
    return mbar * mv(A.T, solve_small(mv(A, A), v / Omega))
