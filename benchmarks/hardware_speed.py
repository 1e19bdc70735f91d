"""Sampled-data loop against the continuous loop, same dt, same run (issue 10's speed check).

    python benchmarks/hardware_speed.py [--B 2048] [--T 2] [--rounds 3]

Runs every variant once to compile, then alternates them (A, B, C, ... A, B, C, ...) and
reports the median rollout-steps/s of each and its ratio to the continuous loop. Float64,
circle, ARC, dt = 1 ms, all host devices (one per core).
"""
import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

from ukjax import batch, default_params  # noqa: E402
from ukjax.sim import Config  # noqa: E402
from ukjax.bench.harness import finish  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--B", type=int, default=2048)
    ap.add_argument("--T", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)
    base = default_params("circle", t_s=0.5 * a.T)
    variants = {
        "continuous": Config(T=a.T, dt=1e-3),
        "continuous, U_max = 24 V": Config(T=a.T, dt=1e-3, voltage_limit=True),
        "sampled Tc = 1 ms": Config(T=a.T, dt=1e-3, control_period=1e-3),
        "sampled Tc = 5 ms, delay 1": Config(T=a.T, dt=1e-3, control_period=5e-3, delay=1),
        "sampled Tc = 1 ms, noise": Config(T=a.T, dt=1e-3, control_period=1e-3, sensor_noise=True),
    }
    rng = np.random.default_rng(0)
    values = np.stack([rng.uniform(0.5, 8, a.B), rng.uniform(0.01, 1, a.B)], axis=1)
    chunk = max(1, a.B // len(jax.devices()))
    runners = {k: batch.make_runner(c, ("k_a", "k_b"), chunk=chunk) for k, c in variants.items()}
    b = base._replace(U_max=24.0, noise_q=1e-4, noise_v=1e-3)

    def once(name):
        t0 = time.perf_counter()
        out = batch.run_chunk(runners[name], values, b)
        assert np.all(np.isfinite(out["e_rms"]))
        return time.perf_counter() - t0

    for k in variants:
        once(k)  # compile
    times = {k: [] for k in variants}
    for _ in range(a.rounds):
        for k in variants:
            times[k].append(once(k))
    steps = a.B * variants["continuous"].n_steps
    rate = {k: steps / statistics.median(v) for k, v in times.items()}
    res = {"B": a.B, "T": a.T, "devices": len(jax.devices()), "rounds": a.rounds,
           "rollout_steps_per_s": rate, "ratio_to_continuous": {k: r / rate["continuous"] for k, r in rate.items()}}
    for k, r in rate.items():
        print(f"{k:28s} {r / 1e6:7.2f} M rollout-steps/s   {r / rate['continuous']:.2f}x continuous")
    return finish(a.json, res)


if __name__ == "__main__":
    sys.exit(main())
