"""Gradient-based gain tuning as a library: log-space gains, optax, robust plant batches.

The loss is the objective J of objective.py (the same function ``ukjax simulate`` reports as
``objective``), computed from a rollout's metrics, on the nominal plant or reduced over a batch
of sampled plants (mean, CVaR or max). Rollouts flagged diverged (or with a non-finite J) are
left out of the loss: their frozen metrics are finite but meaningless; a step where every
rollout is left out is a bad step. Gains are optimised as u = log(gain), so they stay positive
and a step changes them by a relative amount. The optimiser is optax:
apply_if_finite(chain(clip_by_global_norm, adam)). Loss, gradient through the whole horizon and
the optax update form one jitted train step. The gradient is reverse mode (jax.checkpoint around
every step, and around chunks of steps when the horizon's carries would take more than
``REMAT_BYTES``: ``remat_steps``; memory is bounded) by default
(``grad_mode``), for the nominal plant and plant batches alike; forward mode (jax.jacfwd, one
tangent per gain, no checkpoints) on request. Both are exact and tested against central
differences.

Robust plants (``PlantDistribution``): mass-variation amplitude dm ~ U(0, dm_max); motor
mismatch dT1, dT2 ~ base + U(-h, h) independently; initial position (x0, y0) and velocity
(vx0, vy0) offsets ~ U(-h, h) around the base initial state. Training plants come from
PRNGKey(seed) folded with 0; the held-out plants used to evaluate before and after tuning
(``N_HELD_OUT`` of them, always, robust or not) from the same key folded with 1.

Where the gradient lies (issue 29: under sampled control and a voltage limit dJ/du is exact but
1e17-1e54, the landscape rough), ``gradient_check`` compares the derivative along a few random
directions with the secant over the step tuning takes, and ``method='auto'`` then tunes by CMA-ES
(evosax) instead, in log space within a box around the start, a generation's whole population
(x plants) evaluated as one batched program (``population_objective``).

Pure: no files, no printing, no progress bar (progress is a callback). ``tune_and_evaluate`` is
what ``ukjax tune`` runs; ukjax.app.tune writes its outputs.
"""
from __future__ import annotations

import dataclasses
import collections.abc
import functools
import math
import time
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .objective import Weights, needed, objective
from .params import PARAM_NAMES, Params
from . import control, xla
from .sim import Config, check_run, rollout, simulate, with_hardware


class _RegistryView(collections.abc.Mapping):
    """controller name -> one field of its ControllerSpec, read from the registry when asked
    (control.CONTROLLERS), so a controller registered later is tunable too."""

    def __init__(self, field: str):
        self._field = field

    def __getitem__(self, name):
        return getattr(control.CONTROLLERS[name], self._field)

    def __iter__(self):
        return iter(control.CONTROLLERS)

    def __len__(self):
        return len(control.CONTROLLERS)


#: Gains each controller may tune, and the default selection (the registry's: ARC all but alpha0
#: and k_e, the PID's three).
TUNABLE = _RegistryView("tunable")
DEFAULT_TUNED = _RegistryView("default_tuned")
FLAVOURS = ("mean", "cvar", "max")
CVAR_FRACTION = 0.2     # cvar: mean of the worst 20% of the batch (of the plants kept)
#: reverse mode checkpoints every RK4 step (integrate.solve): its backward pass keeps the loop's
#: carry per step and plant, at most CARRY_BYTES (158-174 bytes measured, float64, ARC and PID)
#: plus DELAY_BYTES per sample of measurement delay (48 measured), and recomputes each step from
#: it. Up to REMAT_BYTES for the whole horizon that is all; beyond, chunks of ~sqrt(steps) steps
#: are checkpointed too (remat_steps), and each chunk runs forward once more. 512 MiB (by this
#: bound; what XLA keeps is about half): at 20 s up to 104 plants run unchunked, so that a
#: --robust 256 run stays under issue 12's 700 MiB (benchmarks/JOURNAL.md).
CARRY_BYTES = 256
DELAY_BYTES = 64
REMAT_BYTES = 512 << 20
CLIP_NORM = 10.0        # global-norm clip of the log-space gradient (only spikes are clipped)
LOG_RANGE = 20.0        # the tuned gains stay within a factor e^20 of the start (finite at any lr)
MAX_BAD_STEPS = 5       # consecutive skipped steps before tuning stops
#: A log-space gradient norm above this is unusable: it means the linearised closed loop of the
#: discretised system is unstable (RK4 outside its stability region inside tau3's boundary layer,
#: see docs/model.md), so gradients grow exponentially with the horizon (measured: 1e15 after 0.3 s).
GRAD_LIMIT = 1e6
N_HELD_OUT = 64         # held-out plants for evaluation
RECORD_EVERY = 10       # as `ukjax simulate` (its --record-every default), for compare.png
GRAD_MODES = ("reverse", "forward")
DT_CHECK_TOL = 0.01     # dt_check: a relative change of J above this when dt is halved is suspect

#: Parameters a robust batch samples per plant for the omni robot (see PlantDistribution); another
#: system's are its System.sampled fields (``sampled_fields``), with noise_seed last.
SAMPLED = ("dm", "dT1", "dT2", "x0", "y0", "vx0", "vy0", "noise_seed")
#: what each kind of sampled field draws: (lo, hi) of the uniform draw from a PlantDistribution;
#: 'mass' is absolute (dm ~ U(0, dm_max)), the others are offsets from the base value
KINDS = {"mass": lambda d: (0.0, d.dm_max), "rel": lambda d: (-d.dT_half, d.dT_half),
         "pos": lambda d: (-d.pos_half, d.pos_half), "vel": lambda d: (-d.vel_half, d.vel_half)}


def _system(p_or_type):
    from .params import system_of
    return system_of(p_or_type)


def sampled_fields(p_or_type=Params) -> tuple:
    """The fields a robust batch samples for a parameter type's system, noise_seed last (the omni
    robot: SAMPLED)."""
    return tuple(f for f, _ in _system(p_or_type).sampled) + ("noise_seed",)


def default_distribution(base) -> "PlantDistribution":
    """PlantDistribution with base's system's overrides (System.distribution)."""
    return PlantDistribution(**_system(base).distribution)


class SettingError(ValueError):
    """A tuning setting out of range, worded with the argument names in braces (``template``)
    so that a caller can render them under its own names (the command line: its flags)."""

    #: the arguments of tune_and_evaluate that messages may name
    ARGS = ("steps", "lr", "n_plants", "flavour", "mode", "names", "method", "population", "box", "noise_seeds")

    def __init__(self, template: str, **values):
        self.template, self.values = template, values
        super().__init__(self.render())

    def render(self, names: Optional[dict] = None) -> str:
        names = names or {}
        return self.template.format(**{a: names.get(a, a) for a in self.ARGS}, **self.values)


class PlantDistribution(NamedTuple):
    """The uncertain-plant distribution of a robust batch (uniform, independent)."""
    dm_max: float = 1.0     # dm ~ U(0, dm_max): amplitude of m(t) = m + dm sin t [kg] (paper: 0.5)
    dT_half: float = 0.2    # dT1, dT2 ~ base + U(-dT_half, dT_half): motor constants off by +-20% [-]
    pos_half: float = 0.05  # x0, y0 ~ base + U(-pos_half, pos_half) [m]
    vel_half: float = 0.05  # vx0, vy0 ~ base + U(-vel_half, vel_half) [m/s]


