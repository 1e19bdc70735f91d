"""Gradient-based gain tuning (``ukjax tune``): log-space gains, optax, robust plant batches.

The loss is the objective J of objective.py (the same function ``ukjax simulate`` reports as
``objective``), on the nominal plant or averaged over a batch of sampled plants (mean, CVaR or
max). Gains are optimised as u = log(gain), so they stay positive and a step changes them by a
relative amount. The optimiser is optax: apply_if_finite(chain(clip_by_global_norm, adam)).
Loss, gradient through the whole horizon and the optax update form one jitted train step. The
gradient is reverse mode (jax.checkpoint around chunks of ``REMAT_EVERY`` steps, so memory is
bounded) for plant batches, and by default forward mode (jax.jacfwd, one tangent per gain) for
the nominal plant alone, where it is about 6x cheaper on a CPU (``grad_mode``); both are exact
and tested against central differences.

Robust plants (``PlantDistribution``): mass-variation amplitude dm ~ U(0, dm_max); motor
mismatch dT1, dT2 ~ base + U(-h, h) independently; initial position (x0, y0) and velocity
(vx0, vy0) offsets ~ U(-h, h) around the base initial state. Training plants come from
PRNGKey(seed) folded with 0; the held-out plants used to evaluate before and after tuning
(``N_HELD_OUT`` of them, always, robust or not) from the same key folded with 1.
"""
from __future__ import annotations

import csv
import dataclasses
import functools
import io
import math
import os
import sys
import time
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .objective import Weights, describe, objective
from .params import ARC_GAINS, PARAM_NAMES, PID_GAINS, Params, default_params
from .sim import Config, rollout, simulate

#: Gains each controller may tune, and the default selection (all but alpha0).
TUNABLE = {"arc": ARC_GAINS, "pid": PID_GAINS}
DEFAULT_TUNED = {"arc": tuple(g for g in ARC_GAINS if g != "alpha0"), "pid": PID_GAINS}
FLAVOURS = ("mean", "cvar", "max")
CVAR_FRACTION = 0.2     # cvar: mean of the worst 20% of the batch
REMAT_EVERY = 200       # steps per jax.checkpoint chunk (MEASURED.md: 100-200 is the sweet spot)
CLIP_NORM = 10.0        # global-norm clip of the log-space gradient (only spikes are clipped)
MAX_BAD_STEPS = 5       # consecutive skipped steps before tuning stops
#: A log-space gradient norm above this is unusable: it means the linearised closed loop of the
#: discretised system is unstable (RK4 outside its stability region inside tau3's boundary layer,
#: see NOTES.md), so gradients grow exponentially with the horizon (measured: 1e15 after 0.3 s).
GRAD_LIMIT = 1e6
N_HELD_OUT = 64         # held-out plants for evaluation
RECORD_EVERY = 10       # as `ukjax simulate` (its --record-every default), for compare.png

#: Parameters a robust batch samples per plant (see PlantDistribution).
SAMPLED = ("dm", "dT1", "dT2", "x0", "y0", "vx0", "vy0")


class PlantDistribution(NamedTuple):
    """The uncertain-plant distribution of ``--robust`` (uniform, independent)."""
    dm_max: float = 1.0     # dm ~ U(0, dm_max): amplitude of m(t) = m + dm sin t [kg] (paper: 0.5)
    dT_half: float = 0.2    # dT1, dT2 ~ base + U(-dT_half, dT_half): motor constants off by +-20% [-]
    pos_half: float = 0.05  # x0, y0 ~ base + U(-pos_half, pos_half) [m]
    vel_half: float = 0.05  # vx0, vy0 ~ base + U(-vel_half, vel_half) [m/s]


