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
so the JVP is exact in any direction, not only the gains'. Inputs without a tangent arrive as
symbolic zeros and their terms are never traced (a first run's trace 0.3 s shorter).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from . import robot
from .control import gamma_tilde
from .numerics import hypot_and_floor
from .trajectory import PLANAR, path_and_derivatives


def _sum(xs):
    return functools.reduce(lambda a, b: a + b, xs)


# Tangents are arrays, or None where JAX passes a symbolic zero (an input that is not
# differentiated: in reverse mode every plant field but the tuned gains, and the time). Terms of a
# None tangent are left out: never traced, never computed.
def _nz(x):
    return None if isinstance(x, SymbolicZero) else x


def _add(*xs):
    xs = [x for x in xs if x is not None]
    return _sum(xs) if xs else None


def _mul(c, x):
    return None if x is None else c * x


def _neg(x):
    return None if x is None else -x


def _div(x, c):
    return None if x is None else x / c


def _floored(small, x, on_floor=None):
    """A norm's tangent: on_floor where the floor applies (None: 0), else x (None: 0)."""
    if x is None and on_floor is None:
        return None
    return jnp.where(small, 0.0 if on_floor is None else on_floor, 0.0 if x is None else x)


def _gamma_tilde_tangent(gamma, v, v_):
    """Tangent of control.gamma_tilde: eq. 51 (v + 1)^2, eq. 50 (v^2, v, 1)."""
    if gamma == "eq51":
        return (_mul(2.0 * (v + 1.0), v_),)
    return (_mul(2.0 * v, v_), v_, None)


def field_jvp(con, ctrl, parts, primals, tangents):
    """The JVP of ``parts(p, t, y) -> (dy, tau)`` (loop.field_parts for an ARC controller ``ctrl``
    on the planar constraint ``con``): returns (primal outputs, their tangents). ``tangents`` may
    hold symbolic zeros (defjvp(symbolic_zeros=True))."""
    p, t, y = primals
    is_zero = lambda x: isinstance(x, SymbolicZero)  # noqa: E731
    pd = type(p)(*(_nz(x) for x in tangents[0]))
    td = _nz(tangents[1])
    yd = jax.tree.map(_nz, tangents[2], is_leaf=is_zero)
    out = parts(p, t, y)
    dy, tau = out
    qdd = dy.q_dot
    q, qd, alpha = y.q, y.q_dot, y.ctrl
    q_, qd_, alpha_ = yd.q, yd.q_dot, yd.ctrl
    # the path and m(t) = m + dm sin t along t (t's tangent is zero in a rollout, but exact anyway)
    if td is None:
        xd, xv, xa = path_and_derivatives(con.path, t)
        xd_ = xv_ = xa_ = (None, None)
        st, st_ = jnp.sin(t), None
    else:
        (xd, xv, xa), (xd_, xv_, xa_) = jax.jvp(lambda s: path_and_derivatives(con.path, s), (t,), (td,))
        st, st_ = jax.jvp(jnp.sin, (t,), (td,))
    m, m_, Om, Om_, lam, lam_ = p.m, pd.m, p.Omega, pd.Omega, p.lam, pd.lam
    # Upsilon = q_dot - (xd_dot - lam (q - x_d)), b = xd_ddot - lam (q_dot - xd_dot) (planar terms)
    e = tuple(q[i] - xd[i] for i in range(2))
    e_ = tuple(_add(q_[i], _neg(xd_[i])) for i in range(2))
    ups_ = tuple(_add(qd_[i], _neg(xv_[i]), _mul(e[i], lam_), _mul(lam, e_[i])) for i in range(2))
    dv = tuple(qd[i] - xv[i] for i in range(2))
    # Upsilon and b as the law has them (the same ops: XLA merges them with the primal's)
    _, b, ups = PLANAR.terms(con, q, qd, t, p)
    b_ = tuple(_add(xa_[i], _neg(_mul(dv[i], lam_)), _neg(_mul(lam, _add(qd_[i], _neg(xv_[i])))))
               for i in range(2))
    # Gamma = alpha . Gamma_tilde(||q_dot||)
    v, v_small = hypot_and_floor(*qd)
    v_ = _floored(v_small, _div(_add(*[_mul(qd[i], qd_[i]) for i in range(3)]), jnp.where(v_small, 1.0, v)))
    gt = gamma_tilde(qd, ctrl.gamma)
    gt_ = _gamma_tilde_tangent(ctrl.gamma, v, v_)
    Gam = _sum([a * g for a, g in zip(alpha, gt)])
    Gam_ = _add(*[_add(_mul(g, a_), _mul(a, g_)) for a, a_, g, g_ in zip(alpha, alpha_, gt, gt_)])
    # tau = tau1 + tau2 + tau3 (X, Y; 0 for theta): m b + h + (m / Omega) (-k_c Upsilon + gain sigma)
    r = m / Om
    r_ = _div(_add(m_, _neg(_mul(r, Om_))), Om)
    sig = tuple(Gam * u for u in ups)
    sig_ = tuple(_add(_mul(ups[i], Gam_), _mul(Gam, ups_[i])) for i in range(2))
    ns, s_small = hypot_and_floor(*sig, min_norm=p.eps)
    ns_ = _floored(s_small, _div(_add(_mul(sig[0], sig_[0]), _mul(sig[1], sig_[1])), ns), pd.eps)
    gain = -Gam / ns
    gain_ = _neg(_div(_add(Gam_, _mul(gain, ns_)), ns))
    d = 1.5 * p.T2  # C_bar q_dot = (3 T2 / 2) q_dot on X, Y
    tau_ = tuple(_add(_mul(b[i], m_), _mul(m, b_[i]), _mul(1.5 * qd[i], pd.T2), _mul(d, qd_[i]),
                      None if r_ is None else r_ * (-p.k_c * ups[i] + gain * sig[i]),
                      _mul(r, _add(_neg(_mul(ups[i], pd.k_c)), _neg(_mul(p.k_c, ups_[i])),
                                   _mul(sig[i], gain_), _mul(gain, sig_[i]))))
                 for i in range(2))
    # alpha_dot_i = k_a Gamma_tilde_i ||Upsilon|| - k_b alpha_i (eq. 29)
    un, u_small = hypot_and_floor(*ups)
    un_ = _floored(u_small, _div(_add(_mul(ups[0], ups_[0]), _mul(ups[1], ups_[1])), jnp.where(u_small, 1.0, un)))
    adot_ = tuple(_add(_mul(g * un, pd.k_a), _mul(p.k_a, _add(_mul(un, g_), _mul(g, un_))),
                       _neg(_mul(a, pd.k_b)), _neg(_mul(p.k_b, a_)))
                  for a, a_, g, g_ in zip(alpha, alpha_, gt, gt_))
    # plant: M(t) q_ddot = (1 + dT1) tau - C_true q_dot + f_ext, C_true = (3 T2' / 2) diag(1, 1, 2 L^2)
    k = 1.0 + p.dT1
    dt2 = 1.5 * ((1.0 + p.dT2) * p.T2)
    dt2_ = _mul(1.5, _add(_mul(p.T2, pd.dT2), _mul(1.0 + p.dT2, pd.T2)))
    mt_ = _add(m_, _mul(st, pd.dm), _mul(p.dm, st_))
    mt = robot.true_mass(p, t)
    f_ = (pd.fx, pd.fy)
    num_ = tuple(_add(_mul(tau[i], pd.dT1), _mul(k, tau_[i]), _neg(_mul(qd[i], dt2_)), _neg(_mul(dt2, qd_[i])), f_[i])
                 for i in range(2))
    L = p.L
    c2_ = _mul(2.0, _add(_mul(2.0 * L * dt2 * qd[2], pd.L),
                         _mul(L * L, _add(_mul(qd[2], dt2_), _mul(dt2, qd_[2])))))
    qdd_ = (_div(_add(num_[0], _neg(_mul(qdd[0], mt_))), mt), _div(_add(num_[1], _neg(_mul(qdd[1], mt_))), mt),
            _div(_add(pd.ftheta, _neg(c2_), _neg(_mul(qdd[2], pd.I))), p.I))
    tan = (type(dy)(tuple(qd_), qdd_, adot_), (tau_[0], tau_[1], None))
    # what no input moves is an exact zero
    return out, jax.tree.map(lambda x, o: jnp.zeros_like(o) if x is None else x, tan, out,
                             is_leaf=lambda x: x is None)


def applies(con, ctrl, saturation) -> bool:
    """Whether the written-out tangent covers this loop: ARC on a planar constraint, ideal actuator."""
    return saturation is None and con.planar and ctrl.gamma in ("eq51", "eq50")


def with_tangent(con, ctrl, parts):
    """``parts`` as a custom_jvp whose tangent is ``field_jvp``."""
    f = jax.custom_jvp(parts)
    f.defjvp(lambda primals, tangents: field_jvp(con, ctrl, parts, primals, tangents), symbolic_zeros=True)
    return f