def sample_plants(key, base: Params, n: int, dist: Optional[PlantDistribution] = None,
                  fold: Optional[int] = None) -> Params:
    """n plants around ``base``: Params whose SAMPLED fields are (n,) arrays, the rest base's floats.
    fold: draw with ``jax.random.fold_in(key, fold)`` instead of key (the same plants)."""
    if n < 1:
        raise ValueError(f"the number of plants must be >= 1, got {n}")
    dist = default_distribution(base) if dist is None else dist
    check_distribution(base, dist)
    kinds = _system(base).sampled
    centre = {f: getattr(base, f) for f, k in kinds if k != "mass"}
    return base._replace(**_draw_plants(key, fold, centre, n, dist, kinds))


@functools.partial(xla.jit, static_argnums=(1, 3, 4, 5))
def _draw_plants(key, fold: Optional[int], centre: dict, n: int, dist: PlantDistribution,
                 kinds: tuple = tuple(zip(SAMPLED[:-1], ("mass", "rel", "rel", "pos", "pos", "vel", "vel")))) -> dict:
    """The draws of sample_plants as one small program (eagerly, its dozen random ops compile one
    by one: about 1 s of a first `tune`). The seven uniform draws are one vmapped draw over their
    keys, so XLA compiles one threefry for them; the bits are those of seven separate calls."""
    if fold is not None:
        key = jax.random.fold_in(key, fold)
    dtype = jnp.result_type(float)
    vals = {}  # dm ~ U(0, dm_max); the others are base + U(-half, half)
    if kinds:  # a system with no uncertain fields: every plant is the nominal one (but its noise seed)
        keys = jax.random.split(key, len(kinds))  # noise_seed draws from its own key, below
        lo = jnp.asarray([KINDS[k](dist)[0] for _, k in kinds], dtype)
        hi = jnp.asarray([KINDS[k](dist)[1] for _, k in kinds], dtype)
        u = jax.vmap(lambda k, a, b: jax.random.uniform(k, (n,), dtype, a, b))(keys, lo, hi)
        for i, (f, k) in enumerate(kinds):
            vals[f] = u[i] if k == "mass" else centre[f] + u[i]
    # each plant its own measurement noise, seeded by the key (so by --seed): an integer below
    # 2^24, exact in float32 too; used only when noise is on
    vals["noise_seed"] = jax.random.randint(jax.random.fold_in(key, len(kinds)), (n,), 0, 2 ** 24).astype(dtype)
    return vals


def with_noise_seeds(key, base: Params, n_seeds: int, plants: Optional[Params] = None) -> Params:
    """A training batch of every plant (``plants``, or the nominal plant ``base``) x ``n_seeds``
    measurement-noise seeds: plant-major rows (plant i, seed j at row i n_seeds + j), the seeds
    integers below 2^24 drawn from ``key`` (the same seeds for every plant)."""
    if n_seeds < 1:
        raise ValueError(f"the number of noise seeds must be >= 1, got {n_seeds}")
    dtype = jnp.result_type(float)
    seeds = jax.random.randint(key, (n_seeds,), 0, 2 ** 24).astype(dtype)
    if plants is None:
        rows = {f: jnp.full((n_seeds,), getattr(base, f), dtype) for f in sampled_fields(base)}
    else:
        rows = {f: jnp.repeat(jnp.asarray(getattr(plants, f), dtype), n_seeds) for f in sampled_fields(base)}
        seeds = jnp.tile(seeds, int(plants.noise_seed.shape[0]))
    rows["noise_seed"] = seeds
    return (base if plants is None else plants)._replace(**rows)


def check_noise_seeds(noise_seeds: Optional[int], base: Params) -> None:
    """Raise SettingError when ``noise_seeds`` is given but below 1, or above 1 without
    measurement noise (every seed would give the same rollout)."""
    if noise_seeds is None:
        return
    if isinstance(noise_seeds, bool) or not isinstance(noise_seeds, int) or noise_seeds < 1:
        raise SettingError("{noise_seeds} must be an integer >= 1, got {v!r}", v=noise_seeds)
    if noise_seeds > 1 and not (float(base.noise_q) > 0 or float(base.noise_v) > 0):
        raise SettingError("{noise_seeds} {v} needs measurement noise (noise_q or noise_v > 0, with sampled control): "
                           "without it every seed gives the same rollout", v=noise_seeds)


def check_distribution(base: Params, dist: PlantDistribution) -> None:
    """Raise ValueError when ``dist`` around ``base`` allows a non-positive mass or motor constant."""
    sys_ = _system(base)
    rel = [f for f, k in sys_.sampled if k == "rel"]
    mass_ok = not any(k == "mass" for _, k in sys_.sampled) or dist.dm_max < getattr(base, sys_.mass)
    if not (mass_ok and all(getattr(base, f) - dist.dT_half > -1 for f in rel)):
        raise ValueError("the plant distribution allows a non-positive mass or motor constant")


def plant_axes(ptype: type = Params) -> Params:
    """vmap in_axes for a batch from ``sample_plants``: 0 on SAMPLED fields, None elsewhere
    (ptype: the system's parameter type)."""
    sampled = sampled_fields(ptype)
    return ptype(*(0 if f in sampled else None for f in ptype._fields))


def _as_arrays(p: Params) -> Params:
    dtype = jnp.result_type(float)
    return type(p)(*(jnp.asarray(v, dtype) for v in p))


def _batch_mesh(n: int):
    """A 1-D 'batch' Mesh over all devices when a batch of n divides evenly over them, else None.

    On several processes (jax.distributed) ``jax.devices()`` lists the devices of every process,
    so the mesh spans them all: the plants are split over the processes, and the reductions of
    the loss (its mean over the plants, hence the gradient) run across them inside the jit.
    """
    devs = jax.devices()
    if len(devs) < 2 or n % len(devs):
        return None
    from jax.sharding import Mesh
    return Mesh(np.array(devs), ("batch",))