def sample_plants(key, base: Params, n: int, dist: PlantDistribution = PlantDistribution()) -> Params:
    """n plants around ``base``: Params whose SAMPLED fields are (n,) arrays, the rest base's floats."""
    if n < 1:
        raise ValueError(f"the number of plants must be >= 1, got {n}")
    k = jax.random.split(key, len(SAMPLED))
    dtype = jnp.result_type(float)

    def u(i, lo, hi):
        return jax.random.uniform(k[i], (n,), dtype, lo, hi)

    h = dist
    vals = {
        "dm": u(0, 0.0, h.dm_max),
        "dT1": base.dT1 + u(1, -h.dT_half, h.dT_half), "dT2": base.dT2 + u(2, -h.dT_half, h.dT_half),
        "x0": base.x0 + u(3, -h.pos_half, h.pos_half), "y0": base.y0 + u(4, -h.pos_half, h.pos_half),
        "vx0": base.vx0 + u(5, -h.vel_half, h.vel_half), "vy0": base.vy0 + u(6, -h.vel_half, h.vel_half),
    }
    if not (h.dm_max < base.m and base.dT1 - h.dT_half > -1 and base.dT2 - h.dT_half > -1):
        raise ValueError("the plant distribution allows a non-positive mass or motor constant")
    return base._replace(**vals)


def plant_axes() -> Params:
    """vmap in_axes for a batch from ``sample_plants``: 0 on SAMPLED fields, None elsewhere."""
    return Params(*(0 if f in SAMPLED else None for f in PARAM_NAMES))


def _as_arrays(p: Params) -> Params:
    dtype = jnp.result_type(float)
    return Params(*(jnp.asarray(v, dtype) for v in p))


def _batch_mesh(n: int):
    """A 1-D 'batch' Mesh over all devices when a batch of n divides evenly over them, else None."""
    devs = jax.devices()
    if len(devs) < 2 or n % len(devs):
        return None
    from jax.sharding import Mesh
    return Mesh(np.array(devs), ("batch",))


def _shard_batch(plants: Params) -> Params:
    """Spread a plant batch over all devices when it divides evenly (else leave it on one)."""
    mesh = _batch_mesh(plants.dm.shape[0])
    if mesh is None:
        return plants
    from jax.sharding import NamedSharding, PartitionSpec
    row, rep = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())
    return Params(*(jax.device_put(v, row if f in SAMPLED else rep) for f, v in zip(PARAM_NAMES, plants)))


def reduce_batch(J, flavour: str):
    """Robust loss of a batch of objectives J (B,): 'mean', 'cvar' (mean of the worst
    ceil(CVAR_FRACTION B)) or 'max'."""
    if flavour == "mean":
        return jnp.mean(J)
    if flavour == "max":
        return jnp.max(J)
    if flavour == "cvar":
        k = max(1, math.ceil(CVAR_FRACTION * J.shape[0]))
        return jnp.mean(jax.lax.top_k(J, k)[0])
    raise ValueError(f"unknown robust flavour {flavour!r}; known: {', '.join(FLAVOURS)}")


def with_gains(p: Params, names: Sequence[str], theta) -> Params:
    """p with the fields ``names`` set to the entries of theta (natural units)."""
    return p._replace(**{n: theta[i] for i, n in enumerate(names)})


