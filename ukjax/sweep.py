"""Sweep specs (TOML), grids and Monte Carlo samples, chunked resumable runs, results files.

A spec (see sweeps/*.toml and the README) names a trajectory and controller ([sweep]), fixed
parameters ([fixed]), grid axes ([grid]: lists or ranges), an optional Monte Carlo sample of
uncertain parameters crossed with the grid ([random]) and heatmaps ([[heatmap]]). Rollouts are
the rows of the flattened grid (C order, the sample index last); batch.py runs them chunk by
chunk. Each finished chunk is written atomically to DIR/chunks/, so an interrupted sweep keeps
its work and ``--resume`` finishes it with results identical to an uninterrupted run.

Outputs in DIR: results.npz, results.csv, meta.json, one PNG per heatmap, a copy of the spec.

Library use: ``run_spec(spec_or_path, out_dir)`` returns a SweepResult (arrays as in
results.npz, meta as in meta.json, figure paths); ``figs_8_9(out_dir)`` runs sweeps/fig8_9.toml
and writes fig08.png and fig09.png (``ukjax reproduce``); ``spec_path(name)`` finds a shipped
spec in the repository's sweeps/ folder.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import sys
import time
import tomllib
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np

from .params import PARAM_NAMES, default_params, validate
from .sim import METRIC_NAMES, Config

TABLES = ("sweep", "fixed", "grid", "random", "heatmap")
SWEEP_KEYS = ("trajectory", "controller", "gamma", "T", "dt", "max_state")
REDUCE = ("min", "mean", "max")
#: metrics a heatmap may show (every float metric of sim.rollout)
FLOAT_METRICS = tuple(m for m in METRIC_NAMES if m != "diverged") + ("objective",)

#: units of the parameters and metrics, for axis labels
UNITS = {
    "m": "kg", "dm": "kg", "I": "kg m$^2$", "L": "m", "T1": "N/V", "T2": "N s/m", "dT1": "-", "dT2": "-",
    "fx": "N", "fy": "N", "ftheta": "N m", "Omega": "-", "k_c": "1/s", "eps": "-", "k_a": "-",
    "k_b": "1/s", "lam": "1/s", "alpha0": "-", "Kp": "1/s$^2$", "Ki": "1/s$^3$", "Kd": "1/s",
    "t_s": "s", "x0": "m", "y0": "m", "theta0": "rad", "vx0": "m/s", "vy0": "m/s", "omega0": "rad/s",
    "e_x_rms": "m", "e_y_rms": "m", "e_rms": "m", "e_ss_rms": "m", "e_max": "m",
    "U_A_rms": "V", "U_B_rms": "V", "U_C_rms": "V", "alpha_max": "-", "objective": "-",
}


class Spec(NamedTuple):
    """A validated sweep spec."""
    cfg: Config
    fixed: dict          # {name: float}
    grid: dict           # {name: 1-D float array}, in spec order
    log_axes: tuple      # grid names drawn on log axes (log ranges, log-spaced lists)
    random: Optional[dict]  # {'n', 'seed', 'dists': {name: (kind, a, b)}} or None
    heatmaps: tuple      # dicts: x, y, metric, reduce, at, name
    resolved: dict       # JSON-able resolved spec (meta.json, fingerprint)
    text: Optional[str]  # the TOML text as given (copied beside the results)

    @property
    def axes(self) -> tuple:
        """Names of the result axes: the grid axes, then 'sample' when there is a [random] table."""
        return tuple(self.grid) + (("sample",) if self.random else ())

    @property
    def shape(self) -> tuple:
        return tuple(len(v) for v in self.grid.values()) + ((self.random["n"],) if self.random else ())

    @property
    def n(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def swept(self) -> tuple:
        """Per-rollout Params fields: grid names, then the random ones."""
        return tuple(self.grid) + (tuple(self.random["dists"]) if self.random else ())


# ---------------------------------------------------------------- spec parsing and validation

def _num(x, what):
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"{what} must be a number, got {x!r}")
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x!r}")
    return float(x)


def _int(x, what, lo=1):
    if isinstance(x, bool) or not isinstance(x, int):
        raise ValueError(f"{what} must be an integer, got {x!r}")
    if x < lo:
        raise ValueError(f"{what} must be >= {lo}, got {x}")
    return x


def _param_name(name, table):
    if name not in PARAM_NAMES:
        raise ValueError(f"[{table}]: unknown parameter {name!r}; known: {', '.join(PARAM_NAMES)}")
    return name


def _grid_axis(name, v):
    """(values, is_log) of one [grid] entry: a list of numbers or {start, stop, num, scale}."""
    if isinstance(v, list):
        if not v:
            raise ValueError(f"[grid] {name}: empty list")
        vals = np.array([_num(x, f"[grid] {name} entry") for x in v])
        return vals, _looks_log(vals)
    if isinstance(v, dict):
        extra = sorted(set(v) - {"start", "stop", "num", "scale"})
        if extra:
            raise ValueError(f"[grid] {name}: unknown key {extra[0]!r} (use start, stop, num, scale)")
        for k in ("start", "stop", "num"):
            if k not in v:
                raise ValueError(f"[grid] {name}: range needs {k!r}")
        a, b = _num(v["start"], f"[grid] {name}.start"), _num(v["stop"], f"[grid] {name}.stop")
        num = _int(v["num"], f"[grid] {name}.num")
        scale = v.get("scale", "linear")
        if scale not in ("linear", "log"):
            raise ValueError(f"[grid] {name}.scale must be 'linear' or 'log', got {scale!r}")
        if scale == "log":
            if a <= 0 or b <= 0:
                raise ValueError(f"[grid] {name}: a log range needs start and stop > 0, got {a}, {b}")
            return np.geomspace(a, b, num), True
        return np.linspace(a, b, num), False
    raise ValueError(f"[grid] {name}: expected a list or a {{start, stop, num, scale}} table, got {v!r}")


def _looks_log(v) -> bool:
    """A listed axis is drawn on a log scale when positive, spanning >= 10x, and more evenly
    spaced in log than in linear terms (e.g. [0.01, 0.05, 0.1, 0.5, 1])."""
    v = np.sort(np.asarray(v, float))
    if v.size < 2 or v[0] <= 0 or v[-1] / v[0] < 10:
        return False
    cv = lambda d: float(np.std(d) / np.mean(d)) if np.mean(d) > 0 else np.inf
    return cv(np.diff(np.log(v))) <= cv(np.diff(v))


def _distribution(name, v):
    if not isinstance(v, dict) or len(v) != 1:
        raise ValueError(f"[random] {name}: expected {{uniform = [lo, hi]}} or {{normal = [mean, std]}}")
    (kind, args), = v.items()
    if kind not in ("uniform", "normal"):
        raise ValueError(f"[random] {name}: unknown distribution {kind!r} (use uniform or normal)")
    if not isinstance(args, list) or len(args) != 2:
        raise ValueError(f"[random] {name}.{kind} must be a list of two numbers")
    a, b = (_num(x, f"[random] {name}.{kind}") for x in args)
    if kind == "uniform" and not a <= b:
        raise ValueError(f"[random] {name}: uniform needs lo <= hi, got [{a}, {b}]")
    if kind == "normal" and b < 0:
        raise ValueError(f"[random] {name}: normal needs std >= 0, got {b}")
    return (kind, a, b)


def sample_random(random: dict) -> dict:
    """The Monte Carlo samples {name: (n,) array}, drawn from numpy's default_rng(seed) in spec order."""
    rng = np.random.default_rng(random["seed"])
    out = {}
    for name, (kind, a, b) in random["dists"].items():
        out[name] = rng.uniform(a, b, random["n"]) if kind == "uniform" else rng.normal(a, b, random["n"])
    return out