def _put(v, sharding):
    """v (the same value in every process) as a global array of ``sharding``: each process feeds
    only its own shards (jax.make_array_from_callback), so it works across processes."""
    if sharding.is_fully_addressable:
        if isinstance(v, jax.Array) and len(v.devices()) == 1 and v.ndim:
            v = np.asarray(v)  # sharded from the host: no slicing program to compile for it
        return jax.device_put(v, sharding)
    host = np.asarray(v)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def _gather(x) -> np.ndarray:
    """The whole of a (possibly sharded across processes) result, on every process."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        if x.is_fully_replicated:
            return np.asarray(x.addressable_data(0))
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def _shard_batch(plants: Params) -> Params:
    """Spread a plant batch over all devices (of every process) when it divides evenly (else
    leave it on one device of each process, every process running the whole batch)."""
    mesh = _batch_mesh(plants.noise_seed.shape[0])
    if mesh is None:
        return plants
    from jax.sharding import NamedSharding, PartitionSpec
    row, rep = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())
    sampled = sampled_fields(plants)
    return type(plants)(*(_put(v, row if f in sampled else rep) for f, v in zip(plants._fields, plants)))


def _replicated_step(step_fn: Callable, mesh) -> Callable:
    """The train step with its gains and optimiser state replicated over ``mesh`` at every call.

    The step's outputs come back replicated over the mesh; feeding the first call the same
    placement keeps one compiled program for every step (else the first call, with arrays on one
    device, compiles a second one). Across processes the replicated inputs are global arrays
    built from each process's (identical) values; the outputs are returned as NumPy, except the
    optimiser state, which goes back in as it is.
    """
    from jax.sharding import NamedSharding, PartitionSpec
    rep = NamedSharding(mesh, PartitionSpec())

    def put(x):
        if isinstance(x, jax.Array) and x.sharding == rep:
            return x
        return _put(_gather(x), rep)

    def step(u, opt_state, data):
        u_new, state, loss, g, aux, finite = step_fn(put(u), jax.tree.map(put, opt_state), data)
        return (_gather(u_new), state, _gather(loss), _gather(g), _gather(aux), _gather(finite))

    return step


def reduce_batch(J, flavour: str, keep=None):
    """Robust loss of a batch of objectives J (B,) over the plants where ``keep`` is true.

    flavour: 'mean', 'cvar' (mean of the worst ceil(CVAR_FRACTION n) of the n kept plants) or
    'max'. keep: (B,) bool, default all. Left-out entries get neither value nor gradient (they
    are masked before any arithmetic, so a non-finite J there cannot leak in). With no plant
    kept the loss is NaN (a bad step for the optimiser).
    """
    if flavour not in FLAVOURS:
        raise ValueError(f"unknown robust flavour {flavour!r}; known: {', '.join(FLAVOURS)}")
    keep = jnp.ones(J.shape, bool) if keep is None else keep
    n = jnp.sum(keep.astype(jnp.int32))
    if flavour == "mean":
        loss = jnp.sum(jnp.where(keep, J, 0.0)) / jnp.maximum(n, 1).astype(J.dtype)
    elif flavour == "max":
        loss = jnp.max(jnp.where(keep, J, -jnp.inf))
    else:
        # the worst k of the kept plants, k known only at run time: sort all, weight the first k
        k = jnp.maximum(1, jnp.ceil(CVAR_FRACTION * n.astype(J.dtype))).astype(jnp.int32)
        top = jax.lax.top_k(jnp.where(keep, J, -jnp.inf), J.shape[0])[0]
        first = jnp.arange(J.shape[0]) < k
        loss = jnp.sum(jnp.where(first, top, 0.0)) / k.astype(J.dtype)
    return jnp.where(n > 0, loss, jnp.nan)


def with_gains(p: Params, names: Sequence[str], theta) -> Params:
    """p with the fields ``names`` set to the entries of theta (natural units)."""
    return p._replace(**{n: theta[i] for i, n in enumerate(names)})


def objective_fn(cfg: Config, names: Sequence[str], batched: bool, flavour: str = "mean",
                 weights: Optional[Weights] = None, full_metrics: bool = False, *,
                 remat_every: int = 0) -> Callable:
    """The tuning loss (theta, plants) -> (J, number of rollouts left out), theta in natural units.

    batched=False: plants is one Params (the nominal plant); True: a batch from sample_plants,
    reduced by ``flavour`` over the plants kept. A rollout flagged diverged, or whose J is not
    finite, is left out (the nominal plant alone: the loss is NaN). weights: None for the default
    objective (what simulate reports), else objective.objective(metrics, weights). The rollouts
    compute only the metrics J reads (objective.needed), unless full_metrics (every metric, as
    simulate and sweeps run them: the same J, for comparisons). remat_every: the rollouts'
    checkpoints for reverse mode (sim.rollout's; 0: none, the plain loop; tune's choice for a
    mode and a batch is remat_for).
    """
    names = tuple(names)
    one = _rollout_objective(cfg, weights, full_metrics, remat_every)

    def loss(theta, plants):
        if not batched:
            J, keep = one(with_gains(plants, names, theta))
            return jnp.where(keep, J, jnp.nan), (~keep).astype(jnp.int32)
        # every plant gets its own copy of the gains (sharded like the plants): reverse mode then
        # sums the per-plant cotangents once, after the scan. With one shared theta the backward
        # scan reduces theta's cotangent over the batch at every step, an all-reduce per step
        # across devices (18x slower on 2 devices, measured by the bench's grad_pp).
        n = plants.noise_seed.shape[0]
        tb = jnp.broadcast_to(theta, (n, theta.shape[0]))
        mesh = _batch_mesh(n)
        if mesh is not None:
            from jax.sharding import NamedSharding, PartitionSpec
            tb = jax.lax.with_sharding_constraint(tb, NamedSharding(mesh, PartitionSpec("batch", None)))
        J, keep = jax.vmap(lambda th, p: one(with_gains(p, names, th)), in_axes=(0, plant_axes(type(plants))))(tb, plants)
        return reduce_batch(J, flavour, keep), jnp.sum((~keep).astype(jnp.int32))

    return loss


def _rollout_objective(cfg: Config, weights: Optional[Weights] = None, full_metrics: bool = False,
                       remat_every: int = 0) -> Callable:
    """p -> (J, kept) of one rollout: J = objective(metrics, weights); kept: not flagged diverged
    and J finite (objective_fn)."""
    w = Weights() if weights is None else weights
    # the loss reads J alone: its rollouts keep only the metrics J reads (the loss's forward pass
    # 8-24% faster; benchmarks/JOURNAL.md)
    cfg = dataclasses.replace(cfg, metrics=None if full_metrics else needed(w, hardware=cfg.actuated, inputs=cfg.system.inputs))

    def one(p):
        m, _ = rollout(cfg, p, remat_every=remat_every)
        J = objective(m, w)
        return J, ~m["diverged"] & jnp.isfinite(J)

    return one


def make_optimizer(lr: float) -> optax.GradientTransformation:
    """adam after a global-norm clip, skipping non-finite updates (optax.apply_if_finite)."""
    return optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(CLIP_NORM), optax.adam(lr)),
                                 max_consecutive_errors=MAX_BAD_STEPS)


def make_train_step(loss_fn: Callable, optimizer: optax.GradientTransformation, mode: str = "reverse") -> Callable:
    """One jitted step: loss, gradient, optax update, in log space.

    Args:
      loss_fn: (theta, data) -> (loss, aux), theta in natural units (positive).
      optimizer: an optax transformation of the log-space parameters u = log(theta).
      mode: 'reverse' (jax.value_and_grad; with the loss's checkpoints, objective_fn's
        remat_every, memory is bounded) or 'forward' (jax.jacfwd, one tangent per gain: no
        residuals at all; its cost grows with the gain count, see grad_mode).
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

    return xla.jit(step)


class History(NamedTuple):
    """One row per evaluated step: the gains at which the loss and gradient were taken."""
    step: np.ndarray        # (S,) int
    objective: np.ndarray   # (S,) training loss
    theta: np.ndarray       # (S, P) gains, natural units
    grad_norm: np.ndarray   # (S,) ||dJ/du||, u = log(gain)
    skipped: np.ndarray     # (S,) bool: update skipped (see note)
    diverged: np.ndarray    # (S,) int: training rollouts diverged (left out of the loss)
    time_s: np.ndarray      # (S,) wall time since the start of the loop [s]
    note: np.ndarray        # (S,) str: '', 'non-finite', 'exploding' (norm > GRAD_LIMIT) or
                            # 'diverged' (every training rollout left out)


class TuneResult(NamedTuple):
    theta: np.ndarray       # best gains found (natural units); theta0 itself if nothing improved
    best_step: int
    grad0: np.ndarray       # dJ/du at the starting gains (log space, training loss)
    history: History
    stop_reason: str        # '' when all steps ran


_WHAT = {"non-finite": "non-finite gradient of the objective", "exploding": "exploding gradient of the objective",
         "diverged": "every training rollout diverged"}


def start_state(theta0, lr: float):
    """(theta0 as the loop's dtype, u0 = log theta0, the optimiser's initial state): where
    optimise starts (and the gradient check, which hands optimise its first step)."""
    theta0 = np.asarray(theta0, dtype=np.result_type(float) if jax.config.jax_enable_x64 else np.float32)
    u = jnp.log(jnp.asarray(theta0))
    return theta0, u, make_optimizer(lr).init(u)


