"""How much a rollout's metrics differ between a single run and the same run inside a sweep's
batch, on the shipped hardware sweep (sweeps/hardware.toml), split by the chattering flag.

Each row of the sweep is re-run alone (jit of sim.rollout with the sweep's own row index, so
the measurement noise is the same draw) and compared with the sweep's results.

    python benchmarks/chatter/single_vs_batch.py [--out single_vs_batch.json]
"""
import argparse
import json
import os
import sys
import tempfile

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

from importlib.resources import files  # noqa: E402
from ukjax import sim, xla  # noqa: E402
from ukjax import sweep as core  # noqa: E402
from ukjax.app import sweep as app_sweep  # noqa: E402
from ukjax.params import Params  # noqa: E402

METRICS = ("e_ss_rms", "e_rms", "U_A_rms", "U_tv", "U_peak_ss", "sat_frac", "alpha_max", "objective")


def main(out):
    spec_path = str(files("ukjax.sweeps").joinpath("hardware.toml"))
    with tempfile.TemporaryDirectory() as d:
        res = app_sweep.run_spec(spec_path, os.path.join(d, "sw"), progress=False)
    spec, arrays = res.spec, res.arrays
    flat = {k: np.asarray(v).reshape(-1) for k, v in arrays.items()}
    vals = core.row_values(spec, 0, spec.n)
    base = core.base_params(spec)
    one = xla.jit(lambda cfg, p, i: (lambda m: dict(m, objective=sim.objective(m)))(sim.rollout(cfg, p, i)[0]),
                  static_argnums=0)
    rel = {m: [] for m in METRICS}
    chat = []
    for i in range(spec.n):
        cfg = sim.with_hardware(spec.groups[i // spec.group_size], base)
        p = base._replace(**{k: float(v) for k, v in zip(spec.swept, vals[i])})
        m = one(cfg, p, i)
        chat.append(bool(flat["chattering"][i]))
        for k in METRICS:
            a, b = float(m[k]), float(flat[k][i])
            rel[k].append(abs(a - b) / max(abs(b), 1e-300))
    chat = np.asarray(chat)
    report = {"cpu": _cpu(), "rollouts": int(spec.n), "chattering": int(chat.sum()), "metrics": {}}
    for k in METRICS:
        r = np.asarray(rel[k])
        report["metrics"][k] = {
            "chattering_max_rel": float(r[chat].max()) if chat.any() else None,
            "chattering_median_rel": float(np.median(r[chat])) if chat.any() else None,
            "smooth_max_rel": float(r[~chat].max()) if (~chat).any() else None}
    print(f"{spec.n} rollouts, {int(chat.sum())} chattering ({_cpu()})")
    print("| metric | chattering: max rel. diff | median | not chattering: max rel. diff |\n|---|---|---|---|")
    for k, v in report["metrics"].items():
        f = lambda x: "-" if x is None else f"{x:.2g}"  # noqa: E731
        print(f"| {k} | {f(v['chattering_max_rel'])} | {f(v['chattering_median_rel'])} | {f(v['smooth_max_rel'])} |")
    if out:
        json.dump(report, open(out, "w"), indent=1)


def _cpu():
    for line in open("/proc/cpuinfo"):
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown"


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    main(ap.parse_args().out)
