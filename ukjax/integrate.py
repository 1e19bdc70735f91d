"""Fixed-step RK4 over lax.scan, with observers and result codes (diffrax's solver / SaveAt /
RESULTS split, for one rollout).

The integrator knows nothing of robots or controllers: it calls a vector field
``field(t, y, with_out) -> (dy, out)`` on a state pytree y, where ``out`` is what observers see
at grid points (None when with_out is False: RK4 needs it only at t_k). Observers are
(init, update, finalize) triples fed at every grid point t_0 .. t_N (``Observer``); a record
function gives decimated snapshots for plots. A rollout whose state leaves |.| <= max_state or
turns non-finite is frozen from then on, and its result code says so.
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import functools

import jax
import jax.numpy as jnp
from jax import lax

from .numerics import computed_once


class RESULTS:
    """How a rollout ended (an int32 code in the results)."""
    successful = 0
    diverged = 1   # the state left |.| <= max_state or became non-finite; frozen at its last good value


class Observer(NamedTuple):
    """Statistics of the solution instead of the solution (diffrax SubSaveAt(fn=...) in spirit).

    init() -> acc; update(acc, k, t, y, out, last) -> acc at grid point k (last: k = N);
    finalize(acc, n, h) -> whatever the caller wants (e.g. the Table-2 metrics).
    """
    init: Callable
    update: Callable
    finalize: Callable
    sample: Optional[Callable] = None  # sample(acc, j, t_j, U, U_cmd): one hold of sampled control


class Carry(NamedTuple):
    k: jax.Array          # step index (not batched: shared by every rollout of a vmap)
    y: object             # the state pytree
    acc: object           # the observer's accumulators
    bad: jax.Array        # has diverged (frozen)
    comp: Optional[tuple] = None  # Kahan compensation of the compensated leaves


def _axpy(a, x, y):
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def _is_bad(y, max_state):
    big = functools.reduce(jnp.maximum, [jnp.abs(a) for a in jax.tree.leaves(y)])
    # computed once: otherwise XLA:CPU recomputed every new state leaf inside the freeze select
    # of each leaf (sampled step: 3003 -> 2568 instructions, about 15% less CPU time). inf * 0
    # is NaN, so a non-finite big stays non-finite.
    (big,) = computed_once((big,), big)
    return ~(big <= max_state)  # also true for NaN


def _once(tree, like):
    """computed_once over the leaves of a pytree (like: a finite value of the same run)."""
    leaves, tdef = jax.tree.flatten(tree)
    return jax.tree.unflatten(tdef, list(computed_once(tuple(leaves), like)))


def _false_like(y):
    """False, batched as y is under vmap (the divergence flag starts as the loop makes it: a
    carry that starts unbatched costs lax.scan's batching rule another pass over the body)."""
    a = jax.tree.leaves(y)[0]
    return jnp.any(a != a) & False


def rk4_step(field, t, y, h, compensate: Optional[str] = None, comp=None, materialise: bool = False):
    """One classical RK4 step. Returns (y_new, out at t, comp).

    compensate: name of a field of y whose update is summed with Kahan compensation (used in
    float32 for the position: its rounding over 20000 steps moved micrometre errors by ~1.5%).
    materialise: compute each stage derivative k1..k4 once (numerics.computed_once) instead of
    letting XLA:CPU copy its producers into every kernel that reads it: the closed loop's
    (solve) forward-mode gradient 1.7x faster (ukjax/xla.py's header, 5). The held-voltage
    plant of sampled control is a cheap field that gained nothing from it, so solve_sampled
    leaves it off.
    """
    once = (lambda k: _once(k, t)) if materialise else (lambda k: k)
    k1, out = field(t, y, True)
    k1 = once(k1)
    k2, _ = field(t + 0.5 * h, _axpy(0.5 * h, k1, y), False)
    k2 = once(k2)
    k3, _ = field(t + 0.5 * h, _axpy(0.5 * h, k2, y), False)
    k3 = once(k3)
    k4, _ = field(t + h, _axpy(h, k3, y), False)
    k4 = once(k4)
    incr = jax.tree.map(lambda a, b, c, d: (a + 2.0 * b + 2.0 * c + d) * (h / 6.0), k1, k2, k3, k4)
    y_new = jax.tree.map(jnp.add, y, incr)
    if compensate is not None:
        old = getattr(y, compensate)
        inc_c = tuple(a - b for a, b in zip(getattr(incr, compensate), comp))
        new = tuple(a + b for a, b in zip(old, inc_c))
        comp = tuple((n - o) - i for n, o, i in zip(new, old, inc_c))
        y_new = y_new._replace(**{compensate: new})
    return y_new, out, comp


def solve(field, y0, n: int, h: float, observer: Observer, *, max_state: float,
          record: Optional[Callable] = None, record_every: int = 0, remat_every: int = 0,
          compensate: Optional[str] = None):
    """Integrate y' = field(t, y) from t = 0 over n steps of h, feeding ``observer`` at t_0 .. t_n.

    Args:
      field: (t, y, with_out) -> (dy, out); y0: the initial state pytree (NamedTuple).
      n, h: number of steps and step [s]. observer: an Observer.
      max_state: divergence threshold (see RESULTS.diverged).
      record: (t, y) -> snapshot pytree, taken every ``record_every`` steps and at t_n.
      remat_every: for reverse mode: every step is checkpointed (jax.checkpoint; the backward pass
        keeps the loop's carry per step and recomputes the step from it), and so is each chunk of
        this many steps when it is shorter than n (then only the chunks' first carries are kept
        across the whole horizon, and each chunk runs forward once more). 0: no checkpoints.
      compensate: see rk4_step.
    Returns:
      (observer.finalize(acc, n, h), result code (int32), records or None).
    """
    dtype = jax.tree.leaves(y0)[0].dtype
    comp0 = tuple(jnp.zeros_like(a) for a in getattr(y0, compensate)) if compensate else None

    def step(c: Carry, _):
        t = c.k.astype(dtype) * h
        y_new, out, comp = rk4_step(field, t, c.y, h, compensate, c.comp, materialise=True)
        acc = observer.update(c.acc, c.k, t, c.y, out, False)
        bad = c.bad | _is_bad(y_new, max_state)
        y_new = jax.tree.map(lambda a, b: jnp.where(bad, a, b), c.y, y_new)
        return Carry(c.k + 1, y_new, acc, bad, comp), None

    def snap(c):
        return record(c.k.astype(dtype) * h, c.y)

    carry = Carry(jnp.zeros((), jnp.int32), y0, observer.init(), _false_like(y0), comp0)
    block = record_every or remat_every
    recs = None
    # every step checkpointed (inside checkpointed chunks when there are chunks): a backward pass
    # keeps one carry per step
    inner = jax.checkpoint(step) if remat_every else step
    if not block or block >= n:
        carry, _ = lax.scan(inner, carry, None, length=n)
    else:
        nb, rem = divmod(n, block)

        def block_fn(c, _):
            rec = snap(c) if record_every else None
            c, _ = lax.scan(inner, c, None, length=block)
            return c, rec

        if remat_every:
            block_fn = jax.checkpoint(block_fn)
        carry, recs = lax.scan(block_fn, carry, None, length=nb)
        if rem:
            if record_every:
                recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), recs, snap(carry))
            carry, _ = lax.scan(inner, carry, None, length=rem)
    # the last grid point t_n closes the observer's sums
    tN = carry.k.astype(dtype) * h
    _, outN = field(tN, carry.y, True)
    acc = observer.update(carry.acc, carry.k, tN, carry.y, outN, True)
    if record_every:
        recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), recs, snap(carry))
    code = jnp.where(carry.bad, RESULTS.diverged, RESULTS.successful).astype(jnp.int32)
    return observer.finalize(acc, n, h), code, recs


