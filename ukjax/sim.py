"""One rollout, the public entry points: static Config, rollout (pure, jit/vmap/grad it) and
simulate (one jit, Python results).

The rollout puts the stages together: the closed-loop field (loop.py: sensor, controller,
actuator, plant), RK4 (integrate.py) and the Table-2 observer (metrics.py). Everything is
written for a single rollout; batch.py vmaps it.
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Optional, Union

import jax
import numpy as np
import jax.numpy as jnp

from . import control, integrate, loop
from . import metrics as M
from . import trajectory as traj
from .metrics import METRIC_NAMES
from .objective import objective
from .params import Params, default_dt, default_params

CONTROLLERS = ("arc", "pid")
GAMMAS = ("eq51", "eq50")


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


class Record(NamedTuple):
    """Decimated trajectory for plots (leading axis: recorded time)."""
    t: jax.Array
    q: jax.Array
    q_dot: jax.Array
    alpha: jax.Array
    U: jax.Array
    e: jax.Array
    x_d: jax.Array


def rollout(cfg: Config, p: Params):
    """Simulate one closed-loop rollout and return (metrics, record).

    The stages (loop.py) make the vector field; RK4 (integrate.py) calls it; the Table-2
    observer (metrics.py) sees every grid point.

    Args:
      cfg: static Config.
      p: Params (floats or 0-d arrays; the dtype follows jax_enable_x64).
    Returns:
      metrics: dict of 0-d arrays, keys METRIC_NAMES ('diverged' from the result code; the
        objective is computed from them outside the rollout: objective.objective).
      record: Record of the decimated trajectory (t = 0, R dt, 2 R dt, ..., T), or None.
    """
    p = Params(*(jnp.asarray(v, dtype=jnp.result_type(float)) for v in p))
    if cfg.record_every and not (cfg.record_every < cfg.n_steps):
        raise ValueError("record_every must be smaller than the number of steps")
    con = cfg.constraint
    ctrl = control.make(con, cfg.controller, cfg.gamma)
    field = loop.vector_field(con, ctrl, p)
    y0 = loop.initial_state(ctrl, p)

    def record(t, y):
        _, g = field(t, y, True)
        q = jnp.stack(y.q)
        e = jnp.stack(g.e)
        return Record(t, q, jnp.stack(y.q_dot), jnp.stack(g.alpha), jnp.stack(g.U), e, q[:2] - e)

    compensate = "q" if y0.q[0].dtype == jnp.float32 else None
    metrics, code, recs = integrate.solve(
        field, y0, cfg.n_steps, cfg.step, M.table2(p, cfg.step), max_state=cfg.max_state,
        record=record, record_every=cfg.record_every, remat_every=cfg.remat_every,
        compensate=compensate)
    metrics["diverged"] = code == integrate.RESULTS.diverged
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