def optimise(step_fn: Callable, theta0, data, steps: int, lr: float,
             progress: Optional[Callable[[int, float], None]] = None,
             n_plants: Optional[int] = None, first=None) -> TuneResult:
    """Run ``steps`` updates of a train step from make_train_step and keep the best gains.

    The gradient is taken at the starting point and after every update (steps + 1 evaluations;
    the last update is not applied). A step whose loss or gradient is not finite, or whose
    gradient norm exceeds GRAD_LIMIT, is skipped (its update is not applied) and the gains
    retreat halfway towards the last good point, since the same point would fail again (the
    loss is deterministic). After MAX_BAD_STEPS consecutive skips, or a bad starting point,
    tuning stops. The best row is the good row with the fewest diverged training rollouts
    and, among those, the lowest loss (losses over different sets of kept plants are not
    comparable; a step that diverges fewer plants is better). n_plants: the number of training rollouts (the aux of the step counts
    those left out), to name a step where all of them were 'diverged'. first: step_fn's output at
    the start (start_state), when the caller has it already (the gradient check): not recomputed.
    """
    theta0, u, opt_state = start_state(theta0, lr)
    # every update stays within a factor e^LOG_RANGE of the start, so the gains (and a retreat
    # towards them) stay finite whatever the learning rate
    u_lo, u_hi = u - LOG_RANGE, u + LOG_RANGE
    u_good = None
    rows, bad, stop, g0 = [], 0, "", None
    best, best_key = 0, (math.inf, math.inf)
    t0 = time.perf_counter()
    for k in range(steps + 1):
        u_new, state_new, loss, g, div, finite = first if k == 0 and first is not None else step_fn(u, opt_state, data)
        u_new = jnp.clip(u_new, u_lo, u_hi)
        loss, div, g = float(loss), int(div), np.asarray(g)
        with np.errstate(over="ignore", invalid="ignore"):
            gnorm = float(np.linalg.norm(g))
        if bool(finite) and gnorm <= GRAD_LIMIT:
            note = ""
        elif n_plants is not None and div >= n_plants:
            note = "diverged"
        else:
            note = "non-finite" if not bool(finite) else "exploding"
        with np.errstate(over="ignore"):
            theta = theta0 if k == 0 else np.exp(np.asarray(u))
        rows.append((k, loss, theta, gnorm, bool(note), div, time.perf_counter() - t0, note))
        if k == 0:
            g0 = g
        if not note and (div, loss) < best_key:
            best, best_key = k, (div, loss)
        if progress:
            progress(k, loss)
        if k == steps:
            break
        if note:
            bad += 1
            if u_good is None or bad >= MAX_BAD_STEPS:
                where = "at the starting gains" if u_good is None else f"in {bad} consecutive steps"
                stop = (f"stopped at step {k}: {_WHAT[note]} {where}; "
                        f"the best gains with a usable gradient are kept")
                break
            u = u_good + 0.5 * (u - u_good)
            continue
        bad = 0
        u_good, u, opt_state = u, u_new, state_new
    hist = History(*(np.asarray(c) for c in zip(*rows)))
    return TuneResult(np.asarray(rows[best][2]), best, g0, hist, stop)


def remat_steps(cfg: Config, n_plants: int = 1) -> int:
    """Reverse mode's remat_every for ``n_plants`` rollouts of ``cfg``. The bound counts a carry
    per step, also for sampled control, which keeps one per sample (n_sub times fewer): it errs
    on the safe side, as does CARRY_BYTES (XLA's memory analysis puts what reverse mode keeps at
    64-92 bytes per step and plant). Returns cfg.n_steps (every step
    checkpointed, nothing else: one forward pass, then the backward) when the carries of the whole
    horizon fit REMAT_BYTES, else chunks of about sqrt(n_steps) steps (about 2 sqrt(n_steps)
    carries per plant; each chunk runs forward once more): the first divisor of n_steps from
    ceil(sqrt(n_steps)) to twice that, so no shorter last chunk needs a loop of its own, else
    ceil(sqrt(n_steps)). Every step alone is the faster while it fits (one plant: 3.4x a forward
    pass against 4.4x with chunks; benchmarks/JOURNAL.md)."""
    n = cfg.n_steps
    if n * max(1, n_plants) * _carry_bytes(cfg) <= REMAT_BYTES:
        return n
    r = math.isqrt(n - 1) + 1
    return next((d for d in range(r, 2 * r + 1) if n % d == 0), r)


def remat_bytes(cfg: Config, n_plants: int = 1) -> float:
    """About what reverse mode's checkpoints keep for ``n_plants`` rollouts (remat_steps), in bytes."""
    R, n = remat_steps(cfg, n_plants), cfg.n_steps
    kept = n if R >= n else n / R + R
    return kept * max(1, n_plants) * _carry_bytes(cfg)


def _carry_bytes(cfg: Config) -> int:
    return CARRY_BYTES + DELAY_BYTES * cfg.delay


def remat_for(cfg: Config, mode: str = "reverse", n_plants: int = 1, remat_every: Optional[int] = None) -> int:
    """The checkpoints (sim.rollout's remat_every) a gradient of ``mode`` over ``n_plants``
    rollouts of cfg runs with: reverse mode the caller's remat_every, or remat_steps when it is
    None (tune's choice); forward mode stores no residuals, so it runs the plain loop, 0 (the
    same numbers, measured bitwise), which is also what keeps the parameters' spread zero
    differentiated there (sim.rollout: 22 against 35 ms for the nominal plant's jacfwd).

    Raises:
      ValueError: remat_every neither None nor an integer >= 0; an unknown mode.
    """
    if remat_every is not None and (isinstance(remat_every, bool) or not isinstance(remat_every, int)
                                    or remat_every < 0):
        raise ValueError(f"remat_every must be None (tune's choice) or an integer >= 0, got {remat_every!r}")
    if mode not in GRAD_MODES:
        raise ValueError(f"unknown gradient mode {mode!r}; known: {', '.join(GRAD_MODES)}")
    if mode == "forward":
        return 0
    return remat_steps(cfg, n_plants) if remat_every is None else remat_every


def check_start(base: Params, names: Sequence[str]) -> None:
    """Raise ValueError unless every gain in ``names`` is > 0 in ``base`` (tuned in log space)."""
    for n in names:
        v = float(getattr(base, n))
        if not v > 0:
            raise ValueError(f"cannot tune {n} from {v}: gains are tuned in log space, start it > 0")


def tune(cfg: Config, base: Params, names: Sequence[str], steps: int = 100, lr: float = 0.05,
         plants: Optional[Params] = None, flavour: str = "mean", progress=None,
         weights: Optional[Weights] = None, mode: str = "reverse", *,
         remat_every: Optional[int] = None) -> TuneResult:
    """Tune the gains ``names`` from their values in ``base`` (the optimiser loop alone).

    Args:
      cfg: Config.
      base: starting Params (the nominal plant); every tuned gain must be > 0.
      names: parameters to tune (log space).
      steps: optimiser updates; lr: adam learning rate (relative change per step, roughly).
      plants: None (nominal plant) or a batch from sample_plants, reduced by ``flavour``.
      progress: optional callback(step, loss); weights: see objective_fn; mode: see make_train_step.
      remat_every: reverse mode's checkpoints (sim.rollout's remat_every): None is tune's choice,
        remat_steps for the rollouts of a step; forward mode runs none whatever it is (remat_for).
    Returns:
      TuneResult.
    Raises:
      ValueError: a tuned gain that is not > 0; t_s >= T (sim.check_run).
    """
    step, theta0, data, n = train_setup(cfg, base, names, lr, plants, flavour, weights, mode,
                                        remat_every=remat_every)
    return optimise(step, theta0, data, steps, lr, progress, n)


