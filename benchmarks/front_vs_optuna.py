"""`ukjax front` against Optuna's NSGAIISampler on the same two metrics (issue 32).

    python benchmarks/front_vs_optuna.py [--budget 8192] [--T 20] [--quick] [--out benchmarks/front_vs_optuna.json]

The setting: circle, ARC, 24 V hard limit, sampled control Tc = 5 ms with one period of
measurement delay, dt = 1 ms, float64, no measurement noise, from the default (the paper's)
gains; objectives e_ss_rms and U_rms, both minimised; a setting that chatters or is lost is
excluded (infeasible) for both. The searched gains are ukjax.tune.DEFAULT_TUNED["arc"]
(Omega, k_c, eps, k_a, k_b, lam), each within start * e^-3 .. start * e^3 (log space); both get
the same rollout budget.

  ukjax    the whole process `ukjax front --controller arc --set U_max=24 --control-period 0.005
           --delay 1 --T T --objectives e_ss_rms,U_rms --runs 8 --population 16
           --generations budget/128 --points 32 --seed 0 --no-progress --out DIR` (a fresh, empty
           UKJAX_CACHE_DIR: it compiles cold, as the peer does); its front: front.csv's nominal
           columns (32 points written, thinned from the archive's non-dominated set)
  optuna   in this process: one `ukjax.xla.jit` of one rollout returning (e_ss_rms, U_rms,
           chattering, lost) (cfg = sim.with_hardware(Config(controller="arc", T, dt=1e-3,
           control_period=0.005, delay=1), p)), called once per trial with p._replace(**gains);
           suggest_float(name, lo, hi, log=True) per gain; NSGAIISampler(seed=0) with its
           defaults otherwise (population 50), and trial.set_constraint("flagged", c) with c > 0
           exactly when the rollout chatters or is lost (constrained domination); n_trials = the
           budget. The wall
           time runs from before the jit is built (its one compile included) to the end of
           study.optimize. Its front: the non-dominated feasible trials (all of them, not thinned).

Both hypervolumes are taken against ONE reference point, 1.1 x the largest value of each
objective over both fronts and the start, by ukjax.front.hypervolume (exact, tested against a
grid count in tests/test_front.py). What is in each wall time differs (see "notes" in the JSON):
ukjax's process also imports JAX, re-runs its 32 points and the start alone on the nominal
plant, draws front.png and writes its files; it evaluates each generation as one batch sharded
over one host device per core. Optuna runs one rollout at a time on one device. The machine may
be shared with other jobs: the JSON keeps the load average before and after each run.
"""
import os

_ENV0 = dict(os.environ)  # the subprocess gets the environment as it was before ukjax set XLA_FLAGS

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from ukjax import front, sim, xla  # noqa: E402
from ukjax.metrics import CHATTER_FLOOR_V, CHATTER_FRACTION, LOST_FRACTION, LOST_MIN_SIZE  # noqa: E402
from ukjax.params import default_params  # noqa: E402
from ukjax.tune import DEFAULT_TUNED  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tune_vs_optuna import _code_state  # noqa: E402

BOX_LOG = 3.0          # each gain within start * e^-3 .. start * e^3 (ukjax's default --box e^3)
RUNS, POPULATION = 8, 16   # ukjax's --runs and --population; --generations = budget / (RUNS POPULATION)
POINTS = 32
U_MAX, TC, DELAY, DT = 24.0, 0.005, 1, 1e-3
CONTROLLER = "arc"
OBJECTIVES = ("e_ss_rms", "U_rms")


def setting(T: float = 20.0, **overrides):
    """(cfg, p, names, box): the benchmark's Config (hardware stages from p), the start Params,
    the searched gain names and {name: (lo, hi)}."""
    p = default_params("circle", U_max=U_MAX, **overrides)
    cfg = sim.with_hardware(sim.Config(controller=CONTROLLER, T=T, dt=DT, control_period=TC, delay=DELAY), p)
    names = DEFAULT_TUNED[CONTROLLER]
    start = p._asdict()
    box = {n: (float(start[n]) * math.exp(-BOX_LOG), float(start[n]) * math.exp(BOX_LOG)) for n in names}
    return cfg, p, names, box


