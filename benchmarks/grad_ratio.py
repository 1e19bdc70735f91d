"""Issue 12's gradient target: tune's train step against a forward rollout, by batch size.

    python benchmarks/grad_ratio.py [--sizes 1,4,16,64,256] [--T 20] [--rounds 3] [--compare-full]
                                    [--json PATH]

For each batch size B (B = 1: the nominal plant; B > 1: B plants from tune.sample_plants, spread
over every host device as tune does), in one process, steady state (compiled and run once
before timing), each job's minimum over ``rounds`` passes, the jobs alternating within a round:
  forward   the tuning loss alone (tune.objective_fn, mean over the plants), jitted, over
            rollouts that compute every metric, as simulate and sweeps run them: the ratios'
            baseline;
  forward-lean  the same loss over rollouts that keep only the metrics J reads, as tune's step
            computes it (objective.needed; eighth round);
  forward-mode / reverse-mode   one whole train step of tune.make_train_step (loss, gradient
            w.r.t. the 6 default ARC gains, optax update), forward mode (jax.jacfwd, no
            checkpoints) or reverse mode (jax.checkpoint around every step, and chunks: tune.remat_steps);
  reverse-full  (--compare-full) reverse mode over rollouts with every metric, as before the eighth round.
(--compare-derived, reverse mode without the hand-written ARC tangent, went with that tangent in
issue 30: tune's reverse mode now always differentiates JAX's own.)
`tune --grad auto` picks reverse mode for the nominal plant and for a batch (tune.grad_mode;
until the sixth round of issue 12, forward mode for the nominal plant). Circle, ARC, RK4 at dt = 1 ms, float64. Also records the process's peak RSS
after each size (it only grows, so it is the peak of everything so far) and whether ukjax's
XLA option (ukjax/xla.py) is in effect; UKJAX_XLA_DEFAULTS=0 runs the same without it.
"""
import argparse
import os
import sys
import time

import ukjax
from ukjax import cli

cli._configure_jax(False)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ukjax import default_params, tune  # noqa: E402
from ukjax.bench.harness import finish, machine_info  # noqa: E402
from ukjax.bench.runner import maxrss_mb  # noqa: E402
from ukjax.sim import Config  # noqa: E402


def _once(f, args):
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,4,16,64,256")
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--compare-full", action="store_true",
                    help="also time reverse mode over rollouts that compute every metric (the loss before "
                         "the eighth round: tune's rollouts now keep only what J reads)")
    a = ap.parse_args(argv)
    base = default_params("circle")
    names = tune.DEFAULT_TUNED["arc"]
    theta = jnp.asarray([float(getattr(base, n)) for n in names])
    u = jnp.log(theta)
    res = {"T": a.T, "rounds": a.rounds, "devices": len(jax.devices()), "xla_option": ukjax.xla.active(),
           "machine": machine_info(), "loadavg_start": os.getloadavg()[0], "rows": []}
    print(f"T = {a.T:g} s, {len(jax.devices())} devices, ukjax XLA option {'on' if res['xla_option'] else 'off'}")
    full = " reverse, every metric [ms] | x forward |" if a.compare_full else ""
    print(f"| B | forward [ms] | forward, J's metrics [ms] | forward mode [ms] | x forward | reverse mode [ms] | "
          f"x forward |{full} auto | peak RSS [MiB] |")
    print("|---" * (9 + 2 * a.compare_full) + "|")
    for B in (int(x) for x in a.sizes.split(",")):
        cfg = Config(T=a.T)
        batched = B > 1
        data = (tune._shard_batch(tune._as_arrays(tune.sample_plants(jax.random.PRNGKey(0), base, B)))
                if batched else tune._as_arrays(base))
        jobs = {}
        for name, full in (("forward", True), ("forward-lean", False)):
            loss_f = tune.objective_fn(cfg, names, batched, full_metrics=full)
            jobs[name] = (jax.jit(lambda th, p, f=loss_f: f(th, p)[0]), (theta, data))
        mesh = tune._batch_mesh(B) if batched else None
        steps = [("forward-mode", "forward", False), ("reverse-mode", "reverse", False)]
        if a.compare_full:
            steps.append(("reverse-full", "reverse", True))
        for name, mode, full in steps:
            step = tune.make_train_step(tune.objective_fn(cfg, names, batched, full_metrics=full,
                                                          remat_every=tune.remat_for(cfg, mode, B)),
                                        tune.make_optimizer(0.05), mode)
            if mesh is not None:
                step = tune._replicated_step(step, mesh)
            args = (u, tune.make_optimizer(0.05).init(u), data)
            jobs[name] = (step, args)
        for f, args in jobs.values():  # compile and warm up
            jax.block_until_ready(f(*args))
        t = {k: [] for k in jobs}
        for _ in range(a.rounds):
            for k, (f, args) in jobs.items():
                t[k].append(_once(f, args))
        best = {k: min(v) for k, v in t.items()}
        auto = tune.grad_mode("auto", B if batched else None)
        row = {"B": B, **{k + "_s": v for k, v in best.items()},
               "forward_mode_x": best["forward-mode"] / best["forward"],
               "reverse_mode_x": best["reverse-mode"] / best["forward"], "auto": auto,
               "auto_x": best[auto + "-mode"] / best["forward"],
               "reverse_mode_x_lean_forward": best["reverse-mode"] / best["forward-lean"],
               **({"reverse_full_x": best["reverse-full"] / best["forward"]} if a.compare_full else {}),
               "maxrss_mib": maxrss_mb(),
               "loadavg": os.getloadavg()[0]}
        res["rows"].append(row)
        full = (f" {1e3 * best['reverse-full']:.1f} | {row['reverse_full_x']:.2f} |" if a.compare_full else "")
        print(f"| {B} | {1e3 * best['forward']:.1f} | {1e3 * best['forward-lean']:.1f} | "
              f"{1e3 * best['forward-mode']:.1f} | {row['forward_mode_x']:.2f} | "
              f"{1e3 * best['reverse-mode']:.1f} | {row['reverse_mode_x']:.2f} |{full} {auto} | "
              f"{row['maxrss_mib']:.0f} |", flush=True)
    res["loadavg_end"] = os.getloadavg()[0]
    return finish(a.json, res)


if __name__ == "__main__":
    sys.exit(main())
