"""Benchmark worker: one implementation per process, so each gets its own XLA flags and memory.

    python -m ukjax.bench.runner serve IMPL_JSON      # read job lines on stdin, answer on stdout
    python -m ukjax.bench.runner once IMPL_JSON JOB_JSON

IMPL_JSON: {"impl": "ukjax" | "numpy" | "numba" | "numba-serial" | "c" | "scipy", "x64": bool, "devices": int}
("c": the C roofline kernel, ukjax/bench/cpeer.py).
The host device count (XLA_FLAGS) and float64 (JAX_ENABLE_X64) are process-wide and fixed when
JAX starts, which is why every ukjax configuration runs in its own process; the driver
(harness.py) puts both in the worker's environment. Answers are single lines starting with
``@@BENCH `` (JSON), so library chatter on stdout cannot be mistaken for a result.

The ukjax side uses the public API only: Config, Params, rollout, objective, batch.make_runner /
run_chunk, tune.objective_fn / sample_plants / plant_axes.

Jobs ({"op": ...}):
  throughput  {B, T, dt, repeats, min_time, base, chunk?}: seconds of each full pass over B rollouts
              (ukjax: compile time separately, first chunk call less a warm one; numba: first-call JIT).
  single      {B, T, dt, repeats, min_time, base}: ukjax only: the same B rollouts one after
              another through ukjax.simulate (one rollout as `ukjax simulate` runs it).
  metrics     {B, T, dt, base, first?}: the metrics of sweep_values(B), or of its first rows
              (agreement checks).
  grad        {B, T, dt, base, remat, what, repeats, min_time}: the tuning loss over B plants
              (tune.py); remat: remat_every, or "auto" for tune's choice (tune.remat_steps; the
              answer says which it ran); what: "forward" (the loss over rollouts with every metric), "grad" (value_and_grad w.r.t. the ARC gains, as tune
              does), "grad_pp" (per-plant copies of the gains, see per_plant_gains) or "jacfwd"
              (forward mode, one tangent per gain).
  sweep       {B, T, dt, base, out}: the whole sweep once (a whole-process timing: the parent
              measures wall time from spawn to exit), metrics saved to out/results.npz.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import resource
import sys
import time

#: the gains that `ukjax tune` tunes by default (all ARC gains but alpha0)
GRAD_PARAMS = ("Omega", "k_c", "eps", "k_a", "k_b", "lam")
#: the gains the throughput grid sweeps (peers.sweep_values)
SWEPT = ("k_a", "k_b", "k_c", "eps")


def maxrss_mb() -> float:
    """Peak resident memory of this process so far [MiB] (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def passes(fn, job) -> list:
    """Seconds of each call of fn: at least one, up to job['repeats'], stopping once they add up
    to job['min_time'] seconds (short jobs get several passes, long ones one)."""
    times = []
    while len(times) < max(1, int(job.get("repeats", 1))):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if sum(times) >= float(job.get("min_time", math.inf)):
            break
    return times


@contextlib.contextmanager
def _counting_compiles():
    """A one-element list that counts JAX's backend compiles while the block runs (a timed pass
    must not compile: its figure would be the compile)."""
    from jax import monitoring
    count = [0]

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            count[0] += 1
    monitoring.register_event_duration_secs_listener(listener)
    try:
        yield count
    finally:
        monitoring.unregister_event_duration_listener(listener)


def _config_and_base(job):
    """(Config, base Params) of a job: circle, ARC, its T and dt."""
    from ukjax import Config, Params
    cfg = Config(trajectory="circle", controller="arc", T=float(job["T"]), dt=float(job.get("dt", 1e-3)))
    return cfg, Params(**{k: float(v) for k, v in job["base"].items() if k in Params._fields})


def _params(job, B):
    from ukjax.bench import peers
    params = dict(job["base"])
    params.update(peers.sweep_values(B))
    return params


class UkjaxImpl:
    def __init__(self, x64: bool, devices: int):
        flags = os.environ.get("XLA_FLAGS", "")
        flags = " ".join(f for f in flags.split() if "xla_force_host_platform_device_count" not in f)
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={devices}").strip()
        import jax
        jax.config.update("jax_enable_x64", bool(x64))
        from ukjax import batch
        self.jax = jax
        self.batch = batch
        self.devices = devices
        self.runners = {}

    def _runner(self, cfg, B, chunk, values, base):
        """A compiled chunk function for B rollouts (cached per shape). Returns (runner, compile_s).

        compile_s: the first run_chunk call (trace + XLA compile + one run) less a second, warm
        call on the same chunk, so it takes nothing but batch's public make_runner / run_chunk.
        """
        ndev = self.devices
        chunk = int(chunk or min(self.batch.DEFAULT_CHUNK, math.ceil(B / ndev)))
        key = (cfg, chunk)
        if key in self.runners:
            return self.runners[key], 0.0
        r = self.batch.make_runner(cfg, SWEPT, chunk=chunk, devices=ndev)
        t0 = time.perf_counter()
        self.batch.run_chunk(r, values[:r.rows], base)
        t1 = time.perf_counter()
        self.batch.run_chunk(r, values[:r.rows], base)
        t2 = time.perf_counter()
        return self.runners.setdefault(key, r), max(0.0, (t1 - t0) - (t2 - t1))

    def _run(self, r, values, base):
        """All B rollouts, chunk by chunk, results back on the host (what a sweep does)."""
        import numpy as np
        B = values.shape[0]
        outs = [self.batch.run_chunk(r, values[a:a + r.rows], base) for a in range(0, B, r.rows)]
        return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}

    def _setup(self, job):
        import numpy as np
        from ukjax.bench import peers
        B = int(job["B"])
        cfg, base = _config_and_base(job)
        vals = peers.sweep_values(B)
        values = np.stack([vals[k] for k in SWEPT], axis=1)
        r, compile_s = self._runner(cfg, B, job.get("chunk"), values, base)
        return cfg, values.astype(r.dtype), base, r, compile_s

    def throughput(self, job):
        cfg, values, base, r, compile_s = self._setup(job)
        times = passes(lambda: self._run(r, values, base), job)
        return {"times": times, "compile_s": compile_s, "steps": cfg.n_steps, "rows": r.rows}

    def single(self, job):
        """Seconds of each pass of B rollouts run one after another through ``ukjax.simulate``
        (what ``ukjax simulate`` runs for one rollout: no vmap, no padding to a batch, every
        metric, no record), the gains of sweep_values(B); the first call (compile) is not timed.
        Also returns the metrics of the last pass."""
        from ukjax import simulate
        B = int(job["B"])
        cfg, base = _config_and_base(job)
        grid = _params(job, B)
        ps = [base._replace(**{k: float(grid[k][i]) for k in SWEPT}) for i in range(B)]
        t0 = time.perf_counter()
        simulate(cfg, ps[0], record_every=0)
        compile_s = time.perf_counter() - t0
        out = []

        def run():
            out[:] = [simulate(cfg, p, record_every=0) for p in ps]
        times = passes(run, job)
        metrics = {k: [float(r.metrics[k]) for r in out] for k in out[0].metrics}
        return {"times": times, "compile_s": compile_s, "steps": cfg.n_steps, "rows": B, "metrics": metrics}

    def metrics(self, job):
        _, values, base, r, _ = self._setup(job)
        out = self._run(r, values, base)
        return {"metrics": {k: v.astype(float).tolist() for k, v in out.items()}}

    def sweep(self, job):
        import numpy as np
        cfg, values, base, r, compile_s = self._setup(job)
        t0 = time.perf_counter()
        out = self._run(r, values, base)
        run_s = time.perf_counter() - t0
        np.savez(os.path.join(job["out"], "results.npz"), **out)
        return {"compile_s": compile_s, "run_s": run_s, "n_diverged": int(np.sum(out["diverged"]))}

    def grad(self, job):
        """The tuning loss of tune.py (mean objective over B plants from tune.sample_plants, or the
        nominal plant for B = 1): forward, or value_and_grad w.r.t. GRAD_PARAMS (remat chunks)."""
        import numpy as np
        jax, jnp = self.jax, self.jax.numpy
        from ukjax import tune, xla
        B, what = int(job["B"]), job["what"]
        remat = job.get("remat", 0) if what in ("grad", "grad_pp") else 0
        cfg, base = _config_and_base(job)
        # "auto": tune's own choice for B plants (tune.remat_steps)
        remat = tune.remat_for(cfg, "reverse", B) if remat == "auto" else int(remat)
        # the forward baseline computes every metric, as a sweep's rollout does; the gradient's
        # loss only J's (tune.objective_fn), as tune takes it
        loss = tune.objective_fn(cfg, GRAD_PARAMS, batched=B > 1, full_metrics=what == "forward", remat_every=remat)
        if what == "grad_pp":
            loss = per_plant_gains(tune, cfg, loss, B, remat)
        dtype = jnp.result_type(float)
        if B > 1:  # a robust batch, spread over the devices as `ukjax tune --robust B` does
            data = shard_plants(tune, as_arrays(tune.sample_plants(jax.random.PRNGKey(0), base, B), dtype))
        else:
            data = as_arrays(base, dtype)
        theta = jnp.asarray([getattr(base, k) for k in GRAD_PARAMS], dtype)
        if what == "grad":
            fn = xla.jit(jax.value_and_grad(loss, has_aux=True))
        elif what == "jacfwd":  # forward mode: one tangent per parameter, no residuals stored
            fn = xla.jit(lambda th, d: ((loss(th, d)[0], None), jax.jacfwd(lambda x: loss(x, d)[0])(th)))
        else:  # forward, or grad_pp (whose loss returns its own gradient)
            fn = xla.jit(loss)
        t0 = time.perf_counter()
        compiled = fn.lower(theta, data).compile()
        compile_s = time.perf_counter() - t0
        # the passes call this executable: calling fn would compile again (the jit's own cache
        # does not hold what lower().compile() made), and with one pass over min_time that compile
        # was the figure (B = 256: 2.7-5.1 s against 0.57 s warm)
        out = jax.block_until_ready(compiled(theta, data))  # untimed first execution

        def call():
            nonlocal out
            out = jax.block_until_ready(compiled(theta, data))
        with _counting_compiles() as compiles:
            times = passes(call, job)
        value = float(out[0][0] if what != "forward" else out[0])
        res = {"times": times, "compile_s": compile_s, "steps": cfg.n_steps, "value": value,
               "devices": len(jax.devices()), "remat_every": remat,
               "compiles_while_timed": compiles[0]}
        if what != "forward":
            res["grad"] = dict(zip(GRAD_PARAMS, np.asarray(out[1], float).tolist()))
        return res