def run_optuna(budget: int, T: float = 20.0, seed: int = 0, **overrides) -> dict:
    """Optuna's NSGAIISampler for ``budget`` trials of one jitted rollout each (see the module's doc)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    cfg, p, names, box = setting(T, **overrides)
    lost_at = LOST_FRACTION * max(sim.path_size(cfg.constraint, cfg.n_steps * cfg.step), LOST_MIN_SIZE)
    load0 = os.getloadavg()
    t0 = time.perf_counter()

    def one(q):
        m, _ = sim.rollout(cfg, q)
        chat = m["U_tv"] * TC / (CHATTER_FRACTION * jax.numpy.maximum(m["U_peak_ss"], CHATTER_FLOOR_V))
        return m["e_ss_rms"], m["U_rms"], m["chattering"] | m["lost"] | m["diverged"], chat, m["e_max"] / lost_at

    f = xla.jit(one)
    c0 = time.perf_counter()
    start = [float(x) for x in f(p)[:2]]
    compile_s = time.perf_counter() - c0
    spent = [0.0]
    trials = []

    def objective(trial):
        gains = {n: trial.suggest_float(n, lo, hi, log=True) for n, (lo, hi) in box.items()}
        s = time.perf_counter()
        e, u, bad, chat, lost = (np.asarray(x) for x in f(p._replace(**gains)))
        spent[0] += time.perf_counter() - s
        # the constraint: > 0 exactly when flagged (how far: the log of the larger flag ratio)
        viol = max(math.log(max(float(chat), float(lost), 1e-300)), 0.0) + 1e-3 if bool(bad) else -1.0
        trial.set_constraint("flagged", viol)
        trials.append((float(e), float(u), bool(bad)))
        return float(e), float(u)

    smp = optuna.samplers.NSGAIISampler(seed=seed)  # constraints from trial.set_constraint (Optuna 5)
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=smp)
    study.optimize(objective, n_trials=budget)
    wall = time.perf_counter() - t0
    v = np.asarray([(e, u) for e, u, bad in trials if not bad], float).reshape(-1, 2)
    nd = v[front.nondominated(v)] if len(v) else v
    nd = np.unique(nd, axis=0)
    return {"sampler": "NSGAIISampler", "population_size": smp._population_size if hasattr(smp, "_population_size") else None,
            "front": nd.tolist(), "points": int(len(nd)), "feasible_trials": int(len(v)),
            "start": start, "wall_s": wall, "compile_s": compile_s, "objective_s": spent[0],
            "sampler_overhead_s": wall - compile_s - spent[0], "rollouts": len(study.trials),
            "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg()), "optuna": optuna.__version__}


def _ukjax_cmd(budget: int, T: float, out: str) -> list:
    exe = Path(sys.executable).parent / "ukjax"
    head = [str(exe)] if exe.is_file() else [sys.executable, "-c", "import sys; from ukjax.cli import main; sys.exit(main())"]
    per = RUNS * POPULATION
    if budget % per:
        raise ValueError(f"the budget must be a multiple of runs x population = {per}, got {budget}")
    return head + ["front", "--controller", CONTROLLER, "--set", f"U_max={U_MAX:g}", "--control-period", f"{TC:g}",
                   "--delay", str(DELAY), "--T", f"{T:g}", "--objectives", ",".join(OBJECTIVES),
                   "--runs", str(RUNS), "--population", str(POPULATION), "--generations", str(budget // per),
                   "--points", str(POINTS), "--seed", "0", "--no-progress", "--out", out]


def run_ukjax(budget: int, T: float = 20.0) -> dict:
    """The whole ``ukjax front`` process, timed; its front.csv and summary.json."""
    with tempfile.TemporaryDirectory(prefix="front-vs-optuna-") as tmp:
        out = os.path.join(tmp, "out")
        cmd = _ukjax_cmd(budget, T, out)
        env = {k: v for k, v in _ENV0.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        env["UKJAX_CACHE_DIR"] = os.path.join(tmp, "cache")  # fresh and empty: a cold compile
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        pr = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        if pr.returncode:
            raise RuntimeError(f"{' '.join(cmd)} exited {pr.returncode}: {pr.stderr[-2000:]}")
        with open(os.path.join(out, "summary.json"), encoding="utf-8") as f:
            s = json.load(f)
        with open(os.path.join(out, "front.csv"), encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    v = np.asarray([[float(r[o]) for o in OBJECTIVES] for r in rows], float)
    return {"command": " ".join(["ukjax"] + cmd[cmd.index("front"):]).replace(out, "DIR"),
            "front": v.tolist(), "points": int(len(v)), "summary_hypervolume": s["hypervolume"],
            "summary_reference": s["reference"], "knee": s["knee"], "knee_values": s["knee_values"],
            "marks": s["marks"], "search": s["search"], "rollouts": s["search"]["rollouts"],
            "wall_s": wall, "stdout": pr.stdout.strip(), "stderr_tail": pr.stderr[-1000:],
            "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=8192, help="rollouts per method (a multiple of 128; default 8192)")
    ap.add_argument("--T", type=float, default=20.0, help="simulated time [s] (default 20)")
    ap.add_argument("--quick", action="store_true", help="a smoke run: budget 256, T 4")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)
    budget, T = (256, 4.0) if a.quick else (a.budget, a.T)
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    load0 = os.getloadavg()
    uk = run_ukjax(budget, T)
    print(f"ukjax front: {uk['wall_s']:.1f} s, {uk['points']} points", file=sys.stderr)
    op = run_optuna(budget, T)
    print(f"optuna NSGAIISampler: {op['wall_s']:.1f} s, {op['points']} non-dominated feasible trials", file=sys.stderr)
    fu, fo = np.asarray(uk["front"]), np.asarray(op["front"]).reshape(-1, 2)
    start = np.asarray(op["start"])
    ref = front.REF_MARGIN * np.max(np.vstack([fu, fo, start[None]]) if len(fo) else np.vstack([fu, start[None]]), axis=0)
    hv_u, hv_o = front.hypervolume(fu, ref), front.hypervolume(fo, ref)
    res = {"ukjax front": uk, "optuna NSGAIISampler": op,
           "comparison": {"reference": ref.tolist(), "hypervolume_ukjax": hv_u, "hypervolume_optuna": hv_o,
                          "hypervolume_ratio_ukjax_over_optuna": hv_u / hv_o if hv_o > 0 else None,
                          "wall_ratio_ukjax_over_optuna": uk["wall_s"] / op["wall_s"],
                          "ukjax_points_dominated_by_optuna": int(sum(any(front.dominates(o, u) for o in fo) for u in fu)),
                          "optuna_points_dominated_by_ukjax": int(sum(any(front.dominates(u, o) for u in fu) for o in fo))}}
    c = res["comparison"]
    print(f"circle, ARC, U_max {U_MAX:g} V, Tc {TC * 1e3:g} ms, delay {DELAY}, T {T:g} s, budget {budget}; "
          f"{cpu}, {os.cpu_count()} cores, load {load0[0]:.2f} -> {os.getloadavg()[0]:.2f}")
    print(f"| method | points | hypervolume (shared ref) | wall s |\n|---|---|---|---|\n"
          f"| ukjax front | {uk['points']} | {hv_u:.5g} | {uk['wall_s']:.1f} |\n"
          f"| optuna NSGAIISampler | {op['points']} | {hv_o:.5g} | {op['wall_s']:.1f} |")
    print(f"hypervolume ratio {c['hypervolume_ratio_ukjax_over_optuna']:.4g}, wall-time ratio "
          f"{c['wall_ratio_ukjax_over_optuna']:.3g}; default = paper's gains: "
          + "; ".join(f"{m['label']}: {m['position']}" for m in uk["marks"]))
    if a.out:
        doc = {"setting": {"trajectory": "circle", "controller": CONTROLLER, "U_max": U_MAX, "control_period": TC,
                           "delay": DELAY, "T": T, "dt": DT, "dtype": "float64", "box_log": BOX_LOG,
                           "objectives": list(OBJECTIVES), "searched": list(DEFAULT_TUNED[CONTROLLER]),
                           "budget": budget, "runs": RUNS, "population": POPULATION, "points": POINTS,
                           "quick": bool(a.quick)},
               "machine": {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
                           "jax": jax.__version__, "code": _code_state(), "loadavg_start": list(load0),
                           "loadavg_end": list(os.getloadavg())},
               "notes": ["ukjax's wall time is the whole `ukjax front` process (JAX import, cold compile, the "
                         "search, the nominal re-runs of its points and of the start, front.png, the files); "
                         "Optuna's is its loop with its one compile, in a process where JAX is already imported.",
                         "Both fronts exclude chattering, lost or diverged settings; Optuna's front is every "
                         "non-dominated feasible trial, ukjax's the points front.csv lists (thinned to --points)."],
               "results": res}
        with open(a.out, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=2)
            f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
