"""Controllers as pure (init, apply) pairs: Udwadia-Kalaba adaptive robust control (ARC, paper
eqs. 15, 22, 25-29, 50-51) and the PID baseline.

A ``Controller`` is a NamedTuple of pure functions, optax-style:
  init(p) -> state                                   the controller's own state pytree
  apply(p, state, t, meas) -> (tau, state_dot)        generalised force [N, N, N m] and d state/dt
  adaptive(p, state) -> tuple                         alpha_tilde for the metrics (Fig. 7)
``meas`` is the Measurement the controller sees. The nominal model is what the controller
knows, from the system (ukjax/system.py: ``System.nominal``; the omni robot's M_bar = diag(m, m,
I), C_bar = T2 J^T J, G_bar = 0). Everything is on components (tuples of scalars): under vmap
each is one (batch,) array. There is one ARC law; a constraint's closed-form geometry
(trajectory.PLANAR) specialises its matrices, not the law. For an underactuated system (one with
an input matrix B, k inputs) the law takes its input-level form: K = A M_bar^-1 B in place of
A M_bar^-1, W = B K^+ Omega^-1 (K^+ = K^T (K K^T)^-1 for a full-row-rank K; the Moore-Penrose
inverse otherwise, e.g. a servo constraint that repeats a structural one), tau1 = B K^+ (b +
A M_bar^-1 h).

The adaptive law is a part (``LAWS``): the paper's leakage law (29) and a variant with a
state-dependent leakage. Controllers are registered (``CONTROLLERS``: name, factory, gains with
units, tunable and default-tuned gains); the CLI, gains files, tune and sweeps read the registry.
"""
from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax.numpy as jnp

from . import system as S
from . import trajectory as traj
from . import ukfe
from .numerics import safe_hypot
from .trajectory import path_and_derivatives


class Controller(NamedTuple):
    """A controller as pure functions (see the module docstring)."""
    init: Callable
    apply: Callable
    adaptive: Callable


class Measurement(NamedTuple):
    """What a controller reads: q and q_dot (n-tuples; the omni robot's q = (X, Y, theta))."""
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


def _general_tau1(K, mbar, h):
    return tuple(ukfe.nominal_constraint_force(K.A, jnp.stack(K.b), jnp.stack(mbar), jnp.stack(h)))


def _general_W(K, mbar, Omega, v):
    return tuple(ukfe.robust_map(K.A, jnp.stack(mbar), Omega, jnp.stack(v)))


def _planar_tau1(K, mbar, h):
    """A M^-1 A^T = I2 / m and A^T picks (X, Y): tau1 = (m b + h_xy, 0, ...)."""
    tx, ty = mbar[0] * K.b[0] + h[0], mbar[1] * K.b[1] + h[1]
    return (tx, ty) + (jnp.zeros_like(tx),) * (len(mbar) - 2)


def _planar_W(K, mbar, Omega, v):
    """A A^T = I2: W v = (m v / Omega, 0, ...)."""
    wx, wy = (mbar[0] / Omega) * v[0], (mbar[1] / Omega) * v[1]
    return (wx, wy) + (jnp.zeros_like(wx),) * (len(mbar) - 2)


#: The UK law's tau1 (eq. 15) and W (eqs. 22, 26) per constraint shape (trajectory.Geometry.form):
#: 'general' forms A's matrices and solves (m x m); 'planar' is the closed form for A = [I2 0].
UK_FORMS = {"general": (_general_tau1, _general_W), "planar": (_planar_tau1, _planar_W)}


def _form(con):
    return UK_FORMS[traj.geometry(con).form]


def tau1(con, K, mbar, h) -> tuple:
    """Nominal UK control of eq. (15): A^T (A M_bar^-1 A^T)^-1 [b + A M_bar^-1 (C_bar q_dot + G_bar)]."""
    return _form(con)[0](K, mbar, h)


def tau2(con, K, mbar, p) -> tuple:
    """Feedback of eq. (22): -k_c W Upsilon, W = M_bar A^T (A A^T)^-1 Omega^-1."""
    return _form(con)[1](K, mbar, p.Omega, _scale(-p.k_c, K.ups))


def tau3(con, K, mbar, p, Gamma) -> tuple:
    """Robust term of eqs. (26)-(28): -W mu(sigma) Gamma, sigma = Upsilon Gamma,
    mu sigma = sigma / max(||sigma||, eps) (continuous; docs/model.md)."""
    sigma = _scale(Gamma, K.ups)
    gain = -Gamma / safe_hypot(*sigma, min_norm=p.eps)
    return _form(con)[1](K, mbar, p.Omega, _scale(gain, sigma))


def leakage_law(p, alpha, gt, ups) -> tuple:
    """Adaptive law of eq. (29): alpha_dot = k_a Gamma_tilde ||Upsilon|| - k_b alpha."""
    un = safe_hypot(*ups)
    return tuple(p.k_a * g * un - p.k_b * a for a, g in zip(alpha, gt))


