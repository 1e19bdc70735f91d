"""Many rollouts at once: cache-sized chunks, sharded over every device, one jit for them all.

The single-rollout ``sim.rollout`` is vmapped once, at the top, over the swept Params fields;
the batch axis is sharded over a 1-D device mesh (axis name ``'batch'``) with NamedSharding, so
XLA runs one shard per device in parallel. Each chunk is padded to the same shape, so the jitted
function is traced and compiled once and reused for every chunk.

Devices. On CPU the CLI creates one XLA host device per core before JAX starts
(``--xla_force_host_platform_device_count``), so both cores of a 2-core laptop are busy. On a
GPU machine ``jax.devices()`` lists the GPUs and nothing else changes. On several processes
(``--distributed``; ukjax.app.distributed calls ``jax.distributed.initialize`` in every process
before any other JAX call) the same program runs everywhere: the mesh spans ``jax.devices()``
(the devices of every process, in process order), so a chunk's rows are split over the
processes; each process feeds only its own shards (``jax.make_array_from_callback`` calls back
for the addressable ones alone; ``local_rows`` counts them) and the results are gathered with
``multihost_utils.process_allgather``: every process gets every result, and only process 0
writes files (app/sweep.py). A rollout's bits do not depend on its batch, its position in it or
the device that ran it, so a chunk gives the same bits on any number of processes and devices.
"""
from __future__ import annotations

import functools
import math
from typing import Callable, Iterator, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import xla
from .params import Params
from .metrics import FLAG_METRICS
from .objective import objective
from .sim import Config, rollout

#: Default rollouts per device per chunk. Measured on the 2-core reference machine with the
#: structure-of-arrays step (README, "Sweeps"): rollout-steps per CPU-second are flat from 256 to
#: 8192 per device; 1024 keeps chunks (progress, resume granularity) short.
DEFAULT_CHUNK = 1024


def device_mesh(devices: Optional[int] = None) -> Mesh:
    """A 1-D Mesh named 'batch' over the first ``devices`` devices (default: all, every host).

    On several processes ``devices`` counts the devices of each process: the mesh holds the
    first ``devices`` devices of every process, in process order.
    """
    devs = jax.devices()
    if jax.process_count() > 1:
        per: dict = {}
        for d in devs:
            per.setdefault(d.process_index, []).append(d)
        fewest = min(len(v) for v in per.values())
        n = fewest if devices is None else int(devices)
        if not 1 <= n <= fewest:
            raise ValueError(f"devices must be between 1 and {fewest} (the devices of each process), got {n}")
        return Mesh(np.array([d for p in sorted(per) for d in per[p][:n]]), ("batch",))
    n = len(devs) if devices is None else int(devices)
    if not 1 <= n <= len(devs):
        raise ValueError(f"devices must be between 1 and {len(devs)} (the devices available), got {n}")
    return Mesh(np.array(devs[:n]), ("batch",))


def in_axes_for(swept: Sequence[str], ptype: type = Params) -> Params:
    """The vmap in_axes pytree: 0 on the swept fields, None elsewhere (ptype: the system's
    parameter type)."""
    unknown = sorted(set(swept) - set(ptype._fields))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}")
    return ptype(*(0 if f in swept else None for f in ptype._fields))


def _float_metrics(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in FLAG_METRICS}


def sens_name(metric: str, param: str) -> str:
    """Output name of d metric / d param."""
    return f"d_{metric}_d_{param}"


def batched_fn(cfg: Config, swept: Sequence[str], wrt: Sequence[str] = ()) -> Callable:
    """The un-jitted batched computation (values, base) -> {name: (B,) array}.

    Args:
      cfg: static Config.
      swept: names of the Params fields given per rollout, in the column order of ``values``.
      wrt: swept names to differentiate with respect to: adds 'd_<metric>_d_<param>' for every
        float metric, by forward mode (jax.jacfwd, one tangent per parameter).
    Returns:
      f(values (B, len(swept)), base Params of 0-d arrays, index (B,) int32 global row indices,
      which key each rollout's measurement noise) -> dict of (B,) arrays: every metric
      of ``sim.rollout``, the objective J computed from them (objective.py), and the derivatives.
    """
    swept, wrt = tuple(swept), tuple(wrt)
    missing = sorted(set(wrt) - set(swept))
    if missing:
        raise ValueError(f"cannot differentiate with respect to {missing[0]!r}: it is not swept")
    col = {name: i for i, name in enumerate(swept)}
    d_col = np.array([col[n] for n in wrt], dtype=np.int32)

    def one(x, base, index):
        p = type(base)(*(x[col[f]] if f in col else getattr(base, f) for f in base._fields))
        metrics, _ = rollout(cfg, p, index)
        return dict(metrics, objective=objective(metrics))

    def one_with_sens(x, base, index):
        def g(xd):
            m = one(x.at[d_col].set(xd), base, index)
            return _float_metrics(m), m
        jac, metrics = jax.jacfwd(g, has_aux=True)(x[d_col])
        out = dict(metrics)
        for k, d in jac.items():
            for j, name in enumerate(wrt):
                out[sens_name(k, name)] = d[j]
        return out

    return jax.vmap(one_with_sens if wrt else one, in_axes=(0, None, 0))