def objective_fn(cfg: Config, names: Sequence[str], batched: bool, flavour: str = "mean",
                 weights: Optional[Weights] = None) -> Callable:
    """The tuning loss (theta, plants) -> (J, number of diverged rollouts), theta in natural units.

    batched=False: plants is one Params (the nominal plant); True: a batch from sample_plants,
    reduced by ``flavour``. weights: None for the default objective (what simulate reports),
    else objective.objective(metrics, weights) (library use: other trade-offs).
    """
    names = tuple(names)

    def one(p):
        m, _ = rollout(cfg, p)
        J = m["objective"] if weights is None else objective(m, weights)
        return J, m["diverged"]

    def loss(theta, plants):
        if not batched:
            J, div = one(with_gains(plants, names, theta))
            return J, div.astype(jnp.int32)
        # every plant gets its own copy of the gains (sharded like the plants): reverse mode then
        # sums the per-plant cotangents once, after the scan. With one shared theta the backward
        # scan reduces theta's cotangent over the batch at every step, an all-reduce per step
        # across devices (18x slower on 2 devices, measured by benchmarks/runner.py grad_pp).
        n = plants.dm.shape[0]
        tb = jnp.broadcast_to(theta, (n, theta.shape[0]))
        mesh = _batch_mesh(n)
        if mesh is not None:
            from jax.sharding import NamedSharding, PartitionSpec
            tb = jax.lax.with_sharding_constraint(tb, NamedSharding(mesh, PartitionSpec("batch", None)))
        J, div = jax.vmap(lambda th, p: one(with_gains(p, names, th)), in_axes=(0, plant_axes()))(tb, plants)
        return reduce_batch(J, flavour), jnp.sum(div.astype(jnp.int32))

    return loss


def make_optimizer(lr: float) -> optax.GradientTransformation:
    """adam after a global-norm clip, skipping non-finite updates (optax.apply_if_finite)."""
    return optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(CLIP_NORM), optax.adam(lr)),
                                 max_consecutive_errors=MAX_BAD_STEPS)


GRAD_MODES = ("reverse", "forward")


def make_train_step(loss_fn: Callable, optimizer: optax.GradientTransformation, mode: str = "reverse") -> Callable:
    """One jitted step: loss, gradient, optax update, in log space.

    Args:
      loss_fn: (theta, data) -> (loss, aux), theta in natural units (positive).
      optimizer: an optax transformation of the log-space parameters u = log(theta).
      mode: 'reverse' (jax.value_and_grad; with the Config's checkpointed chunks, memory is
        bounded) or 'forward' (jax.jacfwd, one tangent per gain: no residuals at all, and for
        one rollout cheaper than reverse mode, see the README; cost grows with the gain count).
    Returns:
      step(u, opt_state, data) -> (u_new, opt_state_new, loss, grad_u, aux, finite); a step
      whose loss or gradient is not finite leaves u and the optimiser state unchanged.
    """
    if mode not in GRAD_MODES:
        raise ValueError(f"unknown gradient mode {mode!r}; known: {', '.join(GRAD_MODES)}")

    def log_loss(u, data):
        return loss_fn(jnp.exp(u), data)

    def value_and_grad(u, data):
        if mode == "reverse":
            return jax.value_and_grad(log_loss, has_aux=True)(u, data)
        def f(x):
            loss, aux = log_loss(x, data)
            return loss, (loss, aux)

        g, (loss, aux) = jax.jacfwd(f, has_aux=True)(u)
        return (loss, aux), g

    def step(u, opt_state, data):
        (loss, aux), g = value_and_grad(u, data)
        finite = jnp.isfinite(loss) & jnp.all(jnp.isfinite(g))
        # a non-finite loss with a finite gradient is rejected too
        updates, new_state = optimizer.update(jnp.where(finite, g, jnp.nan), opt_state, u)
        return optax.apply_updates(u, updates), new_state, loss, g, aux, finite

    return jax.jit(step)


class History(NamedTuple):
    """One row per evaluated step: the gains at which the loss and gradient were taken."""
    step: np.ndarray        # (S,) int
    objective: np.ndarray   # (S,) training loss
    theta: np.ndarray       # (S, P) gains, natural units
    grad_norm: np.ndarray   # (S,) ||dJ/du||, u = log(gain)
    skipped: np.ndarray     # (S,) bool: update skipped (see note)
    diverged: np.ndarray    # (S,) int: training rollouts flagged diverged
    time_s: np.ndarray      # (S,) wall time since the start of the loop [s]
    note: np.ndarray        # (S,) str: '', 'non-finite' or 'exploding' (norm > GRAD_LIMIT)


