"""`ukjax tune --method cmaes` against Optuna's CmaEsSampler and TPESampler on the same J (issue 29).

    python benchmarks/tune_vs_optuna.py [--budget 2048] [--T 10] [--quick] [--out benchmarks/tune_vs_optuna.json]

The setting: circle, ARC, 24 V hard limit, sampled control Tc = 2 ms with one period of
measurement delay, dt = 1 ms, float64, from the default gains. The tuned gains are
ukjax.tune.DEFAULT_TUNED["arc"] (Omega, k_c, eps, k_a, k_b, lam), each within
start * e^-3 .. start * e^3 (log space), and every method gets the same rollout budget.

  ukjax    the whole process `ukjax tune --controller arc --set U_max=24 --control-period 0.002
           --delay 1 --T T --method cmaes --population 64 --steps budget/64 --seed 0
           --no-progress --out DIR` (a fresh, empty UKJAX_CACHE_DIR: it compiles cold, as the
           peer does); best J = summary.json's after.nominal.objective
  optuna   in this process: one `ukjax.xla.jit` of `lambda p: ukjax.objective(sim.rollout(cfg,
           p)[0])` (cfg = sim.with_hardware(Config(controller="arc", T, dt=1e-3,
           control_period=0.002, delay=1), p)), called once per trial with p._replace(**gains);
           suggest_float(name, lo, hi, log=True) per gain; CmaEsSampler(seed=0) and
           TPESampler(seed=0) with their defaults otherwise; n_trials = the budget. The wall
           time runs from before the jit is built (its one compile included) to the end of
           study.optimize. The best gains are re-simulated with ukjax.sim.simulate for the
           chattering flag and U_tv.

What is in each wall time differs (see the report in the JSON, "notes"): ukjax's process also
imports JAX, runs its gradient check (a reverse-mode compile), evaluates the start and the
result on the nominal plant and 64 held-out plants, and writes its files and figures; it
evaluates each generation as one batch sharded over one host device per core. Optuna runs one
rollout at a time on one device. The machine may be shared with other jobs: the JSON keeps the
load average before and after each run.
"""
import os

_ENV0 = dict(os.environ)  # the subprocess gets the environment as it was before ukjax set XLA_FLAGS

import argparse  # noqa: E402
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

import ukjax  # noqa: E402
from ukjax import sim, xla  # noqa: E402
from ukjax.params import default_params  # noqa: E402
from ukjax.tune import DEFAULT_TUNED  # noqa: E402

HERE = Path(__file__).resolve().parent
BOX_LOG = 3.0          # each gain within start * e^-3 .. start * e^3 (ukjax's default --box e^3)
POPULATION = 64        # ukjax's --population; --steps = budget / POPULATION
U_MAX, TC, DELAY, DT = 24.0, 0.002, 1, 1e-3
CONTROLLER = "arc"


def setting(T: float = 10.0, **overrides):
    """(cfg, p, names, box): the benchmark's Config (hardware stages from p), the start Params,
    the tuned gain names and {name: (lo, hi)}."""
    p = default_params("circle", U_max=U_MAX, **overrides)
    cfg = sim.with_hardware(sim.Config(controller=CONTROLLER, T=T, dt=DT, control_period=TC, delay=DELAY), p)
    names = DEFAULT_TUNED[CONTROLLER]
    start = p._asdict()
    box = {n: (float(start[n]) * math.exp(-BOX_LOG), float(start[n]) * math.exp(BOX_LOG)) for n in names}
    return cfg, p, names, box