class Batch(NamedTuple):
    """One finished chunk: rows [start, stop) of the flattened sweep and their outputs (NumPy)."""
    index: int
    start: int
    stop: int
    outputs: dict


#: Rollouts each device computes at least per call. With one rollout per device XLA compiles the
#: batch differently (the unit batch dimension is dropped) and a few metrics come out 1 ulp off
#: those of any larger batch (measured: 9 metrics of 40 circle rollouts at T = 2 s, chunk 1 vs 2
#: and 20). A chunk of one per device therefore runs as two (the second a copy, dropped), so a
#: rollout's bits never depend on the chunk size or the number of devices and processes.
MIN_DEVICE_ROWS = 2


class Runner(NamedTuple):
    """A compiled chunk function and what it was built for (see ``make_runner``)."""
    fn: Callable           # jitted (values, base) -> dict, shapes fixed to ``device_rows`` per device
    mesh: Mesh
    rows: int              # rollouts per call (all devices together)
    swept: tuple
    dtype: np.dtype
    device_rows: int = 0   # rows each device computes (max(rows / devices, MIN_DEVICE_ROWS))


def make_runner(cfg: Config, swept: Sequence[str], chunk: Optional[int] = None,
                devices: Optional[int] = None, wrt: Sequence[str] = ()) -> Runner:
    """Build the jitted, sharded chunk function (compiled on its first call, then reused).

    Runners are cached per (cfg, swept, chunk, devices, wrt), so repeated sweeps in one process
    (tests, ``ukjax reproduce``) compile once.

    Args:
      cfg, swept, wrt: as in ``batched_fn``.
      chunk: rollouts per device per call (default DEFAULT_CHUNK).
      devices: how many devices of ``jax.devices()`` to shard over (default all).
    """
    chunk = DEFAULT_CHUNK if chunk is None else int(chunk)
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    mesh = device_mesh(devices)
    return _runner(cfg, tuple(swept), chunk, mesh, tuple(wrt), jnp.result_type(float))


@functools.lru_cache(maxsize=32)
def _runner(cfg, swept, chunk, mesh, wrt, dtype):
    rows = chunk * mesh.size
    device_rows = max(chunk, MIN_DEVICE_ROWS)
    fn = xla.jit(batched_fn(cfg, swept, wrt),
                 in_shardings=(NamedSharding(mesh, PartitionSpec("batch", None)), NamedSharding(mesh, PartitionSpec()),
                               NamedSharding(mesh, PartitionSpec("batch"))),
                 out_shardings=NamedSharding(mesh, PartitionSpec("batch")))
    return Runner(fn, mesh, rows, swept, np.dtype(dtype), device_rows)