def train_setup(cfg: Config, base: Params, names: Sequence[str], lr: float = 0.05,
                plants: Optional[Params] = None, flavour: str = "mean",
                weights: Optional[Weights] = None, mode: str = "reverse", *, remat_every: Optional[int] = None):
    """What tune's loop runs: (train step, starting gains, its data, training rollouts per step);
    remat_every: as in tune (None: remat_for's choice)."""
    names = tuple(names)
    check_start(base, names)
    check_run(cfg, base)
    theta0 = [float(getattr(base, n)) for n in names]
    batched = plants is not None
    n = int(plants.noise_seed.shape[0]) if batched else 1
    cfg = with_hardware(cfg, base)
    loss = objective_fn(cfg, names, batched, flavour, weights, remat_every=remat_for(cfg, mode, n, remat_every))
    data = _shard_batch(_as_arrays(plants)) if batched else _as_arrays(base)
    step = make_train_step(loss, make_optimizer(lr), mode)
    mesh = _batch_mesh(n) if batched else None
    if mesh is not None:
        step = _replicated_step(step, mesh)
    return step, theta0, data, n


def objective_gradient(cfg: Config, p: Params, names: Sequence[str]) -> np.ndarray:
    """dJ/d(gain) on one plant, natural units, by forward mode (one tangent per gain): what a
    ``--robust`` run reports at its start. Called once, so its program's size matters more than
    its speed: about half the reverse-mode one's (loaded, each holds tens of MiB of XLA:CPU's
    runtime, what bounds ``tune --robust``'s peak memory)."""
    theta = jnp.asarray([getattr(p, n) for n in names], jnp.result_type(float))
    return np.asarray(_grad_fn(cfg, tuple(names))(theta, _as_arrays(p)))


@functools.lru_cache(maxsize=16)
def _grad_fn(cfg: Config, names: tuple):
    loss = objective_fn(cfg, names, batched=False)
    return xla.jit(jax.jacfwd(lambda th, pp: loss(th, pp)[0]))


def evaluate_batch(cfg: Config, plants: Params) -> dict:
    """Mean metrics and objective over a plant batch (one jitted vmap); 'diverged' becomes the
    fraction diverged."""
    m = {k: _gather(v) for k, v in _eval_fn(cfg)(_shard_batch(_as_arrays(plants))).items()}
    return {k: float(np.mean(np.asarray(v, float))) for k, v in m.items()}


_EVAL_CACHE: dict = {}


def _metrics_and_objective(cfg: Config, p: Params) -> dict:
    m, _ = rollout(cfg, p)
    return dict(m, objective=objective(m))


def _eval_fn(cfg: Config):
    if cfg not in _EVAL_CACHE:
        _EVAL_CACHE[cfg] = xla.jit(jax.vmap(functools.partial(_metrics_and_objective, cfg),
                                            in_axes=(plant_axes(cfg.system.params),)))
    return _EVAL_CACHE[cfg]


