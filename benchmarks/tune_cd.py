"""`ukjax tune`'s job without autodiff: Adam on central differences of numba rollouts (issue 12).

    python benchmarks/tune_cd.py [--steps 30] [--lr 0.05] [--h 1e-4] [--T 20] [--json PATH]

What a user without autodiff would write: the ARC gains Omega, k_c, eps, k_a, k_b, lam (ukjax
tune's DEFAULT_TUNED['arc']) tuned in log space u = log(gain) from the circle defaults, with
the optimiser of ``ukjax tune`` written out in NumPy (clip_by_global_norm(10), then Adam with
optax's defaults b1 0.9, b2 0.999, eps 1e-8; u kept within e^20 of the start; a step with a
non-finite loss or gradient, or a gradient norm above 1e6, is skipped and u retreats halfway
towards the last good point, as ukjax.tune.optimise). Each gradient is one numba prange batch of
13 rollouts: the nominal gains and u +- h e_i for the 6 gains, dJ/du_i = (J+ - J-) / (2 h).
The loss and gradient are taken steps + 1 times (the last update is not applied), as
``ukjax tune``; the best step is kept (lowest loss among the good ones).

J is objective.py's formula with its default weights, written again below. The numba kernel
(ukjax/bench/peers.py) reports neither U_peak nor U_excess2: both enter J with weight 0 here
(w_peak = 0 by default; U_excess2 = 0 exactly without a voltage limit, U_max = inf by default).

This imports no JAX: peers.py is loaded from its file, not as ukjax.bench.peers (importing the
ukjax package imports JAX).
"""
import argparse
import importlib.util
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np