def _layout(runner: Runner) -> tuple:
    """(src, pos): the computed row at position k is the chunk's row src[k]; the chunk's row r
    comes back at position pos[r]. The identity unless a device computes more rows than its
    share (MIN_DEVICE_ROWS): then each device's extra rows copy its last one."""
    per = runner.rows // runner.mesh.size
    cp = max(per, runner.device_rows)
    if cp == per:
        ident = np.arange(runner.rows)
        return ident, ident
    d, k = np.divmod(np.arange(runner.mesh.size * cp), cp)
    src = d * per + np.minimum(k, per - 1)
    r = np.arange(runner.rows)
    return src, (r // per) * cp + r % per


def _to_device(runner: Runner, values: np.ndarray):
    spec = PartitionSpec("batch", None) if values.ndim == 2 else PartitionSpec("batch")
    sharding = NamedSharding(runner.mesh, spec)
    return jax.make_array_from_callback(values.shape, sharding, lambda index: values[index])


def _to_host(x) -> np.ndarray:
    """The whole of a batch-sharded result, on every process (an all-gather across processes)."""
    if not x.is_fully_addressable:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def local_rows(runner: Runner, n: int) -> int:
    """How many of a chunk's first ``n`` rows (the rest is padding) this process's devices run."""
    src, pos = _layout(runner)
    real = pos[:n]
    sharding = NamedSharding(runner.mesh, PartitionSpec("batch"))
    count = 0
    for index in sharding.addressable_devices_indices_map((len(src),)).values():
        a, b, _ = index[0].indices(len(src))
        count += int(np.count_nonzero((real >= a) & (real < b)))
    return count


def run_chunk(runner: Runner, values: np.ndarray, base: Params, start: int = 0) -> dict:
    """Run up to ``runner.rows`` rollouts; rows beyond len(values) are padding, dropped here.

    Args:
      values: (n, len(swept)) parameter values, n <= runner.rows.
      base: Params of floats for the fields that are not swept.
      start: global index of the first row (keys the rows' measurement noise).
    Returns:
      {name: (n,) NumPy array}.
    """
    values = np.asarray(values, dtype=runner.dtype)
    n = values.shape[0]
    if not 1 <= n <= runner.rows or values.shape[1:] != (len(runner.swept),):
        raise ValueError(f"run_chunk: expected (<= {runner.rows}, {len(runner.swept)}) values, got {values.shape}")
    if n < runner.rows:  # pad with copies of the last row: valid values, same compiled shape
        values = np.concatenate([values, np.repeat(values[-1:], runner.rows - n, axis=0)])
    base = type(base)(*(np.asarray(v, dtype=runner.dtype) for v in base))
    index = (start + np.arange(runner.rows)).astype(np.int32)
    src, pos = _layout(runner)
    out = runner.fn(_to_device(runner, values[src]), base, _to_device(runner, index[src]))
    return {k: v[pos[:n]] for k, v in _outputs_to_host(out).items()}


def _outputs_to_host(out: dict) -> dict:
    """Every output of a chunk as NumPy, on every process. Across processes the outputs go as one
    stacked array (one all-gather per chunk, not one per output: each costs about 4 ms over
    gloo on localhost); the flags travel as 0.0 / 1.0 and come back exactly."""
    if all(v.is_fully_addressable for v in out.values()):
        return {k: np.asarray(v) for k, v in out.items()}
    names = tuple(out)
    host = _to_host(_stacker(names)(out))
    return {k: host[i].astype(out[k].dtype) for i, k in enumerate(names)}


@functools.lru_cache(maxsize=8)
def _stacker(names: tuple) -> Callable:
    dtype = jnp.result_type(float)
    return xla.jit(lambda d: jnp.stack([d[k].astype(dtype) for k in names]))


def run_batch(cfg: Config, base: Params, rows: Callable[[int, int], np.ndarray], n: int,
              swept: Sequence[str], *, chunk: Optional[int] = None, devices: Optional[int] = None,
              wrt: Sequence[str] = (), skip: Callable[[int], bool] = lambda i: False,
              runner: Optional[Runner] = None,
              chunk_rows: Optional[int] = None) -> Iterator[Batch]:
    """Run ``n`` rollouts chunk by chunk, yielding each finished chunk (a generator).

    Args:
      cfg: static Config; base: Params for the fields that are not swept.
      rows: rows(start, stop) -> (stop - start, len(swept)) values of the flattened sweep; called
        once per chunk, so the full table of values never has to exist (bounded memory).
      n: number of rollouts; swept: the swept field names (columns of ``rows``).
      chunk, devices, wrt: as in ``make_runner`` (or pass a ready ``runner``).
      skip: skip(i) true means chunk i is already done (resume); it is not run nor yielded.
      chunk_rows: rollouts per chunk (default and at most ``runner.rows``; a resumed sweep keeps
        the chunk boundaries of the run it resumes).
    Yields:
      Batch(index, start, stop, outputs) in chunk order (a caller shows progress per Batch).
    """
    runner = runner or make_runner(cfg, swept, chunk, devices, wrt)
    step = runner.rows if chunk_rows is None else int(chunk_rows)
    if not 1 <= step <= runner.rows:
        raise ValueError(f"chunk_rows must be between 1 and {runner.rows}, got {step}")
    n_chunks = math.ceil(n / step)
    todo = [i for i in range(n_chunks) if not skip(i)]
    for i in todo:
        start, stop = i * step, min(n, (i + 1) * step)
        yield Batch(i, start, stop, run_chunk(runner, rows(start, stop), base, start))


def run_all(cfg: Config, base: Params, values: dict, **kw) -> dict:
    """Convenience: run every combination row of ``values`` ({name: (n,) array}) and return
    {metric: (n,) array}. For large sweeps use ``run_batch`` (chunked, resumable)."""
    swept = tuple(values)
    table = np.stack([np.asarray(values[k], dtype=float) for k in swept], axis=1)
    outs = [b.outputs for b in run_batch(cfg, base, lambda a, b: table[a:b], len(table), swept, **kw)]
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}