def _check_values(trajectory, fixed, grid, samples):
    """Every value that can occur must pass params.validate (per field; coupled checks at the extremes)."""
    try:
        default_params(trajectory, **fixed)
        values = dict(grid, **samples)
        for name, vals in values.items():
            for v in (float(np.min(vals)), float(np.max(vals))):
                default_params(trajectory, **{**fixed, name: v})
        # |dm| < m couples two fields: check the worst case over the swept values
        base = default_params(trajectory, **fixed)
        dm = values.get("dm", np.array([base.dm]))
        m = values.get("m", np.array([base.m]))
        validate(base._replace(dm=float(np.max(np.abs(dm))), m=float(np.min(m))))
    except ValueError as err:
        raise ValueError(f"spec: {err}") from None


def _heatmap(i, h, grid):
    if not isinstance(h, dict):
        raise ValueError(f"[[heatmap]] {i + 1}: expected a table")
    extra = sorted(set(h) - {"x", "y", "metric", "reduce", "at", "name"})
    if extra:
        raise ValueError(f"[[heatmap]] {i + 1}: unknown key {extra[0]!r}")
    for k in ("x", "y", "metric"):
        if k not in h:
            raise ValueError(f"[[heatmap]] {i + 1}: needs {k!r}")
    x, y, metric = h["x"], h["y"], h["metric"]
    for k, ax in (("x", x), ("y", y)):
        if ax not in grid:
            raise ValueError(f"[[heatmap]] {i + 1}: {k} = {ax!r} is not a grid axis ({', '.join(grid) or 'none'})")
    if x == y:
        raise ValueError(f"[[heatmap]] {i + 1}: x and y must differ")
    if metric not in FLOAT_METRICS:
        raise ValueError(f"[[heatmap]] {i + 1}: unknown metric {metric!r}; known: {', '.join(FLOAT_METRICS)}")
    reduce = h.get("reduce", "mean")
    if reduce not in REDUCE:
        raise ValueError(f"[[heatmap]] {i + 1}: reduce must be one of {', '.join(REDUCE)}, got {reduce!r}")
    at = h.get("at", {})
    if not isinstance(at, dict):
        raise ValueError(f"[[heatmap]] {i + 1}: at must be a table {{name = value}}")
    at_idx = {}
    for name, v in at.items():
        if name not in grid or name in (x, y):
            raise ValueError(f"[[heatmap]] {i + 1}: at.{name}: not a grid axis other than x and y")
        v = _num(v, f"[[heatmap]] {i + 1}: at.{name}")
        hit = np.flatnonzero(np.isclose(grid[name], v, rtol=1e-9, atol=0.0))
        if not hit.size:
            raise ValueError(f"[[heatmap]] {i + 1}: at.{name} = {v} is not a value of the grid")
        at_idx[name] = int(hit[0])
    name = h.get("name", f"heatmap_{i + 1}_{metric}_{y}_vs_{x}")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\") or name.startswith("."):
        raise ValueError(f"[[heatmap]] {i + 1}: name must be a plain file name, got {name!r}")
    return dict(x=x, y=y, metric=metric, reduce=reduce, at=at_idx, name=name)


