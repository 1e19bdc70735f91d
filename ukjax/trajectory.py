"""Desired paths and servo constraints A(q, t) q_dot = c(q, t) (paper eqs. 10-14, 52-53).

A path x_d(t) in the plane becomes the first-order servo constraint
    A = [I2 0],  c(q, t) = xd_dot(t) - lam (x - x_d(t)),
so that Upsilon = A q_dot - c = e_dot + lam e (docs/model.md; lam = 0 is the paper's literal form,
which never sees the position). The second-order form A q_ddot = b (eq. 14) is derived by
forward-mode autodiff (``second_order``), never by hand, so any user constraint works.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp



class Terms(NamedTuple):
    """A constraint evaluated at (q, q_dot, t): what the UK law needs (eqs. 12-14).

    b and ups are m-tuples of scalars (structure of arrays); A is the (m, 3) matrix, or None
    where a closed-form geometry needs none.
    """
    A: Any
    b: tuple      # right side of A q_ddot = b (eq. 14)
    ups: tuple    # Upsilon = A q_dot - c (eq. 20's argument)


class Geometry(NamedTuple):
    """How a constraint's own terms are evaluated (pure functions, static).

    terms(con, q, q_dot, t, p) -> Terms (A, b, Upsilon)
    form: the shape of A that the UK law's closed forms know ('general': any full-row-rank A,
      its matrices formed and solved; 'planar': A = [I2 0]). The law itself, and its closed
      forms per shape, live with the controller (control.py: UK_FORMS): a constraint knows its
      own terms, not its controller.
    The general geometry works for any full-row-rank A (b by forward-mode autodiff); a
    constraint may supply closed forms of its terms (``PLANAR`` below).
    """
    terms: Callable
    form: str = "general"


@dataclasses.dataclass(frozen=True, eq=False)
class Constraint:
    """A first-order constraint A(q, t, p) q_dot = c(q, t, p) (eq. 12), hashable and static.

    Attributes:
      name: registry name.
      A: (q, t, p) -> (m, 3) array, full row rank (Assumption 2).
      c: (q, t, p) -> (m,) array.
      path: optional t -> (2,) desired (X, Y) [m] used for the tracking-error metrics; when None
        the errors are measured against the start point.
      geometry: closed forms of the constraint's matrices (a ``Geometry``), or None for the
        general forms (``GENERAL``). ``path_constraint`` supplies ``PLANAR``.
      output: q -> the tracked output compared with ``path`` (a tuple); None: (q_1, q_2), the
        position in the plane.
    Equality and hashing are by identity: a Config holding a Constraint is keyed by what runs.
    """
    name: str
    A: Callable
    c: Callable
    path: Optional[Callable] = None
    geometry: Optional[Geometry] = None
    output: Optional[Callable] = None

    @property
    def planar(self) -> bool:
        """True when the closed-form planar servo geometry (A = [I2 0]) is used."""
        return self.geometry is PLANAR


def tracked_output(con: Constraint, q) -> tuple:
    """What the tracking error compares with the path: con.output(q), or (q_1, q_2)."""
    return tuple(con.output(q)) if con.output is not None else (q[0], q[1])


def time_derivative(f, t):
    """d f(t) / dt by forward mode (f: scalar time -> array)."""
    t = jnp.asarray(t)
    return jax.jvp(f, (t,), (jnp.ones_like(t),))[1]


def path_and_derivatives(path, t):
    """(x_d, xd_dot, xd_ddot) of a path at time t, derivatives by nested jvp."""
    x_d, xd_dot = jax.jvp(path, (t,), (jnp.ones_like(t),))
    xd_ddot = time_derivative(lambda s: time_derivative(path, s), t)
    return x_d, xd_dot, xd_ddot


def path_constraint(name: str, path: Callable) -> Constraint:
    """Servo constraint that makes (X, Y) follow ``path`` with stabilisation gain p.lam."""
    def A(q, t, p):
        return jnp.eye(2, 3, dtype=q.dtype)

    def c(q, t, p):
        x_d, xd_dot = jax.jvp(path, (t,), (jnp.ones_like(t),))
        return xd_dot - p.lam * (q[:2] - x_d)

    return Constraint(name, A, c, path, geometry=PLANAR)


def second_order(con: Constraint, q, q_dot, t, p):
    """(A, b, Upsilon) of eqs. (12)-(14) at (q, q_dot, t).

    b = dc/dt - (dA/dt) q_dot along the motion, by one jvp of A(q, t) q_dot - c(q, t) in the
    direction (q_dot, 1); Upsilon = A q_dot - c.
    """
    def residual(qq, tt):
        return con.A(qq, tt, p) @ q_dot - con.c(qq, tt, p)

    ups, dres = jax.jvp(residual, (q, t), (q_dot, jnp.ones_like(t)))
    return con.A(q, t, p), -dres, ups


def _general_terms(con, q, q_dot, t, p):
    A, b, ups = second_order(con, jnp.stack(q), jnp.stack(q_dot), t, p)
    return Terms(A, tuple(b), tuple(ups))


#: The general terms: b by ``second_order`` (jvp); the law forms A's matrices and solves.
GENERAL = Geometry(_general_terms, "general")


def _planar_terms(con, q, q_dot, t, p):
    """A = [I2 0], c = xd_dot - lam (x - x_d), b = xd_ddot - lam (x_dot - xd_dot) in closed form
    (what ``second_order`` derives by autodiff; tested)."""
    x_d, xd_dot, xd_ddot = path_and_derivatives(con.path, t)  # t is shared by a vmapped batch
    ups = tuple(q_dot[i] - (xd_dot[i] - p.lam * (q[i] - x_d[i])) for i in range(2))
    b = tuple(xd_ddot[i] - p.lam * (q_dot[i] - xd_dot[i]) for i in range(2))
    return Terms(None, b, ups)


#: Closed forms of the planar servo constraint A = [I2 0] of a path (eqs. 52-53).
PLANAR = Geometry(_planar_terms, "planar")


def geometry(con: Constraint) -> Geometry:
    """The constraint's geometry (its closed forms, or the general ones)."""
    return con.geometry or GENERAL