class SampledCarry(NamedTuple):
    k: jax.Array          # grid index
    x: object             # the plant state pytree
    cs: object            # the controller state (stepped at samples only)
    hist: tuple           # the plant states at the last `delay` samples, oldest first
    acc: object
    bad: jax.Array
    comp: Optional[tuple] = None


def solve_sampled(control_at_sample, hold_field, grid_point, x0, cs0, n_samples: int, n_sub: int,
                  h: float, observer: Observer, *, delay: int = 0, max_state: float,
                  record: Optional[Callable] = None, record_every: int = 0, remat_every: int = 0,
                  compensate: Optional[str] = None):
    """Sampled-data control: at t_j = j n_sub h the controller acts (a discrete map), then the
    plant is integrated by RK4 over n_sub steps with what it decided held.

    Args:
      control_at_sample: (j, t_j, x_meas, cs) -> (held, obs, cs_next); x_meas is the plant state
        at t_{max(0, j - delay)} (the initial state while j < delay); obs goes to observer.sample.
      hold_field: held -> field(t, x, with_out) of the plant alone.
      grid_point: (t, x, cs) -> what observer.update sees on the dt grid.
      x0, cs0: initial plant and controller states. n_samples, n_sub, h: the grids.
      delay: measurement delay in samples. record: (t, x, cs, held) -> snapshot at every
        ``record_every``-th sample and at t_N. remat_every: as in solve, with a sample (n_sub steps)
        in place of a step: every sample is checkpointed, and so is each block of about that many
        steps (whole samples).
    Returns:
      (observer.finalize(acc, n, h), result code, records or None), n = n_samples n_sub.
    """
    dtype = jax.tree.leaves(x0)[0].dtype
    comp0 = tuple(jnp.zeros_like(a) for a in getattr(x0, compensate)) if compensate else None

    def sample(c: SampledCarry, j):
        t_j = c.k.astype(dtype) * h
        x_meas = c.hist[0] if delay else c.x
        held, obs, cs_next = control_at_sample(j, t_j, x_meas, c.cs)
        acc = observer.sample(c.acc, j, t_j, *obs)
        field = hold_field(held)

        def step(cc, _):
            k, x, acc, bad, comp = cc
            t = k.astype(dtype) * h
            x_new, _, comp = rk4_step(field, t, x, h, compensate, comp)
            acc = observer.update(acc, k, t, x, grid_point(t, x, c.cs), False)
            bad = bad | _is_bad(x_new, max_state)
            x_new = jax.tree.map(lambda a, b: jnp.where(bad, a, b), x, x_new)
            return (k + 1, x_new, acc, bad, comp), None

        inner = (c.k, c.x, acc, c.bad, c.comp)
        if n_sub == 1:  # Tc = dt: no inner loop (a length-1 scan costs a loop per sample)
            (k, x, acc, bad, comp), _ = step(inner, None)
        else:
            (k, x, acc, bad, comp), _ = lax.scan(step, inner, None, length=n_sub)
        bad = bad | _is_bad(cs_next, max_state)
        cs_next = jax.tree.map(lambda a, b: jnp.where(bad, a, b), c.cs, cs_next)
        hist = (c.hist[1:] + (c.x,)) if delay else ()
        rec = record(t_j, c.x, c.cs, held) if record_every else None
        return SampledCarry(k, x, cs_next, hist, acc, bad, comp), rec

    carry = SampledCarry(jnp.zeros((), jnp.int32), x0, cs0, (x0,) * delay, observer.init(),
                         _false_like(x0), comp0)
    every = max(1, int(round(record_every / n_sub))) if record_every else 0
    block = every or (max(1, remat_every // n_sub) if remat_every else 0)
    js = jnp.arange(n_samples, dtype=jnp.int32)
    recs = None
    inner = jax.checkpoint(sample) if remat_every else sample  # as in solve
    if not block or block >= n_samples:
        carry, recs = lax.scan(inner, carry, js)
        if record_every:
            recs = jax.tree.map(lambda a: a[::every], recs) if every > 1 else recs
    else:
        nb, rem = divmod(n_samples, block)

        def block_fn(c, jb):
            c, r = lax.scan(inner, c, jb)
            return c, (jax.tree.map(lambda a: a[0], r) if record_every else None)

        if remat_every:
            block_fn = jax.checkpoint(block_fn)
        carry, recs = lax.scan(block_fn, carry, js[:nb * block].reshape(nb, block))
        if rem:
            carry, r = lax.scan(inner, carry, js[nb * block:])
            if record_every:
                recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[:1]]), recs, r)
    tN = carry.k.astype(dtype) * h
    acc = observer.update(carry.acc, carry.k, tN, carry.x, grid_point(tN, carry.x, carry.cs), True)
    if record_every:
        # at t_N there is no command in the run (no hold follows): the snapshot shows the
        # command the controller would give there
        heldN, _, _ = control_at_sample(n_samples, tN, carry.hist[0] if delay else carry.x, carry.cs)
        snapN = record(tN, carry.x, carry.cs, heldN)
        recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), recs, snapN)
    code = jnp.where(carry.bad, RESULTS.diverged, RESULTS.successful).astype(jnp.int32)
    return observer.finalize(acc, n_samples * n_sub, h), code, recs
