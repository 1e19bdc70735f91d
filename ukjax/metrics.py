"""The Table-2 metrics as an observer of the rollout (init / update / finalize).

Trapezoidal rule on the step grid with t = 0 included (NOTES.md):
  e_x_rms = sqrt(int e_x^2 dt / T), likewise e_y_rms; e_rms = sqrt(e_x_rms^2 + e_y_rms^2);
  U_i_rms = sqrt(int U_i^2 dt / T); e_max = max ||e|| and
  e_ss_rms = sqrt(int_{t_s}^T ||e||^2 dt / (T - t_s)) over t >= t_s; U_peak = max |U_i| over the
  grid and the wheels (RMS hides start-up spikes); alpha_max = max alpha_tilde.
The objective J is computed from these outside the rollout (objective.py).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .integrate import Observer
from .numerics import safe_div, safe_hypot, safe_sqrt

METRIC_NAMES = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max",
                "U_A_rms", "U_B_rms", "U_C_rms", "U_peak", "alpha_max", "diverged")


class GridPoint(NamedTuple):
    """What the metrics see at a grid point: the tracking error, the wheel voltages, alpha_tilde."""
    e: tuple        # (e_x, e_y) [m]
    U: tuple        # (U_A, U_B, U_C) [V]
    alpha: tuple    # alpha_tilde components [-]


class Acc(NamedTuple):
    """Metric accumulators (trapezoidal sums and running maxima)."""
    ex2: jax.Array      # integral of e_x^2
    ey2: jax.Array      # integral of e_y^2
    u2: tuple           # integrals of U_A^2, U_B^2, U_C^2
    ess2: jax.Array     # integral of ||e||^2 over t >= t_s
    e_max: jax.Array    # max ||e|| over t >= t_s
    alpha_max: jax.Array
    u_peak: jax.Array


def settle_index(t_s, h):
    """First grid index k with k h >= t_s (a tolerance of 1e-6 steps absorbs rounding)."""
    return jnp.ceil(t_s / h - 1e-6)


def table2(p, h: float) -> Observer:
    """The Table-2 observer for parameters p (t_s, alpha0) and step h [s].

    update(acc, k, t, y, g: GridPoint, last) adds grid point k; finalize(acc, n, h) -> metrics
    dict (METRIC_NAMES but 'diverged', which the rollout adds from its result code).
    """
    zero = jnp.zeros_like(p.x0)

    def init():
        return Acc(zero, zero, (zero, zero, zero), zero, zero, p.alpha0 + zero, zero)

    def update(acc: Acc, k, t, y, g: GridPoint, last):
        ex, ey = g.e
        en = safe_hypot(ex, ey)
        ks = settle_index(p.t_s, h)
        kf = k.astype(ex.dtype)
        w = jnp.where((k == 0) | last, 0.5 * h, h)
        in_ss = kf >= ks
        w_ss = jnp.where(in_ss, jnp.where((kf == ks) | last, 0.5 * h, h), 0.0)
        return Acc(
            ex2=acc.ex2 + w * ex * ex,
            ey2=acc.ey2 + w * ey * ey,
            u2=tuple(s + w * u * u for s, u in zip(acc.u2, g.U)),
            ess2=acc.ess2 + w_ss * en * en,
            e_max=jnp.where(in_ss, jnp.maximum(acc.e_max, en), acc.e_max),
            alpha_max=jnp.maximum(acc.alpha_max, functools.reduce(jnp.maximum, g.alpha)),
            u_peak=jnp.maximum(acc.u_peak, functools.reduce(jnp.maximum, [jnp.abs(u) for u in g.U])),
        )

    def finalize(acc: Acc, n: int, h: float) -> dict:
        T = n * h
        t_ss = (n - settle_index(p.t_s, h)) * h
        ex, ey = safe_sqrt(acc.ex2 / T), safe_sqrt(acc.ey2 / T)
        u = [safe_sqrt(a / T) for a in acc.u2]
        return {
            "e_x_rms": ex, "e_y_rms": ey, "e_rms": safe_sqrt(ex ** 2 + ey ** 2),
            "e_ss_rms": safe_sqrt(safe_div(acc.ess2, t_ss)), "e_max": acc.e_max,
            "U_A_rms": u[0], "U_B_rms": u[1], "U_C_rms": u[2], "U_peak": acc.u_peak,
            "alpha_max": acc.alpha_max,
        }

    return Observer(init, update, finalize)
