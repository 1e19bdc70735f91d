"""XLA:CPU's cost per scan iteration and per fused kernel, against the ukjax step (issue 12).

    python benchmarks/xla_floor.py [--n 20000] [--json PATH]

One device, float64, steady state (compiled and run once before timing; medians of 5 runs):
  trivial     lax.scan of x -> x + 1 on a scalar: the floor of one while-loop iteration;
  kernels K   a scan whose body is K kernels that XLA cannot fuse into one (a chain of
              divides, each also carried out of the loop, so each is materialised): the cost of
              one more kernel per iteration;
  ukjax B     one ukjax step (circle, ARC, RK4, every metric) at B = 1, 4, 16: per step, with the
              number of fusions in its while body (jax.jit(...).lower(...).compile().as_text()).
ukjax's XLA option (ukjax/xla.py) is on unless UKJAX_XLA_DEFAULTS=0: with it every while loop
is one hoisted function, so the kernel counts no longer cost a dispatch each; run both ways.
"""
import argparse
import json
import os
import re
import statistics
import sys
import time

os.environ["XLA_FLAGS"] = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                                   if "device_count" not in f) + " --xla_force_host_platform_device_count=1"

import ukjax  # noqa: E402  (before JAX starts: ukjax's XLA option, ukjax/xla.py, unless UKJAX_XLA_DEFAULTS=0)
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import lax  # noqa: E402


def _time(f, *args, reps=5):
    jax.block_until_ready(f(*args))
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def body_fusions(f, *args) -> int:
    """Fusions in the innermost while body of f's compiled HLO."""
    txt = f.lower(*args).compile().as_text()
    comps, cur = {}, None
    for line in txt.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line) if not line.startswith(" ") else None
        if m:
            cur = m.group(1)
            comps[cur] = []
        elif cur and line.strip() == "}":
            cur = None
        elif cur:
            comps[cur].append(line)
    bodies = [re.search(r"body=%?([\w.\-]+)", x).group(1) for ls in comps.values() for x in ls if " while(" in x]
    counts = [sum(" fusion(" in x or "wrapped_" in x.split("=")[0] for x in comps[b]) for b in bodies]
    return max(counts) if counts else 0


def trivial(n):
    f = jax.jit(lambda x: lax.scan(lambda c, _: (c + 1.0, None), x, None, length=n)[0])
    return _time(f, jnp.zeros(())) / n


def kernels(n, K, B=1):
    def body(c, _):
        xs, y = c
        new, prev = [], None
        for x in xs:
            # a divide is "expensive": XLA does not duplicate it into a second consumer, and each
            # one is also carried out of the iteration, so each is its own kernel
            prev = ((x if prev is None else prev) + 1e-3) / y
            new.append(prev)
        return (tuple(new), y), None
    f = jax.jit(lambda xs, y: lax.scan(body, (xs, y), None, length=n)[0][0])
    xs, y = tuple(jnp.zeros((B,)) for _ in range(K)), jnp.full((B,), 1.0000001)
    return _time(f, xs, y) / n, body_fusions(f, xs, y)


def ukjax_step(n, B):
    from ukjax import default_params, rollout
    from ukjax.params import Params
    from ukjax.sim import Config
    cfg = Config(T=n * 1e-3, dt=1e-3)
    base = default_params("circle", t_s=0.5 * n * 1e-3)
    p = Params(*(jnp.full((B,), v, jnp.float64) for v in base))
    f = jax.jit(jax.vmap(lambda q: rollout(cfg, q)[0]))
    return _time(f, p) / n, body_fusions(f, p)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="scan length (steps)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    res = {"n": a.n, "loadavg": os.getloadavg()[0], "xla_option": ukjax.xla.active()}
    print(f"ukjax's XLA option (every while loop compiled whole): {'on' if res['xla_option'] else 'off'}")
    res["trivial_us"] = trivial(a.n) * 1e6
    print(f"trivial scan (x + 1, scalar): {res['trivial_us']:.3f} us per iteration")
    res["kernels"] = {}
    for K in (1, 10, 40):
        t, nf = kernels(a.n, K)
        res["kernels"][K] = {"us": t * 1e6, "fusions": nf}
        print(f"chain of {K:2d} divides (B = 1): {t * 1e6:.3f} us per iteration, {nf} kernels in the body")
    res["ukjax"] = {}
    for B in (1, 4, 16):
        t, nf = ukjax_step(min(a.n, 5000), B)
        res["ukjax"][B] = {"us": t * 1e6, "fusions": nf, "steps_per_s": B / t}
        print(f"ukjax step B = {B:2d}: {t * 1e6:.2f} us per step, {nf} kernels, {B / t / 1e6:.2f} M rollout-steps/s")
    k = res["kernels"]
    per = (k[40]["us"] - k[1]["us"]) / max(1, k[40]["fusions"] - k[1]["fusions"])
    res["per_kernel_us"] = per
    print(f"=> about {per:.3f} us per extra kernel; floor {res['trivial_us']:.3f} us per iteration; "
          f"load average {res['loadavg']:.2f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