def _load_peers():
    """ukjax/bench/peers.py as a module of its own (it imports only math and numpy; numba lazily)."""
    path = Path(__file__).resolve().parents[1] / "ukjax" / "bench" / "peers.py"
    if not path.is_file():  # an installed ukjax: find the package folder without importing it
        spec = importlib.util.find_spec("ukjax")
        path = Path(list(spec.submodule_search_locations)[0]) / "bench" / "peers.py"
    spec = importlib.util.spec_from_file_location("_ukjax_peers", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


peers = _load_peers()

#: ukjax.tune's settings, written again (tests/test_tune_cd.py checks them against ukjax.tune)
NAMES = ("Omega", "k_c", "eps", "k_a", "k_b", "lam")
LR, CLIP_NORM, LOG_RANGE, GRAD_LIMIT, MAX_BAD_STEPS = 0.05, 10.0, 20.0, 1e6, 5
B1, B2, ADAM_EPS = 0.9, 0.999, 1e-8
#: objective.py's references and default weights
E_REF, ESS_REF, U_REF, U_PEAK_REF = 1e-3, 1e-4, 10.0, 100.0
#: (w_tv's U_tv term counts only on hardware; this peer runs the continuous loop without a limit)
WEIGHTS = {"w_e": 1.0, "w_ss": 1.0, "w_u": 1.0, "w_alpha": 0.0, "w_peak": 0.0, "w_sat": 1.0, "w_tv": 1.0}
#: the circle defaults of ukjax.params (default_params('circle')) that the numba kernel reads
CIRCLE = {"m": 60.0, "dm": 0.5, "I": 2.0, "L": 0.3, "T1": 1.5, "T2": 38.0, "dT1": 0.0, "dT2": 0.0,
          "fx": 0.0, "fy": 0.0, "ftheta": 0.0, "Omega": 1.4, "k_c": 8.0, "eps": 1e-3, "k_a": 2.0,
          "k_b": 0.1, "lam": 4.0, "alpha0": 0.15, "t_s": 2.0, "x0": 1.05, "y0": 0.95,
          "theta0": math.pi / 6, "vx0": 0.1, "vy0": 0.06, "omega0": -0.02}


def objective(m: dict, w: dict = WEIGHTS):
    """objective.py's J of a metrics mapping (NumPy; arrays give arrays)."""
    u_rms = np.sqrt((m["U_A_rms"] ** 2 + m["U_B_rms"] ** 2 + m["U_C_rms"] ** 2) / 3.0)
    return (w["w_e"] * m["e_rms"] / E_REF + w["w_ss"] * m["e_ss_rms"] / ESS_REF
            + w["w_u"] * u_rms / U_REF + w["w_alpha"] * m["alpha_max"]
            + w["w_peak"] * m.get("U_peak", 0.0) / U_PEAK_REF
            + w["w_sat"] * m.get("U_excess2", 0.0) / U_REF ** 2)


def loss_and_grad(u, base: dict, T: float, dt: float, h: float):
    """J at gains exp(u) and dJ/du by central differences: one numba batch of 1 + 2 len(u) rollouts.

    Returns (J, grad (P,)); a diverged rollout gives J = nan (the nominal) or a nan entry.
    """
    P = len(u)
    U = np.tile(u, (1 + 2 * P, 1))
    for i in range(P):
        U[1 + 2 * i, i] += h
        U[2 + 2 * i, i] -= h
    params = dict(base)
    params.update({n: np.exp(U[:, i]) for i, n in enumerate(NAMES)})
    m = peers.numba_rollouts(params, 1 + 2 * P, T, dt, parallel=True)
    J = np.where(m["diverged"], np.nan, objective(m))
    return J[0], (J[1::2] - J[2::2]) / (2 * h)


class Adam:
    """optax.chain(clip_by_global_norm(CLIP_NORM), adam(lr)) on a vector, in NumPy."""

    def __init__(self, n: int, lr: float):
        self.lr, self.mu, self.nu, self.count = lr, np.zeros(n), np.zeros(n), 0

    def update(self, g):
        norm = np.linalg.norm(g)
        if norm > CLIP_NORM:
            g = g * (CLIP_NORM / norm)
        self.count += 1
        self.mu = B1 * self.mu + (1 - B1) * g
        self.nu = B2 * self.nu + (1 - B2) * g * g
        mh, nh = self.mu / (1 - B1 ** self.count), self.nu / (1 - B2 ** self.count)
        return -self.lr * mh / (np.sqrt(nh) + ADAM_EPS)


def tune(steps: int, lr: float, h: float, T: float, dt: float, base: dict = CIRCLE, log=print) -> dict:
    """The optimiser loop (ukjax.tune.optimise's rules). Returns the history and the best gains."""
    theta0 = np.array([base[n] for n in NAMES], float)
    u = np.log(theta0)
    lo, hi = u - LOG_RANGE, u + LOG_RANGE
    opt, u_good, bad, rows, stop = Adam(len(u), lr), None, 0, [], ""
    t0 = time.perf_counter()
    for k in range(steps + 1):
        J, g = loss_and_grad(u, base, T, dt, h)
        gnorm = float(np.linalg.norm(g))
        ok = bool(np.isfinite(J) and np.all(np.isfinite(g)) and gnorm <= GRAD_LIMIT)
        rows.append({"step": k, "objective": float(J), "theta": np.exp(u).tolist(), "grad_norm": gnorm,
                     "skipped": not ok, "time_s": time.perf_counter() - t0})
        log(f"step {k:3d}  J = {J:.6g}  |dJ/du| = {gnorm:.3g}" + ("" if ok else "  (skipped)"))
        if k == steps:
            break
        if not ok:
            bad += 1
            if u_good is None or bad >= MAX_BAD_STEPS:
                stop = f"stopped at step {k}: unusable gradient"
                break
            u = u_good + 0.5 * (u - u_good)
            continue
        # Adam's state advances only on a good step (apply_if_finite keeps it on a bad one)
        bad, u_good = 0, u
        u = np.clip(u + opt.update(g), lo, hi)
    good = [r for r in rows if not r["skipped"]]
    best = min(good, key=lambda r: r["objective"]) if good else rows[0]
    return {"history": rows, "best_step": best["step"], "best_objective": best["objective"],
            "gains": dict(zip(NAMES, best["theta"])), "final_objective": rows[-1]["objective"],
            "stop_reason": stop, "loop_s": time.perf_counter() - t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--lr", type=float, default=LR)
    ap.add_argument("--h", type=float, default=1e-4, help="central-difference step in log space")
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    peers.numba_rollouts(CIRCLE, 1, 2 * a.dt, a.dt)  # compile (numba has no cache here: each process compiles)
    compile_s = time.perf_counter() - t0
    res = tune(a.steps, a.lr, a.h, a.T, a.dt)
    print("best step", res["best_step"], "J =", f"{res['best_objective']:.6g}")
    print("gains:", ", ".join(f"{n} = {v:.6g}" for n, v in res["gains"].items()))
    print(f"numba compile {compile_s:.1f} s, loop {res['loop_s']:.1f} s")
    if a.json:
        out = {"steps": a.steps, "lr": a.lr, "h": a.h, "T": a.T, "dt": a.dt, "names": list(NAMES),
               "compile_s": compile_s, **res, "rollouts_per_step": 1 + 2 * len(NAMES),
               "threads": int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1))}
        tmp = a.json + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1)
        os.replace(tmp, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
