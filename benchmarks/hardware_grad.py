"""The tuning gradient in sampled mode against continuous control (issue 10's speed item).

    python benchmarks/hardware_grad.py [--T 2] [--B 1] [--rounds 3] [--json PATH]

tune.py's loss (the default objective) with respect to the ARC gains Omega, k_c, eps, k_a, k_b,
lam, as `ukjax tune` takes it: reverse mode (value_and_grad with the checkpoints of
tune.remat_steps, the default) and forward mode (jacfwd, one tangent per gain, `--grad
forward`), each against the forward pass of the same loop. B = 1 is the
nominal plant; B > 1 plants from tune.sample_plants on all host devices, as `tune --robust B`.
Compile excluded (lower().compile() first); the variants alternate, medians of the rounds.
Compiled with ukjax.xla.jit, as tune's programs are (before the ninth round of issue 12: jax.jit).
Float64, circle, ARC, dt = 1 ms.
"""
import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

from ukjax import default_params, tune, xla  # noqa: E402
from ukjax.bench.runner import GRAD_PARAMS, as_arrays, shard_plants  # noqa: E402
from ukjax.sim import Config, with_hardware  # noqa: E402
from ukjax.bench.harness import finish  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=float, default=2.0)
    ap.add_argument("--B", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    base = default_params("circle", t_s=0.5 * a.T)
    hw = base._replace(U_max=24.0, noise_q=1e-4, noise_v=1e-3)
    loops = {
        "continuous": (Config(T=a.T, dt=1e-3), base),
        "sampled Tc = 1 ms": (Config(T=a.T, dt=1e-3, control_period=1e-3), base),
        "sampled Tc = 2 ms, delay 1, 24 V": (Config(T=a.T, dt=1e-3, control_period=2e-3, delay=1),
                                             base._replace(U_max=24.0)),
        "sampled Tc = 2 ms, delay 1, 24 V, noise": (Config(T=a.T, dt=1e-3, control_period=2e-3, delay=1), hw),
    }
    dtype = jnp.result_type(float)
    fns = {}
    for name, (cfg, p) in loops.items():
        cfg = with_hardware(cfg, p)
        if a.B > 1:
            data = shard_plants(tune, as_arrays(tune.sample_plants(jax.random.PRNGKey(0), p, a.B), dtype))
        else:
            data = as_arrays(p, dtype)
        theta = jnp.asarray([getattr(p, k) for k in GRAD_PARAMS], dtype)
        loss = tune.objective_fn(cfg, GRAD_PARAMS, batched=a.B > 1)
        rloss = tune.objective_fn(cfg, GRAD_PARAMS, batched=a.B > 1, remat_every=tune.remat_for(cfg, "reverse", a.B))
        # xla.jit, as tune compiles its programs (ukjax/xla.py)
        for mode, f in (("forward", xla.jit(loss)),
                        ("reverse", xla.jit(jax.value_and_grad(rloss, has_aux=True))),
                        ("jacfwd", xla.jit(lambda th, d, loss=loss: jax.jacfwd(lambda x: loss(x, d)[0])(th)))):
            t0 = time.perf_counter()
            c = f.lower(theta, data).compile()
            comp = time.perf_counter() - t0
            jax.block_until_ready(c(theta, data))
            fns[(name, mode)] = (c, theta, data, comp)
            print(f"compiled {name} / {mode} in {comp:.1f} s", file=sys.stderr)
    times = {k: [] for k in fns}
    for _ in range(a.rounds):
        for k, (c, th, d, _) in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(c(th, d))
            times[k].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    rows = []
    for name in loops:
        fwd = med[(name, "forward")]
        for mode in ("forward", "reverse", "jacfwd"):
            t = med[(name, mode)]
            rows.append({"loop": name, "mode": mode, "time_s": t, "x_forward": t / fwd,
                         "x_continuous_same_mode": t / med[("continuous", mode)],
                         "compile_s": fns[(name, mode)][3]})
    print(f"B = {a.B}, T = {a.T:g} s, {len(jax.devices())} devices, load average {os.getloadavg()[0]:.2f}")
    print("| loop | pass | time [s] | x its forward | x continuous, same pass | compile [s] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['loop']} | {r['mode']} | {r['time_s']:.3f} | {r['x_forward']:.2f} | "
              f"{r['x_continuous_same_mode']:.2f} | {r['compile_s']:.1f} |")
    return finish(a.json, {"B": a.B, "T": a.T, "rounds": a.rounds, "loadavg": os.getloadavg()[0], "rows": rows})


if __name__ == "__main__":
    sys.exit(main())