def circle_path(t):
    """Circle of eq. (52): X = 0.5 sin t + 1, Y = 0.5 cos t + 0.5 [m]."""
    return jnp.stack([0.5 * jnp.sin(t) + 1.0, 0.5 * jnp.cos(t) + 0.5])


def square_path(t):
    """Square of eq. (53): X = sign(cos t) cos^2 t, Y = sign(sin t) sin^2 t [m].

    Continuous velocity; the acceleration jumps at t = pi/2 + k pi (the corners).
    """
    c, s = jnp.cos(t), jnp.sin(t)
    return jnp.stack([_sign_right(c) * c * c, _sign_right(s) * s * s])


def _sign_right(x):
    """sign(x) with sign(0) = +1: the path's values are unchanged (x^2 = 0 there), and its
    acceleration at t = 0 (sin t = 0) takes the value it has just after, as an integrator needs."""
    return jnp.where(x >= 0, 1.0, -1.0).astype(x.dtype)


# A nonholonomic example: drive like a unicycle. Forward speed V_x = 0.5 m/s, no lateral slip
# V_y = 0 (not integrable: a genuinely nonholonomic constraint) and yaw rate 1 rad/s.
UNICYCLE_V, UNICYCLE_W = 0.5, 1.0


def _unicycle_A(q, t, p):
    s, c = jnp.sin(q[2]), jnp.cos(q[2])
    z, o = jnp.zeros_like(s), jnp.ones_like(s)
    return jnp.stack([jnp.stack([c, s, z]), jnp.stack([-s, c, z]), jnp.stack([z, z, o])])


def _unicycle_c(q, t, p):
    return jnp.array([UNICYCLE_V, 0.0, UNICYCLE_W], dtype=q.dtype)


def unicycle_path(t):
    """Ideal path of the unicycle constraint from its default start (1, 0.5, 0) [m]."""
    r = UNICYCLE_V / UNICYCLE_W
    return jnp.stack([1.0 + r * jnp.sin(UNICYCLE_W * t), 0.5 - r * (jnp.cos(UNICYCLE_W * t) - 1.0)])


TRAJECTORIES = {
    "circle": path_constraint("circle", circle_path),
    "square": path_constraint("square", square_path),
    "unicycle": Constraint("unicycle", _unicycle_A, _unicycle_c, unicycle_path),
}


#: The shipped constraints (their default start is the paper's, params.INITIAL_STATE).
BUILTIN = dict(TRAJECTORIES)


def register(con: Constraint) -> Constraint:
    """Make a user constraint available by name (CLI, sweep specs). Returns it."""
    TRAJECTORIES[con.name] = con
    return con


def get(name) -> Constraint:
    """Look up a constraint by name (a Constraint passes through)."""
    if isinstance(name, Constraint):
        return name
    try:
        return TRAJECTORIES[name]
    except KeyError:
        raise ValueError(f"unknown trajectory {name!r}; known: {', '.join(TRAJECTORIES)}") from None