def as_arrays(p, dtype):
    """Params of jnp arrays in the working float type (what the tuning loss takes)."""
    import jax.numpy as jnp
    return type(p)(*(jnp.asarray(v, dtype) for v in p))


def shard_plants(tune, plants):
    """Spread a plant batch over all devices when it divides evenly, as `ukjax tune --robust B`:
    the sampled fields (tune.plant_axes() == 0) split along the batch, the rest replicated."""
    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    devs = jax.devices()
    axes = tune.plant_axes()
    n = next(v.shape[0] for v, a in zip(plants, axes) if a == 0)
    if len(devs) < 2 or n % len(devs):
        return plants
    mesh = Mesh(np.array(devs), ("batch",))
    row, rep = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())
    return type(plants)(*(jax.device_put(v, row if a == 0 else rep) for v, a in zip(plants, axes)))


def per_plant_gains(tune, cfg, loss, B, remat_every=0):
    """The proposed fix for reverse mode over a sharded plant batch: give every plant its own
    copy of the gains (a (B, P) array sharded like the plants) and sum the per-plant cotangents
    once, after the scan. With one shared theta, the backward scan accumulates theta's cotangent
    across the batch at every step, which on several devices is an all-reduce per step.

    remat_every: the rollouts' checkpoints (sim.rollout's). Returns (theta, plants) -> ((J,
    n_diverged), dJ/dtheta), like value_and_grad(loss, has_aux).
    """
    import jax
    import jax.numpy as jnp
    import numpy as np
    from ukjax import rollout
    from ukjax.objective import objective
    names = GRAD_PARAMS

    def value_and_grad(theta, plants):
        tb = jnp.broadcast_to(theta, (B, theta.shape[0]))
        devs = jax.devices()
        if len(devs) > 1 and B % len(devs) == 0:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec
            mesh = Mesh(np.array(devs), ("batch",))
            tb = jax.lax.with_sharding_constraint(tb, NamedSharding(mesh, PartitionSpec("batch", None)))

        def one(th, p):
            m, _ = rollout(cfg, p._replace(**{n: th[i] for i, n in enumerate(names)}), remat_every=remat_every)
            return objective(m), m["diverged"]

        def lb(tb):
            J, div = jax.vmap(one, in_axes=(0, tune.plant_axes()))(tb, plants)
            return jnp.mean(J), jnp.sum(div.astype(jnp.int32))

        (v, div), g = jax.value_and_grad(lb, has_aux=True)(tb)
        return (v, div), g.sum(0)

    return value_and_grad