def _nominal_cfg(cfg: Config) -> Config:
    """The nominal evaluation's Config: as `ukjax simulate` (record every RECORD_EVERY steps;
    fewer on very short horizons; recording does not change the metrics)."""
    n = cfg.n_steps
    rec = RECORD_EVERY if RECORD_EVERY < n else (max(1, n // 2) if n >= 2 else 0)
    return dataclasses.replace(cfg, record_every=rec)


class Evaluation(NamedTuple):
    """Gains evaluated on the nominal plant and on the held-out plants."""
    nominal: dict           # metrics incl. objective, as ``ukjax simulate`` reports them
    record: Optional[dict]  # the nominal rollout recorded every RECORD_EVERY steps (NumPy), or None
    held_out: dict          # mean metrics over the held-out plants ('diverged': the fraction)


def evaluate(cfg: Config, p: Params, held_out: Params) -> Evaluation:
    """Metrics of gains ``p`` on the nominal plant and the held-out plants.

    The nominal rollout is ``sim.simulate`` with record_every RECORD_EVERY, i.e. what
    ``ukjax simulate`` runs with its defaults, so its numbers are the same. The held-out plants
    take p's controller gains.
    """
    cfg0 = dataclasses.replace(cfg, record_every=0)
    res = simulate(_nominal_cfg(cfg), p)
    gains = {n: getattr(p, n) for n in TUNABLE[cfg.controller]}
    return Evaluation(res.metrics, res.record, evaluate_batch(cfg0, held_out._replace(**gains)))


def dt_check(cfg: Config, before: Params, after: Params) -> dict:
    """Nominal objective at dt and at dt / 2, before and after: a resolution check of the gains.

    Tuning rewards high loop gain; near the limit of what RK4 resolves (the boundary layer of
    tau3, docs/model.md) J starts to depend on the step itself. rel_diff above DT_CHECK_TOL is suspect.
    """
    return {"before": _dt_row(cfg, before), "after": _dt_row(cfg, after)}


def _dt_row(cfg: Config, p: Params, J: Optional[float] = None) -> dict:
    """The dt check of p; J: p's nominal objective where evaluate has it (the same rollout)."""
    if J is None:
        J = simulate(_nominal_cfg(cfg), p).metrics["objective"]  # as evaluate: compiled once
    return _dt_row_from(J, _half_dt_objective(cfg, p))


def _half_dt_objective(cfg: Config, p: Params) -> float:
    return simulate(dataclasses.replace(_nominal_cfg(cfg), record_every=0, dt=cfg.step / 2), p).metrics["objective"]


def _dt_row_from(J: float, J2: float) -> dict:
    return {"objective": J, "objective_half_dt": J2, "rel_diff": abs(J - J2) / max(abs(J2), 1e-300)}


# --- the gradient check and CMA-ES (issue 29) ---

#: the tuning methods of tune_and_evaluate: 'auto' is the gradient where the gradient check finds
#: it informative, CMA-ES otherwise
METHODS = ("auto", "gradient", "cmaes")
CHECK_DIRECTIONS = 3    # random unit directions of the gradient check
#: a direction agrees when rel_error = |observed - predicted| / max(|observed|, |predicted|) is
#: below this: the same sign and magnitudes within a factor 2 (0.5 < observed / predicted < 2)
CHECK_TOL = 0.5
#: the gradient is informative when it is finite and at least this many directions agree (a majority)
CHECK_AGREE = 2
BOX = math.exp(3.0)     # CMA-ES searches log(gain) within log(start) +- log(BOX): a factor e^3 each way
#: CMA-ES's initial step size (std of log gain) as a fraction of the box's half-width log(box):
#: 1/3, so the box is 3 sigma each way (at the default box, sigma 1: gains a factor e apart)
CMA_SIGMA = 1.0 / 3.0
POPULATION = 16         # CMA-ES candidates per generation by default


def population_objective(cfg: Config, names: Sequence[str], batched: bool, flavour: str = "mean",
                         weights: Optional[Weights] = None) -> Callable:
    """(thetas (N, P) natural units, plants) -> (J (N,), left out (N,) int): the tuning loss of
    objective_fn for N candidate gain sets at once, as ONE vmap of N x B rollouts (B: the plants
    of a robust batch, 1 for the nominal plant), reduced per candidate by ``flavour``. The N x B
    rows are spread over the devices when they divide evenly (the rows of a batch are computed
    lane by lane, so a candidate's J does not depend on the split). Forward rollouts only, with
    no checkpoints (they would not change the values)."""
    names = tuple(names)
    one = _rollout_objective(cfg, weights)

    def f(thetas, plants):
        N = thetas.shape[0]
        B = int(plants.noise_seed.shape[0]) if batched else 1
        tb = jnp.repeat(thetas, B, axis=0) if B > 1 else thetas  # row i B + j: candidate i, plant j
        mesh = _batch_mesh(N * B)
        row = None
        if mesh is not None:
            from jax.sharding import NamedSharding, PartitionSpec
            row = NamedSharding(mesh, PartitionSpec("batch"))
            tb = jax.lax.with_sharding_constraint(tb, NamedSharding(mesh, PartitionSpec("batch", None)))
        if batched:
            ptype = type(plants)
            sampled = sampled_fields(ptype)
            pb = ptype(*(jnp.tile(v, N) if fld in sampled else v for fld, v in zip(ptype._fields, plants)))
            if row is not None:
                pb = ptype(*(jax.lax.with_sharding_constraint(v, row) if fld in sampled else v
                             for fld, v in zip(ptype._fields, pb)))
            J, keep = jax.vmap(lambda th, p: one(with_gains(p, names, th)), in_axes=(0, plant_axes(ptype)))(tb, pb)
        else:
            J, keep = jax.vmap(lambda th: one(with_gains(plants, names, th)))(tb)
        J, keep = J.reshape(N, B), keep.reshape(N, B)
        loss = jax.vmap(lambda j, k: reduce_batch(j, flavour, k))(J, keep)
        return loss, jnp.sum((~keep).astype(jnp.int32), axis=1)

    return f


@functools.lru_cache(maxsize=16)
def _population_program(cfg: Config, names: tuple, batched: bool, flavour: str, weights: Optional[Weights]):
    return xla.jit(population_objective(cfg, names, batched, flavour, weights))


class GradientCheck(NamedTuple):
    """Does the gradient predict how J changes over a step of the size tuning takes?"""
    informative: bool
    reason: str             # one line: why (not)
    step: float             # s: the length of the step in log-gain space
    directions: np.ndarray  # (K, P) unit directions d in log-gain space
    predicted: np.ndarray   # (K,) s dJ/du . d
    observed: np.ndarray    # (K,) J(u + s d) - J(u), the same batched program for both
    rel_error: np.ndarray   # (K,) |observed - predicted| / max(|observed|, |predicted|)
    objective: float        # J(u) of that program
    left_out: int           # the start's training rollouts left out there
    rollouts: int           # rollouts it took (K + 1 candidates x the plants)

    def as_dict(self) -> dict:
        agree = self.rel_error < CHECK_TOL
        return {"informative": bool(self.informative), "reason": self.reason, "step": self.step,
                "directions": self.directions, "predicted": self.predicted, "observed": self.observed,
                "rel_error": self.rel_error, "agree": agree, "n_agree": int(np.sum(agree)),
                "threshold": {"rel_error_below": CHECK_TOL, "directions_agreeing_at_least": CHECK_AGREE,
                              "measure": "rel_error = |observed - predicted| / max(|observed|, |predicted|): "
                                         "observed = J(u + s d) - J(u), predicted = s dJ/du . d, u = log(gains), "
                                         "d a random unit direction; below 0.5 means the same sign and a ratio "
                                         "within a factor 2"},
                "objective": self.objective, "left_out": self.left_out, "rollouts": self.rollouts}


def check_step(lr: float, n_gains: int) -> float:
    """The step length the gradient check measures over: adam's first step, lr on every log gain
    (|u_1 - u_0| = lr sqrt(P) whatever the gradient's size)."""
    return float(lr) * math.sqrt(n_gains)


def gradient_check(pop_fn: Callable, u0, grad_u, data, step: float, key, n_plants: int = 1,
                   n_dirs: int = CHECK_DIRECTIONS) -> GradientCheck:
    """Compare the directional derivative s g.d with the secant J(u0 + s d) - J(u0) along n_dirs
    random unit directions d (drawn from ``key``); J(u0) and the n_dirs secant ends are ONE call of
    ``pop_fn`` (population_objective's program). Informative: g finite and at least CHECK_AGREE
    directions with rel_error below CHECK_TOL."""
    u0 = jnp.asarray(u0)
    g = np.asarray(grad_u, float)
    d = jax.random.normal(key, (n_dirs, u0.shape[0]), u0.dtype)
    d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
    us = jnp.concatenate([u0[None], u0[None] + step * d])
    J, left = pop_fn(jnp.exp(us), data)
    J, left = _gather(J).astype(float), _gather(left)
    d = np.asarray(d, float)
    with np.errstate(all="ignore"):
        pred = step * (d @ g)
        obs = J[1:] - J[0]
        err = np.abs(obs - pred) / np.maximum(np.maximum(np.abs(obs), np.abs(pred)), 1e-300)
    err = np.where(np.isfinite(err), err, np.inf)
    n_ok = int(np.sum(err < CHECK_TOL))
    if not np.all(np.isfinite(g)):
        ok, why = False, "the gradient at the start is not finite"
    elif not np.isfinite(J[0]):
        ok, why = False, "J at the start is not finite"
    else:
        ok = n_ok >= CHECK_AGREE
        ratio = np.nanmax(np.abs(pred) / np.maximum(np.abs(obs), 1e-300)) if n_ok < n_dirs else None
        why = (f"the gradient predicts the change of J over a step of {step:.3g} in log(gains) along "
               f"{n_ok} of {n_dirs} random directions (relative error < {CHECK_TOL:g}"
               + (f"; predicted/observed up to {ratio:.3g}" if ratio is not None else "") + ")")
    return GradientCheck(bool(ok), why, float(step), d, pred, obs, err, float(J[0]), int(left[0]),
                         (n_dirs + 1) * n_plants)


def choose_method(method: str, check: GradientCheck) -> tuple:
    """(method, reason): 'gradient' or 'cmaes'; auto: the gradient where the check found it informative."""
    if method == "gradient":
        return "gradient", "--method gradient" + ("" if check.informative else " (the gradient check failed: " + check.reason + ")")
    if method == "cmaes":
        return "cmaes", "--method cmaes"
    if check.informative:
        return "gradient", "auto: " + check.reason
    if not math.isfinite(check.objective):  # a broken start: the gradient's loop says why and stops
        return "gradient", "auto: " + check.reason + " (nothing to tune from)"
    return "cmaes", "auto: " + check.reason + "; CMA-ES instead"


def _cma_es(population: int, n: int, sigma: float):
    """evosax's CMA-ES (0.3 API: CMA_ES(population_size, solution); init(key, mean, params);
    ask(key, state, params); tell(key, population, fitness, state, params)) and its params."""
    from evosax.algorithms import CMA_ES
    es = CMA_ES(population_size=population, solution=jnp.zeros(n, jnp.result_type(float)))
    return es, es.default_params.replace(std_init=jnp.asarray(sigma, jnp.result_type(float)))


@functools.lru_cache(maxsize=8)
def _cma_program(cfg: Config, names: tuple, batched: bool, flavour: str, weights: Optional[Weights],
                 population: int, half: float):
    """(init(key), generation(state, key, u0, data, scale)) of CMA-ES in z = log(gains) - log(start):
    one generation (ask, the whole population's rollouts, tell) is one jitted program. Candidates
    outside the box |z| <= half are evaluated at their clip onto the box and penalised by
    scale |z - clip(z)|^2 (the ranking CMA-ES sees; J itself is the clipped point's)."""
    es, params = _cma_es(population, len(names), CMA_SIGMA * half)
    pop = population_objective(cfg, names, batched, flavour, weights)

    def init(key):
        # strongly typed, as generation returns it (else its second call compiles again)
        state = es.init(key, jnp.zeros(len(names), jnp.result_type(float)), params)
        return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), state)

    def generation(state, key, u0, data, scale):
        k_ask, k_tell = jax.random.split(key)
        # CMA-ES itself runs whole on every device, as on one (no sums split over devices: the
        # same bits); only the rollouts are spread over them (population_objective)
        mesh = _batch_mesh(population * (int(data.noise_seed.shape[0]) if batched else 1))
        whole = lambda x: x  # noqa: E731
        if mesh is not None:
            from jax.sharding import NamedSharding, PartitionSpec
            rep = NamedSharding(mesh, PartitionSpec())
            whole = lambda x: jax.tree.map(lambda v: jax.lax.with_sharding_constraint(v, rep), x)  # noqa: E731
        z, state = whole(es.ask(k_ask, state, params))
        zc = jnp.clip(z, -half, half)
        J, left = whole(pop(jnp.exp(u0 + zc), data))
        fit = J + scale * jnp.sum((z - zc) ** 2, axis=1)  # NaN (every rollout left out): ranked last
        state, _ = es.tell(k_tell, z, fit, state, params)
        return whole(state), zc, J, left

    return xla.jit(init), xla.jit(generation)


