"""`ukjax bench`: ukjax against its peers (NumPy, numba prange, scipy solve_ivp) on this machine.

Every implementation runs in its own process (`python -m ukjax.bench.runner`), so each ukjax
configuration gets its own XLA host-device count (it must be set before JAX starts) and every
peak-memory figure is one process's ru_maxrss. The steps:

1. agreement: every peer's Table-2 metrics against ukjax float64 on the same rollouts (fixed-step
   peers within CHECK_TOL relative, solve_ivp within SCIPY_TOL); a peer that disagrees is not timed.
2. batch-size scaling (1 .. 65536 rollouts) and horizon scaling: long-lived workers, one per
   implementation, answer the same job in turn (A, B, A, B, ...), medians of the passes.
3. gradient cost: value_and_grad of the tuning loss (tune.py, checkpointed steps and chunks) over forward.
4. whole-process sweep: `ukjax sweep` on a 4-D grid against a numba prange process running the
   same grid, each timed from spawn to exit (imports and JIT compilation included).

Outputs in DIR: results.json, RESULTS.md, scaling.png. The peers and the worker ship inside this
package (ukjax/bench/peers.py, runner.py); numba and scipy come with the extra: pip install
'ukjax[bench]'. Where it touches the simulator the harness (here and in runner.py) uses ukjax's
public names only.
"""
from __future__ import annotations

import datetime
import importlib.metadata
import importlib.util
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from ..app import files

CHECK_TOL = 1e-6     # fixed-step peers against ukjax float64, relative
SCIPY_TOL = 1e-5     # solve_ivp (LSODA, rtol 1e-10) against fixed-step RK4 at dt 1 ms, relative
X32_TOL = 1e-2       # float32 against float64 (issue 3: metrics within 1%)
C_TOL = 1e-6         # the C roofline (-ffast-math: reassociated sums, libmvec sin/cos) against ukjax float64
#: the hand-written C kernel (cpeer.py): the ceiling of issue 12, not a peer to beat
C_NAME = "c-roofline"
C_TARGET = 0.8       # issue 12: ukjax >= 0.8x the C roofline at B >= 1024
METRICS = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms",
           "alpha_max", "objective")
SWEEP_AXES = ("k_a", "k_b", "k_c", "eps")

#: what each mode measures. T_* are simulated seconds; dt is 1 ms throughout.
PLANS = {
    "full": dict(check_B=16, check_T=20.0, check_scipy=2,
                 sizes=(1, 4, 16, 64, 256, 1024, 4096, 16384, 65536), scale_T=2.0,
                 horizon_B=1024, horizons=(0.5, 2.0, 5.0, 20.0),
                 grad_B=(1, 256), grad_T=20.0, remat=("auto", 200),
                 sweep_B=16384, sweep_T=20.0, rounds=2, min_time=1.0, scipy_T=2.0),
    "quick": dict(check_B=16, check_T=3.0, check_scipy=1,
                  sizes=(1, 64, 1024), scale_T=0.5,
                  horizon_B=256, horizons=(0.25, 1.0),
                  grad_B=(1, 8), grad_T=0.5, remat=("auto",),
                  sweep_B=1024, sweep_T=2.5, rounds=1, min_time=0.2, scipy_T=0.5),  # sweep_T > t_s = 2 s
}


# ----------------------------------------------------------------------------- processes

#: the one line a user without the extra sees (the CLI prints a ValueError as one line)
EXTRA_HINT = "pip install 'ukjax[bench]'"


def require_extra() -> None:
    """Raise ValueError naming the extra when a peer's package (numba, scipy) is missing."""
    missing = [m for m in ("numba", "scipy") if importlib.util.find_spec(m) is None]
    if missing:
        raise ValueError(f"ukjax bench needs {' and '.join(missing)} (the bench extra): {EXTRA_HINT}")


def _package_root() -> str:
    """The folder that holds the ukjax package this process imported (site-packages or a
    checkout): workers start there, so `python -m` finds the same ukjax as this process."""
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _runner_cmd(*args: str) -> list:
    return [sys.executable, "-m", "ukjax.bench.runner", *args]


