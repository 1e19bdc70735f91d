"""Two carts joined by a nonlinear spring, a force on the first only: an underactuated System.

q = (x1, x2) [m]; one input, the force F [N] on cart 1. The spring between the carts has a
linear and a cubic (Duffing) part, with a damper: with d = x1 - x2,
    m1(t) x1_ddot = F - (k d + k3 d^3 + c d_dot),    m2 x2_ddot = k d + k3 d^3 + c d_dot,
m1(t) = m1 + dm sin t, the true springs k (1 + dk), k3 (1 + dk). B = (1, 0)^T: two coordinates,
one input. The controller knows M_bar = diag(m1, m2) and h = C_bar q_dot + G_bar (the nominal
spring and damper forces) and uses the input-level UK law (K = A M_bar^-1 B).

The shipped servo constraint (``carts``) makes the sum s = x1 + x2 follow s_d(t) = 0.2 sin t:
A = [1, 1], c = s_d_dot - lam (s - s_d); K = 1 / m1, full rank. What is left, x2, is a damped
oscillator (stable zero dynamics), so the motion stays bounded.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import paramtypes as P
from .. import trajectory as traj
from ..system import System, register

PLANT = {"m1": 1.0, "m2": 0.5, "k": 20.0, "k3": 50.0, "c": 0.5, "dm": 0.1, "dk": 0.0}
START = {"x10": 0.05, "x20": -0.02, "v10": 0.0, "v20": 0.0}
CartsParams = P.make_params("CartsParams", PLANT, START)

INFO = {
    "m1": ("kg", "nominal mass of the driven cart (the true one is m1 + dm sin t)"),
    "m2": ("kg", "mass of the second cart"),
    "k": ("N/m", "linear spring between the carts (nominal; the true one is k (1 + dk))"),
    "k3": ("N/m^3", "cubic spring between the carts (nominal; the true one is k3 (1 + dk))"),
    "c": ("N s/m", "damper between the carts"),
    "dm": ("kg", "amplitude of the driven cart's true mass variation"),
    "dk": ("-", "relative error of the true springs"),
    "U_max": ("N", "force limit; inf (JSON null): no limit"),
    "x10": ("m", "initial x1"), "x20": ("m", "initial x2"),
    "v10": ("m/s", "initial x1 velocity"), "v20": ("m/s", "initial x2 velocity"),
}

#: the shipped constraint: s = x1 + BETA x2 follows s_d(t) = AMPLITUDE sin t
BETA, AMPLITUDE = 1.0, 0.2


def _coupling(p, q, q_dot, k, k3):
    d, dd = q[0] - q[1], q_dot[0] - q_dot[1]
    return k * d + k3 * d * d * d + p.c * dd


def nominal(p, q, q_dot):
    f = _coupling(p, q, q_dot, p.k, p.k3)
    return (p.m1, p.m2), (f, -f)


def to_inputs(p, q, tau, aux=None):
    return (tau[0],)


def force(p, q, u, aux=None):
    return (u[0], jnp.zeros_like(u[0]))


def ideal_force(p, q, tau):
    return force(p, q, to_inputs(p, q, tau))


def acceleration(p, t, q, q_dot, F):
    f = _coupling(p, q, q_dot, (1.0 + p.dk) * p.k, (1.0 + p.dk) * p.k3)
    m1 = p.m1 + p.dm * jnp.sin(t)
    return (F[0] - f) / m1, (F[1] + f) / p.m2


def input_matrix(p, q):
    one = jnp.ones_like(q[0])
    return jnp.stack([jnp.stack([one]), jnp.stack([0.0 * one])])


def validate(p):
    for f in ("m1", "m2", "k"):
        if not getattr(p, f) > 0:
            raise ValueError(f"parameter {f} must be > 0, got {getattr(p, f)}")
    for f in ("k3", "c"):
        if getattr(p, f) < 0:
            raise ValueError(f"parameter {f} must be >= 0, got {getattr(p, f)}")
    if not abs(p.dm) < p.m1:
        raise ValueError(f"|dm| must be < m1 so the true mass stays positive, got dm={p.dm}, m1={p.m1}")
    if not p.dk > -1:
        raise ValueError(f"dk must be > -1 (true springs positive), got {p.dk}")


def _path(t):
    return jnp.stack([AMPLITUDE * jnp.sin(t)])


def _A(q, t, p):
    return jnp.array([[1.0, BETA]], dtype=q.dtype)


def _c(q, t, p):
    s_d, s_d_dot = jax.jvp(_path, (t,), (jnp.ones_like(t),))
    return s_d_dot - p.lam * (q[0] + BETA * q[1] - s_d)


CARTS_CONSTRAINT = traj.register(traj.Constraint(
    "carts", _A, _c, _path, output=lambda q: (q[0] + BETA * q[1],)))
traj.BUILTIN["carts"] = CARTS_CONSTRAINT

CARTS = register(System(
    name="carts",
    description="two carts and a nonlinear spring, a force on one (2 coordinates, 1 input: underactuated)",
    coords=("x1", "x2"), inputs=("F",), input_unit="N", errors=("s",),
    params=CartsParams, info=INFO, start=(("x10", "x20"), ("v10", "v20")),
    trajectories=("carts",), default_dt={"carts": 1e-3}, initial_state={"carts": dict(START)},
    nominal=nominal, acceleration=acceleration, to_inputs=to_inputs, force=force,
    ideal_force=ideal_force, input_matrix=input_matrix, sampled=(("dm", "mass"), ("dk", "rel"), ("x10", "pos"), ("x20", "pos"), ("v10", "vel"), ("v20", "vel")),
    mass="m1", distribution={"dm_max": 0.2, "pos_half": 0.01, "vel_half": 0.01}, validate=validate,
))