def cmaes(cfg: Config, base: Params, names: Sequence[str], generations: int, population: int = POPULATION,
          box: float = BOX, plants: Optional[Params] = None, flavour: str = "mean",
          weights: Optional[Weights] = None, seed: int = 0, start: Optional[tuple] = None,
          progress=None) -> TuneResult:
    """Tune the gains ``names`` by CMA-ES (evosax) in log space within a factor ``box`` of the start.

    The mean starts at the start's gains, the step size at CMA_SIGMA log(box). Every generation is
    one jitted program: the population x plants rollouts in one vmap (population_objective). The
    result is the best candidate over all generations (fewest rollouts left out, then lowest loss),
    or the start when none beats it. History: row 0 the start, then one row per generation with
    the best J so far and its gains (grad_norm: the start's ||dJ/du||, NaN after; diverged: the
    generation's rollouts left out; skipped: every one of them was).

    start: (J, left out, dJ/du) at the start when the caller has them (the gradient check), else
    J from the same program and no gradient. seed: PRNGKey(seed) folded with 3 drives CMA-ES.
    """
    names = tuple(names)
    check_start(base, names)
    check_run(cfg, base)
    cfg = with_hardware(cfg, base)
    batched = plants is not None
    n_pl = int(plants.noise_seed.shape[0]) if batched else 1
    data = _shard_batch(_as_arrays(plants)) if batched else _as_arrays(base)
    theta0, u0, _ = start_state([float(getattr(base, n)) for n in names], 0.05)
    if start is None:
        J, left = _population_program(cfg, names, batched, flavour, weights)(jnp.exp(u0)[None], data)
        start = (float(_gather(J)[0]), int(_gather(left)[0]), np.full(len(names), np.nan))
    J0, left0, g0 = start
    half = math.log(box)
    init, generation = _cma_program(cfg, names, batched, flavour, weights, int(population), half)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 3)
    state = init(jax.random.fold_in(key, 0))
    mesh = _batch_mesh(int(population) * n_pl)
    if mesh is not None:  # as the generations return it (replicated): one compiled program for them all
        from jax.sharding import NamedSharding, PartitionSpec
        state = jax.device_put(state, NamedSharding(mesh, PartitionSpec()))
    scale = jnp.asarray(abs(J0) + 1.0 if math.isfinite(J0) else 1.0, u0.dtype)
    with np.errstate(over="ignore", invalid="ignore"):
        g0n = float(np.linalg.norm(np.asarray(g0, float)))
    t0 = time.perf_counter()
    best_theta, best_key, best_gen = theta0, ((left0, J0) if math.isfinite(J0) else (math.inf, math.inf)), 0
    rows = [(0, J0, theta0, g0n, False, left0, 0.0, "")]
    if progress:
        progress(0, J0)
    u0_np = np.asarray(u0)
    for k in range(1, generations + 1):
        state, zc, J, left = generation(state, jax.random.fold_in(key, k), u0, data, scale)
        zc, J, left = np.asarray(_gather(zc)), np.asarray(_gather(J), float), np.asarray(_gather(left))
        ok = np.isfinite(J)
        if np.any(ok):
            i = min(np.flatnonzero(ok), key=lambda j: (int(left[j]), float(J[j])))
            if (int(left[i]), float(J[i])) < best_key:
                best_key, best_gen = (int(left[i]), float(J[i])), k
                best_theta = np.exp(u0_np + zc[i])
        skipped = not np.any(ok)
        rows.append((k, best_key[1], best_theta, math.nan, skipped, int(np.sum(left)),
                     time.perf_counter() - t0, "diverged" if skipped else ""))
        if progress:
            progress(k, best_key[1])
    hist = History(*(np.asarray(c) for c in zip(*rows)))
    return TuneResult(np.asarray(best_theta), best_gen, np.asarray(g0), hist, "")


# --- settings and the whole job ---

def tuned_names(names: Optional[Sequence[str]], controller: str) -> tuple:
    """The gains to tune, checked against the controller's tunable gains (None: DEFAULT_TUNED).

    Raises:
      SettingError naming ``names``; ValueError for an unknown controller.
    """
    if controller not in TUNABLE:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(TUNABLE)}")
    if names is None:
        return DEFAULT_TUNED[controller]
    names = list(names)
    if not names:
        raise SettingError("{names} is empty")
    known = ", ".join(TUNABLE[controller])
    for n in names:
        if n not in PARAM_NAMES:
            raise SettingError("{names}: unknown parameter {n!r}; tunable for {c}: {known}", n=n, c=controller, known=known)
        if n not in TUNABLE[controller]:
            other = [c for c, g in TUNABLE.items() if n in g]
            why = f"a gain of {other[0]}" if other else "not a gain"
            raise SettingError("{names}: {n} is {why}, not tunable for {c}; tunable: {known}",
                               n=n, why=why, c=controller, known=known)
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SettingError("{names}: {n} is given twice", n=dup[0])
    return tuple(names)


def check_settings(steps: int, lr: float, n_plants: Optional[int], flavour: str, mode: str,
                   method: str = "auto", population: Optional[int] = None, box: float = BOX) -> None:
    """Raise SettingError for a tuning setting out of range (see tune_and_evaluate)."""
    if steps < 0:
        raise SettingError("{steps} must be >= 0, got {v}", v=steps)
    if not (math.isfinite(lr) and lr > 0):
        raise SettingError("{lr} must be a positive number, got {v}", v=lr)
    if n_plants is not None and n_plants < 1:
        raise SettingError("{n_plants} must be >= 1, got {v}", v=n_plants)
    if flavour not in FLAVOURS:
        raise SettingError("{flavour} must be one of " + ", ".join(FLAVOURS) + ", got {v!r}", v=flavour)
    if flavour != "mean" and n_plants is None:
        raise SettingError("{flavour} {v} needs {n_plants} (a batch of plants)", v=flavour)
    if mode not in ("auto",) + GRAD_MODES:
        raise SettingError("{mode} must be auto, reverse or forward, got {v!r}", v=mode)
    if method not in METHODS:
        raise SettingError("{method} must be auto, gradient or cmaes, got {v!r}", v=method)
    if population is not None and (isinstance(population, bool) or not isinstance(population, int) or population < 2):
        raise SettingError("{population} must be an integer >= 2 (CMA-ES ranks its candidates), got {v!r}", v=population)
    if not (isinstance(box, (int, float)) and not isinstance(box, bool) and math.isfinite(box) and box > 1):
        raise SettingError("{box} must be a factor > 1 (the gains stay within start / F .. start x F), got {v!r}", v=box)