def load_spec(spec, T: Optional[float] = None, dt: Optional[float] = None) -> Spec:
    """Read and validate a sweep spec.

    Args:
      spec: path of a TOML file, or a dict of the same tables.
      T, dt: override [sweep] T and dt (used by ``ukjax reproduce``).
    Raises:
      ValueError: one line naming the problem (unknown table or name, empty list, num < 1, ...).
    """
    text = None
    if isinstance(spec, dict):
        data = spec
    else:
        try:
            with open(spec, "rb") as f:
                raw = f.read()
        except OSError as err:
            raise ValueError(f"cannot read spec {str(spec)!r}: {err.strerror or err}") from None
        try:
            text = raw.decode("utf-8")
            data = tomllib.loads(text)
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
            raise ValueError(f"spec {str(spec)!r} is not valid TOML: {err}") from None
    unknown = sorted(set(data) - set(TABLES))
    if unknown:
        raise ValueError(f"spec: unknown table [{unknown[0]}]; known: {', '.join(TABLES)}")
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise ValueError("spec: missing [sweep] table")
    extra = sorted(set(sw) - set(SWEEP_KEYS))
    if extra:
        raise ValueError(f"[sweep]: unknown key {extra[0]!r}; known: {', '.join(SWEEP_KEYS)}")
    cfg_kw = {k: sw[k] for k in ("trajectory", "controller", "gamma") if k in sw}
    for k, v in cfg_kw.items():
        if not isinstance(v, str):
            raise ValueError(f"[sweep] {k} must be a string, got {v!r}")
    for k in ("T", "dt", "max_state"):
        if k in sw:
            cfg_kw[k] = _num(sw[k], f"[sweep] {k}")
    if T is not None:
        cfg_kw["T"] = float(T)
    if dt is not None:
        cfg_kw["dt"] = float(dt)
    cfg = Config(**cfg_kw)
    trajectory = cfg.trajectory

    fixed_t = data.get("fixed", {})
    grid_t = data.get("grid", {})
    rand_t = data.get("random")
    heat_t = data.get("heatmap", [])
    for name, t in (("fixed", fixed_t), ("grid", grid_t)):
        if not isinstance(t, dict):
            raise ValueError(f"spec: [{name}] must be a table")
    fixed = {_param_name(k, "fixed"): _num(v, f"[fixed] {k}") for k, v in fixed_t.items()}
    grid, log_axes = {}, []
    for k, v in grid_t.items():
        _param_name(k, "grid")
        if k in fixed:
            raise ValueError(f"spec: parameter {k!r} is both fixed and gridded")
        grid[k], is_log = _grid_axis(k, v)
        if is_log:
            log_axes.append(k)
    random = None
    if rand_t is not None:
        if not isinstance(rand_t, dict):
            raise ValueError("spec: [random] must be a table")
        if "n" not in rand_t:
            raise ValueError("[random]: needs n (number of samples)")
        n = _int(rand_t["n"], "[random] n")
        seed = _int(rand_t.get("seed", 0), "[random] seed", lo=0)
        dists = {}
        for k, v in rand_t.items():
            if k in ("n", "seed"):
                continue
            _param_name(k, "random")
            if k in fixed or k in grid:
                raise ValueError(f"spec: parameter {k!r} is both random and {'fixed' if k in fixed else 'gridded'}")
            dists[k] = _distribution(k, v)
        if not dists:
            raise ValueError("[random]: no parameter to sample")
        random = dict(n=n, seed=seed, dists=dists)
    if not grid and random is None:
        raise ValueError("spec: [grid] needs at least one parameter (or give a [random] table)")
    _check_values(trajectory, fixed, grid, sample_random(random) if random else {})
    if isinstance(heat_t, dict):
        heat_t = [heat_t]
    if not isinstance(heat_t, list):
        raise ValueError("spec: [[heatmap]] must be an array of tables")
    heatmaps = tuple(_heatmap(i, h, grid) for i, h in enumerate(heat_t))
    names = [h["name"] for h in heatmaps]
    if len(set(names)) != len(names):
        raise ValueError("spec: two heatmaps have the same name")
    resolved = {
        "sweep": {"trajectory": trajectory if isinstance(trajectory, str) else trajectory.name,
                  "controller": cfg.controller, "gamma": cfg.gamma, "T": cfg.T, "dt": cfg.dt,
                  "max_state": cfg.max_state, "n_steps": cfg.n_steps},
        "fixed": fixed,
        "grid": {k: v.tolist() for k, v in grid.items()},
        "log_axes": list(log_axes),
        "random": None if random is None else {"n": random["n"], "seed": random["seed"],
                                               "dists": {k: list(v) for k, v in random["dists"].items()}},
        "heatmap": [dict(h, at={k: float(grid[k][i]) for k, i in h["at"].items()}) for h in heatmaps],
    }
    return Spec(cfg, fixed, grid, tuple(log_axes), random, heatmaps, resolved, text)