def state_leakage_law(p, alpha, gt, ups) -> tuple:
    """The leakage law with a state-dependent leakage (as in the ARC literature):
    alpha_dot = k_a Gamma_tilde ||Upsilon|| - (k_b + k_e exp(-||Upsilon||)) alpha: more leakage
    near the constraint (small ||Upsilon||), the plain law (29) far from it."""
    un = safe_hypot(*ups)
    leak = p.k_b + p.k_e * jnp.exp(-un)
    return tuple(p.k_a * g * un - leak * a for a, g in zip(alpha, gt))


#: The adaptive laws (name -> (p, alpha, Gamma_tilde, Upsilon) -> alpha_dot), ``Config.law``.
LAWS = {"eq29": leakage_law, "state-leakage": state_leakage_law}
#: The gains each law reads beyond eq. (29)'s (a run of another law ignores them).
LAW_GAINS = {"eq29": (), "state-leakage": ("k_e",)}


def register_law(name: str, law: Callable, gains: tuple = ()) -> Callable:
    """Add an adaptive law (p, alpha, gt, ups) -> alpha_dot by name (``Config(law=name)``)."""
    LAWS[name] = law
    LAW_GAINS[name] = tuple(gains)
    return law


def input_level_terms(system, p, K, mbar, q):
    """(B, K^+ (k, m), A M^-1) of the input-level UK law for an underactuated system."""
    B = system.input_matrix(p, q)
    AMi = K.A / jnp.stack(mbar)
    return B, jnp.linalg.pinv(AMi @ B), AMi


def _input_level(system, p, K, mbar, h, q, Omega, vs):
    """tau1 = B K^+ (b + A M^-1 h) and W v = B K^+ v / Omega for each v in vs (n-tuples)."""
    B, Kp, AMi = input_level_terms(system, p, K, mbar, q)
    BKp = B @ Kp
    t1 = tuple(BKp @ (jnp.stack(K.b) + AMi @ jnp.stack(h)))
    return t1, [tuple(BKp @ (jnp.stack(v) / Omega)) for v in vs]


def arc_law(con, gamma, p, alpha, t, meas: Measurement, system=None, law: str = "eq29"):
    """tau = tau1 + tau2 + tau3 (eq. 25) and alpha_dot (eq. 29, or ``law``) at one instant.

    Gamma = alpha . Gamma_tilde (eqs. 50/51). system: a System or name (None: the omni robot).
    Returns (tau n-tuple, alpha_dot tuple, Upsilon tuple).
    """
    system = S.get(system or "omni")
    mbar, h = system.nominal(p, meas.q, meas.q_dot)  # M_bar and C_bar q_dot + G_bar
    gt = gamma_tilde(meas.q_dot, gamma)
    Gamma = functools.reduce(lambda a, b: a + b, [a * g for a, g in zip(alpha, gt)])
    if system.fully_actuated:
        K = traj.geometry(con).terms(con, meas.q, meas.q_dot, t, p)
        tau = _add(tau1(con, K, mbar, h), tau2(con, K, mbar, p), tau3(con, K, mbar, p, Gamma))
    else:  # the input-level form: the general terms (A is needed), K = A M^-1 B
        K = traj.GENERAL.terms(con, meas.q, meas.q_dot, t, p)
        sigma = _scale(Gamma, K.ups)
        gain = -Gamma / safe_hypot(*sigma, min_norm=p.eps)
        t1, (t2, t3) = _input_level(system, p, K, mbar, h, meas.q, p.Omega,
                                    (_scale(-p.k_c, K.ups), _scale(gain, sigma)))
        tau = _add(t1, t2, t3)
    return tau, LAWS[law](p, alpha, gt, K.ups), K.ups


def arc_controller(con, gamma: str = "eq51", system=None, law: str = "eq29") -> Controller:
    """Adaptive robust control as an (init, apply) pair; its state is alpha_tilde (1 or 3 components)."""
    n_alpha = 1 if gamma == "eq51" else 3
    if law not in LAWS:
        raise ValueError(f"unknown adaptive law {law!r}; known: {', '.join(LAWS)}")

    def init(p):
        return (p.alpha0 + jnp.zeros_like(p.alpha0),) * n_alpha

    def apply(p, alpha, t, meas):
        tau, alpha_dot, _ = arc_law(con, gamma, p, alpha, t, meas, system, law)
        return tau, alpha_dot

    return Controller(init, apply, lambda p, alpha: alpha)


