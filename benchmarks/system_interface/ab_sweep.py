"""One measurement of sweep throughput against the C kernel, for the A/B of issue 31.

Runs in whichever ukjax is on the path (a checkout of main before the system interface, via
PYTHONPATH, or this tree): a k_c x eps grid of ROLLOUTS ARC rollouts on the circle (T, dt as
below) through batch.run_all (what `ukjax sweep` runs), best of REPEATS after a warm-up, and the
C kernel (ukjax.bench.cpeer, gcc -O3, OpenMP) on the same rollouts in the same process,
interleaved with ukjax's repeats (best of each). Prints
one JSON line: {"ukjax": rollout-steps/s, "c": rollout-steps/s, "ratio": ukjax / c}.
"""
import json
import os
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

from ukjax import batch  # noqa: E402
from ukjax.bench import cpeer  # noqa: E402
from ukjax.params import default_params  # noqa: E402
from ukjax.sim import Config  # noqa: E402

ROLLOUTS, T, DT, REPEATS = 2048, 2.0, 1e-3, 5


def main():
    cfg = Config(T=T, dt=DT)
    base = default_params(t_s=1.0)
    k_c = np.geomspace(1.0, 100.0, 64)
    eps = np.geomspace(1e-4, 1e-1, ROLLOUTS // 64)
    kc, ep = (a.ravel() for a in np.meshgrid(k_c, eps, indexing="ij"))
    steps = ROLLOUTS * cfg.n_steps
    params = dict(base._asdict())
    params.update(k_c=kc, eps=ep)
    batch.run_all(cfg, base, {"k_c": kc, "eps": ep})  # compile
    cpeer.c_rollouts(params, ROLLOUTS, T=T, dt=DT)  # build
    best = cbest = float("inf")
    for _ in range(REPEATS):  # interleaved, best of each: load changes hit both alike
        t0 = time.perf_counter()
        batch.run_all(cfg, base, {"k_c": kc, "eps": ep})
        best = min(best, time.perf_counter() - t0)
        t0 = time.perf_counter()
        cpeer.c_rollouts(params, ROLLOUTS, T=T, dt=DT)
        cbest = min(cbest, time.perf_counter() - t0)
    out = {"ukjax": steps / best, "c": steps / cbest, "ratio": cbest / best,
           "loadavg": os.getloadavg()[0]}
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
