"""One rollout, the public entry points: static Config, rollout (pure, jit/vmap/grad it) and
simulate (one jit, Python results).

The rollout puts the stages together: the closed-loop field (loop.py: sensor, controller,
actuator, plant), RK4 (integrate.py) and the Table-2 observer (metrics.py). Everything is
written for a single rollout; batch.py vmaps it.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple, Optional, Union

import jax
import numpy as np
import jax.numpy as jnp

from . import control, integrate, loop, xla
from . import metrics as M
from . import system as S
from .numerics import computed_once
from . import trajectory as traj
from .metrics import METRIC_NAMES
from .objective import objective
from .params import Params, default_dt, default_params

#: The registered controllers' names at import (the registry itself: control.CONTROLLERS).
CONTROLLERS = tuple(control.CONTROLLERS)
GAMMAS = ("eq51", "eq50")
SATURATIONS = ("hard", "smooth")
ANTI_WINDUP = ("none", "freeze")


@dataclasses.dataclass(frozen=True)
class Config:
    """Static settings: they fix shapes and scan lengths (hashable; a jit static argument).

    Attributes:
      trajectory: a registered trajectory name or a trajectory.Constraint (None: the system's
        default, the omni robot's circle); after construction
        it holds the Constraint itself, so jit caches are keyed by what runs (a re-registered
        name is a new Constraint and compiles anew).
      controller: 'arc' (adaptive robust, eqs. 25-29) or 'pid'.
      gamma: 'eq51' (scalar alpha, the paper's simulation) or 'eq50' (3-vector alpha).
      T: simulated time [s]; dt: RK4 step [s], T a whole multiple of it (within 1e-9 relative;
        the step is T / round(T / dt)); None means the trajectory's default (params.default_dt),
        resolved at construction.
      record_every: store the state every this many steps for plots (0: store nothing).
      max_state: a rollout whose |q|, |q_dot| or alpha exceeds this (or is not finite) is
        flagged ``diverged`` and frozen, so its metrics stay finite.
      control_period: Tc [s] of sampled-data control (zero-order hold of the voltages); 0 is
        continuous control inside the ODE. Tc must be a whole multiple of ``step`` and T of Tc.
      delay: measurement delay in whole control periods (sampled control only).
      saturation: 'hard' (clip) or 'smooth' (a differentiable soft clip, actuator.SMOOTH_WIDTH).
      anti_windup: 'none', or 'freeze' (no adaptation / integration while a wheel saturates).
      voltage_limit: compile the actuator's limit U_max in (``with_hardware`` sets it when a
        run has a finite U_max; sampled control always has the actuator stage).
      sensor_noise: compile the measurement noise in (sampled control only; ``with_hardware``).
      metrics: the metrics a rollout returns, as a tuple of names (None: all of METRIC_NAMES;
        'diverged' always). Only their accumulators run in the loop: ``tune`` gives its loss's
        rollouts objective.needed(weights), so the gradient carries and differentiates no
        metric the loss does not read.
      system: a registered system name or a system.System (default: the paper's omni robot);
        after construction it holds the System itself.
      law: the adaptive law of an adaptive controller (control.LAWS: 'eq29', the paper's, or
        'state-leakage').
    """
    trajectory: Union[str, traj.Constraint, None] = None
    controller: str = "arc"
    gamma: str = "eq51"
    T: float = 20.0
    dt: Optional[float] = None
    record_every: int = 0
    max_state: float = 1e6
    control_period: float = 0.0
    delay: int = 0
    saturation: str = "hard"
    anti_windup: str = "none"
    voltage_limit: bool = False
    sensor_noise: bool = False
    metrics: Optional[tuple] = None
    system: Union[str, S.System] = "omni"
    law: str = "eq29"

    def __post_init__(self):
        sys_ = S.get(self.system or "omni")
        object.__setattr__(self, "system", sys_)
        con = traj.get(sys_.default_trajectory if self.trajectory is None else self.trajectory)
        object.__setattr__(self, "trajectory", con)
        if traj.BUILTIN.get(con.name) is con and con.name not in sys_.trajectories:
            raise ValueError(f"the system {sys_.name!r} follows the trajectories {', '.join(sys_.trajectories)}; "
                             f"got {con.name!r}")
        if self.dt is None:
            object.__setattr__(self, "dt", default_dt(con.name, sys_.name))
        if self.controller not in control.CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; known: {', '.join(control.CONTROLLERS)}")
        spec = control.CONTROLLERS[self.controller]
        if spec.fully_actuated and not sys_.fully_actuated:
            raise ValueError(f"controller {self.controller!r} needs a fully actuated system; {sys_.name!r} is "
                             "underactuated (use --controller arc)")
        if self.law not in control.LAWS:
            raise ValueError(f"unknown adaptive law {self.law!r}; known: {', '.join(control.LAWS)}")
        if self.gamma not in GAMMAS:
            raise ValueError(f"unknown gamma {self.gamma!r}; known: {', '.join(GAMMAS)}")
        for name in ("T", "dt", "max_state"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v}")
        if self.dt >= self.T:
            raise ValueError(f"dt must be smaller than T, got dt={self.dt}, T={self.T}")
        steps = self.T / self.dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ValueError(f"T must be a whole multiple of dt, got T={self.T:g}, dt={self.dt:g} "
                             f"({steps:.6g} steps); try dt = {self.T / max(1, round(steps)):.6g}")
        _check_count("record_every", self.record_every)
        if spec.needs_path and con.path is None:
            raise ValueError(f"the controller {self.controller!r} needs a trajectory with a desired path")
        if self.saturation not in SATURATIONS:
            raise ValueError(f"unknown saturation {self.saturation!r}; known: {', '.join(SATURATIONS)}")
        if self.anti_windup not in ANTI_WINDUP:
            raise ValueError(f"unknown anti_windup {self.anti_windup!r}; known: {', '.join(ANTI_WINDUP)}")
        Tc = self.control_period
        if isinstance(Tc, bool) or not isinstance(Tc, (int, float)) or not math.isfinite(Tc) or Tc < 0:
            raise ValueError(f"control_period must be a finite number >= 0, got {Tc!r}")
        if Tc > 0:
            sub, n = Tc / self.step, self.T / Tc
            if abs(sub - round(sub)) > 1e-9 * max(1.0, sub) or round(sub) < 1:
                raise ValueError(f"control_period must be a whole multiple of the step {self.step:g} s, got {Tc:g}")
            if round(n) < 1:
                raise ValueError(f"control_period {Tc:g} s is longer than the run (T = {self.T:g} s): "
                                 "not one control sample")
            if abs(n - round(n)) > 1e-9 * max(1.0, n):
                raise ValueError(f"T must be a whole multiple of control_period, got T={self.T:g}, control_period={Tc:g}")
        if isinstance(self.delay, bool) or not isinstance(self.delay, int) or self.delay < 0:
            raise ValueError(f"delay must be an integer >= 0 (control periods), got {self.delay!r}")
        if self.delay and not Tc:
            raise ValueError("delay needs sampled control (control_period > 0)")
        if self.delay and self.delay >= self.n_samples:
            raise ValueError(f"delay must be smaller than the run's {self.n_samples} control samples "
                             f"(the controller would never see a measurement), got {self.delay}")
        if self.sensor_noise and not Tc:
            raise ValueError("measurement noise needs sampled control (control_period > 0)")
        if self.metrics is not None:
            if isinstance(self.metrics, str):
                raise ValueError(f"metrics must be a tuple of metric names, got the string {self.metrics!r}")
            object.__setattr__(self, "metrics", M.check_needs(self.metrics, self.metric_names))

    @property
    def sampled(self) -> bool:
        return self.control_period > 0

    @property
    def steps_per_sample(self) -> int:
        """RK4 steps in one control period."""
        return int(round(self.control_period / self.step))

    @property
    def n_samples(self) -> int:
        return self.n_steps // self.steps_per_sample

    @property
    def actuated(self) -> bool:
        """Whether the actuator stage (voltages, limit, hold) is compiled in."""
        return self.voltage_limit or self.sampled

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
    def metric_names(self) -> tuple:
        """The metrics of this Config's system (metrics.metric_names)."""
        return M.METRIC_NAMES if self.system.name == "omni" else M.metric_names(self.system)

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
    if cfg.saturation == "smooth" and not cfg.voltage_limit and not math.isfinite(float(p.U_max)):
        raise ValueError("saturation 'smooth' needs a voltage limit (set U_max): without one it does nothing")
    noisy = float(p.noise_q) > 0 or float(p.noise_v) > 0
    if noisy and not cfg.sampled:
        raise ValueError("noise_q and noise_v need sampled control (a control_period > 0)")


def check_params_type(cfg: Config, p) -> None:
    """ValueError when p is not of cfg's system's parameter type (a robot's Params for the carts)."""
    if not isinstance(p, cfg.system.params):
        raise ValueError(f"the system {cfg.system.name!r} takes {cfg.system.params.__name__} parameters, got "
                         f"{type(p).__name__} (use default_params(system={cfg.system.name!r}))")


def with_hardware(cfg: Config, p: Params) -> Config:
    """cfg with the static hardware stages that the values of p need: the voltage limit when
    U_max is finite, the measurement noise when noise_q or noise_v is > 0 (Python floats)."""
    limit = cfg.voltage_limit or math.isfinite(float(p.U_max))
    noise = cfg.sensor_noise or float(p.noise_q) > 0 or float(p.noise_v) > 0
    if (limit, noise) == (cfg.voltage_limit, cfg.sensor_noise):
        return cfg
    return dataclasses.replace(cfg, voltage_limit=limit, sensor_noise=noise)


class Record(NamedTuple):
    """Decimated trajectory for plots (leading axis: recorded time)."""
    t: jax.Array
    q: jax.Array
    q_dot: jax.Array
    alpha: jax.Array
    U: jax.Array
    e: jax.Array
    x_d: jax.Array


def _check_count(name: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {v!r}")


def rollout(cfg: Config, p: Params, index=0, *, remat_every: int = 0):
    """Simulate one closed-loop rollout and return (metrics, record).

    The stages (loop.py) make the vector field; RK4 (integrate.py) calls it; the Table-2
    observer (metrics.py) sees every grid point. With ``cfg.control_period`` > 0 the controller
    acts every Tc on a (delayed, noisy) measurement and the voltages are held in between.

    Args:
      cfg: static Config.
      p: Params (floats or 0-d arrays; the dtype follows jax_enable_x64).
      index: the rollout's global index (keys its measurement noise; batch.py passes the row).
      remat_every: reverse mode's checkpoints, a Python int >= 0 (0: none, the plain loop, what
        forward rollouts and forward mode run): with R > 0 every step is checkpointed
        (jax.checkpoint), and chunks of R steps too when R is shorter than the horizon
        (integrate.solve / solve_sampled; tune.remat_for picks it from the memory it takes).
        With R > 0 the parameters' spread zero is also cut from differentiation (stop_gradient:
        its tangent is zero anyway). Neither changes the values (bit for bit) or the gradient
        (to roundoff); only what reverse mode stores and recomputes.
    Returns:
      metrics: dict of 0-d arrays, keys METRIC_NAMES, or cfg.metrics and 'diverged' ('diverged'
        from the result code; the objective is computed from them outside the rollout: objective.objective).
      record: Record of the decimated trajectory (t = 0, R dt, 2 R dt, ..., T), or None.
    """
    _check_count("remat_every", remat_every)
    ptype = type(p)
    p = ptype(*(jnp.asarray(v, dtype=jnp.result_type(float)) for v in p))
    zero = _spread_zero(p, index)
    # reverse mode (remat_every > 0): the zero has no tangent, so only the differentiated fields carry
    # one (the spread zero's tangent is zero, but every field's would be computed and transposed:
    # 1.4x slower). Forward mode (jacfwd) keeps it: there every field's tangent batched over the
    # gains fuses better, as _spread_zero says of vmap.
    spread = jax.lax.stop_gradient(zero) if remat_every else zero
    p = ptype(*(v + spread for v in p))
    if cfg.record_every and not (cfg.record_every < cfg.n_steps):
        raise ValueError("record_every must be smaller than the number of steps")
    con, system = cfg.constraint, cfg.system
    ctrl = control.CONTROLLERS[cfg.controller].factory(cfg)
    y0 = loop.initial_state(ctrl, p, system)
    compensate = "q" if y0.q[0].dtype == jnp.float32 else None
    observer = M.table2(p, cfg.step, limited=cfg.voltage_limit, control_period=cfg.control_period,
                        needs=cfg.metrics, path_size=path_size(con, cfg.n_steps * cfg.step),
                        names=cfg.metric_names)

    def reference(q, e):  # the desired output: the tracked output minus the error
        return (q[:2] if con.output is None else jnp.stack(traj.tracked_output(con, q))) - e

    if cfg.sampled:
        at_sample, hold_field, grid_point = loop.sampled_stages(
            con, ctrl, p, cfg.control_period, cfg.saturation, cfg.anti_windup, cfg.sensor_noise, index,
            system)

        def record(t, x, cs, U):
            g = grid_point(t, x, cs)
            q, e = jnp.stack(x.q), jnp.stack(g.e)
            return Record(t, q, jnp.stack(x.q_dot), jnp.stack(g.alpha), jnp.stack(U), e, reference(q, e))

        metrics, code, recs = integrate.solve_sampled(
            at_sample, hold_field, grid_point, y0._replace(ctrl=()), y0.ctrl, cfg.n_samples,
            cfg.steps_per_sample, cfg.step, observer, delay=cfg.delay, max_state=cfg.max_state,
            record=record, record_every=cfg.record_every, remat_every=remat_every,
            compensate=compensate)
    else:
        field = loop.vector_field(con, ctrl, p, cfg.saturation if cfg.voltage_limit else None, cfg.anti_windup,
                                  system)

        def record(t, y):
            _, g = field(t, y, True)
            q, e = jnp.stack(y.q), jnp.stack(g.e)
            return Record(t, q, jnp.stack(y.q_dot), jnp.stack(g.alpha), jnp.stack(g.U), e, reference(q, e))

        metrics, code, recs = integrate.solve(
            field, y0, cfg.n_steps, cfg.step, observer, max_state=cfg.max_state,
            record=record, record_every=cfg.record_every, remat_every=remat_every,
            compensate=compensate)
    metrics["diverged"] = code == integrate.RESULTS.diverged
    # the voltage-activity term of J counts on hardware: a finite limit (per rollout) or sampled control
    metrics["hardware"] = jnp.isfinite(p.U_max) | cfg.sampled
    metrics = _finite_metrics(metrics)
    if "lost" in metrics:
        metrics["lost"] = metrics["lost"] | metrics["diverged"]
    return metrics, recs


#: Points at which path_size evaluates the desired path.
PATH_SIZE_POINTS = 1001


#: path_size looks at the path over at least this horizon [s] (the paper's runs), so that a short
#: run is judged against the whole path, not the arc it covers.
PATH_SIZE_MIN_T = 20.0


def path_size(con, T: float) -> float:
    """The desired path's size [m] for the ``lost`` flag (metrics.LOST_FRACTION): half the longest
    side of its bounding box over [0, max(T, PATH_SIZE_MIN_T)], from PATH_SIZE_POINTS points (a
    Python float, computed once per Config; 0 for a constraint without a path)."""
    if con.path is None:
        return 0.0
    return _path_size(con, max(float(T), PATH_SIZE_MIN_T))


@functools.lru_cache(maxsize=64)
def _path_size(con, T: float) -> float:
    ts = np.linspace(0.0, T, PATH_SIZE_POINTS)
    with jax.ensure_compile_time_eval():
        xy = np.asarray(jax.vmap(lambda t: jnp.stack(con.path(t)[:2]))(jnp.asarray(ts)))
    return float(0.5 * np.max(xy.max(axis=0) - xy.min(axis=0)))


def _spread_zero(p, index):
    """An exact zero that depends on every field of p and on the rollout index; p with it added
    to each field has every field batched whenever any field (or the index) is (v + 0 = v, so no
    number changes).

    Under vmap with only a few swept fields (batch.py, tune's plant batches) the rest of p are
    scalars, and XLA:CPU then fuses the step very differently: the scalar time-and-parameter
    terms are folded into the batched kernels and the cheap heading polynomials are duplicated
    into every consumer (the evidence: ukjax/xla.py's header, 4). The zero is finite-guarded,
    so an unused non-finite field (U_max =
    inf) stays what it is and poisons nothing; it is computed once, outside the time loop.
    """
    dtype = jnp.result_type(float)
    vals = list(p) + [jnp.asarray(index).astype(dtype)]
    zero = functools.reduce(jnp.add, [jnp.where(jnp.isfinite(v), v * 0.0, 0.0) for v in vals])
    # computed once: XLA:CPU otherwise copied the whole sum into every kernel that reads a field
    (zero,) = computed_once((zero,), zero)
    return zero


def _finite_metrics(metrics: dict) -> dict:
    """A rollout whose metrics left the float range (a state or voltage too large before the
    divergence check could freeze it: x0 = 1e300, k_c = 1e300) is flagged diverged, and its float
    metrics are clipped to +-sqrt(float max) / 10, so that they, and J from them, stay finite."""
    floats = [k for k in metrics if k not in M.FLAG_METRICS]
    dtype = jnp.result_type(float)
    big = jnp.asarray(math.sqrt(float(jnp.finfo(dtype).max)) / 10, dtype)
    bad = jnp.zeros((), bool)
    out = dict(metrics)
    for k in floats:
        v = metrics[k]
        ok = jnp.isfinite(v)
        bad = bad | ~jnp.all(ok)
        out[k] = jnp.where(ok, jnp.clip(v, -big, big), big)
    out["diverged"] = metrics["diverged"] | bad
    return out


def _rollout_and_objective(cfg: Config, p: Params):
    m, rec = rollout(cfg, p)
    return dict(m, objective=objective(m)), rec


_rollout_jit = xla.jit(_rollout_and_objective, static_argnums=0)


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
        params = default_params(cfg.trajectory, system=cfg.system)
    check_params_type(cfg, params)
    check_run(cfg, params)
    cfg = with_hardware(cfg, params)
    metrics, rec = _rollout_jit(cfg, params)
    metrics = {k: (bool(v) if k in M.FLAG_METRICS else float(v)) for k, v in metrics.items()}
    record = None if rec is None else {k: np.asarray(v) for k, v in rec._asdict().items()}
    return Result(metrics, record)