def spec_path(name: str) -> str:
    """Path of a spec shipped in the repository's sweeps/ folder (beside the ukjax package)."""
    folder = Path(__file__).resolve().parent.parent / "sweeps"
    path = folder / name
    if not path.is_file():
        raise ValueError(f"spec {name!r} not found in {str(folder)!r} (the repository's sweeps/ folder; "
                         "run from a source checkout or an editable install)")
    return str(path)


# ---------------------------------------------------------------- rows of the flattened sweep

def row_values(spec: Spec, start: int, stop: int, samples: Optional[dict] = None) -> np.ndarray:
    """Parameter values of rollouts [start, stop): (stop - start, len(spec.swept)), float64."""
    idx = np.unravel_index(np.arange(start, stop, dtype=np.int64), spec.shape)
    cols = [spec.grid[k][i] for k, i in zip(spec.grid, idx)]
    if spec.random:
        samples = sample_random(spec.random) if samples is None else samples
        cols += [samples[k][idx[-1]] for k in spec.random["dists"]]
    return np.stack(cols, axis=1).astype(np.float64)


def base_params(spec: Spec):
    """Params for the fields that are not swept: project defaults for the trajectory + [fixed]."""
    name = spec.cfg.trajectory if isinstance(spec.cfg.trajectory, str) else spec.cfg.trajectory.name
    return default_params(name, **spec.fixed)


# ---------------------------------------------------------------- running, resuming, files

def _dtype_name() -> str:
    import jax.numpy as jnp
    return str(jnp.dtype(jnp.result_type(float)))


