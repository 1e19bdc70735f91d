"""Controllers as pure (init, apply) pairs: Udwadia-Kalaba adaptive robust control (ARC, paper
eqs. 15, 22, 25-29, 50-51) and the PID baseline.

A ``Controller`` is a NamedTuple of pure functions, optax-style:
  init(p) -> state                                   the controller's own state pytree
  apply(p, state, t, meas) -> (tau, state_dot)        generalised force [N, N, N m] and d state/dt
  adaptive(p, state) -> tuple                         alpha_tilde for the metrics (Fig. 7)
``meas`` is the Measurement the controller sees. The nominal model is what the controller
knows: M_bar = diag(m, m, I), C_bar = T2 J^T J, G_bar = 0. Everything is on components (tuples
of scalars): under vmap each is one (batch,) array. There is one ARC law; a constraint's
closed-form geometry (trajectory.PLANAR) specialises its matrices, not the law.
"""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax.numpy as jnp

from . import robot
from . import trajectory as traj
from .numerics import safe_hypot
from .trajectory import path_and_derivatives


class Controller(NamedTuple):
    """A controller as pure functions (see the module docstring)."""
    init: Callable
    apply: Callable
    adaptive: Callable


class Measurement(NamedTuple):
    """What a controller reads: q = (X, Y, theta), q_dot (3-tuples)."""
    q: tuple
    q_dot: tuple


def _add(*forces):
    return tuple(functools.reduce(lambda a, b: a + b, fs) for fs in zip(*forces))


def _scale(k, v):
    return tuple(k * vi for vi in v)


def gamma_tilde(q_dot, gamma: str) -> tuple:
    """Gamma_tilde: eq. (51) ('eq51': ((||q_dot|| + 1)^2,)) or eq. (50) ('eq50': (||q_dot||^2, ||q_dot||, 1))."""
    v = safe_hypot(*q_dot)
    if gamma == "eq51":
        return ((v + 1.0) ** 2,)
    if gamma == "eq50":
        return (v * v, v, jnp.ones_like(v))
    raise ValueError(f"unknown gamma {gamma!r}; use 'eq51' or 'eq50'")


def tau1(con, K, mbar, h) -> tuple:
    """Nominal UK control of eq. (15): A^T (A M_bar^-1 A^T)^-1 [b + A M_bar^-1 (C_bar q_dot + G_bar)]."""
    return traj.geometry(con).tau1(K, mbar, h)


def tau2(con, K, mbar, p) -> tuple:
    """Feedback of eq. (22): -k_c W Upsilon, W = M_bar A^T (A A^T)^-1 Omega^-1."""
    return traj.geometry(con).W(K, mbar, p.Omega, _scale(-p.k_c, K.ups))


def tau3(con, K, mbar, p, Gamma) -> tuple:
    """Robust term of eqs. (26)-(28): -W mu(sigma) Gamma, sigma = Upsilon Gamma,
    mu sigma = sigma / max(||sigma||, eps) (continuous; docs/model.md)."""
    sigma = _scale(Gamma, K.ups)
    gain = -Gamma / safe_hypot(*sigma, min_norm=p.eps)
    return traj.geometry(con).W(K, mbar, p.Omega, _scale(gain, sigma))


def leakage_law(p, alpha, gt, ups) -> tuple:
    """Adaptive law of eq. (29): alpha_dot = k_a Gamma_tilde ||Upsilon|| - k_b alpha."""
    un = safe_hypot(*ups)
    return tuple(p.k_a * g * un - p.k_b * a for a, g in zip(alpha, gt))


def arc_law(con, gamma, p, alpha, t, meas: Measurement):
    """tau = tau1 + tau2 + tau3 (eq. 25) and alpha_dot (eq. 29) at one instant.

    Gamma = alpha . Gamma_tilde (eqs. 50/51). Returns (tau 3-tuple, alpha_dot tuple, Upsilon tuple).
    """
    mbar = robot.nominal_mass(p)
    K = traj.geometry(con).terms(con, meas.q, meas.q_dot, t, p)
    h = robot.damping_force(meas.q_dot, p.L, p.T2)  # C_bar q_dot + G_bar, G_bar = 0
    gt = gamma_tilde(meas.q_dot, gamma)
    Gamma = functools.reduce(lambda a, b: a + b, [a * g for a, g in zip(alpha, gt)])
    tau = _add(tau1(con, K, mbar, h), tau2(con, K, mbar, p), tau3(con, K, mbar, p, Gamma))
    return tau, leakage_law(p, alpha, gt, K.ups), K.ups


def arc_controller(con, gamma: str = "eq51") -> Controller:
    """Adaptive robust control as an (init, apply) pair; its state is alpha_tilde (1 or 3 components)."""
    n_alpha = 1 if gamma == "eq51" else 3

    def init(p):
        return (p.alpha0 + jnp.zeros_like(p.x0),) * n_alpha

    def apply(p, alpha, t, meas):
        tau, alpha_dot, _ = arc_law(con, gamma, p, alpha, t, meas)
        return tau, alpha_dot

    return Controller(init, apply, lambda p, alpha: alpha)


def pid_controller(con) -> Controller:
    """Task-space PID as an (init, apply) pair: tau = M_bar (Kp e + Ki z + Kd e_dot), z_dot = e.

    e = (x_d - X, y_d - Y, theta0 - theta): the path in the plane, heading held at theta0.
    Gains are normalised by the nominal inertia, so Kp [1/s^2], Ki [1/s^3], Kd [1/s] act alike
    on all three axes. The derivative term uses the measured velocity. The state is z (3 components).
    Not adaptive: ``adaptive`` reports the constant alpha0, as the metrics have always done.
    """
    def init(p):
        zero = jnp.zeros_like(p.x0)
        return (zero, zero, zero)

    def apply(p, z, t, meas):
        x_d, xd_dot, _ = path_and_derivatives(con.path, t)
        q, q_dot = meas.q, meas.q_dot
        e = (x_d[0] - q[0], x_d[1] - q[1], p.theta0 - q[2])
        e_dot = (xd_dot[0] - q_dot[0], xd_dot[1] - q_dot[1], -q_dot[2])
        mbar = robot.nominal_mass(p)
        tau = tuple(mi * (p.Kp * ei + p.Ki * zi + p.Kd * di) for mi, ei, zi, di in zip(mbar, e, z, e_dot))
        return tau, e

    return Controller(init, apply, lambda p, z: (p.alpha0 + jnp.zeros_like(z[0]),))


def make(con, kind: str, gamma: str = "eq51") -> Controller:
    """The controller named ``kind`` ('arc' or 'pid') for constraint ``con``."""
    if kind == "arc":
        return arc_controller(con, gamma)
    if kind == "pid":
        return pid_controller(con)
    raise ValueError(f"unknown controller {kind!r}; known: arc, pid")


def arc(p, con, gamma, t, q, q_dot, alpha):
    """``arc_law`` on (3,) arrays: (tau (3,), alpha_dot (k,), Upsilon (m,)) as arrays.

    For analysis code (bounds.py, tests) that works with vectors; the closed loop uses the
    component form.
    """
    meas = Measurement(tuple(q[i] for i in range(3)), tuple(q_dot[i] for i in range(3)))
    alpha = tuple(alpha[i] for i in range(alpha.shape[0]))
    tau, alpha_dot, ups = arc_law(con, gamma, p, alpha, t, meas)
    return jnp.stack(tau), jnp.stack(alpha_dot), jnp.stack(ups)