class TuneResult(NamedTuple):
    theta: np.ndarray       # best gains found (natural units); theta0 itself if nothing improved
    best_step: int
    grad0: np.ndarray       # dJ/du at the starting gains (log space, training loss)
    history: History
    stop_reason: str        # '' when all steps ran


def optimise(step_fn: Callable, theta0, data, steps: int, lr: float,
             progress: Optional[Callable[[int, float], None]] = None) -> TuneResult:
    """Run ``steps`` updates of a train step from make_train_step and keep the best gains.

    The gradient is taken at the starting point and after every update (steps + 1 evaluations;
    the last update is not applied). A step whose loss or gradient is not finite, or whose
    gradient norm exceeds GRAD_LIMIT, is skipped (its update is not applied) and the gains
    retreat halfway towards the last good point, since the same point would fail again (the
    loss is deterministic). After MAX_BAD_STEPS consecutive skips, or a bad starting point,
    tuning stops. The best row is the one with the lowest loss among good rows with no
    diverged rollout.
    """
    theta0 = np.asarray(theta0, dtype=np.result_type(float) if jax.config.jax_enable_x64 else np.float32)
    u = jnp.log(jnp.asarray(theta0))
    u_good = None
    opt_state = make_optimizer(lr).init(u)
    rows, bad, stop, g0 = [], 0, "", None
    best, best_loss = 0, math.inf
    t0 = time.perf_counter()
    for k in range(steps + 1):
        u_new, state_new, loss, g, div, finite = step_fn(u, opt_state, data)
        loss, div, g = float(loss), int(div), np.asarray(g)
        with np.errstate(over="ignore", invalid="ignore"):
            gnorm = float(np.linalg.norm(g))
        note = "" if bool(finite) and gnorm <= GRAD_LIMIT else (
            "non-finite" if not bool(finite) else "exploding")
        theta = theta0 if k == 0 else np.exp(np.asarray(u))
        rows.append((k, loss, theta, gnorm, bool(note), div, time.perf_counter() - t0, note))
        if k == 0:
            g0 = g
        if not note and div == 0 and loss < best_loss:
            best, best_loss = k, loss
        if progress:
            progress(k, loss)
        if k == steps:
            break
        if note:
            bad += 1
            if u_good is None or bad >= MAX_BAD_STEPS:
                where = "at the starting gains" if u_good is None else f"in {bad} consecutive steps"
                stop = (f"stopped at step {k}: {note} gradient of the objective {where} (see the note "
                        f"column of history.csv); the best gains with a usable gradient are kept")
                break
            u = u_good + 0.5 * (u - u_good)
            continue
        bad = 0
        u_good, u, opt_state = u, u_new, state_new
    hist = History(*(np.asarray(c) for c in zip(*rows)))
    return TuneResult(np.asarray(rows[best][2]), best, g0, hist, stop)


def _remat_cfg(cfg: Config) -> Config:
    return cfg if cfg.remat_every else dataclasses.replace(cfg, remat_every=REMAT_EVERY)


def tune(cfg: Config, base: Params, names: Sequence[str], steps: int = 100, lr: float = 0.05,
         plants: Optional[Params] = None, flavour: str = "mean", progress=None,
         weights: Optional[Weights] = None, mode: str = "reverse") -> TuneResult:
    """Tune the gains ``names`` from their values in ``base`` (library entry point of ``ukjax tune``).

    Args:
      cfg: Config (a remat_every of 0 is replaced by REMAT_EVERY).
      base: starting Params (the nominal plant); every tuned gain must be > 0.
      names: parameters to tune (log space).
      steps: optimiser updates; lr: adam learning rate (relative change per step, roughly).
      plants: None (nominal plant) or a batch from sample_plants, reduced by ``flavour``.
      progress: optional callback(step, loss); weights: see objective_fn; mode: see make_train_step.
    Returns:
      TuneResult.
    """
    names = tuple(names)
    theta0 = [float(getattr(base, n)) for n in names]
    for n, v in zip(names, theta0):
        if not v > 0:
            raise ValueError(f"cannot tune {n} from {v}: gains are tuned in log space, start it > 0 (--set {n}=...)")
    cfg = _remat_cfg(cfg)
    batched = plants is not None
    loss = objective_fn(cfg, names, batched, flavour, weights)
    data = _shard_batch(_as_arrays(plants)) if batched else _as_arrays(base)
    return optimise(make_train_step(loss, make_optimizer(lr), mode), theta0, data, steps, lr, progress)


