"""`ukjax tune` against its no-autodiff peer, as whole processes on the same machine (issue 12).

    python benchmarks/tune_vs_cd.py [--steps 30] [--rounds 3] [--json benchmarks/tune_vs_cd.json]

Three commands, each a fresh process, alternating within every round (cold, warm, peer):
  ukjax cold   ukjax tune --steps S --out DIR --no-progress, UKJAX_CACHE_DIR a fresh empty folder
  ukjax warm   the same, UKJAX_CACHE_DIR a folder primed by one untimed run before the rounds
  numba CD     python benchmarks/tune_cd.py --steps S (Adam on central differences, numba prange)
Circle, ARC, T = 20 s, dt = 1 ms, float64, the 6 default gains, lr 0.05: the defaults of both.
A whole `ukjax tune` also evaluates the start and the result (the nominal rollout and 64
held-out plants each) and checks them at dt / 2, and writes its files and figures; the peer
only tunes. Both are timed as they are (what a user waits for); the JSON also keeps ukjax's
own loop time (run.json's seconds) and the peer's numba compile and loop times. The loss
histories of the two are compared step by step (they run the same optimiser on the same J).
"""
import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ukjax.bench.harness import finish, machine_info

HERE = Path(__file__).resolve().parent


def _ukjax_cmd(steps: int, out: str) -> list:
    """The venv's ``ukjax`` entry point (beside sys.executable), else the same main() by -c."""
    exe = Path(sys.executable).parent / "ukjax"
    head = [str(exe)] if exe.is_file() else [sys.executable, "-c", "import sys; from ukjax.cli import main; sys.exit(main())"]
    return head + ["tune", "--steps", str(steps), "--out", out, "--no-progress"]


def _timed(cmd: list, env: dict) -> dict:
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}: {p.stderr[-2000:]}")
    return {"wall_s": wall, "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg())}


def _ukjax_losses(out: str) -> tuple:
    with open(os.path.join(out, "history.csv"), newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    losses = [float(r["objective"]) for r in rows]
    t = [float(r["time_s"]) for r in rows]
    with open(os.path.join(out, "run.json"), encoding="utf-8") as f:
        run = json.load(f)
    # time_s[0] holds the first train step's compile (or cache load); the rest is the loop proper
    return losses, run, (t[-1] - t[0]) / max(1, len(t) - 1)


def _summary(times: list) -> dict:
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "times_s": times}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=str(HERE / "tune_vs_cd.json"))
    a = ap.parse_args(argv)
    info = machine_info()
    base_env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    runs = {"ukjax cold": [], "ukjax warm": [], "numba CD": []}
    with tempfile.TemporaryDirectory(prefix="tune-vs-cd-") as tmp:
        warm_cache = os.path.join(tmp, "warm-cache")
        warm_env = dict(base_env, UKJAX_CACHE_DIR=warm_cache)
        prime = _timed(_ukjax_cmd(a.steps, os.path.join(tmp, "prime")), warm_env)
        print(f"primed the warm cache in {prime['wall_s']:.1f} s (untimed)", file=sys.stderr)
        for r in range(a.rounds):
            out = os.path.join(tmp, f"cold-{r}")
            env = dict(base_env, UKJAX_CACHE_DIR=os.path.join(tmp, f"cold-cache-{r}"))
            row = _timed(_ukjax_cmd(a.steps, out), env)
            row["losses"], run, row["per_step_s"] = _ukjax_losses(out)
            row["loop_s"] = run["seconds"]
            runs["ukjax cold"].append(row)

            out = os.path.join(tmp, f"warm-{r}")
            row = _timed(_ukjax_cmd(a.steps, out), warm_env)
            row["losses"], run, row["per_step_s"] = _ukjax_losses(out)
            row["loop_s"] = run["seconds"]
            runs["ukjax warm"].append(row)

            js = os.path.join(tmp, f"cd-{r}.json")
            row = _timed([sys.executable, str(HERE / "tune_cd.py"), "--steps", str(a.steps), "--json", js], base_env)
            with open(js, encoding="utf-8") as f:
                cd = json.load(f)
            row["losses"] = [h["objective"] for h in cd["history"]]
            row["loop_s"], row["compile_s"] = cd["loop_s"], cd["compile_s"]
            row["gains"] = cd["gains"]
            t = [h["time_s"] for h in cd["history"]]
            row["per_step_s"] = (t[-1] - t[0]) / max(1, len(t) - 1)
            runs["numba CD"].append(row)
            for name, rows in runs.items():
                print(f"round {r}: {name:10s} {rows[-1]['wall_s']:6.1f} s  (load {rows[-1]['loadavg_before'][0]:.2f}"
                      f" -> {rows[-1]['loadavg_after'][0]:.2f})", file=sys.stderr)
    res = {name: {**_summary([x["wall_s"] for x in rows]),
                  "loop_median_s": statistics.median(x["loop_s"] for x in rows),
                  "per_step_median_s": statistics.median(x["per_step_s"] for x in rows), "runs": rows}
           for name, rows in runs.items()}
    res["numba CD"]["compile_median_s"] = statistics.median(x["compile_s"] for x in runs["numba CD"])
    uk, nb = runs["ukjax warm"][0]["losses"], runs["numba CD"][0]["losses"]
    rel = [abs(x - y) / abs(x) for x, y in zip(uk, nb)]
    agree = {"ukjax_final": uk[-1], "numba_final": nb[-1], "final_rel_diff": rel[-1],
             "max_rel_diff_over_steps": max(rel), "ukjax_start": uk[0], "numba_start": nb[0]}
    ratio = {f"{k} / numba CD": res[k]["median_s"] / res["numba CD"]["median_s"] for k in ("ukjax cold", "ukjax warm")}
    info["loadavg_end"] = list(os.getloadavg())
    print(f"steps {a.steps}, rounds {a.rounds}, {info['cores']} cores, load {info['loadavg_start'][0]:.2f}"
          f" -> {info['loadavg_end'][0]:.2f}")
    for name in runs:
        s = res[name]
        print(f"{name:10s} median {s['median_s']:6.1f} s  range {s['min_s']:.1f}-{s['max_s']:.1f} s"
              f"  (loop {s['loop_median_s']:.1f} s, {1e3 * s['per_step_median_s']:.0f} ms per step after the first)")
    for k, v in ratio.items():
        print(f"{k}: {v:.2f}x")
    print(f"final J: ukjax {agree['ukjax_final']:.8g}, numba CD {agree['numba_final']:.8g} "
          f"(rel diff {agree['final_rel_diff']:.1e}; at most {agree['max_rel_diff_over_steps']:.1e} over the steps)")
    return finish(a.json, {"steps": a.steps, "rounds": a.rounds, "machine": info, "prime": prime,
                           "results": res, "ratio": ratio, "agreement": agree,
                           "commands": {"ukjax": f"ukjax tune --steps {a.steps} --out DIR --no-progress",
                                        "numba CD": f"benchmarks/tune_cd.py --steps {a.steps}"}})


if __name__ == "__main__":
    sys.exit(main())