def fingerprint(spec: Spec, sensitivity: bool) -> str:
    """Identity of a sweep's results: the resolved spec (heatmaps aside), precision, sensitivity."""
    key = {k: v for k, v in spec.resolved.items() if k != "heatmap"}
    key.update(dtype=_dtype_name(), sensitivity=bool(sensitivity))
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


class SweepResult(NamedTuple):
    """What ``run_spec`` returns."""
    spec: Spec
    arrays: dict         # as saved in results.npz
    meta: dict           # as saved in meta.json
    figures: list        # paths of the PNGs written


def _chunk_file(out_dir, i):
    return os.path.join(out_dir, "chunks", f"chunk_{i:06d}.npz")


def _load_npz(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _read_state(out_dir):
    path = os.path.join(out_dir, "chunks", "state.json")
    if not os.path.exists(path):
        return None
    try:
        with open(path, encoding="utf-8") as f:
            state = json.load(f)
        if not isinstance(state, dict):
            raise ValueError
        return state
    except (OSError, ValueError):
        raise ValueError(f"--resume: {path!r} is unreadable; not a sweep folder of this tool?") from None


def _chunk_done(out_dir, i, fp, start, stop):
    path = _chunk_file(out_dir, i)
    if not os.path.exists(path):
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["__fingerprint"]) == fp and int(z["__start"]) == start and int(z["__stop"]) == stop
    except (OSError, ValueError, KeyError):
        return False  # a damaged chunk is simply run again


def run_spec(spec, out_dir: str, *, resume: bool = False, devices: Optional[int] = None,
             chunk: Optional[int] = None, sensitivity: bool = False, progress: bool = True,
             T: Optional[float] = None, dt: Optional[float] = None, log=None) -> SweepResult:
    """Run a sweep spec and write results.npz, results.csv, meta.json, heatmaps and the spec copy.

    Args:
      spec: TOML path, dict, or a Spec from ``load_spec``.
      out_dir: output folder (created).
      resume: skip the chunks already in out_dir/chunks (same spec required).
      devices, chunk: devices to shard over and rollouts per device per chunk (batch.py).
      sensitivity: also d metric / d grid parameter at every point (forward mode).
      progress: tqdm bar on stderr.
      T, dt: override the spec's horizon and step.
      log: callable for one-line messages (default: none).
    Returns:
      SweepResult(spec, arrays, meta, figures).
    """
    from . import batch
    from .app import files
    import jax

    t_start = time.perf_counter()
    if not isinstance(spec, Spec):
        spec = load_spec(spec, T=T, dt=dt)
    files.check_writable(out_dir)
    fp = fingerprint(spec, sensitivity)
    state = _read_state(out_dir) if resume else None
    if state is not None and state.get("fingerprint") != fp:
        raise ValueError(f"--resume: {out_dir!r} holds a sweep of a different spec, precision or "
                         "--sensitivity setting; use another --out")
    wrt = tuple(spec.grid) if sensitivity else ()
    n_dev = batch.device_mesh(devices).size
    # as many chunks as the requested size needs, then evened out so the last one is not
    # mostly padding (2304 rollouts on 2 devices: 2 chunks of 576 per device, not 1024 + 128)
    want = batch.DEFAULT_CHUNK if chunk is None else chunk
    if want >= 1:
        chunk = math.ceil(spec.n / (math.ceil(spec.n / (want * n_dev)) * n_dev))
    runner = batch.make_runner(spec.cfg, spec.swept, chunk, devices, wrt)
    rows = int(state["chunk_rows"]) if state is not None else runner.rows
    if rows != runner.rows:  # a resumed run keeps the chunk boundaries (and shapes) of the first
        runner = batch.make_runner(spec.cfg, spec.swept, math.ceil(rows / n_dev), devices, wrt)
    writer = jax.process_index() == 0
    chunks_dir = os.path.join(out_dir, "chunks")
    if writer:
        files.ensure_dir(chunks_dir)
        if state is None:  # a fresh run: clear the chunks of an older sweep in this folder
            for f in os.listdir(chunks_dir):
                if f.startswith("chunk_") and f.endswith(".npz"):
                    os.remove(os.path.join(chunks_dir, f))
            files.write_json(os.path.join(chunks_dir, "state.json"),
                             {"fingerprint": fp, "chunk_rows": rows, "n": spec.n})
    n, samples = spec.n, sample_random(spec.random) if spec.random else None
    n_chunks = math.ceil(n / rows)
    done = {i for i in range(n_chunks) if resume and _chunk_done(out_dir, i, fp, i * rows, min(n, (i + 1) * rows))}
    if done and log:
        log(f"resuming: {len(done)} of {n_chunks} chunks already done")
    t_run = time.perf_counter()
    computed, first = 0, None  # first: (rollouts, seconds) of the first chunk run (it compiles)
    for b in batch.run_batch(spec.cfg, base_params(spec), lambda a, z: row_values(spec, a, z, samples), n,
                             spec.swept, runner=runner, chunk_rows=rows, skip=done.__contains__,
                             progress=progress):
        computed += b.stop - b.start
        if first is None:
            first = (computed, time.perf_counter() - t_run)
        if writer:
            extra = {"__fingerprint": np.array(fp), "__start": np.array(b.start), "__stop": np.array(b.stop)}
            files.write_npz(_chunk_file(out_dir, b.index), **b.outputs, **extra)
    run_s = time.perf_counter() - t_run
    # on several hosts every process runs every chunk; process 0 alone writes and reads files
    arrays = assemble(spec, out_dir, n_chunks, rows, samples) if writer else {}
    wall = time.perf_counter() - t_start
    steps = computed * spec.cfg.n_steps
    meta = {
        "spec": spec.resolved, "fingerprint": fp,
        "versions": _versions(), "dtype": _dtype_name(),
        "devices": [str(d) for d in runner.mesh.devices.flat], "n_devices": int(runner.mesh.size),
        "platform": jax.devices()[0].platform, "processes": jax.process_count(),
        "chunk": runner.rows // runner.mesh.size, "chunk_rows": rows, "n_chunks": n_chunks,
        "resumed_chunks": len(done), "sensitivity": bool(sensitivity),
        "rollouts": n, "computed_rollouts": computed, "n_steps": spec.cfg.n_steps,
        "wall_s": wall, "run_s": run_s,
        "rollout_steps_per_s": steps / wall if computed else None,
        "rollout_steps_per_s_run": steps / run_s if computed else None,
        # after the first chunk (which includes compiling): the steady rate of a long sweep
        "rollout_steps_per_s_steady": ((computed - first[0]) * spec.cfg.n_steps / (run_s - first[1])
                                       if first and computed > first[0] else None),
        "first_chunk_s": first[1] if first else None,
        "n_diverged": int(np.count_nonzero(arrays["diverged"])) if writer else None,
    }
    figures = []
    if writer:
        write_results(spec, out_dir, arrays, meta, samples)
        figures = write_heatmaps(spec, out_dir, arrays, sensitivity)
        meta["wall_s"] = time.perf_counter() - t_start
        if computed:
            meta["rollout_steps_per_s"] = steps / meta["wall_s"]
        files.write_json(os.path.join(out_dir, "meta.json"), meta)
    return SweepResult(spec, arrays, meta, figures)