def objective_gradient(cfg: Config, p: Params, names: Sequence[str]) -> np.ndarray:
    """dJ/d(gain) on one plant, natural units, by reverse mode (checkpointed chunks)."""
    theta = jnp.asarray([getattr(p, n) for n in names], jnp.result_type(float))
    return np.asarray(_grad_fn(_remat_cfg(cfg), tuple(names))(theta, _as_arrays(p)))


@functools.lru_cache(maxsize=16)
def _grad_fn(cfg: Config, names: tuple):
    loss = objective_fn(cfg, names, batched=False)
    return jax.jit(jax.grad(lambda th, pp: loss(th, pp)[0]))


def evaluate_batch(cfg: Config, plants: Params) -> dict:
    """Mean metrics over a plant batch (one jitted vmap); 'diverged' becomes the fraction diverged."""
    fn = _eval_fn(cfg)
    m = jax.device_get(fn(_shard_batch(_as_arrays(plants))))
    return {k: float(np.mean(np.asarray(v, float))) for k, v in m.items()}


_EVAL_CACHE: dict = {}


def _eval_fn(cfg: Config):
    if cfg not in _EVAL_CACHE:
        _EVAL_CACHE[cfg] = jax.jit(jax.vmap(lambda p: rollout(cfg, p)[0], in_axes=(plant_axes(),)))
    return _EVAL_CACHE[cfg]


