"""One rollout: static Config, ODE state, one RK4 step, lax.scan, Table-2 metric accumulators.

Everything here is written for a single rollout; batch.py vmaps it. The controller is evaluated
inside the ODE right-hand side (continuous-time control, as a solve_ivp reference would do).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple, Optional, Union

import jax
import numpy as np
import jax.numpy as jnp
from jax import lax

from . import control, robot
from . import trajectory as traj
from .numerics import safe_div, safe_hypot, safe_sqrt
from .objective import objective
from .params import Params, default_dt, default_params

CONTROLLERS = ("arc", "pid")
GAMMAS = ("eq51", "eq50")
METRIC_NAMES = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max",
                "U_A_rms", "U_B_rms", "U_C_rms", "U_peak", "alpha_max", "diverged")


@dataclasses.dataclass(frozen=True)
class Config:
    """Static settings: they fix shapes and scan lengths (hashable; a jit static argument).

    Attributes:
      trajectory: a registered trajectory name or a trajectory.Constraint; after construction
        it holds the Constraint itself, so jit caches are keyed by what runs (a re-registered
        name is a new Constraint and compiles anew).
      controller: 'arc' (adaptive robust, eqs. 25-29) or 'pid'.
      gamma: 'eq51' (scalar alpha, the paper's simulation) or 'eq50' (3-vector alpha).
      T: simulated time [s]; dt: RK4 step [s] (the step is T / round(T / dt)); None means the
        trajectory's default (params.default_dt), resolved at construction.
      record_every: store the state every this many steps for plots (0: store nothing).
      remat_every: checkpoint (jax.checkpoint) chunks of this many steps for reverse mode.
      max_state: a rollout whose |q|, |q_dot| or alpha exceeds this (or is not finite) is
        flagged ``diverged`` and frozen, so its metrics stay finite.
    """
    trajectory: Union[str, traj.Constraint] = "circle"
    controller: str = "arc"
    gamma: str = "eq51"
    T: float = 20.0
    dt: Optional[float] = None
    record_every: int = 0
    remat_every: int = 0
    max_state: float = 1e6

    def __post_init__(self):
        con = traj.get(self.trajectory)
        object.__setattr__(self, "trajectory", con)
        if self.dt is None:
            object.__setattr__(self, "dt", default_dt(con.name))
        if self.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; known: {', '.join(CONTROLLERS)}")
        if self.gamma not in GAMMAS:
            raise ValueError(f"unknown gamma {self.gamma!r}; known: {', '.join(GAMMAS)}")
        for name in ("T", "dt", "max_state"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v}")
        if self.dt >= self.T:
            raise ValueError(f"dt must be smaller than T, got dt={self.dt}, T={self.T}")
        for name in ("record_every", "remat_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if self.controller == "pid" and con.path is None:
            raise ValueError("the PID baseline needs a trajectory with a desired path")

    @property
    def n_steps(self) -> int:
        return max(1, int(round(self.T / self.dt)))

    @property
    def step(self) -> float:
        """The step actually used, T / n_steps [s]."""
        return self.T / self.n_steps

    @property
    def constraint(self) -> traj.Constraint:
        return self.trajectory

    @property
    def trajectory_name(self) -> str:
        return self.trajectory.name

    @property
    def n_alpha(self) -> int:
        return 1 if self.gamma == "eq51" else 3


def check_run(cfg: Config, p: Params) -> None:
    """Raise ValueError for a run that cannot give a meaningful answer (before any compute).

    t_s >= T would leave no steady-state window: e_max and e_ss_rms would read 0, a "perfect" run.
    """
    t_s = float(p.t_s)
    if not t_s < cfg.n_steps * cfg.step:
        raise ValueError(f"t_s must be smaller than T, got t_s={t_s:g}, T={cfg.n_steps * cfg.step:g}")


class Y(NamedTuple):
    """ODE state, one scalar per leaf (structure of arrays: under vmap each leaf is one
    (batch,) array, which XLA:CPU fuses and vectorises far better than (batch, 3) slices)."""
    q: tuple        # (X [m], Y [m], theta [rad])
    q_dot: tuple    # (X_dot, Y_dot, theta_dot)
    alpha: tuple    # alpha_tilde (eq. 29), 1 or 3 components; constant alpha0 under PID
    z: tuple        # integral of the PID error (zeros under ARC), 3 components


class Acc(NamedTuple):
    """Metric accumulators carried through the scan (trapezoidal sums and running maxima)."""
    ex2: jax.Array      # integral of e_x^2
    ey2: jax.Array      # integral of e_y^2
    u2: tuple           # integrals of U_A^2, U_B^2, U_C^2
    ess2: jax.Array     # integral of ||e||^2 over t >= t_s
    e_max: jax.Array    # max ||e|| over t >= t_s
    alpha_max: jax.Array
    u_peak: jax.Array   # max over the grid and the wheels of |U_i| (RMS hides start-up spikes)


class Carry(NamedTuple):
    k: jax.Array        # step index (not batched: shared by every rollout of a vmap)
    y: Y
    acc: Acc
    diverged: jax.Array
    comp: Optional[tuple] = None  # Kahan compensation of the position update (float32 only)


def initial_state(cfg: Config, p: Params) -> Y:
    """Initial ODE state from the parameters x0..omega0 and alpha0."""
    zero = jnp.zeros_like(p.x0)
    return Y((p.x0, p.y0, p.theta0), (p.vx0, p.vy0, p.omega0),
             (p.alpha0 + zero,) * cfg.n_alpha, (zero, zero, zero))


def rhs(cfg: Config, p: Params, t, y: Y, with_U: bool = True):
    """ODE right-hand side of the closed loop. Returns (dy, U) with U the wheel voltages [V].

    with_U=False skips forming U (None is returned): the plant is driven by tau directly,
    which is exact (robot.plant_acceleration_scalars); RK4 needs U only at grid points.
    Planar path constraints take the closed-form law on components; any other constraint
    goes through the general small-matrix law (control.arc).
    """
    con = cfg.constraint
    zeros = lambda leaves: tuple(jnp.zeros_like(a) for a in leaves)
    if cfg.controller == "arc" and con.planar:
        tau, alpha_dot, _ = control.arc_planar_scalars(p, con.path, cfg.gamma, t, y.q, y.q_dot, y.alpha)
        z_dot = zeros(y.z)
    elif cfg.controller == "arc":
        tau, alpha_dot, _ = control.arc(p, con, cfg.gamma, t, jnp.stack(y.q), jnp.stack(y.q_dot), jnp.stack(y.alpha))
        tau, alpha_dot = tuple(tau), tuple(alpha_dot)
        z_dot = zeros(y.z)
    else:
        tau, z_dot = control.pid(p, con, t, y.q, y.q_dot, y.z)
        alpha_dot = zeros(y.alpha)
    U = robot.voltages_scalars(tau, y.q[2], p.L, p.T1) if with_U else None
    q_ddot = robot.plant_acceleration_scalars(p, t, y.q_dot, tau)
    return Y(y.q_dot, q_ddot, alpha_dot, z_dot), U


def tracking_error(cfg: Config, p: Params, t, q):
    """e = (X - x_d(t), Y - y_d(t)) [m] as two scalars; against the start point when the
    constraint has no path."""
    path = cfg.constraint.path
    ref = path(t) if path is not None else (p.x0, p.y0)
    return q[0] - ref[0], q[1] - ref[1]


def _axpy(a, x, y):
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def _settle_index(cfg: Config, p: Params):
    return jnp.ceil(p.t_s / cfg.step - 1e-6)


def _accumulate(cfg, p, acc: Acc, k, t, y: Y, U, last=False):
    """Add grid point k (time t) to the trapezoidal sums and maxima."""
    h = cfg.step
    ex, ey = tracking_error(cfg, p, t, y.q)
    en = safe_hypot(ex, ey)
    ks = _settle_index(cfg, p)
    kf = k.astype(ex.dtype)
    w = jnp.where((k == 0) | last, 0.5 * h, h)
    in_ss = kf >= ks
    w_ss = jnp.where(in_ss, jnp.where((kf == ks) | last, 0.5 * h, h), 0.0)
    a_max = functools.reduce(jnp.maximum, y.alpha)
    return Acc(
        ex2=acc.ex2 + w * ex * ex,
        ey2=acc.ey2 + w * ey * ey,
        u2=tuple(s + w * u * u for s, u in zip(acc.u2, U)),
        ess2=acc.ess2 + w_ss * en * en,
        e_max=jnp.where(in_ss, jnp.maximum(acc.e_max, en), acc.e_max),
        alpha_max=jnp.maximum(acc.alpha_max, a_max),
        u_peak=jnp.maximum(acc.u_peak, functools.reduce(jnp.maximum, [jnp.abs(u) for u in U])),
    )


def _is_bad(cfg: Config, y: Y):
    leaves = jax.tree.leaves(y)
    big = functools.reduce(jnp.maximum, [jnp.abs(a) for a in leaves])
    return ~(big <= cfg.max_state)  # also true for NaN


def step(cfg: Config, p: Params, c: Carry) -> Carry:
    """One classical RK4 step of the closed loop, with grid point k added to the metrics."""
    h = cfg.step
    t = c.k.astype(c.y.q[0].dtype) * h
    k1, U = rhs(cfg, p, t, c.y)
    acc = _accumulate(cfg, p, c.acc, c.k, t, c.y, U)
    k2, _ = rhs(cfg, p, t + 0.5 * h, _axpy(0.5 * h, k1, c.y), with_U=False)
    k3, _ = rhs(cfg, p, t + 0.5 * h, _axpy(0.5 * h, k2, c.y), with_U=False)
    k4, _ = rhs(cfg, p, t + h, _axpy(h, k3, c.y), with_U=False)
    incr = jax.tree.map(lambda a, b, cc, d: (a + 2.0 * b + 2.0 * cc + d) * (h / 6.0), k1, k2, k3, k4)
    y_new = jax.tree.map(jnp.add, c.y, incr)
    comp = c.comp
    if comp is not None:
        # compensated (Kahan) summation of the position: in float32 the rounding of q + incr
        # (|q| ~ 1 m, increments ~ 1e-3 m) over 20000 steps moves the micrometre steady-state
        # errors by ~1.5%; the other leaves are not needed for 1% (measured)
        inc_c = tuple(a - b for a, b in zip(incr.q, comp))
        q_new = tuple(a + b for a, b in zip(c.y.q, inc_c))
        comp = tuple((qn - q) - ic for qn, q, ic in zip(q_new, c.y.q, inc_c))
        y_new = y_new._replace(q=q_new)
    diverged = c.diverged | _is_bad(cfg, y_new)
    y_new = jax.tree.map(lambda a, b: jnp.where(diverged, a, b), c.y, y_new)
    return Carry(c.k + 1, y_new, acc, diverged, comp)


class Record(NamedTuple):
    """Decimated trajectory for plots (leading axis: recorded time)."""
    t: jax.Array
    q: jax.Array
    q_dot: jax.Array
    alpha: jax.Array
    U: jax.Array
    e: jax.Array
    x_d: jax.Array


def _record(cfg, p, c: Carry) -> Record:
    t = c.k.astype(c.y.q[0].dtype) * cfg.step
    _, U = rhs(cfg, p, t, c.y)
    e = jnp.stack(tracking_error(cfg, p, t, c.y.q))
    q = jnp.stack(c.y.q)
    return Record(t, q, jnp.stack(c.y.q_dot), jnp.stack(c.y.alpha), jnp.stack(U), e, q[:2] - e)


def _scan(cfg: Config, p: Params, carry: Carry):
    """Run all steps: one scan, or blocks (recording and/or checkpointing) plus a remainder."""
    n = cfg.n_steps
    body = lambda c, _: (step(cfg, p, c), None)
    block = cfg.record_every or cfg.remat_every
    if not block or block >= n:
        if cfg.remat_every:
            body = jax.checkpoint(body)
        carry, _ = lax.scan(body, carry, None, length=n)
        return carry, None
    nb, rem = divmod(n, block)

    def block_fn(c, _):
        rec = _record(cfg, p, c) if cfg.record_every else None
        c, _ = lax.scan(body, c, None, length=block)
        return c, rec

    if cfg.remat_every:
        block_fn = jax.checkpoint(block_fn)
    carry, recs = lax.scan(block_fn, carry, None, length=nb)
    if rem:
        if cfg.record_every:
            recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), recs, _record(cfg, p, carry))
        carry, _ = lax.scan(body, carry, None, length=rem)
    return carry, recs


def rollout(cfg: Config, p: Params):
    """Simulate one closed-loop rollout and return (metrics, record).

    Args:
      cfg: static Config.
      p: Params (floats or 0-d arrays; the dtype follows jax_enable_x64).
    Returns:
      metrics: dict of 0-d arrays, keys METRIC_NAMES (the objective is computed from them
        outside the rollout: objective.objective).
      record: Record of the decimated trajectory (t = 0, R dt, 2 R dt, ..., T), or None.
    """
    p = Params(*(jnp.asarray(v, dtype=jnp.result_type(float)) for v in p))
    y0 = initial_state(cfg, p)
    zero = jnp.zeros_like(p.x0)
    acc0 = Acc(zero, zero, (zero, zero, zero), zero, zero, p.alpha0 + zero, zero)
    comp0 = tuple(jnp.zeros_like(a) for a in y0.q) if y0.q[0].dtype == jnp.float32 else None
    carry0 = Carry(jnp.zeros((), jnp.int32), y0, acc0, jnp.zeros((), bool), comp0)
    if cfg.record_every and not (cfg.record_every < cfg.n_steps):
        raise ValueError("record_every must be smaller than the number of steps")
    carry, recs = _scan(cfg, p, carry0)
    # the last grid point t_N closes the trapezoidal sums
    tN = carry.k.astype(p.x0.dtype) * cfg.step
    _, UN = rhs(cfg, p, tN, carry.y)
    acc = _accumulate(cfg, p, carry.acc, carry.k, tN, carry.y, UN, last=True)
    if cfg.record_every:
        recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), recs, _record(cfg, p, carry))
    T = cfg.n_steps * cfg.step
    ks = _settle_index(cfg, p)
    t_ss = (cfg.n_steps - ks) * cfg.step
    ex, ey = safe_sqrt(acc.ex2 / T), safe_sqrt(acc.ey2 / T)
    u = [safe_sqrt(a / T) for a in acc.u2]
    metrics = {
        "e_x_rms": ex, "e_y_rms": ey, "e_rms": safe_sqrt(ex ** 2 + ey ** 2),
        "e_ss_rms": safe_sqrt(safe_div(acc.ess2, t_ss)), "e_max": acc.e_max,
        "U_A_rms": u[0], "U_B_rms": u[1], "U_C_rms": u[2], "U_peak": acc.u_peak,
        "alpha_max": acc.alpha_max, "diverged": carry.diverged,
    }
    return metrics, recs


def _rollout_and_objective(cfg: Config, p: Params):
    m, rec = rollout(cfg, p)
    return dict(m, objective=objective(m)), rec


_rollout_jit = jax.jit(_rollout_and_objective, static_argnums=0)


class Result(NamedTuple):
    """What ``simulate`` returns: metrics as Python values and the recorded trajectory (NumPy)."""
    metrics: dict
    record: Optional[dict]


def simulate(cfg: Config = Config(), params: Optional[Params] = None, record_every: Optional[int] = None) -> Result:
    """Run one rollout under one jit and return its metrics (floats) and recorded trajectory.

    Args:
      cfg: Config (trajectory, controller, T, dt, ...).
      params: Params; default: ``default_params(cfg.trajectory)``.
      record_every: overrides cfg.record_every (0 or None: as in cfg).
    Returns:
      Result(metrics={name: float or bool}, record={'t', 'q', 'q_dot', 'alpha', 'U', 'e', 'x_d'}
      as NumPy arrays, or None).
    """
    if record_every:
        cfg = dataclasses.replace(cfg, record_every=int(record_every))
    if params is None:
        params = default_params(cfg.trajectory)
    check_run(cfg, params)
    metrics, rec = _rollout_jit(cfg, params)
    metrics = {k: (bool(v) if k == "diverged" else float(v)) for k, v in metrics.items()}
    record = None if rec is None else {k: np.asarray(v) for k, v in rec._asdict().items()}
    return Result(metrics, record)