def grad_mode(choice: str, n_plants: Optional[int]) -> str:
    """'auto': reverse mode, for one rollout and for a batch of plants (n_plants is kept for
    callers; it no longer matters). With every step checkpointed (remat_steps) it is the cheaper
    mode at every batch size (benchmarks/grad_ratio.json: 0.7x forward mode for one plant, 0.44x
    for 256)."""
    if choice != "auto":
        return choice
    return "reverse"


class TuneReport(NamedTuple):
    """What ``tune_and_evaluate`` returns: the tuned Params and everything measured about them."""
    names: tuple                # the tuned gains
    base: Params                # the start (the nominal plant)
    params: Params              # the result: base with the best gains (base itself if none better)
    result: TuneResult          # the optimiser's history
    before: Evaluation          # base on the nominal and held-out plants
    after: Evaluation           # params likewise (before itself when nothing improved)
    gradient: np.ndarray        # dJ/d(gain) at base on the nominal plant, natural units
    dt_check: dict              # see dt_check
    mode: str                   # the gradient mode used
    n_plants: Optional[int]     # training plants (None: the nominal plant)
    dist: PlantDistribution
    method: str = "gradient"    # the method that ran: 'gradient' or 'cmaes'
    method_reason: str = ""     # why (choose_method)
    gradient_check: Optional[GradientCheck] = None
    rollouts: int = 0           # the tuning's rollout budget (gradient: evaluations x plants; CMA-ES:
                                # population x plants x generations), the gradient check apart
    population: Optional[int] = None  # CMA-ES candidates per generation (None: the gradient ran)
    box: float = BOX
    noise_seeds: Optional[int] = None  # measurement-noise seeds per training plant (None: the plant's own)


def tune_and_evaluate(cfg: Config, base: Params, names: Optional[Sequence[str]] = None, steps: int = 100,
                      lr: float = 0.05, n_plants: Optional[int] = None, flavour: str = "mean",
                      mode: str = "auto", seed: int = 0, dist: Optional[PlantDistribution] = None,
                      progress: Optional[Callable[[int, float], None]] = None, method: str = "auto",
                      population: Optional[int] = None, box: float = BOX,
                      noise_seeds: Optional[int] = None,
                      stage: Optional[Callable[[str], None]] = None) -> TuneReport:
    """The whole tuning job of ``ukjax tune``: sample plants, evaluate, tune, evaluate, check.

    Args:
      cfg: Config; base: the starting Params (nominal plant); names: gains to tune (None:
        DEFAULT_TUNED of the controller); steps, lr: see tune; n_plants: None (tune on the
        nominal plant) or the size of the robust training batch; flavour: its reduction;
      mode: 'auto' (see grad_mode), 'reverse' or 'forward'; seed: PRNG seed of the plants (and
        of the gradient check's directions and CMA-ES); dist: the plant distribution (None: the
        system's, default_distribution); progress:
        optional callback(step, loss).
      method: 'gradient', 'cmaes' or 'auto' (the gradient where gradient_check finds it
        informative, else CMA-ES; the check runs whatever the method); population: CMA-ES
        candidates per generation (None: POPULATION); box: CMA-ES's search box, a factor > 1 each
        way around the start. With CMA-ES, steps counts generations.
      noise_seeds: tune the mean (flavour) J over this many measurement-noise seeds per training
        plant (the nominal plant, or each of the n_plants): a batch of plants x seeds, the seeds
        from PRNGKey(seed) folded with 4 (the held-out plants draw their own, fold 1).
      stage: optional callback(text), called as each stage outside the steps begins (the
        evaluations and compiles before the first step, and the evaluations after the last).
    Returns:
      TuneReport.
    Raises:
      SettingError (a setting out of range), ValueError (gains not > 0, t_s >= T).
    """
    check_settings(steps, lr, n_plants, flavour, mode, method, population, box)
    population = POPULATION if population is None else int(population)
    names = tuned_names(names, cfg.controller)
    check_run(cfg, base)
    cfg = with_hardware(cfg, base)
    check_start(base, names)
    dist = default_distribution(base) if dist is None else dist
    check_distribution(base, dist)
    check_noise_seeds(noise_seeds, base)
    mode = grad_mode(mode, n_plants)
    key = jax.random.PRNGKey(seed)
    plants = None if n_plants is None else sample_plants(key, base, n_plants, dist, fold=0)
    if noise_seeds is not None:
        plants = with_noise_seeds(jax.random.fold_in(key, 4), base, noise_seeds, plants)

    say = stage or (lambda text: None)

    def start():  # what does not depend on the tuning
        say(f"evaluating the start on the nominal plant and {N_HELD_OUT} held-out plants (compiling)")
        held_out = sample_plants(key, base, N_HELD_OUT, dist, fold=1)
        ev = evaluate(cfg, base, held_out)
        grad_base = None if plants is None else objective_gradient(cfg, base, names)
        return held_out, ev, grad_base

    def main():
        say("compiling the train step; the gradient at the start")
        step, theta0, data, n = train_setup(cfg, base, names, lr, plants, flavour, mode=mode)
        th0, u0, state0 = start_state(theta0, lr)
        first = step(u0, state0, data)  # the gradient at the start: the check's, and the loop's first step
        if jax.process_count() > 1:  # across processes the gradient alone (its loss is reduced inside the jit)
            if method == "cmaes":
                raise ValueError("CMA-ES runs in one process, not across several")
            check, chosen, reason = None, "gradient", "several processes: the gradient (no gradient check)"
        else:
            pop = _population_program(cfg, names, plants is not None, flavour, None)
            say("checking the gradient against secants along 3 directions")
            check = gradient_check(pop, u0, first[3], data, check_step(lr, len(names)),
                                   jax.random.fold_in(key, 2), n)
            chosen, reason = choose_method(method, check)
        say(f"tuning by {'the gradient (adam)' if chosen == 'gradient' else 'CMA-ES'}: {steps} "
            + ("steps" if chosen == "gradient" else "generations"))
        if chosen == "gradient":
            res = optimise(step, theta0, data, steps, lr, progress, n, first=first)
            budget = len(res.history.step) * n
        else:
            res = cmaes(cfg, base, names, steps, population, box, plants, flavour, seed=seed,
                        start=(check.objective, check.left_out, np.asarray(first[3])), progress=progress)
            budget = population * n * steps
        return res, chosen, reason, check, budget

    held_out, before, grad_base = start()
    res, chosen, reason, check, budget = main()
    say("evaluating the tuned gains (nominal, held-out, the dt/2 check)")
    dt_before = _dt_row_from(before.nominal["objective"], _half_dt_objective(cfg, base))
    if res.best_step == 0:
        p_after = base  # exactly the starting point (no exp(log(x)) round trip)
    else:
        p_after = with_gains(base, names, [float(v) for v in res.theta])
    after = evaluate(cfg, p_after, held_out) if res.best_step else before
    theta0 = np.asarray([getattr(base, n) for n in names], float)
    # dJ/dtheta = (dJ/du) / theta on the nominal plant
    grad = res.grad0 / theta0 if plants is None else grad_base
    dt = {"before": dt_before,
          "after": dt_before if p_after is base else _dt_row(cfg, p_after, after.nominal["objective"])}
    return TuneReport(names, base, p_after, res, before, after, np.asarray(grad), dt,
                      mode, n_plants, dist, chosen, reason, check, budget,
                      population if chosen == "cmaes" else None, box, noise_seeds)