def _nominal_cfg(cfg: Config) -> Config:
    """The nominal evaluation's Config: as `ukjax simulate` (record every RECORD_EVERY steps;
    fewer on very short horizons; recording does not change the metrics)."""
    n = cfg.n_steps
    rec = RECORD_EVERY if RECORD_EVERY < n else (max(1, n // 2) if n >= 2 else 0)
    return dataclasses.replace(cfg, remat_every=0, record_every=rec)


def evaluate(cfg: Config, p: Params, held_out: Params):
    """Metrics of gains ``p``: (nominal metrics, nominal record, held-out mean metrics).

    The nominal rollout is ``sim.simulate`` with record_every RECORD_EVERY, i.e. what
    ``ukjax simulate`` runs with its defaults, so its numbers are the same.
    """
    cfg0 = dataclasses.replace(cfg, remat_every=0, record_every=0)
    res = simulate(_nominal_cfg(cfg), p)
    gains = {n: getattr(p, n) for n in TUNABLE[cfg.controller]}
    return res.metrics, res.record, evaluate_batch(cfg0, held_out._replace(**gains))


# --- command line ---

def parse_names(spec: Optional[str], controller: str) -> tuple:
    """--params 'k_c,k_a' -> ('k_c', 'k_a'), checked against the controller's tunable gains."""
    if controller not in TUNABLE:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(TUNABLE)}")
    if spec is None:
        return DEFAULT_TUNED[controller]
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if not names:
        raise ValueError("--params is empty")
    for n in names:
        if n not in PARAM_NAMES:
            raise ValueError(f"--params: unknown parameter {n!r}; tunable for {controller}: {', '.join(TUNABLE[controller])}")
        if n not in TUNABLE[controller]:
            other = [c for c, g in TUNABLE.items() if n in g]
            why = f"a gain of {other[0]}" if other else "not a gain"
            raise ValueError(f"--params: {n} is {why}, not tunable for {controller}; "
                             f"tunable: {', '.join(TUNABLE[controller])}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"--params: {dup[0]} is given twice")
    return tuple(names)


def _check_args(args):
    if args.steps < 0:
        raise ValueError(f"--steps must be >= 0, got {args.steps}")
    if not (math.isfinite(args.lr) and args.lr > 0):
        raise ValueError(f"--lr must be a positive number, got {args.lr}")
    if args.robust is not None and args.robust < 1:
        raise ValueError(f"--robust must be >= 1, got {args.robust}")
    if args.worst not in FLAVOURS:
        raise ValueError(f"--worst must be one of {', '.join(FLAVOURS)}, got {args.worst!r}")
    if args.worst != "mean" and args.robust is None:
        raise ValueError(f"--worst {args.worst} needs --robust N (a batch of plants)")
    if getattr(args, "grad", "auto") not in ("auto",) + GRAD_MODES:
        raise ValueError(f"--grad must be auto, reverse or forward, got {args.grad!r}")


def grad_mode(choice: str, robust: Optional[int]) -> str:
    """--grad auto: forward mode for one rollout (measured 2.5x a rollout against 14.6x for
    checkpointed reverse mode, 20 s circle, 2-core CPU), reverse mode for a batch of plants."""
    if choice != "auto":
        return choice
    return "forward" if robust is None else "reverse"


def gains_file(cfg: Config, p: Params, names: Sequence[str]) -> dict:
    """gains.json: the controller's gains and every value that differs from the defaults.

    Loadable by ``ukjax simulate --gains`` (params.load_gains); the non-default plant or
    initial-state values (from --set or --gains) are included so simulate runs the same plant.
    """
    traj = cfg.trajectory if isinstance(cfg.trajectory, str) else cfg.trajectory.name
    ref = default_params(traj)
    keep = {f: float(v) for f, v in p._asdict().items()
            if f in TUNABLE[cfg.controller] or float(v) != float(getattr(ref, f))}
    return {"controller": cfg.controller, "trajectory": traj, "params": keep,
            "tuned": list(names), "T": cfg.n_steps * cfg.step, "dt": cfg.step}


def history_csv(hist: History, names: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["step", "objective", *names, "grad_norm", "skipped", "diverged", "time_s", "note"])
    for i in range(len(hist.step)):
        w.writerow([int(hist.step[i]), repr(float(hist.objective[i])),
                    *(repr(float(v)) for v in hist.theta[i]), repr(float(hist.grad_norm[i])),
                    int(bool(hist.skipped[i])), int(hist.diverged[i]), f"{hist.time_s[i]:.3f}", hist.note[i]])
    return buf.getvalue()


def run_tune_cli(args) -> dict:
    """``ukjax tune``: check everything, tune, then write gains.json, history.csv, loss.png,
    compare.png, summary.json and run.json (settings) into args.out. Returns the summary."""
    from .app import files, plots
    from .cli import default_dt, resolve_params

    _check_args(args)
    names = parse_names(args.params, args.controller)
    cfg = Config(trajectory=args.trajectory, controller=args.controller, T=args.T,
                 dt=default_dt(args.trajectory, args.dt), remat_every=REMAT_EVERY)
    base = resolve_params(args.trajectory, args.controller, args.gains, args.set)
    for n in names:
        if not getattr(base, n) > 0:
            raise ValueError(f"cannot tune {n} from {getattr(base, n)}: gains are tuned in log space, start it > 0")
    files.check_writable(args.out)

    mode = grad_mode(getattr(args, "grad", "auto"), args.robust)
    key = jax.random.PRNGKey(args.seed)
    dist = PlantDistribution()
    held_out = sample_plants(jax.random.fold_in(key, 1), base, N_HELD_OUT, dist)
    plants = None if args.robust is None else sample_plants(jax.random.fold_in(key, 0), base, args.robust, dist)

    before = evaluate(cfg, base, held_out)
    bar = _progress(args.steps)
    try:
        res = tune(cfg, base, names, args.steps, args.lr, plants, args.worst, mode=mode,
                   progress=(lambda k, J: bar.set_postfix_str(f"J={J:.4g}", refresh=False) or bar.update(1)) if bar else None)
    finally:
        if bar is not None:
            bar.close()
    if res.best_step == 0:
        p_after = base  # exactly the starting point (no exp(log(x)) round trip)
    else:
        p_after = with_gains(base, names, [float(v) for v in res.theta])
    after = evaluate(cfg, p_after, held_out) if res.best_step else before
    theta0 = np.asarray([getattr(base, n) for n in names], float)
    if plants is None:
        grad = res.grad0 / theta0  # dJ/dtheta = (dJ/du) / theta on the nominal plant
    else:
        grad = objective_gradient(cfg, base, names)

    summary = {
        "before": {"nominal": before[0], "held_out": before[2]},
        "after": {"nominal": after[0], "held_out": after[2]},
        "gradient": {n: float(g) for n, g in zip(names, grad)},
        "objective": describe(Weights()),
    }
    run = {"trajectory": args.trajectory, "controller": args.controller, "tuned": list(names),
           "T": cfg.n_steps * cfg.step, "dt": cfg.step, "dtype": "float32" if args.x32 else "float64",
           "steps": args.steps, "steps_run": int(res.history.step[-1]), "lr": args.lr,
           "robust": args.robust, "worst": args.worst if args.robust else None, "seed": args.seed,
           "gradient_mode": mode, "best_step": res.best_step, "stop_reason": res.stop_reason,
           "skipped_steps": int(np.sum(res.history.skipped)),
           "optimizer": f"optax.apply_if_finite(chain(clip_by_global_norm({CLIP_NORM}), adam(lr)), "
                        f"max_consecutive_errors={MAX_BAD_STEPS}) on log(gains)",
           "remat_every": cfg.remat_every, "plant_distribution": dist._asdict(), "sampled": list(SAMPLED),
           "held_out": N_HELD_OUT, "cvar_fraction": CVAR_FRACTION,
           "start": {n: float(v) for n, v in zip(names, theta0)},
           "seconds": float(res.history.time_s[-1])}

    run["dt_check"] = dt_check(cfg, base, p_after)
    # not part of J (RMS voltages hide short spikes): the peak wheel voltage on the nominal plant,
    # from the recorded grid (every RECORD_EVERY steps)
    run["U_peak"] = {name: float(np.max(np.abs(r[1]["U"]))) if r[1] is not None else None
                     for name, r in (("before", before), ("after", after))}

    files.ensure_dir(args.out)
    out = lambda name: os.path.join(args.out, name)  # noqa: E731
    files.write_text(out("history.csv"), history_csv(res.history, names))
    what = f"{args.controller} on the {args.trajectory}" + (f", {args.robust} plants ({args.worst})" if plants is not None else "")
    files.save_figure(plots.tune_loss_figure(res.history.step, res.history.objective, res.history.skipped,
                                             res.best_step, title=f"tuning {what}"), out("loss.png"))
    files.save_figure(plots.tune_compare_figure(before[1], after[1], before[0], after[0],
                                                title=f"{what}: before and after tuning"), out("compare.png"))
    files.write_json(out("run.json"), run)
    files.write_json(out("gains.json"), gains_file(cfg, p_after, names))
    files.write_json(out("summary.json"), summary)
    b, a = summary["before"], summary["after"]
    print(f"objective nominal {b['nominal']['objective']:.5g} -> {a['nominal']['objective']:.5g}, "
          f"held-out {b['held_out']['objective']:.5g} -> {a['held_out']['objective']:.5g} "
          f"(best step {res.best_step} of {run['steps_run']}); wrote {out('gains.json')}")
    rel = run["dt_check"]["after"]["rel_diff"]
    if rel > DT_CHECK_TOL:
        print(f"ukjax tune: warning: the tuned objective changes by {100 * rel:.2g}% when dt is halved: "
              f"the gains are close to what RK4 at dt = {cfg.step:g} s can resolve (see run.json)", file=sys.stderr)
    if res.stop_reason:
        print(f"ukjax tune: {res.stop_reason}", file=sys.stderr)
        if res.best_step == 0:
            raise SystemExit(1)  # nothing usable came out of the run
    return summary


DT_CHECK_TOL = 0.01


def dt_check(cfg: Config, before: Params, after: Params) -> dict:
    """Nominal objective at dt and at dt / 2, before and after: a resolution check of the gains.

    Tuning rewards high loop gain; near the limit of what RK4 resolves (the boundary layer of
    tau3, NOTES.md) J starts to depend on the step itself.
    """
    out = {}
    full = _nominal_cfg(cfg)  # as evaluate: compiled once
    half = dataclasses.replace(full, record_every=0, dt=cfg.step / 2)
    for name, p in (("before", before), ("after", after)):
        J, J2 = simulate(full, p).metrics["objective"], simulate(half, p).metrics["objective"]
        out[name] = {"objective": J, "objective_half_dt": J2, "rel_diff": abs(J - J2) / max(abs(J2), 1e-300)}
    return out


def _progress(steps):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=steps + 1, desc="tune", unit="step", disable=None, leave=False)


# --- tuned ARC vs tuned PID (README table and figure) ---

COMPARE_KEYS = ("objective", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms", "alpha_max")


def comparison_rows(run_dirs: Sequence[str]) -> list:
    """(label, nominal metrics, held-out metrics) for each tune output folder: its untuned
    start ('before') and its result ('after'); a start shared by several runs is listed once."""
    import json
    rows, seen = [], set()
    for d in run_dirs:
        with open(os.path.join(d, "summary.json"), encoding="utf-8") as f:
            s = json.load(f)
        with open(os.path.join(d, "run.json"), encoding="utf-8") as f:
            r = json.load(f)
        what = f"{r['trajectory']} {r['controller'].upper()}"
        robust = f", robust {r['robust']} {r['worst']}" if r.get("robust") else ""
        key = (r["trajectory"], r["controller"], json.dumps(s["before"]["nominal"], sort_keys=True))
        if key not in seen:
            seen.add(key)
            rows.append((f"{what} default", s["before"]["nominal"], s["before"]["held_out"]))
        rows.append((f"{what} tuned{robust}", s["after"]["nominal"], s["after"]["held_out"]))
    return rows


def comparison_markdown(rows) -> str:
    """A markdown table of comparison_rows (nominal plant; last column: held-out mean J)."""
    head = ["run", "J", "e RMS [m]", "e_ss RMS [m]", "e_max [m]", "U_A [V]", "U_B [V]", "U_C [V]",
            "alpha_max", "J held-out"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    fmt = lambda v: f"{v:.4g}" if abs(v) >= 1e-2 or v == 0 else f"{v:.2e}"  # noqa: E731
    for label, m, h in rows:
        lines.append("| " + " | ".join([label] + [fmt(m[k]) for k in COMPARE_KEYS] + [fmt(h["objective"])]) + " |")
    return "\n".join(lines) + "\n"


def write_comparison(run_dirs: Sequence[str], out: str) -> str:
    """comparison.md and comparison.png in ``out`` from several tune output folders."""
    from .app import files, plots
    rows = comparison_rows(run_dirs)
    files.ensure_dir(out)
    md = comparison_markdown(rows)
    files.write_text(os.path.join(out, "comparison.md"), md)
    files.save_figure(plots.tune_comparison_figure([(lbl, m) for lbl, m, _ in rows]),
                      os.path.join(out, "comparison.png"))
    return md


if __name__ == "__main__":  # python -m ukjax.tune OUT RUN_DIR... (the README's comparison)
    if len(sys.argv) < 3:
        sys.exit("usage: python -m ukjax.tune OUT_DIR TUNE_RUN_DIR...")
    print(write_comparison(sys.argv[2:], sys.argv[1]), end="")
