"""A differential-drive robot as a System: two driven wheels, no lateral slip (nonholonomic).

q = (X, Y, theta); inputs: the right and left wheel voltages U_R, U_L. The wheels sit at +-b
from the centre on the axle; their ground speeds are V = J q_dot with
    J(theta) = [[cos, sin,  b],
                [cos, sin, -b]],
each motor pushes along the heading with F_i = T1 U_i - T2 V_i (the omni robot's motor model),
so the generalised force is J^T F = B U - T2 J^T J q_dot, B = T1 J^T (3 x 2: underactuated).
The wheels cannot slip sideways: A_s q_dot = 0 with A_s = [-sin, cos, 0], a structural
constraint the true plant keeps by its ideal constraint force (the Udwadia-Kalaba equation,
closed form below). The true mass is m + dm sin t, the true T1, T2 are T1 (1 + dT1), T2 (1 + dT2).

The controller knows M_bar = diag(m, m, I), h = T2 J^T J q_dot and B; it uses the input-level UK
law (control.py), which, for the shipped unicycle constraint (forward speed, no lateral speed,
yaw rate), acts on the forward and yaw rows (K's lateral row is zero: the structural
constraint keeps it).
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import paramtypes as P
from ..system import System, register

PLANT = {"m": 20.0, "dm": 0.2, "I": 0.8, "b": 0.2, "T1": 1.5, "T2": 5.0, "dT1": 0.0, "dT2": 0.0}
START = {"x0": 1.0, "y0": 0.5, "theta0": 0.0, "vx0": 0.3, "vy0": 0.0, "omega0": 0.6}
DiffDriveParams = P.make_params("DiffDriveParams", PLANT, START)
#: Default RK4 step [s]. The robot is light (the boundary-layer loop gain Gamma^2 / (eps Omega)
#: scales with M_bar): against solve_ivp over 2 s from the default start, dt = 1e-3 leaves the
#: wheel voltages 0.01 V (U_rms 0.2%) off, dt = 2.5e-4 4e-6 V (tests/test_systems.py).
DT = 2.5e-4

INFO = {
    "m": ("kg", "nominal mass (what the controller knows); the true mass is m + dm sin(t)"),
    "dm": ("kg", "amplitude of the true mass variation"),
    "I": ("kg m^2", "moment of inertia about the centre"),
    "b": ("m", "half the track: each wheel's distance from the centre"),
    "T1": ("N/V", "motor force per volt"),
    "T2": ("N s/m", "motor damping"),
    "dT1": ("-", "relative error of the true T1"),
    "dT2": ("-", "relative error of the true T2"),
    "U_max": ("V", "per-wheel voltage limit; inf (JSON null): no limit"),
    "x0": ("m", "initial X"), "y0": ("m", "initial Y"), "theta0": ("rad", "initial heading"),
    "vx0": ("m/s", "initial X velocity"), "vy0": ("m/s", "initial Y velocity (no slip: vx0 tan(theta0))"),
    "omega0": ("rad/s", "initial yaw rate"),
}


def _sc(q):
    return jnp.sin(q[2]), jnp.cos(q[2])


def _damping(q, q_dot, b, T2):
    """T2 J^T J q_dot: J q_dot = (f + b w, f - b w), f = c x_dot + s y_dot."""
    s, c = _sc(q)
    f = c * q_dot[0] + s * q_dot[1]
    w = b * q_dot[2]
    return 2.0 * T2 * c * f, 2.0 * T2 * s * f, 2.0 * T2 * b * w


def nominal(p, q, q_dot):
    return (p.m, p.m, p.I), _damping(q, q_dot, p.b, p.T2)


def to_inputs(p, q, tau, aux=None):
    """U = B^+ tau = (J J^T)^-1 J tau / T1: u_R,L = ((c tau_x + s tau_y) / 2 +- tau_theta / (2 b)) / T1."""
    s, c = _sc(q)
    f = 0.5 * (c * tau[0] + s * tau[1])
    g = tau[2] / (2.0 * p.b)
    return (f + g) / p.T1, (f - g) / p.T1


def force(p, q, u, aux=None):
    """The true motors' generalised force T1_true J^T U."""
    s, c = _sc(q)
    k = (1.0 + p.dT1) * p.T1
    total, diff = u[0] + u[1], u[0] - u[1]
    return k * c * total, k * s * total, k * p.b * diff


def ideal_force(p, q, tau):
    return force(p, q, to_inputs(p, q, tau))


def acceleration(p, t, q, q_dot, F):
    """The true q_ddot: M(t) q_ddot = F - T2_true J^T J q_dot + A_s^T lambda, A_s q_ddot = b_s.

    With A_s = [-s, c, 0], A_s M^-1 A_s^T = 1 / m(t) and b_s = theta_dot (c x_dot + s y_dot)
    (from d/dt (A_s q_dot) = 0), the Udwadia-Kalaba equation gives
    q_ddot = a + (-s, c, 0) (b_s - A_s a), a = M(t)^-1 Q."""
    s, c = _sc(q)
    d = _damping(q, q_dot, p.b, (1.0 + p.dT2) * p.T2)
    mt = p.m + p.dm * jnp.sin(t)
    ax, ay, ath = (F[0] - d[0]) / mt, (F[1] - d[1]) / mt, (F[2] - d[2]) / p.I
    bs = q_dot[2] * (c * q_dot[0] + s * q_dot[1])
    r = bs - (-s * ax + c * ay)
    return ax - s * r, ay + c * r, ath


def input_matrix(p, q):
    """B = T1 J^T (3 x 2)."""
    s, c = _sc(q)
    return p.T1 * jnp.stack([jnp.stack([c, c]), jnp.stack([s, s]), jnp.stack([p.b + 0 * c, -p.b + 0 * c])])


def validate(p):
    if not abs(p.dm) < p.m:
        raise ValueError(f"|dm| must be < m so the true mass stays positive, got dm={p.dm}, m={p.m}")
    for f in ("b",):
        if not getattr(p, f) > 0:
            raise ValueError(f"parameter {f} must be > 0, got {getattr(p, f)}")
    if not (p.dT1 > -1 and p.dT2 > -1):
        raise ValueError("dT1 and dT2 must be > -1 (true T1, T2 positive)")


DIFFDRIVE = register(System(
    name="diffdrive",
    description="a differential-drive robot (3 coordinates, 2 wheel voltages, no lateral slip)",
    coords=("X", "Y", "theta"), inputs=("R", "L"), input_unit="V", errors=("x", "y"),
    params=DiffDriveParams, info=INFO,
    start=(("x0", "y0", "theta0"), ("vx0", "vy0", "omega0")),
    trajectories=("unicycle",), default_dt={"unicycle": DT}, initial_state={"unicycle": dict(START)},
    nominal=nominal, acceleration=acceleration, to_inputs=to_inputs, force=force,
    ideal_force=ideal_force, input_matrix=input_matrix, sampled=(("dm", "mass"), ("dT1", "rel"), ("dT2", "rel"), ("x0", "pos"), ("y0", "pos")),
    validate=validate,
))
