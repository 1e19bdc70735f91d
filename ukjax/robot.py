"""Three-wheeled omnidirectional robot (paper Sec. II, eqs. 1-7, made consistent as in docs/model.md).

q = (X, Y, theta). Wheel speeds V = J(theta) q_dot (eq. 3); motor force F = T1 U - T2 V (eq. 4);
generalised force J^T F, so  M q_ddot + T2 J^T J q_dot = T1 J^T U  (eq. 7 with G = 0).

The closed loop works on components (structure of arrays): q, q_dot, forces and voltages are
3-tuples of scalars, so that under vmap each one is a (batch,) array that XLA fuses. The
functions below also accept (3,) arrays (anything indexable by 0, 1, 2) and return tuples.
"""
from __future__ import annotations

import jax.numpy as jnp

from .numerics import sincos

PHI = jnp.pi / 3  # angle phi of eq. (2): 120 degree wheel spacing


def _shifted(s, c):
    """sin and cos of theta -+ phi from s = sin(theta), c = cos(theta) (angle-sum identities)."""
    cphi, sphi = 0.5, 0.8660254037844386  # cos(pi/3), sin(pi/3)
    return s * cphi - c * sphi, c * cphi + s * sphi, s * cphi + c * sphi, c * cphi - s * sphi


def wheel_jacobian(theta, L):
    """J(theta) of eq. (3): wheel speeds V = J q_dot. Shape (3, 3); rows are wheels A, B, C.

    sin(theta -+ phi) and cos(theta -+ phi) come from sin(theta), cos(theta) by the angle-sum
    identities: two transcendental evaluations instead of six.
    """
    s, c = jnp.sin(theta), jnp.cos(theta)
    sm, cm, sp, cp = _shifted(s, c)
    L = jnp.broadcast_to(L, s.shape)
    return jnp.stack([
        jnp.stack([-s, c, L]),
        jnp.stack([sm, -cm, L]),
        jnp.stack([sp, -cp, L]),
    ])


def mass_matrix(m, I):
    """M = diag(m, m, I) of eq. (7) [kg, kg, kg m^2]."""
    return jnp.diag(jnp.stack([m, m, jnp.broadcast_to(I, jnp.shape(m))]))


def nominal_mass(p):
    """Diagonal of M_bar = diag(m, m, I), what the controller knows (eq. 8) [kg, kg, kg m^2]."""
    return (p.m, p.m, p.I)


def true_mass(p, t):
    """True mass m(t) = m + dm sin t [kg] (Sec. IV: m_bar = 60, m_tilde = 0.5 sin t)."""
    return p.m + p.dm * jnp.sin(t)


def damping_matrix(theta, L, T2):
    """C of eq. (7): T2 J^T J = (3 T2 / 2) diag(1, 1, 2 L^2) [N s/m]; C q_dot is the damping force."""
    J = wheel_jacobian(theta, L)
    return T2 * (J.T @ J)


def damping_force(q_dot, L, T2):
    """C q_dot = T2 J^T J q_dot in closed form: (3 T2 / 2) diag(1, 1, 2 L^2) q_dot (eq. 7, phi = pi/3)."""
    d = 1.5 * T2
    return (d * q_dot[0], d * q_dot[1], 2.0 * L * L * d * q_dot[2])


def input_matrix(theta, L, T1):
    """B = T1 J^T of eq. (7): generalised force tau = B U for wheel voltages U [N/V]."""
    return T1 * wheel_jacobian(theta, L).T


def voltages(tau, theta, L, T1, sc=None):
    """Wheel voltages U = (T1 J^T)^-1 tau that produce the generalised force tau [V].

    Closed form: (T1 J^T)^-1 = J (J^T J)^-1 / T1 with J^T J = diag(3/2, 3/2, 3 L^2), so
    U = J(theta) diag(2/3, 2/3, 1/(3 L^2)) tau / T1. Returns (U_A, U_B, U_C).
    sc: (sin theta, cos theta) if the caller has them (a stage that also needs motor_force).
    """
    s, c = sincos(theta) if sc is None else sc  # vectorised: libm sin/cos were 30% of the step
    sm, cm, sp, cp = _shifted(s, c)
    gx, gy, gth = tau[0] / (1.5 * T1), tau[1] / (1.5 * T1), L * tau[2] / (3.0 * L * L * T1)
    return (-s * gx + c * gy + gth, sm * gx - cm * gy + gth, sp * gx - cp * gy + gth)


def motor_force(p, theta, U, sc=None):
    """Generalised force of the true motors, T1_true J(theta)^T U (eqs. 4, 7) [N, N, N m].

    sc: (sin theta, cos theta) if the caller has them; else computed here without a fusion
    barrier (this runs inside every RK4 stage of a limited or sampled loop).
    """
    s, c = sincos(theta) if sc is None else sc
    sm, cm, sp, cp = _shifted(s, c)
    k = (1.0 + p.dT1) * p.T1
    return (k * (-s * U[0] + sm * U[1] + sp * U[2]),
            k * (c * U[0] - cm * U[1] - cp * U[2]),
            k * p.L * (U[0] + U[1] + U[2]))


def ideal_motor_force(p, tau):
    """``motor_force`` for U = voltages(tau) at the same heading, exactly: (1 + dT1) tau.

    T1_true J^T (T1 J^T)^-1 tau = (1 + dT1) tau, so an unlimited actuator needs neither J(theta)
    nor U between grid points.
    """
    k = 1.0 + p.dT1
    return (k * tau[0], k * tau[1], k * tau[2])


def plant_acceleration(p, t, q_dot, force):
    """True plant q_ddot at time t (eqs. 5-7): M(t) q_ddot = force - C_true q_dot + f_ext.

    Args:
      p: Params; t: time [s]; q_dot: (X_dot, Y_dot, theta_dot);
      force: the motors' generalised force T1_true J^T U (``motor_force``) [N, N, N m].
    M(t) = diag(m(t), m(t), I) with m(t) = m + dm sin t; the true T2 is T2 (1 + dT2);
    (fx, fy, ftheta) is a constant external generalised force. Returns a 3-tuple.
    """
    cx, cy, cth = damping_force(q_dot, p.L, (1.0 + p.dT2) * p.T2)
    mt = true_mass(p, t)
    return ((force[0] - cx + p.fx) / mt, (force[1] - cy + p.fy) / mt, (force[2] - cth + p.ftheta) / p.I)