def pid_controller(con, system=None) -> Controller:
    """Task-space PID as an (init, apply) pair: tau = M_bar (Kp e + Ki z + Kd e_dot), z_dot = e.

    e = (x_d - q_1, y_d - q_2, ..., q0_i - q_i): the path's coordinates followed, the others held
    at their start (the omni robot: (x_d - X, y_d - Y, theta0 - theta), heading held at theta0).
    Gains are normalised by the nominal inertia, so Kp [1/s^2], Ki [1/s^3], Kd [1/s] act alike
    on all axes. The derivative term uses the measured velocity. The state is z (n components).
    Not adaptive: ``adaptive`` reports the constant alpha0, as the metrics have always done.
    A fully actuated system only (tau must be any generalised force).
    """
    system = S.get(system or "omni")
    n = system.n

    def init(p):
        zero = jnp.zeros_like(p.alpha0)
        return (zero,) * n

    def apply(p, z, t, meas):
        x_d, xd_dot, _ = path_and_derivatives(con.path, t)
        q, q_dot = meas.q, meas.q_dot
        m = x_d.shape[0]
        held = system.start[0]
        e = tuple(x_d[i] - q[i] for i in range(m)) + tuple(getattr(p, held[i]) - q[i] for i in range(m, n))
        e_dot = tuple(xd_dot[i] - q_dot[i] for i in range(m)) + tuple(-q_dot[i] for i in range(m, n))
        mbar, _ = system.nominal(p, q, q_dot)
        tau = tuple(mi * (p.Kp * ei + p.Ki * zi + p.Kd * di) for mi, ei, zi, di in zip(mbar, e, z, e_dot))
        return tau, e

    return Controller(init, apply, lambda p, z: (p.alpha0 + jnp.zeros_like(z[0]),))


class ControllerSpec(NamedTuple):
    """A registered controller.

    name: ``Config(controller=name)``, ``--controller``; factory(cfg) -> Controller, from the
    static Config (cfg.constraint, cfg.system, cfg.gamma, cfg.law); gains: the parameter fields
    it reads; units: {gain: unit} for sweeps and plots (defaults: params.PARAM_INFO); tunable:
    what tune may tune; default_tuned: what tune tunes without --gains; needs_path: it reads the
    constraint's desired path; fully_actuated: it needs a fully actuated system; description:
    one line for --help; adaptive: it has an adaptive law (``--law``)."""
    name: str
    factory: Callable
    gains: tuple
    units: dict
    tunable: tuple
    default_tuned: tuple
    needs_path: bool = False
    fully_actuated: bool = False
    description: str = ""
    adaptive: bool = False


class Context(NamedTuple):
    """What a controller factory reads of the static Config (sim.Config has the same attributes)."""
    constraint: object
    system: object
    gamma: str = "eq51"
    law: str = "eq29"


#: The controller registry: name -> ControllerSpec.
CONTROLLERS: dict = {}


def register(spec: ControllerSpec) -> ControllerSpec:
    """Register a controller (it then works in Config, simulate, sweeps and tune). Returns it.
    Its gains must be fields of the systems' parameter types (params.Params)."""
    if not isinstance(spec, ControllerSpec):
        raise TypeError(f"register takes a ControllerSpec, got {type(spec).__name__}")
    CONTROLLERS[spec.name] = spec
    return spec


def _units(names):
    from .paramtypes import PARAM_INFO
    return {n: PARAM_INFO[n][0] for n in names}


_ARC_GAINS = ("Omega", "k_c", "eps", "k_a", "k_b", "lam", "alpha0", "k_e")  # k_e: the 'state-leakage' law's
register(ControllerSpec(
    "arc", lambda cfg: arc_controller(cfg.constraint, cfg.gamma, cfg.system, cfg.law),
    _ARC_GAINS, _units(_ARC_GAINS), _ARC_GAINS,
    tuple(g for g in _ARC_GAINS if g not in ("alpha0", "k_e")),
    description="Udwadia-Kalaba adaptive robust control (eqs. 15, 22, 25-29)", adaptive=True))
register(ControllerSpec(
    "pid", lambda cfg: pid_controller(cfg.constraint, cfg.system),
    ("Kp", "Ki", "Kd"), _units(("Kp", "Ki", "Kd")), ("Kp", "Ki", "Kd"), ("Kp", "Ki", "Kd"),
    needs_path=True, fully_actuated=True, description="task-space PID baseline"))


def make(con, kind: str, gamma: str = "eq51", system=None, law: str = "eq29") -> Controller:
    """The controller named ``kind`` (a registered name) for constraint ``con``."""
    if kind in CONTROLLERS:
        return CONTROLLERS[kind].factory(Context(con, S.get(system or "omni"), gamma, law))
    raise ValueError(f"unknown controller {kind!r}; known: {', '.join(CONTROLLERS)}")


def arc(p, con, gamma, t, q, q_dot, alpha, system=None, law: str = "eq29"):
    """``arc_law`` on arrays: (tau (n,), alpha_dot (k,), Upsilon (m,)) as arrays.

    For analysis code (bounds.py, tests) that works with vectors; the closed loop uses the
    component form.
    """
    n = q.shape[0]
    meas = Measurement(tuple(q[i] for i in range(n)), tuple(q_dot[i] for i in range(n)))
    alpha = tuple(alpha[i] for i in range(alpha.shape[0]))
    tau, alpha_dot, ups = arc_law(con, gamma, p, alpha, t, meas, system, law)
    return jnp.stack(tau), jnp.stack(alpha_dot), jnp.stack(ups)