def assemble(spec: Spec, out_dir: str, n_chunks: int, rows: int, samples=None) -> dict:
    """Read the chunk files back into arrays shaped like the sweep (results.npz layout)."""
    flat = None
    for i in range(n_chunks):
        path = _chunk_file(out_dir, i)
        try:
            z = _load_npz(path)
        except (OSError, ValueError) as err:
            raise OSError(f"cannot read chunk file {path!r}: {err}") from None
        out = {k: v for k, v in z.items() if not k.startswith("__")}
        if flat is None:
            flat = {k: np.empty(spec.n, dtype=v.dtype) for k, v in out.items()}
        a, b = int(z["__start"]), int(z["__stop"])
        for k, v in out.items():
            flat[k][a:b] = v
    arrays = {k: np.asarray(v) for k, v in spec.grid.items()}
    if spec.random:
        arrays["sample"] = np.arange(spec.random["n"])
        samples = sample_random(spec.random) if samples is None else samples
        arrays.update({k: samples[k] for k in spec.random["dists"]})
    arrays["axes"] = np.array(spec.axes)
    for k, v in flat.items():
        arrays[k] = v.reshape(spec.shape)
    return arrays


def _versions():
    import jax
    import jaxlib
    from . import __version__
    return {"ukjax": __version__, "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def output_names(arrays: dict) -> list:
    """The per-rollout output arrays of a results dict: metrics, objective, diverged, sensitivities."""
    names = [k for k in FLOAT_METRICS + ("diverged",) if k in arrays]
    return names + sorted(k for k in arrays if k.startswith("d_"))


def write_results(spec: Spec, out_dir: str, arrays: dict, meta: dict, samples=None) -> None:
    """results.npz, results.csv (one row per rollout) and the spec copy."""
    from .app import files
    files.write_npz(os.path.join(out_dir, "results.npz"), **arrays)
    outs = output_names(arrays)
    param_cols = list(spec.grid) + (["sample"] + list(spec.random["dists"]) if spec.random else [])
    header = ",".join(param_cols + outs)
    path = os.path.join(out_dir, "results.csv")
    step = 65536
    with files.atomic_path(path, suffix=".csv") as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(header + "\n")
            for a in range(0, spec.n, step):
                b = min(spec.n, a + step)
                idx = np.unravel_index(np.arange(a, b), spec.shape)
                cols = [spec.grid[k][i] for k, i in zip(spec.grid, idx)]
                if spec.random:
                    cols.append(idx[-1])
                    cols += [arrays[k][idx[-1]] for k in spec.random["dists"]]
                cols += [arrays[k].reshape(-1)[a:b].astype(float) for k in outs]
                np.savetxt(f, np.stack(cols, axis=1), delimiter=",", fmt="%.10g")
    if spec.text is not None:
        files.write_text(os.path.join(out_dir, "spec.toml"), spec.text)
    else:
        files.write_json(os.path.join(out_dir, "spec.json"), spec.resolved)


# ---------------------------------------------------------------- heatmaps

def reduce_map(spec: Spec, arrays: dict, name: str, x: str, y: str, reduce: str = "mean", at: dict = None):
    """A 2-D map (len(y), len(x)) of output ``name``, diverged rollouts excluded.

    The axes other than x and y are fixed at ``at`` ({axis: index}) or reduced with min, mean or
    max over the rollouts that did not diverge. Returns (values, n_diverged, n_total) per cell;
    a cell whose rollouts all diverged has value NaN and n_diverged == n_total (plots mark it).
    """
    at = at or {}
    axes = list(spec.axes)
    vals = np.asarray(arrays[name], dtype=float)
    div = np.asarray(arrays["diverged"], dtype=bool)
    index = tuple(at[a] if a in at else slice(None) for a in axes)
    vals, div = vals[index], div[index]
    kept = [a for a in axes if a not in at]
    order = [kept.index(y), kept.index(x)] + [i for i, a in enumerate(kept) if a not in (x, y)]
    vals = np.transpose(vals, order).reshape(len(spec.grid[y]), len(spec.grid[x]), -1)
    div = np.transpose(div, order).reshape(vals.shape)
    good = ~div & np.isfinite(vals)
    n_good = good.sum(axis=-1)
    masked = np.where(good, vals, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        if reduce == "mean":
            out = masked.sum(axis=-1) / n_good
        elif reduce == "min":
            out = np.where(good, vals, np.inf).min(axis=-1)
        else:
            out = np.where(good, vals, -np.inf).max(axis=-1)
    out = np.where(n_good > 0, out, np.nan)
    return out, div.sum(axis=-1), np.full(n_good.shape, vals.shape[-1])


def _label(name):
    u = UNITS.get(name)
    return f"{name} [{u}]" if u else name


def heatmap_panels(spec: Spec, arrays: dict, h: dict, names: list) -> list:
    """Inputs for plots.sweep_heatmaps: one dict per panel."""
    panels = []
    for name in names:
        vals, ndiv, ntot = reduce_map(spec, arrays, name, h["x"], h["y"], h["reduce"], h["at"])
        if name.startswith("d_"):
            metric, _, param = name[2:].partition("_d_")
            m_u, p_u = UNITS.get(metric, "-"), UNITS.get(param, "-")
            label = f"d {metric} / d {param} [{m_u} / {p_u}]"
        else:
            label = _label(name)
        panels.append(dict(values=vals, n_diverged=ndiv, n_total=ntot, label=label, signed=name.startswith("d_")))
    return panels


def _title(spec: Spec, h: dict) -> str:
    others = [a for a in spec.axes if a not in (h["x"], h["y"])]
    parts = [f"{a} = {spec.grid[a][i]:.4g}" for a, i in h["at"].items()]
    rest = [a for a in others if a not in h["at"]]
    if rest:
        parts.append(f"{h['reduce']} over {', '.join(rest)}")
    traj = spec.resolved["sweep"]["trajectory"]
    head = f"{traj}, {spec.cfg.controller.upper()}, T = {spec.cfg.T:g} s"
    return head + ("; " + "; ".join(parts) if parts else "")


def write_heatmaps(spec: Spec, out_dir: str, arrays: dict, sensitivity: bool = False) -> list:
    """One PNG per [[heatmap]] (and, with sensitivities, one per heatmap and grid parameter)."""
    from .app import files, plots
    paths = []
    for h in spec.heatmaps:
        kw = dict(x=spec.grid[h["x"]], y=spec.grid[h["y"]], xlabel=_label(h["x"]), ylabel=_label(h["y"]),
                  xlog=h["x"] in spec.log_axes, ylog=h["y"] in spec.log_axes, title=_title(spec, h))
        path = os.path.join(out_dir, h["name"] + ".png")
        files.save_figure(plots.sweep_heatmaps(heatmap_panels(spec, arrays, h, [h["metric"]]), **kw), path)
        paths.append(path)
        if sensitivity:
            for p in spec.grid:
                name = f"d_{h['metric']}_d_{p}"
                path = os.path.join(out_dir, f"{h['name']}_d_{p}.png")
                files.save_figure(plots.sweep_heatmaps(heatmap_panels(spec, arrays, h, [name]), **kw), path)
                paths.append(path)
    return paths


def figs_8_9(out_dir: str, *, T: Optional[float] = None, dt: Optional[float] = None,
             progress: bool = False, devices: Optional[int] = None, chunk: Optional[int] = None,
             sweep_dir: Optional[str] = None) -> dict:
    """Run sweeps/fig8_9.toml and write fig08.png (alpha_max) and fig09.png (e_rms, e_ss_rms, e_max).

    Args:
      out_dir: where fig08.png and fig09.png go.
      T, dt: override the spec's horizon and step.
      sweep_dir: where the sweep's own files go (default out_dir/sweep_fig8_9).
    Returns:
      {'fig08': path, 'fig09': path, 'result': SweepResult}.
    """
    from .app import files, plots
    spec = load_spec(spec_path("fig8_9.toml"), T=T, dt=dt)
    files.ensure_dir(out_dir)
    res = run_spec(spec, sweep_dir or os.path.join(out_dir, "sweep_fig8_9"), devices=devices,
                   chunk=chunk, progress=progress)
    h = dict(x="k_a", y="k_b", reduce="mean", at={})
    kw = dict(x=spec.grid["k_a"], y=spec.grid["k_b"], xlabel=_label("k_a"), ylabel=_label("k_b"),
              xlog="k_a" in spec.log_axes, ylog="k_b" in spec.log_axes)
    out = {"result": res}
    for fig, names, title in (("fig08", ["alpha_max"], "Fig. 8: effect of k_a and k_b on max alpha"),
                              ("fig09", ["e_rms", "e_ss_rms", "e_max"], "Fig. 9: effect of k_a and k_b on the tracking error")):
        path = os.path.join(out_dir, f"{fig}.png")
        files.save_figure(plots.sweep_heatmaps(heatmap_panels(spec, res.arrays, h, names),
                                               title=f"{title}\n{_title(spec, h)}", **kw), path)
        out[fig] = path
    return out


# ---------------------------------------------------------------- CLI

def run_sweep_cli(args) -> None:
    """``ukjax sweep SPEC.toml --out DIR [--resume] [--devices N] [--chunk N] [--x32] [--sensitivity]``."""
    spec = load_spec(args.spec)
    if args.chunk is not None and args.chunk < 1:
        raise ValueError(f"--chunk must be >= 1, got {args.chunk}")
    log = lambda msg: print(f"ukjax sweep: {msg}", file=sys.stderr)
    res = run_spec(spec, args.out, resume=args.resume, devices=args.devices, chunk=args.chunk,
                   sensitivity=args.sensitivity, progress=not args.no_progress, log=log)
    m = res.meta
    rate = m["rollout_steps_per_s"]
    rate_s = f"{rate / 1e6:.2f} M rollout-steps/s" if rate else "nothing left to run"
    print(f"{m['rollouts']} rollouts ({m['computed_rollouts']} run, {m['n_diverged']} diverged) "
          f"x {m['n_steps']} steps in {m['wall_s']:.1f} s wall: {rate_s} "
          f"({m['n_devices']} {m['platform']} devices x chunk {m['chunk']}, {m['dtype']}); wrote {args.out}")