def run_optuna(sampler: str, budget: int, T: float = 10.0, seed: int = 0, enqueue_start: bool = False,
               **overrides) -> dict:
    """Optuna's ``sampler`` ("cmaes" or "tpe") for ``budget`` trials of one jitted rollout each.

    enqueue_start: the first trial is the start's gains (study.enqueue_trial; one of the budget's
    trials). Off in the benchmark (the samplers as they come; CmaEsSampler centres its search on
    the box's centre in log space, which is the start); the smoke test turns it on, so that its 4
    trials cannot all be worse than the start. overrides: Params fields (t_s below a short T).

    Returns a dict: best_J, best_gains, J_start, wall_s (jit built, compiled and every trial),
    compile_s (the first call), objective_s (the trials' rollouts, the compile's call excluded),
    rollouts, trials [{gains, J}] (every trial), the re-simulated best (chattering, U_tv, lost, J)
    and optuna's version.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    cfg, p, names, box = setting(T, **overrides)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    J = xla.jit(lambda q: ukjax.objective(sim.rollout(cfg, q)[0]))
    c0 = time.perf_counter()
    J_start = float(J(p))
    compile_s = time.perf_counter() - c0
    spent = [0.0]
    trials = []

    def objective(trial):
        gains = {n: trial.suggest_float(n, lo, hi, log=True) for n, (lo, hi) in box.items()}
        s = time.perf_counter()
        v = float(J(p._replace(**gains)))
        spent[0] += time.perf_counter() - s
        trials.append({"gains": gains, "J": v})
        return v

    if sampler == "cmaes":
        smp = optuna.samplers.CmaEsSampler(seed=seed)
    elif sampler == "tpe":
        smp = optuna.samplers.TPESampler(seed=seed)
    else:
        raise ValueError(f"unknown sampler {sampler!r}")
    study = optuna.create_study(direction="minimize", sampler=smp)
    if enqueue_start:
        study.enqueue_trial({n: float(getattr(p, n)) for n in names})
    study.optimize(objective, n_trials=budget)
    wall = time.perf_counter() - t0
    best = dict(study.best_params)
    r = sim.simulate(cfg, p._replace(**best)).metrics
    return {"sampler": type(smp).__name__, "best_J": float(study.best_value), "best_gains": best,
            "J_start": J_start, "wall_s": wall, "compile_s": compile_s, "objective_s": spent[0],
            "sampler_overhead_s": wall - compile_s - spent[0], "rollouts": len(study.trials),
            "best_trial": study.best_trial.number, "enqueue_start": enqueue_start,
            "best_resimulated": {"objective": r["objective"], "chattering": r["chattering"],
                                 "U_tv": r["U_tv"], "lost": r["lost"], "e_ss_rms": r["e_ss_rms"],
                                 "U_peak": r["U_peak"]},
            "trials": trials, "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg()),
            "optuna": optuna.__version__}


def _ukjax_cmd(budget: int, T: float, out: str) -> list:
    exe = Path(sys.executable).parent / "ukjax"
    head = [str(exe)] if exe.is_file() else [sys.executable, "-c", "import sys; from ukjax.cli import main; sys.exit(main())"]
    if budget % POPULATION:
        raise ValueError(f"the budget must be a multiple of the population {POPULATION}, got {budget}")
    return head + ["tune", "--controller", CONTROLLER, "--set", f"U_max={U_MAX:g}", "--control-period", f"{TC:g}",
                   "--delay", str(DELAY), "--T", f"{T:g}", "--method", "cmaes", "--population", str(POPULATION),
                   "--steps", str(budget // POPULATION), "--seed", "0", "--no-progress", "--out", out]


def run_ukjax(budget: int, T: float = 10.0) -> dict:
    """The whole ``ukjax tune --method cmaes`` process, timed; its summary.json's numbers."""
    with tempfile.TemporaryDirectory(prefix="tune-vs-optuna-") as tmp:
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
        with open(os.path.join(out, "run.json"), encoding="utf-8") as f:
            run = json.load(f)
        with open(os.path.join(out, "gains.json"), encoding="utf-8") as f:
            gains = json.load(f)
    b, a = s["before"]["nominal"], s["after"]["nominal"]
    return {"command": " ".join(["ukjax"] + cmd[cmd.index("tune"):]).replace(out, "DIR"),
            "best_J": a["objective"], "J_start": b["objective"], "rollouts": s["rollouts"],
            "method": s["method"], "gradient_informative": s["gradient_informative"],
            "best_gains": {n: gains["params"][n] for n in gains["tuned"]},
            "after": {"chattering": a["chattering"], "U_tv": a["U_tv"], "lost": a["lost"],
                      "e_ss_rms": a["e_ss_rms"], "U_peak": a["U_peak"]},
            "before": {"chattering": b["chattering"], "U_tv": b["U_tv"]},
            "flags": s["flags"], "wall_s": wall, "loop_s": run.get("seconds"),
            "best_step": run.get("best_step"), "stderr_tail": pr.stderr[-1000:],
            "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg())}


def _code_state() -> dict:
    """The commit this ukjax comes from and whether its tracked files differ from it (None: no git)."""
    root = Path(ukjax.__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", "ukjax"],
                               capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "ukjax_modified": None}
    return {"commit": head.stdout.strip(), "ukjax_modified": bool(dirty.stdout.strip())}


def _row(name, r):
    imp = 100.0 * (r["J_start"] - r["best_J"]) / r["J_start"]
    return f"| {name} | {r['best_J']:.4f} | {r['J_start']:.4f} | {imp:.1f} | {r['rollouts']} | {r['wall_s']:.1f} |"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=2048, help="rollouts per method (a multiple of 64; default 2048)")
    ap.add_argument("--T", type=float, default=10.0, help="simulated time [s] (default 10)")
    ap.add_argument("--quick", action="store_true", help="a smoke run: budget 128")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)
    budget = 128 if a.quick else a.budget
    if budget < POPULATION or budget % POPULATION:
        ap.error(f"--budget must be a positive multiple of {POPULATION}")
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    load0 = os.getloadavg()
    res = {}
    res["ukjax cmaes"] = run_ukjax(budget, a.T)
    print(f"ukjax tune: {res['ukjax cmaes']['wall_s']:.1f} s", file=sys.stderr)
    for name, smp in (("optuna CmaEsSampler", "cmaes"), ("optuna TPESampler", "tpe")):
        res[name] = run_optuna(smp, budget, a.T)
        print(f"{name}: {res[name]['wall_s']:.1f} s", file=sys.stderr)
    table = ["| method | best J | J at start | improvement % | rollouts | wall s |", "|---|---|---|---|---|---|"]
    table += [_row(k, v) for k, v in res.items()]
    chat = ["| method | chattering (best) | U_tv (best) [V/s] | e_ss_rms (best) [m] |", "|---|---|---|---|"]
    for k, v in res.items():
        m = v["after"] if k.startswith("ukjax") else v["best_resimulated"]
        chat.append(f"| {k} | {m['chattering']} | {m['U_tv']:.1f} | {m['e_ss_rms']:.3g} |")
    print(f"circle, ARC, U_max {U_MAX:g} V, Tc {TC * 1e3:g} ms, delay {DELAY}, T {a.T:g} s, budget {budget}; "
          f"{cpu}, {os.cpu_count()} cores, load {load0[0]:.2f} -> {os.getloadavg()[0]:.2f}")
    print("\n".join(table))
    print()
    print("\n".join(chat))
    if a.out:
        for v in res.values():
            v.pop("trials", None)  # 2 x budget gain sets: not kept in the JSON
        doc = {"setting": {"trajectory": "circle", "controller": CONTROLLER, "U_max": U_MAX, "control_period": TC,
                           "delay": DELAY, "T": a.T, "dt": DT, "dtype": "float64", "box_log": BOX_LOG,
                           "tuned": list(DEFAULT_TUNED[CONTROLLER]), "budget": budget, "population": POPULATION},
               "machine": {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
                           "jax": jax.__version__, "code": _code_state(), "loadavg_start": list(load0), "loadavg_end": list(os.getloadavg())},
               "results": res, "table": "\n".join(table), "table_best": "\n".join(chat)}
        with open(a.out, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=2)
            f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
