"""Gradient-safe elementary functions: every norm, sqrt and division of the model goes here.

The gradient of ||x|| (or sqrt(x)) at zero is NaN/inf in plain JAX. The double-where trick masks
the input before the singular operation and the output after it, so both the value and the
gradient are finite (the gradient at exactly zero is the subgradient 0).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def safe_norm(x, axis=None, keepdims=False, min_norm=0.0):
    """Euclidean norm with a finite gradient at x = 0.

    Args:
      x: array.
      axis, keepdims: as in jnp.linalg.norm.
      min_norm: values below this are returned as ``min_norm`` (gradient 0 there).
    Returns:
      max(||x||, min_norm); its gradient at x = 0 is 0.
    """
    sq = jnp.sum(jnp.square(x), axis=axis, keepdims=keepdims)
    tiny = jnp.asarray(jnp.finfo(sq.dtype).tiny, sq.dtype)
    floor = jnp.maximum(jnp.asarray(min_norm, sq.dtype) ** 2, tiny)
    small = sq <= floor
    safe_sq = jnp.where(small, jnp.ones_like(sq), sq)
    return jnp.where(small, jnp.asarray(min_norm, sq.dtype), jnp.sqrt(safe_sq))


def safe_hypot(*xs, min_norm=0.0):
    """max(sqrt(sum x_i^2), min_norm) of scalars (or same-shape arrays), gradient 0 at zero.

    The scalar form of ``safe_norm`` for the structure-of-arrays hot path: under vmap each x_i
    is one (batch,) array and everything stays elementwise.
    """
    return hypot_and_floor(*xs, min_norm=min_norm)[0]


def hypot_and_floor(*xs, min_norm=0.0):
    """(safe_hypot(*xs, min_norm=min_norm), floored): floored is where the value is min_norm
    (sum x_i^2 <= max(min_norm^2, tiny)), so a hand-written tangent can take the same branch."""
    sq = sum(x * x for x in xs)
    tiny = jnp.asarray(jnp.finfo(sq.dtype).tiny, sq.dtype)
    small = sq <= jnp.maximum(jnp.asarray(min_norm, sq.dtype) ** 2, tiny)
    return jnp.where(small, jnp.asarray(min_norm, sq.dtype), jnp.sqrt(jnp.where(small, 1.0, sq))), small


def safe_sqrt(x):
    """sqrt(max(x, 0)) with a finite (zero) gradient at x <= 0."""
    small = x <= 0
    safe_x = jnp.where(small, jnp.ones_like(x), x)
    return jnp.where(small, jnp.zeros_like(x), jnp.sqrt(safe_x))


def safe_div(num, den, fallback=0.0):
    """num / den where den != 0, else ``fallback``; finite gradients on both branches."""
    zero = den == 0
    safe_den = jnp.where(zero, jnp.ones_like(den), den)
    return jnp.where(zero, jnp.asarray(fallback, jnp.result_type(num, den)), num / safe_den)


def mv(A, x):
    """A @ x for small matrices as an elementwise product and a sum.

    Under vmap this stays a fusible elementwise expression instead of a batched dot_general,
    which XLA:CPU runs far slower for 2x3 and 3x3 operands.
    """
    return jnp.sum(A * x[..., None, :], axis=-1)


def solve_small(S, r):
    """Solve S x = r for a small square S (closed-form adjugate for n <= 3, LU otherwise)."""
    n = S.shape[-1]
    if n == 1:
        return r / S[..., 0, :]
    if n == 2:
        a, b, c, d = S[0, 0], S[0, 1], S[1, 0], S[1, 1]
        det = a * d - b * c
        return jnp.stack([d * r[0] - b * r[1], a * r[1] - c * r[0]]) / det
    if n == 3:
        cof = jnp.stack([jnp.cross(S[1], S[2]), jnp.cross(S[2], S[0]), jnp.cross(S[0], S[1])])
        det = jnp.dot(S[0], cof[0])
        return jnp.sum(cof * r[:, None], axis=0) / det
    return jnp.linalg.solve(S, r)


# fdlibm's minimax kernels for sin and cos on [-pi/4, pi/4] and a 3-part Cody-Waite pi/2
_SIN = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
        2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_COS = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
        -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
_PIO2 = (1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624871116645580e-21)


def _horner(z, coefs):
    acc = coefs[-1]
    for c in coefs[-2::-1]:
        acc = c + z * acc
    return acc


def _sincos_poly(x):
    k = jnp.round(x * (2.0 / math.pi))
    r = ((x - k * _PIO2[0]) - k * _PIO2[1]) - k * _PIO2[2]
    z = r * r
    s = r + r * z * _horner(z, _SIN)
    c = 1.0 - 0.5 * z + z * z * _horner(z, _COS)
    n = jnp.bitwise_and(k.astype(jnp.int64), 3)
    sin = jnp.where(n == 0, s, jnp.where(n == 1, c, jnp.where(n == 2, -s, -c)))
    cos = jnp.where(n == 0, c, jnp.where(n == 1, -s, jnp.where(n == 2, -c, s)))
    return sin, cos


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x) from one range reduction and two short polynomials, all elementwise.

    XLA:CPU lowers float64 sin and cos to scalar libm calls; this form vectorises (see
    xla.py's header). Within 2 ulp of libm for |x| < 1e6 (a larger angle means the rollout has
    diverged). float32 and lower use jnp.sin, jnp.cos. ``computed_once`` is what keeps XLA from
    recomputing the polynomials inside every consumer, where that matters.
    Derivatives: d sin = cos dx, d cos = -sin dx (custom_jvp), any order.
    """
    x = jnp.asarray(x)
    if x.dtype != jnp.float64:
        return jnp.sin(x), jnp.cos(x)
    return _sincos_poly(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def computed_once(values: tuple, like) -> tuple:
    """``values`` (a tuple of arrays), materialised once instead of recomputed in each consumer.

    XLA:CPU duplicates cheap elementwise producers (the sin/cos polynomials, the noise hash)
    into every fused kernel that reads them, and lax.optimization_barrier does not stop it there
    (it is expanded before fusion). A division is "expensive" to XLA, so it is never duplicated:
    each value is divided by an exact 1 that XLA cannot fold (like * 0 + 1, with ``like`` finite
    wherever the values are; elsewhere both are NaN already). x / 1 = x, so no number changes.
    Where it pays and by how much: ukjax/xla.py's header (3).
    """
    one = like * 0.0 + 1.0
    return tuple(v / one for v in values)