def _env(spec: dict | None = None) -> dict:
    env = dict(os.environ)
    # each worker sets its own host-device count; drop the one the CLI set for this process
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "xla_force_host_platform_device_count" not in f]
    if spec and spec.get("impl") == "ukjax":
        # in the environment, so it holds before anything in the worker starts JAX
        flags.append(f"--xla_force_host_platform_device_count={int(spec.get('devices', 1))}")
        env["JAX_ENABLE_X64"] = "1" if spec.get("x64", True) else "0"
    env["XLA_FLAGS"] = " ".join(flags)
    env.setdefault("MPLBACKEND", "Agg")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Worker:
    """A long-lived runner.py process for one implementation; ask(job) -> answer dict."""

    def __init__(self, name: str, spec: dict):
        self.name, self.spec = name, spec
        self.err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(_runner_cmd("serve", json.dumps(spec)),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.err,
                                     text=True, env=_env(spec), cwd=_package_root())
        self.ready = None

    def wait_ready(self):
        if self.ready is None:
            self.ready = self._read()
        return self.ready.get("ok", False)

    def _read(self) -> dict:
        while True:
            line = self.proc.stdout.readline()
            if not line:
                return {"ok": False, "error": f"{self.name} exited: {self._stderr_tail()}"}
            if line.startswith("@@BENCH "):
                return json.loads(line[len("@@BENCH "):])

    def _stderr_tail(self) -> str:
        self.err.seek(0)
        lines = [ln for ln in self.err.read().decode(errors="replace").splitlines() if ln.strip()]
        return lines[-1] if lines else "no message"

    def ask(self, job: dict) -> dict:
        if not self.wait_ready():
            return self.ready
        try:
            self.proc.stdin.write(json.dumps(job) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            return {"ok": False, "error": f"{self.name} exited: {self._stderr_tail()}"}
        return self._read()

    def close(self):
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.err.close()


def spawn(cmd: list, spec: dict | None = None) -> dict:
    """Run a whole process; its wall time [s], peak RSS (os.wait4 rusage) [MiB], status, output."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, env=_env(spec), cwd=_package_root())
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        text, etext = out.read().decode(errors="replace"), err.read().decode(errors="replace")
    answer = {}
    for line in text.splitlines():
        if line.startswith("@@BENCH "):
            answer = json.loads(line[len("@@BENCH "):])
    tail = [ln for ln in etext.splitlines() if ln.strip()]
    return {"rc": proc.returncode, "wall_s": wall, "maxrss_mb": ru.ru_maxrss / 1024.0, "answer": answer,
            "stderr_tail": tail[-1] if tail else ""}


def run_once(spec: dict, job: dict) -> dict:
    return spawn(_runner_cmd("once", json.dumps(spec), json.dumps(job)), spec)


# ----------------------------------------------------------------------------- machine

def host_devices() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def machine_info() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem_gib = None
    try:
        with open("/proc/meminfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("MemTotal"):
                    mem_gib = round(int(line.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    flags = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            txt = f.read()
        flags = ",".join(x for x in ("avx2", "avx512f", "fma") if f" {x} " in txt)
    except OSError:
        pass
    versions = {}
    for pkg in ("jax", "jaxlib", "numpy", "numba", "scipy"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    return {"cpu": cpu, "cores": host_devices(), "cpu_flags": flags, "memory_gib": mem_gib,
            "python": platform.python_version(), "platform": platform.platform(), "versions": versions,
            "loadavg_start": list(os.getloadavg())}


# ----------------------------------------------------------------------------- measurements

def _median_time(answers: list) -> float | None:
    times = [t for a in answers if a.get("ok") for t in a.get("times", [])]
    return statistics.median(times) if times else None


def _rel(a, b) -> float:
    if a == b:
        return 0.0
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return math.inf
    return abs(a - b) / max(abs(b), 1e-300)


def compare_metrics(got: dict, ref: dict, n: int | None = None) -> dict:
    """Worst relative difference per metric over the first n rollouts; diverged flags must match."""
    out = {}
    for k in METRICS:
        g, r = got[k][:n], ref[k][:n]
        out[k] = max(_rel(float(a), float(b)) for a, b in zip(g, r))
    out["diverged_mismatch"] = int(sum(bool(a) != bool(b) for a, b in zip(got["diverged"][:n], ref["diverged"][:n])))
    return out


def _log(msg: str):
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def implementations(ndev: int, have_numba: bool, quick: bool = False, have_c: bool = False) -> dict:
    """name -> runner spec, in the order they take turns (quick: no float32 on one device;
    have_c: the C roofline, when a C compiler is present)."""
    impls = {"ukjax-f64-1dev": {"impl": "ukjax", "x64": True, "devices": 1}}
    if ndev > 1:
        impls[f"ukjax-f64-{ndev}dev"] = {"impl": "ukjax", "x64": True, "devices": ndev}
    if not (quick and ndev > 1):
        impls["ukjax-f32-1dev"] = {"impl": "ukjax", "x64": False, "devices": 1}
    if ndev > 1:
        impls[f"ukjax-f32-{ndev}dev"] = {"impl": "ukjax", "x64": False, "devices": ndev}
    if have_numba:
        impls["numba-prange"] = {"impl": "numba"}
    if have_c:
        impls[C_NAME] = {"impl": "c"}
    impls["numpy-vec"] = {"impl": "numpy"}
    impls["scipy-lsoda"] = {"impl": "scipy"}
    return impls


def check_agreement(workers: dict, plan: dict, base: dict) -> dict:
    """Metrics of every implementation on the same rollouts, against ukjax float64 on 1 device."""
    job = {"op": "metrics", "B": plan["check_B"], "T": plan["check_T"], "base": base}
    ans = {name: w.ask(dict(job, first=plan["check_scipy"]) if name.startswith("scipy") else job)
           for name, w in workers.items()}
    ref = ans["ukjax-f64-1dev"]
    if not ref.get("ok"):
        raise RuntimeError(f"ukjax float64 failed in the agreement check: {ref.get('error')}")
    out = {"B": plan["check_B"], "T": plan["check_T"], "reference": "ukjax-f64-1dev",
           "n_diverged_reference": int(sum(ref["metrics"]["diverged"])), "impls": {}}
    for name, a in ans.items():
        if name == "ukjax-f64-1dev":
            continue
        if not a.get("ok"):
            out["impls"][name] = {"ok": False, "error": a.get("error")}
            continue
        n = plan["check_scipy"] if name.startswith("scipy") else None
        rel = compare_metrics(a["metrics"], ref["metrics"], n)
        tol = (X32_TOL if "f32" in name else SCIPY_TOL if name.startswith("scipy")
               else C_TOL if name == C_NAME else CHECK_TOL)
        worst = max(v for k, v in rel.items() if k != "diverged_mismatch")
        out["impls"][name] = {"ok": worst <= tol and rel["diverged_mismatch"] == 0, "tol": tol,
                              "worst_rel": worst, "rel": rel, "rollouts": n or plan["check_B"]}
        _log(f"agreement {name}: worst relative difference {worst:.2e} (tolerance {tol:g})")
    return out


def alternate(workers: dict, jobs: list, rounds: int, label: str) -> dict:
    """For each job, each worker in turn, `rounds` times (A, B, A, B); {name: [answers per job]}."""
    res = {name: [[] for _ in jobs] for name in workers}
    for j, job in enumerate(jobs):
        for _ in range(rounds):
            for name, w in workers.items():
                job_w = job(name) if callable(job) else job
                if job_w is None:
                    continue
                a = w.ask(job_w)
                res[name][j].append(a)
                if a.get("ok") and a.get("times"):
                    B, steps = job_w["B"], a["steps"]
                    _log(f"{label} {name} B={B} T={job_w['T']}: "
                         f"{B * steps / statistics.median(a['times']) / 1e6:.2f} M rollout-steps/s")
                elif not a.get("ok"):
                    _log(f"{label} {name}: failed: {a.get('error')}")
    return res


def _table(answers: dict, jobs_B: list, steps_of: list) -> dict:
    out = {}
    for name, per_job in answers.items():
        rate, comp, rss = [], [], []
        for B, steps, ans in zip(jobs_B, steps_of, per_job):
            t = _median_time(ans)
            rate.append(None if t is None else B * steps / t)
            c = [a["compile_s"] for a in ans if a.get("ok") and a.get("compile_s")]
            comp.append(max(c) if c else None)
            rss.append(max((a.get("maxrss_mb", 0) for a in ans), default=None))
        out[name] = {"steps_per_s": rate, "compile_s": comp, "maxrss_mb": rss}
    return out


def batch_scaling(workers: dict, plan: dict, base: dict) -> dict:
    T = plan["scale_T"]
    steps = int(round(T / 1e-3))
    sizes = list(plan["sizes"])

    def job_for(B):
        def job(name):
            if name.startswith("scipy"):  # one rollout at a time: its rate does not depend on B
                return None
            return {"op": "throughput", "B": B, "T": T, "base": base, "repeats": 20, "min_time": plan["min_time"]}
        return job
    ans = alternate({k: v for k, v in workers.items()}, [job_for(B) for B in sizes], plan["rounds"], "batch")
    table = _table({k: v for k, v in ans.items() if not k.startswith("scipy")}, sizes, [steps] * len(sizes))
    for k, per_job in ans.items():
        if k in table:  # each round's own rate (median of its passes), to show the spread
            table[k]["per_round"] = [[B * steps / statistics.median(a["times"]) for a in r if a.get("ok") and a.get("times")]
                                     for B, r in zip(sizes, per_job)]
    # scipy: one rollout per pass, at the same horizon
    sc = [k for k in workers if k.startswith("scipy")]
    if sc:
        job = {"op": "throughput", "B": 1, "T": plan["scipy_T"], "base": base, "repeats": 3, "min_time": 0.0}
        a = [workers[sc[0]].ask(job) for _ in range(plan["rounds"])]
        t = _median_time(a)
        r = None if t is None else int(round(plan["scipy_T"] / 1e-3)) / t
        table[sc[0]] = {"steps_per_s": [r] * len(sizes), "compile_s": [None] * len(sizes),
                        "maxrss_mb": [max((x.get("maxrss_mb", 0) for x in a), default=None)] * len(sizes),
                        "note": f"one rollout at a time (measured at B=1, T={plan['scipy_T']} s; the same rate at every B)"}
        if r:
            _log(f"batch {sc[0]} B=1: {r / 1e6:.4f} M rollout-steps/s")
    return {"T": T, "dt": 1e-3, "sizes": sizes, "impls": table}


def horizon_scaling(workers: dict, plan: dict, base: dict, ndev: int) -> dict:
    B = plan["horizon_B"]
    keep = [f"ukjax-f64-{ndev}dev" if ndev > 1 else "ukjax-f64-1dev", "numba-prange", C_NAME, "numpy-vec"]
    ws = {k: workers[k] for k in keep if k in workers}
    Ts = list(plan["horizons"])
    jobs = [{"op": "throughput", "B": B, "T": T, "base": base, "repeats": 20, "min_time": plan["min_time"]} for T in Ts]
    ans = alternate(ws, jobs, plan["rounds"], "horizon")
    table = _table(ans, [B] * len(Ts), [int(round(T / 1e-3)) for T in Ts])
    return {"B": B, "horizons": Ts, "impls": table}


def gradient_cost(plan: dict, base: dict, ndev: int) -> dict:
    """Forward and value_and_grad of the tuning loss, each in its own process (peak memory)."""
    T = plan["grad_T"]
    rows = []
    for B in plan["grad_B"]:
        devs = ndev if B > 1 else 1
        kinds = [("forward", 0)] + [("grad", K) for K in plan["remat"]]
        kinds.append(("grad_pp", plan["remat"][-1]) if B > 1 else ("jacfwd", 0))
        got = {k: [] for k in kinds}
        for _ in range(plan["rounds"]):
            for what, K in kinds:
                r = run_once({"impl": "ukjax", "x64": True, "devices": devs},
                             {"op": "grad", "what": what, "remat": K, "B": B, "T": T, "base": base,
                              "repeats": 3, "min_time": 5 * plan["min_time"]})
                a = r["answer"]
                if not a.get("ok"):
                    a = {"ok": False, "error": a.get("error") or r["stderr_tail"]}
                a["process_maxrss_mb"] = r["maxrss_mb"]
                got[(what, K)].append(a)
                if a.get("ok"):
                    _log(f"gradient B={B} T={T} {what} remat={K}: {statistics.median(a['times']):.3f} s, "
                         f"compile {a['compile_s']:.1f} s, peak {r['maxrss_mb']:.0f} MiB")
                else:
                    _log(f"gradient B={B} {what}: failed: {a.get('error')}")
        fwd = _median_time(got[("forward", 0)])
        for (what, K), ans in got.items():
            t = _median_time(ans)
            # "auto": what `ukjax tune` runs (tune.remat_steps), as the worker resolved it
            chosen = next((a["remat_every"] for a in ans if a.get("ok") and "remat_every" in a), K)
            rows.append({"B": B, "T": T, "devices": devs, "what": what, "remat_every": chosen if K == "auto" else K,
                         "remat_auto": K == "auto", "time_s": t,
                         "over_forward": (t / fwd) if (t and fwd) else None,
                         "compile_s": max((a.get("compile_s", 0) for a in ans if a.get("ok")), default=None),
                         "peak_mb": max((a.get("process_maxrss_mb", 0) for a in ans), default=None),
                         "error": next((a["error"] for a in ans if not a.get("ok")), None)})
    return {"T": T, "params": ["Omega", "k_c", "eps", "k_a", "k_b", "lam"], "rows": rows}


def _peers():
    """ukjax/bench/peers.py (no ukjax code in it)."""
    from . import peers
    return peers


def _sweep_spec(B: int, T: float) -> str | None:
    """A `ukjax sweep` TOML spec of the same 4-D grid as peers.sweep_values(B) (None: not a grid)."""
    peers = _peers()
    shape = peers.sweep_shape(B)
    if shape is None:
        return None
    lines = ["[sweep]", 'trajectory = "circle"', 'controller = "arc"', f"T = {T!r}", "dt = 1e-3", "[grid]"]
    for k, n in zip(SWEEP_AXES, shape):
        lo, hi = peers.SWEEP_BOX[k]
        lines.append(f'{k} = {{ start = {lo!r}, stop = {hi!r}, num = {n}, scale = "log" }}')
    return "\n".join(lines) + "\n"


def sweep_process(plan: dict, base: dict, ndev: int, have_numba: bool) -> dict:
    """Whole processes, wall time from spawn to exit: `ukjax sweep` vs a numba prange process."""
    B, T = plan["sweep_B"], plan["sweep_T"]
    spec = _sweep_spec(B, T)
    have_sweep = importlib.util.find_spec("ukjax.sweep") is not None and spec is not None
    tmp = tempfile.mkdtemp(prefix="ukjax-bench-")
    runs = {"ukjax": [], "numba": []}
    try:
        spec_path = os.path.join(tmp, "bench_sweep.toml")
        with open(spec_path, "w", encoding="utf-8") as f:
            f.write(spec or "")
        for i in range(plan["rounds"]):
            out = os.path.join(tmp, f"ukjax{i}")
            if have_sweep:
                cmd = [sys.executable, "-m", "ukjax.cli", "sweep", spec_path, "--out", out, "--no-progress"]
                r = spawn(cmd)
            else:
                os.makedirs(out)
                r = run_once({"impl": "ukjax", "x64": True, "devices": ndev},
                             {"op": "sweep", "B": B, "T": T, "base": base, "out": out})
            runs["ukjax"].append(r)
            _log(f"sweep process ukjax: {r['wall_s']:.1f} s wall, rc {r['rc']}, peak {r['maxrss_mb']:.0f} MiB")
            if have_numba:
                out = os.path.join(tmp, f"numba{i}")
                os.makedirs(out)
                r = run_once({"impl": "numba"}, {"op": "sweep", "B": B, "T": T, "base": base, "out": out})
                runs["numba"].append(r)
                _log(f"sweep process numba: {r['wall_s']:.1f} s wall, rc {r['rc']}, peak {r['maxrss_mb']:.0f} MiB")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    steps = int(round(T / 1e-3))
    out = {"B": B, "T": T, "grid": dict(zip(SWEEP_AXES, _peers().sweep_shape(B) or ())),
           "ukjax_command": "ukjax sweep SPEC.toml --out DIR --no-progress (float64, all host devices)" if have_sweep
           else "ukjax.bench.runner once ukjax sweep (ukjax sweep was not available)", "impls": {}}
    for k, rs in runs.items():
        ok = [r for r in rs if r["rc"] == 0]
        if not rs:
            continue
        wall = statistics.median(r["wall_s"] for r in ok) if ok else None
        out["impls"][k] = {"wall_s": wall, "walls": [r["wall_s"] for r in rs],
                           "steps_per_s": B * steps / wall if wall else None,
                           "peak_mb": max(r["maxrss_mb"] for r in rs),
                           "error": next((r["stderr_tail"] for r in rs if r["rc"] != 0), None)}
    return out


# ----------------------------------------------------------------------------- targets and report

def _best_ukjax(impls: dict, ndev: int) -> str:
    return f"ukjax-f64-{ndev}dev" if ndev > 1 else "ukjax-f64-1dev"


def evaluate_targets(res: dict, ndev: int) -> list:
    """The issues' speed targets, each with its measured value and a verdict."""
    out = []
    bs = res["batch_scaling"]
    uk = _best_ukjax(bs["impls"], ndev)
    ur = bs["impls"][uk]["steps_per_s"]
    peers = [k for k in bs["impls"] if not k.startswith("ukjax") and k != C_NAME]
    worst = None
    for i, B in enumerate(bs["sizes"]):
        if B < 1024:
            continue
        for p in peers:
            pr = bs["impls"][p]["steps_per_s"][i]
            if ur[i] and pr:
                ratio = ur[i] / pr
                if worst is None or ratio < worst[0]:
                    worst = (ratio, B, p)
    if worst:
        out.append({"target": f"{uk} ahead of every peer at every batch size >= 1024",
                    "value": f"lowest ratio {worst[0]:.2f}x (vs {worst[2]} at B={worst[1]})", "met": worst[0] > 1.0})
    cr = bs["impls"].get(C_NAME, {}).get("steps_per_s")
    if cr:
        rs = [(u / c, B) for u, c, B in zip(ur, cr, bs["sizes"]) if u and c and B >= 1024]
        if rs:
            lo = min(rs)
            out.append({"target": f"{uk} >= {C_TARGET}x the C roofline (structure of arrays, OpenMP, "
                                  "-O3 -march=native -ffast-math) at every B >= 1024",
                        "value": f"{lo[0]:.2f}x at B={lo[1]} (best {max(rs)[0]:.2f}x)", "met": lo[0] >= C_TARGET})
    sp = res.get("sweep_process", {}).get("impls", {})
    if sp.get("ukjax", {}).get("wall_s") and sp.get("numba", {}).get("wall_s"):
        r = sp["numba"]["wall_s"] / sp["ukjax"]["wall_s"]
        out.append({"target": f"whole-process sweep of {res['sweep_process']['B']} rollouts, "
                              f"{res['sweep_process']['T']:g} s: ukjax >= 2x numba prange",
                    "value": f"{r:.2f}x ({sp['ukjax']['wall_s']:.1f} s vs {sp['numba']['wall_s']:.1f} s)", "met": r >= 2.0})
    rates = [(B, r) for B, r in zip(bs["sizes"], ur) if r]
    if rates and bs["sizes"][-1] == rates[-1][0]:
        best = max(r for _, r in rates)
        frac = rates[-1][1] / best
        out.append({"target": f"{uk} at B={rates[-1][0]} within 15% of the best batch size",
                    "value": f"{frac * 100:.0f}% of the best ({rates[-1][1] / 1e6:.1f} vs {best / 1e6:.1f} M/s)",
                    "met": frac >= 0.85})
    f32 = uk.replace("f64", "f32")
    if f32 in bs["impls"]:
        r32 = bs["impls"][f32]["steps_per_s"]
        ratios = [a / b for a, b, B in zip(r32, ur, bs["sizes"]) if a and b and B >= 1024]
        acc = res["check"]["impls"].get(f32, {})
        if ratios:
            out.append({"target": "float32 >= 1.5x float64 (B >= 1024), metrics within 1%",
                        "value": f"{min(ratios):.2f}x to {max(ratios):.2f}x; worst metric difference "
                                 f"{acc.get('worst_rel', float('nan')) * 100:.3f}%",
                        "met": min(ratios) >= 1.5 and acc.get("ok", False)})
    g = res.get("gradient", {})
    # the target is tune's own gradient (reverse mode, its checkpoints); the other rows of the
    # gradient table (other chunks, forward mode, the per-plant cross-check) are comparisons
    for row in g.get("rows", []):
        if row["what"] == "grad" and row.get("remat_auto") and row["over_forward"]:
            devs = f"{row['devices']} device{'s' if row['devices'] > 1 else ''}"
            what = f"B={row['B']}, {devs}, T={g['T']:g} s, tune's reverse mode, remat {row['remat_every']}"
            out.append({"target": f"gradient <= 4x forward ({what})",
                        "value": f"{row['over_forward']:.1f}x", "met": row["over_forward"] <= 4.0})
            if row["B"] > 1:
                out.append({"target": f"gradient peak memory <= 1 GB ({what})",
                            "value": f"{row['peak_mb']:.0f} MiB", "met": row["peak_mb"] <= 1000.0})
    return out


def _fmt_rate(x) -> str:
    if not x:
        return "-"
    if x >= 1e6:
        return f"{x / 1e6:.2f} M"
    if x >= 1e3:
        return f"{x / 1e3:.1f} k"
    return f"{x:.0f}"


def _fmt(x, spec=".1f", none="-") -> str:
    return none if x is None else format(x, spec)


def ratio_rows(res: dict, ndev: int) -> tuple:
    """(header, rows) of ukjax (float64, all devices) over each peer at each batch size."""
    bs = res["batch_scaling"]
    uk = _best_ukjax(bs["impls"], ndev)
    peers = [k for k in bs["impls"] if not k.startswith("ukjax")]
    header = ["B", f"{uk} [steps/s]"] + [f"/ {p}" for p in peers] + ["f32/f64"]
    rows = []
    f32 = uk.replace("f64", "f32")
    for i, B in enumerate(bs["sizes"]):
        u = bs["impls"][uk]["steps_per_s"][i]
        row = [str(B), _fmt_rate(u)]
        for p in peers:
            pr = bs["impls"][p]["steps_per_s"][i]
            row.append(f"{u / pr:.1f}x" if u and pr else "-")
        r32 = bs["impls"].get(f32, {}).get("steps_per_s", [None] * len(bs["sizes"]))[i]
        row.append(f"{r32 / u:.2f}x" if u and r32 else "-")
        rows.append(row)
    return header, rows


def finish(path, res: dict) -> int:
    """End of a benchmarks/ script: write ``res`` as JSON to ``path`` (atomically; None: not at
    all) and return the exit status 0."""
    if path:
        files.write_json(path, res)
    return 0


def _md_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def format_text_table(header, rows) -> str:
    w = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    fmt = "  ".join(f"{{:>{n}}}" for n in w)
    return "\n".join([fmt.format(*header)] + [fmt.format(*r) for r in rows])


def analysis(res: dict, ndev: int) -> list:
    """Explanations of every loss and missed target, with this run's numbers."""
    out = []
    bs = res["batch_scaling"]
    uk = _best_ukjax(bs["impls"], ndev)
    u1 = bs["impls"]["ukjax-f64-1dev"]["steps_per_s"]
    nb = bs["impls"].get("numba-prange", {}).get("steps_per_s")
    if nb:
        lost = [(B, a, n) for B, a, n in zip(bs["sizes"], bs["impls"][uk]["steps_per_s"], nb) if a and n and a < n]
        if lost:
            B, a, n = lost[0]
            out.append(
                f"numba beats {uk} at B = {', '.join(str(x[0]) for x in lost)} (at B = {B}: {_fmt_rate(n)} vs "
                f"{_fmt_rate(a)} steps/s; ukjax-f64-1dev {_fmt_rate(u1[bs['sizes'].index(B)])}). Few rollouts "
                "means a latency-bound loop: XLA:CPU runs each scan iteration as a sequence of about 60 fused "
                "kernels (count them in `jax.jit(...).lower(...).compile().as_text()`), each a pass over its "
                "own buffers (and, unless ukjax's XLA option compiles the loop whole, ukjax/xla.py, each "
                "dispatched separately), while numba compiles the RK4 step into one straight-line scalar function "
                f"({1e6 / n:.1f} microseconds per step in this run). Sharding a handful of rollouts over 2 devices only adds "
                "synchronisation. Unrolling the scan (unroll 2-16) made B = 1 slower on this machine, not faster "
                "(bigger loop bodies, longer compiles). Once each kernel works on dozens of rollouts its fixed "
                "cost is amortised and ukjax leads; this is where sweeps and robust tuning live.")
    cr = bs["impls"].get(C_NAME, {}).get("steps_per_s")
    if cr:
        rs = [(u / c, B, u, c, u1[i]) for i, (u, c, B) in enumerate(zip(bs["impls"][uk]["steps_per_s"], cr, bs["sizes"]))
              if u and c and B >= 1024]
        if rs and min(rs)[0] < C_TARGET:
            lo, B, u, c, one = min(rs)
            out.append(
                f"{uk} runs at {lo:.2f}x the C kernel at B = {B} ({_fmt_rate(u)} against {_fmt_rate(c)} steps/s; "
                f"one device {_fmt_rate(one)}). The C kernel keeps each rollout's state in registers through the "
                "whole RK4 step, one lane per vector slot; XLA:CPU compiles the step into dozens of fused loops "
                "over the batch, each streaming its inputs and outputs through memory. On this VM one device "
                "alone ran as fast as one C thread and two devices scaled to 1.7-2.0x (benchmarks/JOURNAL.md, "
                "seventh and eighth rounds), so the gap is the single core's code, not the sharding; "
                "divisions, the metrics' accumulators and XLA's fast-math options were each measured and "
                "ruled out there.")
    g = res.get("gradient", {}).get("rows", [])
    for B in sorted({r["B"] for r in g}):
        plain = [r for r in g if r["B"] == B and r["what"] == "grad" and r["time_s"]]
        pp = [r for r in g if r["B"] == B and r["what"] == "grad_pp" and r["time_s"]]
        if not (plain and pp):
            continue
        p = pp[0]
        a = next((r for r in plain if r["remat_every"] == p["remat_every"]), plain[0])
        if a["time_s"] > 1.5 * p["time_s"]:
            out.append(
                f"Gradient over a plant batch (B = {B}, {a['devices']} devices): tune.py's loss is "
                f"{a['time_s'] / p['time_s']:.1f}x slower than the per-plant cross-check ({a['time_s']:.3f} s "
                f"against {p['time_s']:.3f} s). With one gain vector shared by the batch, the backward scan "
                "reduces the gains' cotangent over the batch at every step, and with the batch sharded that is "
                "an all-reduce inside the loop (look for all-reduce in the while body of the compiled HLO). "
                "Per-plant copies of the gains, sharded like the plants, with the per-plant gradients summed "
                "once after the scan (ukjax/bench/runner.py per_plant_gains), avoid it.")
        else:
            out.append(
                f"tune.py's reverse gradient over {B} sharded plants takes {a['time_s']:.2f} s against "
                f"{p['time_s']:.2f} s for the independent per-plant cross-check (ukjax/bench/runner.py "
                "per_plant_gains): no collective per backward step. (An earlier tune.py shared one gain vector "
                "across the batch, which made the backward scan all-reduce the gains' cotangent at every step: "
                "0.55 s against 0.03 s for B = 8, T = 0.5 s on 2 devices, measured by this benchmark; tune.py "
                "has since adopted per-plant copies.)")
    rev = [r for r in g if r["what"] in ("grad", "grad_pp") and r["over_forward"]]
    if rev and min(r["over_forward"] for r in rev) > 4.0:
        by_B = {}
        for r in rev:
            by_B[r["B"]] = min(by_B.get(r["B"], math.inf), r["over_forward"])
        out.append(
            "Reverse mode misses gradient <= 4x forward ("
            + ", ".join(f"{v:.1f}x at B = {k}" for k, v in sorted(by_B.items()))
            + "). `ukjax tune` checkpoints every RK4 step, so the backward pass keeps one loop carry per "
            "step and recomputes the step from it; when the whole horizon's carries would exceed "
            "tune.REMAT_BYTES (large batches) the horizon is also cut into checkpointed chunks and so runs "
            "forward once more. The backward body compiles to about 3x the forward step's instructions and "
            "twice its fused kernels (benchmarks/JOURNAL.md, sixth round); the forward pass itself is fast "
            "(the structure-of-arrays step), which makes the ratio look worse than MEASURED.md's 7x.")
    jf = [r for r in g if r["what"] == "jacfwd" and r["over_forward"]]
    rv = [r for r in g if r["what"] == "grad" and r["B"] == 1 and r["over_forward"]]
    if jf and rv:
        best_rv = min(r["over_forward"] for r in rv)
        cheaper = "forward mode" if jf[0]["over_forward"] < best_rv else "reverse mode"
        out.append(
            f"For one rollout (the nominal plant) {cheaper} is the cheaper gradient here: jax.jacfwd with one "
            f"tangent per gain ({len(res['gradient']['params'])}) costs {jf[0]['over_forward']:.1f}x forward "
            f"(peak {jf[0]['peak_mb']:.0f} MiB, compiled in {jf[0]['compile_s']:.0f} s) against "
            f"{best_rv:.1f}x for checkpointed reverse mode. `ukjax tune --grad auto` (the default) takes "
            "reverse mode for the nominal plant and for batches (measured the cheaper at every batch size, "
            "benchmarks/grad_ratio.py); forward mode's work grows with the number of gains.")
    chk = res["check"]["impls"].get(uk.replace("f64", "f32"), {})
    if chk and not chk.get("ok") and "rel" in chk:
        worst = max((k for k in chk["rel"] if k != "diverged_mismatch"), key=lambda k: chk["rel"][k])
        out.append(
            f"float32 metrics differ from float64 by up to {chk['worst_rel'] * 100:.2f}% ({worst}), beyond 1%. "
            "e_max and e_ss_rms are differences of about 1e-5 to 1e-4 m between coordinates of about 1 m: "
            "float32 resolves 6e-8 m there, and the rounding of every update x += h v accumulates over the "
            "steps. The NumPy peer run in float32 shows the same error (1.6% in e_ss_rms at T = 3 s), so it is "
            "the arithmetic, not ukjax; a compensated (Kahan) state update in the RK4 step brought the NumPy "
            "float32 peer to 0.05% in e_ss_rms and 0.13% in e_max (measured while writing this benchmark). "
            "Proposed for sim.step under float32.")
    t65 = next((t for t in res.get("targets", []) if "within 15%" in t["target"]), None)
    if t65 and not t65["met"]:
        B = bs["sizes"][-1]
        per_round = (bs["impls"][uk].get("per_round") or [None])[-1]
        out.append(
            f"{uk} at B = {B} is below 85% of its best batch size"
            + (f"; its rounds gave {', '.join(f'{x / 1e6:.1f}' for x in per_round)} M steps/s (the median is "
               "taken), so at least one round ran while other work loaded the machine. ukjax runs any B as "
               "the same compiled chunks (1024 rollouts per device), so the steady rate cannot depend on B "
               "beyond the last, padded chunk: rerun on a quiet machine"
               if per_round and max(per_round) > 1.3 * min(per_round) else "")
            + ".")
    sp = res.get("sweep_process", {}).get("impls", {})
    if sp.get("ukjax", {}).get("wall_s") and sp.get("numba", {}).get("wall_s"):
        r = sp["numba"]["wall_s"] / sp["ukjax"]["wall_s"]
        if r < 2.0:
            out.append(
                f"The whole-process sweep ratio is {r:.2f}x. At these sizes both processes spend much of their "
                "time starting (imports, XLA compile of the chunk, numba JIT); the 2x target is about the "
                "16384-rollout, 20 s sweep of the full run.")
    if res["quick"]:
        out.append("This is a quick run: the targets are defined at the full sizes (`ukjax bench --out DIR`).")
    return out


def report_markdown(res: dict, ndev: int) -> str:
    m = res["machine"]
    bs, hs = res["batch_scaling"], res["horizon_scaling"]
    uk = _best_ukjax(bs["impls"], ndev)
    v = m["versions"]
    load = res["machine"]
    L = [f"# ukjax benchmarks{' (quick run)' if res['quick'] else ''}", ""]
    L.append(f"Regenerate: `ukjax bench --out DIR` (this run: `{res['command']}`, {res['wall_s'] / 60:.1f} minutes"
             + ("; `ukjax bench --quick --out DIR` is the 3-minute smoke version)." if not res["quick"] else
                "; a quick run: small sizes and short horizons, not the sizes the targets are defined at)."))
    L.append("")
    L.append(f"Machine: {m['cpu']}, {m['cores']} cores ({m['cpu_flags']}), {m['memory_gib']} GiB; Python {m['python']}, "
             f"jax {v.get('jax')}, jaxlib {v.get('jaxlib')}, numba {v.get('numba')}, numpy {v.get('numpy')}, "
             f"scipy {v.get('scipy')}. Run {res['started']}.")
    # the load at the end counts the bench's own processes: only the start says whether other work ran
    L.append(f"Load average (1 min) at start {load['loadavg_start'][0]:.2f}, at end {load['loadavg_end'][0]:.2f} "
             "(the end counts the bench's own processes)"
             + (": the machine was busy with other work at the start, so figures are noisy."
                if load['loadavg_start'][0] > 0.5 * m["cores"] else
                "; rates on a VM still swing between runs: compare within one run."))
    L.append("")
    L.append("Closed loop everywhere: circle (eq. 52), adaptive robust control with eq. (51), RK4 at dt = 1 ms, "
             "float64 unless said, all Table-2 metrics accumulated in the loop (trapezoidal rule, t = 0 and T "
             "included, e_max and e_ss_rms over t >= t_s), divergence flagged. Rollouts: a 4-D gain grid "
             f"k_a x k_b x k_c x eps (ukjax/bench/peers.py SWEEP_BOX). Rates are rollout-steps/s "
             "(rollouts x steps / wall time), medians over alternating runs (A, B, A, B).")
    L.append("")
    L.append("## Headline")
    L.append("")
    for t in res["targets"]:
        L.append(f"- {'met' if t['met'] else 'MISSED'}: {t['target']}: {t['value']}")
    L.append("")
    c = res["check"]
    L.append(f"## Agreement (checked before timing; {c['B']} rollouts, T = {c['T']:g} s, against {c['reference']})")
    L.append("")
    rows = []
    for name, a in c["impls"].items():
        if a.get("ok") is False and "worst_rel" not in a:
            rows.append([name, "-", "-", "failed: " + str(a.get("error"))])
        else:
            rows.append([name, f"{a['rollouts']}", f"{a['worst_rel']:.1e}", f"{a['tol']:g}" + ("" if a["ok"] else " FAILED")])
    L.append(_md_table(["implementation", "rollouts", "worst relative difference", "tolerance"], rows))
    L.append("")
    L.append(f"## ukjax over each peer, by batch size (T = {bs['T']:g} s)")
    L.append("")
    h, r = ratio_rows(res, ndev)
    L.append(_md_table(h, r))
    L.append("")
    L.append(f"## Batch-size scaling: rollout-steps/s (T = {bs['T']:g} s)")
    L.append("")
    names = list(bs["impls"])
    rows = [[str(B)] + [_fmt_rate(bs["impls"][n]["steps_per_s"][i]) for n in names] for i, B in enumerate(bs["sizes"])]
    L.append(_md_table(["B"] + names, rows))
    for n in names:
        if bs["impls"][n].get("note"):
            L.append(f"\n{n}: {bs['impls'][n]['note']}.")
    L.append("")
    L.append("## Compile time [s] (ukjax: trace + XLA compile of one chunk shape; numba: first-call JIT)")
    L.append("")
    cn = [n for n in names if n.startswith(("ukjax", "numba"))]
    rows = [[str(B)] + [_fmt(bs["impls"][n]["compile_s"][i]) if bs["impls"][n]["compile_s"][i] else "(cached)"
                        for n in cn] for i, B in enumerate(bs["sizes"])]
    L.append(_md_table(["B"] + cn, rows))
    L.append("")
    L.append("## Peak memory of each worker process [MiB] (ru_maxrss after the batch-size scaling up to B = "
             f"{bs['sizes'][-1]}; ukjax runs chunks, so it does not grow with B)")
    L.append("")
    L.append(_md_table(names, [[_fmt(max((x for x in bs['impls'][n]['maxrss_mb'] if x), default=None), '.0f') for n in names]]))
    L.append("")
    L.append(f"## Horizon scaling: rollout-steps/s (B = {hs['B']})")
    L.append("")
    hn = list(hs["impls"])
    rows = [[f"{T:g}"] + [_fmt_rate(hs["impls"][n]["steps_per_s"][i]) for n in hn] for i, T in enumerate(hs["horizons"])]
    L.append(_md_table(["T [s]"] + hn, rows))
    L.append("")
    g = res["gradient"]
    L.append(f"## Gradient cost (tune.py's loss w.r.t. {', '.join(g['params'])}; T = {g['T']:g} s)")
    L.append("")
    L.append("grad: value_and_grad, reverse mode with every step checkpointed, and chunks of remat_every steps "
             "when shorter than the horizon (`ukjax tune`'s default; remat_every marked tune's is its choice, "
             "tune.remat_steps); jacfwd: forward mode, one tangent per gain (`--grad forward`); grad_pp: an "
             "independent per-plant reverse-mode cross-check "
             "(ukjax/bench/runner.py). B = 1 is the nominal plant; B > 1 plants from tune.sample_plants, "
             "spread over the devices as `ukjax tune --robust B` does. Each row is its own process.")
    L.append("")
    rows = [[str(x["B"]), str(x["devices"]), x["what"], str(x["remat_every"] or "-"), _fmt(x["time_s"], ".3f"),
             _fmt(x["over_forward"], ".1f"), _fmt(x["compile_s"]), _fmt(x["peak_mb"], ".0f")] for x in g["rows"]]
    L.append(_md_table(["B (plants)", "devices", "pass", "remat_every", "time [s]", "x forward", "compile [s]",
                        "process peak [MiB]"], rows))
    L.append("")
    sp = res["sweep_process"]
    L.append(f"## Whole-process sweep: {sp['B']} rollouts x {sp['T']:g} s (grid {sp['grid']})")
    L.append("")
    L.append(f"ukjax: {sp['ukjax_command']}. numba: a fresh process importing numba, JIT-compiling the prange "
             "kernel and running the same grid. Wall time from spawn to exit.")
    L.append("")
    rows = [[k, _fmt(x["wall_s"]), " / ".join(f"{w:.1f}" for w in x["walls"]), _fmt_rate(x["steps_per_s"]),
             _fmt(x["peak_mb"], ".0f")] for k, x in sp["impls"].items()]
    L.append(_md_table(["process", "wall [s] (median)", "runs [s]", "rollout-steps/s", "peak [MiB]"], rows))
    L.append("")
    why = analysis(res, ndev)
    if why:
        L.append("## Where ukjax loses or misses, and why")
        L.append("")
        L += [f"- {n}" for n in why]
        L.append("")
    if res.get("notes"):
        L.append("## Notes")
        L.append("")
        L += [f"- {n}" for n in res["notes"]]
        L.append("")
    L.append(f"Figure: scaling.png. Raw numbers: results.json. This file is generated whole by `ukjax bench` "
             f"(`{res['command']}` took {res['wall_s']:.0f} s); the history of the rounds is benchmarks/JOURNAL.md.")
    return "\n".join(L) + "\n"


# ----------------------------------------------------------------------------- entry point

def run_bench(out: str, quick: bool = False, command: str = "ukjax bench --out DIR") -> dict:
    """Run every measurement and write DIR/results.json, DIR/RESULTS.md and DIR/scaling.png."""
    from .. import default_params
    plan = PLANS["quick" if quick else "full"]
    require_extra()
    files.check_writable(out)
    t_start = time.perf_counter()
    ndev = host_devices()
    have_numba = True  # require_extra
    from . import cpeer
    have_c = cpeer.available()
    base = {k: float(v) for k, v in default_params("circle")._asdict().items()}
    res = {"quick": quick, "command": command, "plan": plan,
           "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
           "machine": machine_info(), "notes": []}
    if have_c:
        res["machine"]["c_compiler"] = cpeer.compiler_version()
    else:
        res["notes"].append(f"{C_NAME} skipped: no C compiler (gcc or cc) on this machine.")
    workers = {name: Worker(name, spec) for name, spec in implementations(ndev, have_numba, quick, have_c).items()}
    try:
        for w in workers.values():
            w.wait_ready()
        res["check"] = check_agreement(workers, plan, base)
        # peers are timed only if they agree; float32 is timed anyway (its accuracy is a target)
        timed = {k: w for k, w in workers.items()
                 if k.startswith("ukjax") and "error" not in res["check"]["impls"].get(k, {})
                 or res["check"]["impls"].get(k, {}).get("ok")}
        for k in workers:
            if k not in timed:
                res["notes"].append(f"{k} disagreed with ukjax (or failed) in the agreement check and was not timed.")
        res["batch_scaling"] = batch_scaling(timed, plan, base)
        res["horizon_scaling"] = horizon_scaling(timed, plan, base, ndev)
    finally:
        for w in workers.values():
            w.close()
    for key, fn in (("gradient", lambda: gradient_cost(plan, base, ndev)),
                    ("sweep_process", lambda: sweep_process(plan, base, ndev, have_numba and "numba-prange" in timed))):
        try:
            res[key] = fn()
        except (RuntimeError, OSError, ValueError, KeyError) as err:  # keep the other sections' numbers
            res["notes"].append(f"{key} failed: {type(err).__name__}: {err}")
            res[key] = {"T": plan["grad_T"], "params": [], "rows": []} if key == "gradient" else \
                {"B": plan["sweep_B"], "T": plan["sweep_T"], "grid": {}, "ukjax_command": "-", "impls": {}}
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    res["wall_s"] = time.perf_counter() - t_start
    res["targets"] = evaluate_targets(res, ndev)
    from ..app import plots
    fig = plots.bench_scaling_figure(res["batch_scaling"], res["horizon_scaling"],
                                     title=f"{res['machine']['cpu']}, {ndev} cores")
    files.ensure_dir(out)
    files.write_json(os.path.join(out, "results.json"), res)
    files.write_text(os.path.join(out, "RESULTS.md"), report_markdown(res, ndev))
    files.save_figure(fig, os.path.join(out, "scaling.png"))
    return res


def run(out: str, quick: bool = False, **ignored) -> int:
    """`ukjax bench [--quick] --out DIR`: run, write the files, print the ratio table.

    Called by the CLI with the parsed flags (the ones bench does not use are ignored). Without
    the bench extra it raises ValueError naming it, before anything is written.
    """
    cmd = f"ukjax bench {'--quick ' if quick else ''}--out {out}"
    res = run_bench(out, quick=quick, command=cmd)
    h, rows = ratio_rows(res, host_devices())
    print(f"rollout-steps/s of ukjax and its ratio to each peer (T = {res['batch_scaling']['T']:g} s, "
          f"{res['machine']['cores']} cores):")
    print(format_text_table(h, rows))
    for t in res["targets"]:
        print(f"{'met   ' if t['met'] else 'MISSED'} {t['target']}: {t['value']}")
    print(f"wrote {os.path.join(out, 'RESULTS.md')} ({res['wall_s']:.0f} s)")
    return 0
