"""The paper's three-wheeled omnidirectional robot as a System (its equations: ukjax/robot.py).

q = (X, Y, theta), three wheel voltages U_A, U_B, U_C; M = diag(m(t), m, I), C = T2 J^T J,
B = T1 J^T (square: fully actuated, so the paper's UK law is used as it is).
"""
from __future__ import annotations

from .. import paramtypes as P
from .. import robot
from ..numerics import computed_once, sincos
from ..system import System, register


#: The matrix forms the Theorem-1 analysis (bounds.py) reads, independent of the loop's closed forms.
damping_matrix = robot.damping_matrix
true_mass = robot.true_mass


def nominal(p, q, q_dot):
    """M_bar = diag(m, m, I) and h = C_bar q_dot = T2 J^T J q_dot (G_bar = 0): eq. (8)."""
    return robot.nominal_mass(p), robot.damping_force(q_dot, p.L, p.T2)


def acceleration(p, t, q, q_dot, force):
    return robot.plant_acceleration(p, t, q_dot, force)


def to_inputs(p, q, tau, aux=None):
    """U = (T1 J(theta)^T)^-1 tau [V]."""
    return robot.voltages(tau, q[2], p.L, p.T1, aux)


def force(p, q, u, aux=None):
    """T1_true J(theta)^T U [N, N, N m]."""
    return robot.motor_force(p, q[2], u, aux)


def ideal_force(p, q, tau):
    return robot.ideal_motor_force(p, tau)


def prepare(q):
    """sin and cos of the heading, computed once for the voltages and the motors' force."""
    return computed_once(sincos(q[2]), q[2])


OMNI = register(System(
    name="omni",
    description="the paper's three-wheeled omnidirectional robot (3 coordinates, 3 wheel voltages)",
    coords=("X", "Y", "theta"), inputs=("A", "B", "C"), input_unit="V", errors=("x", "y"),
    params=P.Params,
    info={f: P.PARAM_INFO[f] for f in P.OMNI_PLANT + P.OMNI_START},
    start=(("x0", "y0", "theta0"), ("vx0", "vy0", "omega0")),
    trajectories=("circle", "square", "unicycle"),
    default_dt=dict(P.DEFAULT_DT), initial_state=P.INITIAL_STATE,
    nominal=nominal, acceleration=acceleration, to_inputs=to_inputs, force=force,
    ideal_force=ideal_force, prepare=prepare, input_matrix=None,
    sampled=(("dm", "mass"), ("dT1", "rel"), ("dT2", "rel"), ("x0", "pos"), ("y0", "pos"),
             ("vx0", "vel"), ("vy0", "vel")),
))