class PeerImpl:
    def __init__(self, impl: str):
        from ukjax.bench import peers
        self.peers = peers
        self.impl = impl
        self.compiled = False
        self.jit_s = 0.0

    def _call(self, params, B, T, dt):
        p = self.peers
        if self.impl == "numpy":
            return p.numpy_rollouts(params, B, T, dt)
        if self.impl in ("numba", "numba-serial"):
            return p.numba_rollouts(params, B, T, dt, parallel=self.impl == "numba")
        if self.impl == "c":
            from ukjax.bench import cpeer
            return cpeer.c_rollouts(params, B, T, dt)
        out = [p.scipy_rollout({k: (v[i] if hasattr(v, "__len__") else v) for k, v in params.items()}, T, dt)
               for i in range(B)]
        return {k: [o[k] for o in out] for k in out[0]}

    def _compile(self):
        """numba: JIT on the first call; c: the gcc build (timed here, separately from the runs)."""
        if self.impl not in ("numba", "numba-serial", "c") or self.compiled:
            return 0.0
        t0 = time.perf_counter()
        if self.impl == "c":
            from ukjax.bench import cpeer
            cpeer.build()
            self.compiled = True
            self.jit_s = time.perf_counter() - t0
            return self.jit_s
        self.peers.numba_kernel()
        import numpy as np
        P = self.peers.param_matrix(dict({k: 1.0 for k in self.peers.COLUMNS}, eps=1e-3), 1)
        self.peers.numba_kernel(self.impl == "numba")(P, 1, 1e-3, np.zeros((1, 10)))
        self.compiled = True
        self.jit_s = time.perf_counter() - t0
        return self.jit_s

    def throughput(self, job):
        B, T, dt = int(job["B"]), float(job["T"]), float(job.get("dt", 1e-3))
        params = _params(job, B)
        self._compile()
        compile_s, self.jit_s = self.jit_s, 0.0  # reported once, with the first timing
        times = passes(lambda: self._call(params, B, T, dt), job)
        return {"times": times, "compile_s": compile_s, "steps": self.peers.n_steps(T, dt)}

    def metrics(self, job):
        B, T, dt = int(job["B"]), float(job["T"]), float(job.get("dt", 1e-3))
        params = _params(job, B)
        self._compile()
        n = int(job.get("first", B))  # only the first n rollouts of the B (scipy is slow)
        params = {k: (v[:n] if hasattr(v, "__len__") else v) for k, v in params.items()}
        out = self._call(params, n, T, dt)
        return {"metrics": {k: [float(x) for x in v] for k, v in out.items()}}

    def sweep(self, job):
        import numpy as np
        B, T, dt = int(job["B"]), float(job["T"]), float(job.get("dt", 1e-3))
        params = _params(job, B)
        compile_s = self._compile()
        t0 = time.perf_counter()
        out = self._call(params, B, T, dt)
        run_s = time.perf_counter() - t0
        np.savez(os.path.join(job["out"], "results.npz"), **{k: np.asarray(v) for k, v in out.items()})
        return {"compile_s": compile_s, "run_s": run_s, "n_diverged": int(np.sum(out["diverged"]))}


def make_impl(spec: dict):
    if spec["impl"] == "ukjax":
        return UkjaxImpl(spec.get("x64", True), int(spec.get("devices", 1)))
    if spec["impl"] in ("numpy", "numba", "numba-serial", "c", "scipy"):
        return PeerImpl(spec["impl"])
    raise ValueError(f"unknown implementation {spec['impl']!r}")


def answer(impl, job) -> str:
    try:
        res = getattr(impl, job["op"])(job)
        res["ok"] = True
    except Exception as err:  # reported to the driver, which records it in results.json
        res = {"ok": False, "error": f"{type(err).__name__}: {err}".splitlines()[0]}
    res["maxrss_mb"] = maxrss_mb()
    return "@@BENCH " + json.dumps(res)


def main(argv):
    mode, spec = argv[0], json.loads(argv[1])
    impl = make_impl(spec)
    if mode == "once":
        print(answer(impl, json.loads(argv[2])), flush=True)
        return 0
    print("@@BENCH " + json.dumps({"ok": True, "ready": True}), flush=True)
    for line in sys.stdin:
        if line.strip():
            print(answer(impl, json.loads(line)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
