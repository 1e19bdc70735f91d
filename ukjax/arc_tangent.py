"""The continuous ARC loop's field with its tangent written out (a custom_jvp), for reverse mode.

The primal is the loop's own code (loop.field_parts: the controller, the ideal actuator and the
plant, one law); only its derivative is written here, for the case the tuning gradient runs:
adaptive robust control (eqs. 15, 22, 26-29, Gamma_tilde of eq. 51 or 50) on a planar servo
constraint (trajectory.PLANAR), the ideal actuator and the true plant (eqs. 5-7). JAX transposes
this tangent for reverse mode, and it transposes into fewer operations than the tangent JAX
derives from the stages: ``tune``'s checkpointed reverse-mode step 2-16% faster up to 16 plants
and 13-18% at 64-256 (benchmarks/RESULTS.md, issue 12's ninth round), with gradients equal to the
derived ones to 1e-10 over 1000 steps (tests/test_arc_tangent.py, which checks the tangent
against jax.jvp of the stages in random directions, the floors of every norm included). Forward
mode (jacfwd over six gains) ran 1.6-2.1x slower with it, so the rollout uses it only under
reverse mode's checkpoints (sim.rollout: remat_every > 0).

Every input has its tangent, the plant's and the time's (path derivatives by jax.jvp) included,
so the JVP is exact in any direction, not only the gains'.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import robot
from .control import gamma_tilde
from .numerics import hypot_and_floor
from .trajectory import path_and_derivatives


def _sum(xs):
    return functools.reduce(lambda a, b: a + b, xs)


def _gamma_tilde_tangent(gamma, v, v_):
    """Tangent of control.gamma_tilde: eq. 51 (v + 1)^2, eq. 50 (v^2, v, 1)."""
    if gamma == "eq51":
        return (2.0 * (v + 1.0) * v_,)
    return (2.0 * v * v_, v_, jnp.zeros_like(v_))


def field_jvp(con, ctrl, parts, primals, tangents):
    """The JVP of ``parts(p, t, y) -> (dy, tau)`` (loop.field_parts for an ARC controller ``ctrl``
    on the planar constraint ``con``): returns (primal outputs, their tangents)."""
    p, t, y = primals
    pd, td, yd = tangents
    out = parts(p, t, y)
    dy, tau = out
    qdd = dy.q_dot
    q, qd, alpha = y.q, y.q_dot, y.ctrl
    q_, qd_, alpha_ = yd.q, yd.q_dot, yd.ctrl
    # the path and m(t) = m + dm sin t along t (t's tangent is zero in a rollout, but exact anyway)
    (xd, xv, xa), (xd_, xv_, xa_) = jax.jvp(lambda s: path_and_derivatives(con.path, s), (t,), (td,))
    st, st_ = jax.jvp(jnp.sin, (t,), (td,))
    m, m_, Om, Om_, lam, lam_ = p.m, pd.m, p.Omega, pd.Omega, p.lam, pd.lam
    # Upsilon = q_dot - (xd_dot - lam (q - x_d)), b = xd_ddot - lam (q_dot - xd_dot) (planar terms)
    e = tuple(q[i] - xd[i] for i in range(2))
    e_ = tuple(q_[i] - xd_[i] for i in range(2))
    ups = tuple(qd[i] - (xv[i] - lam * e[i]) for i in range(2))
    ups_ = tuple(qd_[i] - xv_[i] + lam_ * e[i] + lam * e_[i] for i in range(2))
    dv = tuple(qd[i] - xv[i] for i in range(2))
    b = tuple(xa[i] - lam * dv[i] for i in range(2))
    b_ = tuple(xa_[i] - lam_ * dv[i] - lam * (qd_[i] - xv_[i]) for i in range(2))
    # Gamma = alpha . Gamma_tilde(||q_dot||)
    v, v_small = hypot_and_floor(*qd)
    v_ = jnp.where(v_small, 0.0, _sum([qd[i] * qd_[i] for i in range(3)]) / jnp.where(v_small, 1.0, v))
    gt = gamma_tilde(qd, ctrl.gamma)
    gt_ = _gamma_tilde_tangent(ctrl.gamma, v, v_)
    Gam = _sum([a * g for a, g in zip(alpha, gt)])
    Gam_ = _sum([a_ * g + a * g_ for a, a_, g, g_ in zip(alpha, alpha_, gt, gt_)])
    # tau = tau1 + tau2 + tau3 (X, Y; 0 for theta): m b + h + (m / Omega) (-k_c Upsilon + gain sigma)
    r = m / Om
    r_ = (m_ - r * Om_) / Om
    sig = tuple(Gam * u for u in ups)
    sig_ = tuple(Gam_ * ups[i] + Gam * ups_[i] for i in range(2))
    ns, s_small = hypot_and_floor(*sig, min_norm=p.eps)
    ns_ = jnp.where(s_small, pd.eps, (sig[0] * sig_[0] + sig[1] * sig_[1]) / ns)
    gain = -Gam / ns
    gain_ = -(Gam_ + gain * ns_) / ns
    d = 1.5 * p.T2  # C_bar q_dot = (3 T2 / 2) q_dot on X, Y
    tau_ = tuple(m_ * b[i] + m * b_[i] + 1.5 * pd.T2 * qd[i] + d * qd_[i]
                 + r_ * (-p.k_c * ups[i] + gain * sig[i])
                 + r * (-pd.k_c * ups[i] - p.k_c * ups_[i] + gain_ * sig[i] + gain * sig_[i])
                 for i in range(2))
    # alpha_dot_i = k_a Gamma_tilde_i ||Upsilon|| - k_b alpha_i (eq. 29)
    un, u_small = hypot_and_floor(*ups)
    un_ = jnp.where(u_small, 0.0, (ups[0] * ups_[0] + ups[1] * ups_[1]) / jnp.where(u_small, 1.0, un))
    adot_ = tuple(pd.k_a * g * un + p.k_a * (g_ * un + g * un_) - pd.k_b * a - p.k_b * a_
                  for a, a_, g, g_ in zip(alpha, alpha_, gt, gt_))
    # plant: M(t) q_ddot = (1 + dT1) tau - C_true q_dot + f_ext, C_true = (3 T2' / 2) diag(1, 1, 2 L^2)
    k = 1.0 + p.dT1
    dt2 = 1.5 * ((1.0 + p.dT2) * p.T2)
    dt2_ = 1.5 * (pd.dT2 * p.T2 + (1.0 + p.dT2) * pd.T2)
    mt_ = m_ + pd.dm * st + p.dm * st_
    mt = robot.true_mass(p, t)
    f_ = (pd.fx, pd.fy)
    num_ = tuple(pd.dT1 * tau[i] + k * tau_[i] - dt2_ * qd[i] - dt2 * qd_[i] + f_[i] for i in range(2))
    L, L_ = p.L, pd.L
    c2_ = 2.0 * ((2.0 * L * L_) * dt2 * qd[2] + L * L * (dt2_ * qd[2] + dt2 * qd_[2]))
    qdd_ = ((num_[0] - qdd[0] * mt_) / mt, (num_[1] - qdd[1] * mt_) / mt,
            (pd.ftheta - c2_ - qdd[2] * pd.I) / p.I)
    zero = jnp.zeros_like(tau_[0])
    return out, (type(dy)(tuple(qd_), qdd_, adot_), (tau_[0], tau_[1], zero))


def applies(con, ctrl, saturation) -> bool:
    """Whether the written-out tangent covers this loop: ARC on a planar constraint, ideal actuator."""
    return saturation is None and con.planar and ctrl.gamma in ("eq51", "eq50")


def with_tangent(con, ctrl, parts):
    """``parts`` as a custom_jvp whose tangent is ``field_jvp``."""
    f = jax.custom_jvp(parts)
    f.defjvp(lambda primals, tangents: field_jvp(con, ctrl, parts, primals, tangents))
    return f
