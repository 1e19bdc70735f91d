"""The actuator stage: the commanded wheel voltages, the per-wheel limit U_max, and the force the
motors then apply (issue 10).

    U_cmd = (T1 J(theta_meas)^T)^-1 tau          what the controller asks for (nominal map)
    U     = sat(U_cmd; U_max)                     hard: clip; smooth: a differentiable soft clip
    F     = (1 + dT1) T1 J(theta_true)^T U        the true motors, at the true heading

Without a limit and with continuous control the stage is not compiled in: F = (1 + dT1) tau
exactly (robot.ideal_motor_force) and the loop is the paper's, in numbers and in speed.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

#: Width of the smooth saturation's knee, as a fraction of U_max: sat(u) differs from the clip by
#: at most SMOOTH_WIDTH * ln 2 * U_max (at |u| = U_max) and by less than 1e-4 U_max beyond
#: |u| = U_max (1 +- 10 SMOOTH_WIDTH).
SMOOTH_WIDTH = 0.02


def _softplus(x):
    return jax.nn.softplus(x)


def saturate(U, U_max, kind: str = "hard"):
    """Per-wheel limit of a 3-tuple of voltages [V].

    hard: clip(U, -U_max, U_max) (U_max = inf leaves U unchanged).
    smooth: U - w softplus((U - U_max) / w) + w softplus((-U - U_max) / w), w = SMOOTH_WIDTH U_max:
      equal to the clip away from the knees, smooth (and with a useful gradient) through them.
    """
    if kind == "hard":
        return tuple(jnp.clip(u, -U_max, U_max) for u in U)
    if kind == "smooth":
        w = SMOOTH_WIDTH * U_max
        finite = jnp.isfinite(U_max)
        ws = jnp.where(finite, w, 1.0)
        Us = jnp.where(finite, U_max, 0.0)
        out = []
        for u in U:
            soft = u - ws * _softplus((u - Us) / ws) + ws * _softplus((-u - Us) / ws)
            out.append(jnp.where(finite, soft, u))
        return tuple(out)
    raise ValueError(f"unknown saturation {kind!r}; known: hard, smooth")


def saturated(U_cmd, U_max):
    """Whether any wheel's command exceeds the limit (a boolean scalar)."""
    return jnp.any(jnp.stack([jnp.abs(u) > U_max for u in U_cmd]), axis=0)


def excess2(U_cmd, U_max):
    """sum_i relu(|U_cmd,i| - U_max)^2 [V^2]: the command beyond the limit (a smooth penalty;
    sat_frac itself has zero gradient)."""
    big = jnp.isfinite(U_max)
    Us = jnp.where(big, U_max, 0.0)
    return sum(jnp.where(big, jnp.square(jnp.maximum(jnp.abs(u) - Us, 0.0)), 0.0) for u in U_cmd)
