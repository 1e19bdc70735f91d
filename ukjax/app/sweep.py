"""The `ukjax sweep` command: spec files, chunk files, resume, results files, heatmaps, Figs. 8-9.

The spec itself is parsed and validated by the core (ukjax/sweep.py); this module reads the
file, runs the chunks through batch.run_chunk with a progress bar (one Config per static group:
a grid over control_period or delay), and writes. Each finished
chunk is written atomically to DIR/chunks/, so an interrupted sweep keeps its work and
``--resume`` finishes it with results identical to an uninterrupted run.

Outputs in DIR: results.npz, results.csv, meta.json, one PNG per heatmap, a copy of the spec
(spec.toml, or spec.json for a spec given as a dict). After the chunks, the rollouts of each
best cell run once more at dt/2 (``dt_checks``, one small batch); meta.json keeps the records
(dt_check) beside the counts n_diverged, n_lost and n_chattering.

Library use: ``run_spec(spec_or_path, out_dir)`` returns a SweepResult (arrays as in
results.npz, meta as in meta.json, figure paths); ``figs_8_9(out_dir)`` runs the shipped
fig8_9.toml and writes fig08.png and fig09.png (``ukjax reproduce``); ``spec_path(name)`` finds
a shipped spec; ``run(...)`` is the command.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import platform
import sys
import time
from typing import NamedTuple, Optional

import numpy as np

from .. import specs
from .. import sweep as core
from . import budget as _budget
from . import files, messages, signals
from . import progress as _progress

CMD = "sweep"


class SweepResult(NamedTuple):
    """What ``run_spec`` returns."""
    spec: core.Spec
    arrays: dict         # as saved in results.npz
    meta: dict           # as saved in meta.json
    figures: list        # paths of the PNGs written


# ---------------------------------------------------------------- spec files

def spec_path(name: str) -> str:
    """Path of a spec shipped with ukjax (the repository's sweeps/ folder; package data when installed)."""
    return specs.spec_file(name)


def read_spec_text(path: str) -> str:
    """The text of a spec file; a name that is not a file here (fig8_9, fig8_9.toml,
    sweeps/fig8_9.toml) is looked up among the shipped specs."""
    p = str(path)
    if not p.strip() or "\x00" in p:
        raise ValueError(f"the spec must be a file name, got {p!r}" + (" (a NUL character)" if "\x00" in p else ""))
    if not os.path.isfile(p):  # not a file here (a folder of the same name is not a spec either)
        p = specs.shipped_or_path(p, specs.spec_file, ("sweeps",))
    try:
        with open(p, "rb") as f:
            raw = f.read()
    except OSError as err:
        raise ValueError(f"cannot read spec {str(path)!r}: {err.strerror or err} (the shipped specs, by name: "
                         f"{', '.join(specs.known_specs())})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"spec {str(path)!r} is not valid TOML: {err}") from None


def load_spec(spec, T: Optional[float] = None, dt: Optional[float] = None,
              hardware: Optional[dict] = None, budget=None) -> core.Spec:
    """A validated Spec from a TOML file path, a dict of the same tables, or a Spec (returned as is).

    Args:
      T, dt: override [sweep] T and dt (used by ``ukjax reproduce``).
      hardware: {control_period, delay, saturation, anti_windup} overriding [sweep] (the
        command's flags; None values are ignored).
      budget: callable(n_rollouts, n_axes) refusing a sweep too big (``sweep_budget``), called
        before the grid is built.
    Raises:
      ValueError: one line naming the problem.
    """
    if isinstance(spec, core.Spec):
        return spec
    if isinstance(spec, dict):
        return core.parse_spec(spec, T=T, dt=dt, hardware=hardware, budget=budget)
    return core.parse_toml(read_spec_text(spec), source=f"spec {str(spec)!r}", T=T, dt=dt, hardware=hardware,
                           budget=budget)


def sweep_budget(out_dir: str, sensitivity: bool = False, itemsize: int = 8):
    """A budget for load_spec: refuse (one line, with the estimate) a sweep whose results cannot
    be held in memory while assembled, or written to the free disk at out_dir."""
    def check(n: int, n_axes: int):
        n_out = len(core.FLOAT_METRICS) + len(core.FLAGS) + (len(core.FLOAT_METRICS) * n_axes if sensitivity else 0)
        mem, disk = _budget.sweep_bytes(n, n_out, n_out + n_axes + 2, itemsize)
        _budget.check(f"the sweep ({float(n):.3g} rollouts x {n_out} outputs)", memory=mem, disk=disk,
                      path=out_dir, hint="use a smaller grid or [random] n")
    return check


# ---------------------------------------------------------------- chunk files and resume

def _n_chunks(out_dir) -> int:
    """How many chunk files out_dir/chunks holds (finished work an interrupted sweep keeps)."""
    d = os.path.join(out_dir, "chunks")
    try:
        return sum(bool(files.CHUNK_RE.fullmatch(n)) for n in os.listdir(d))
    except OSError:
        return 0


def _chunk_file(out_dir, i):
    return os.path.join(out_dir, "chunks", f"chunk_{i:06d}.npz")


def _load_npz(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _checksum(arrays: dict) -> str:
    """sha256 of a chunk's outputs (names, dtypes, shapes and bytes), stored in the chunk."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        v = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{v.dtype.str}|{v.shape}|".encode())
        h.update(v.tobytes())
    return h.hexdigest()


def _read_chunk(path):
    """(arrays, None) for a whole chunk, or (None, reason) for a damaged one: every member is read
    (zip CRC-32) and the stored checksum of the outputs compared."""
    try:
        z = _load_npz(path)
    except Exception as err:  # BadZipFile, EOFError, OSError, ValueError, ...: all mean damaged
        return None, (str(err).splitlines() or [type(err).__name__])[0] or type(err).__name__
    try:
        start, stop, fp = int(z["__start"]), int(z["__stop"]), str(z["__fingerprint"])
    except (KeyError, ValueError, TypeError):
        return None, "not a chunk of ukjax sweep"
    outputs = {k: v for k, v in z.items() if not k.startswith("__")}
    if "__sha256" in z and str(z["__sha256"]) != _checksum(outputs):
        return None, "checksum mismatch"
    if not outputs or any(v.shape != (stop - start,) for v in outputs.values()):
        return None, "wrong shape"
    return dict(outputs, __start=start, __stop=stop, __fingerprint=fp), None


def _read_state(out_dir):
    """(state, None) or (None, why): the chunk layout of an earlier run of this folder."""
    path = os.path.join(out_dir, "chunks", "state.json")
    if not os.path.exists(path):
        return None, "is missing"
    try:
        with open(path, "rb") as f:
            state = json.loads(f.read().decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None, "is unreadable"
    rows = state.get("chunk_rows") if isinstance(state, dict) else None
    if not isinstance(rows, int) or isinstance(rows, bool) or rows < 1:
        return None, "has no valid chunk_rows"
    if not isinstance(state.get("fingerprint"), str):
        return None, "has no fingerprint"
    return state, None


def _rebuild_rows(spec, out_dir, fp):
    """The chunk size of the chunks already in out_dir/chunks (for a state.json that is missing
    or damaged), or None when none is usable. Raises ValueError when they fit no one layout."""
    d = os.path.join(out_dir, "chunks")
    found = {}
    for name in sorted(os.listdir(d)) if os.path.isdir(d) else []:
        if name.startswith("chunk_") and name.endswith(".npz"):
            z, _ = _read_chunk(os.path.join(d, name))
            if z is not None and z["__fingerprint"] == fp:
                found[name] = (z["__start"], z["__stop"])
    if not found:
        return None, 0
    rows = max(b - a for a, b in found.values())
    ranges = chunk_ranges(spec, rows)
    for name, ab in found.items():
        i = int(name[6:-4])
        if i >= len(ranges) or tuple(ranges[i]) != ab:
            raise ValueError(f"--resume: {os.path.join(d, 'state.json')!r} is missing or damaged and the "
                             "chunks there fit no one layout; use another --out")
    return rows, len(found)


def assemble(spec: core.Spec, out_dir: str, n_chunks: int, rows: int, samples=None) -> dict:
    """Read the chunk files back into arrays shaped like the sweep (results.npz layout): one
    flat array per output, filled chunk by chunk (the results are held once)."""
    flat = None
    for i in range(n_chunks):
        path = _chunk_file(out_dir, i)
        z, why = _read_chunk(path)
        if z is None:
            raise OSError(f"cannot read chunk file {path!r}: {why}")
        out = {k: v for k, v in z.items() if not k.startswith("__")}
        if flat is None:
            flat = {k: np.empty(spec.n, dtype=v.dtype) for k, v in out.items()}
        a, b = int(z["__start"]), int(z["__stop"])
        for k, v in out.items():
            flat[k][a:b] = v
    return core.shape_results(spec, flat, samples)


def _versions():
    import jax
    import jaxlib
    from .. import __version__
    return {"ukjax": __version__, "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


class _Bar:
    """A tqdm bar over the rollouts of the chunks still to run (stderr), or nothing."""

    def __init__(self, total, enabled):
        self.bar = None
        if enabled and total:
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="rollout", unit_scale=True, desc="sweep", smoothing=0.3,
                            file=sys.stderr)

    def update(self, n):
        if self.bar is not None:
            self.bar.update(n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


# ---------------------------------------------------------------- running

def chunk_ranges(spec: core.Spec, rows: int) -> list:
    """(start, stop) of every chunk: ``rows`` rollouts each, cut at the boundaries of the static
    groups (one Config per chunk). Without static grid axes: [i rows, (i + 1) rows)."""
    size = spec.group_size
    per_group = math.ceil(size / rows)
    return [(g * size + j * rows, min(g * size + (j + 1) * rows, (g + 1) * size))
            for g in range(len(spec.groups)) for j in range(per_group)]


def output_names(spec: core.Spec, sensitivity: bool = False) -> list:
    """The top-level names a finished sweep writes in its folder (meta.json last)."""
    names = ["results.npz", "results.csv", "results.nc", "explore.html",
             "spec.toml" if spec.text is not None else "spec.json"]
    names += [stem + ".png" for h in spec.heatmaps for stem, _ in core.heatmap_outputs(spec, h, sensitivity)]
    return names + ["chunks", "meta.json"]


def _rate(rate) -> str:
    if not rate:
        return "nothing left to run"
    for unit, k in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if rate >= k:
            return f"{rate / k:.3g} {unit} rollout-steps/s"
    return f"{rate:.3g} rollout-steps/s"


def run_spec(spec, out_dir: str, *, resume: bool = False, devices: Optional[int] = None,
             chunk: Optional[int] = None, sensitivity: bool = False, progress: bool = True,
             T: Optional[float] = None, dt: Optional[float] = None, log=None,
             hardware: Optional[dict] = None, overwrite: bool = False, warn=None, shard=None,
             held=None) -> SweepResult:
    """Run a sweep spec and write results.npz, results.csv, meta.json, heatmaps and the spec copy.

    Args:
      spec: TOML path, dict, or a Spec from ``load_spec`` / ``core.parse_spec``.
      out_dir: output folder (created; held with files.locked_output for the whole run).
      resume: skip the chunks already in out_dir/chunks (same spec required); every chunk is
        checked (zip CRC and the stored checksum) and a damaged one is run again (``warn``).
        A missing or damaged chunks/state.json is rebuilt from the chunks; nothing is deleted.
      devices, chunk: devices to shard over and rollouts per device per chunk (batch.py); on
        several processes ``devices`` counts the devices of each process.
      sensitivity: also d metric / d grid parameter at every point (forward mode).
      progress: tqdm bar on stderr.
      T, dt: override the spec's horizon and step.
      log: callable for one-line messages (default: none); warn: for warnings (default: log).
      hardware: {control_period, delay, saturation, anti_windup} overriding the spec's [sweep].
      overwrite: replace another run's outputs in out_dir (only the files ukjax writes).
      shard: (I, N): run only the I-th of N parts of the chunks (app/shard.py) into out_dir,
        which then holds chunks/ and shard.json, no results; ``ukjax merge`` joins the parts.
      held: an OutputFolder of out_dir already held by the caller (``ukjax merge``).
    Returns:
      SweepResult(spec, arrays, meta, figures) (on processes other than 0: no arrays, no figures).
    Raises:
      ValueError / OSError (one line) before any compute for a bad spec, a sweep too big for the
      memory or the disk, a bad output name, a folder in use or holding another run.
    Files: the chunks are written atomically and durably; results, heatmaps and the spec copy
    after the compute; meta.json last: a folder without meta.json holds no finished sweep.

    Several processes (after ``jax.distributed.initialize``, app/distributed.py): every process
    calls this with the same arguments; each chunk is split over the devices of all processes
    and process 0 alone touches out_dir (the lock, the checks, the chunks, the results; the other
    processes need not see the folder). Every decision of process 0 (a refusal, the chunks a
    resume skips, a failed write) reaches every process, so all go on or all stop together.
    """
    import jax
    from .. import batch
    from . import distributed as dist

    t_start = time.perf_counter()
    writer = jax.process_index() == 0
    if not writer:  # one voice: process 0 says what happens (errors are said by every process)
        log = warn = None
    warn = warn or log
    itemsize = 8 if jax.config.jax_enable_x64 else 4
    with contextlib.ExitStack() as stack:
        err = plan = folder = None
        try:
            budget = sweep_budget(out_dir, sensitivity, itemsize) if writer else None
            was_spec = isinstance(spec, core.Spec)
            spec = load_spec(spec, T=T, dt=dt, hardware=hardware, budget=budget)
            if was_spec and budget is not None:
                budget(spec.n, len(spec.grid))
            n_dev = batch.device_mesh(devices).size
            chunk = core.even_chunk(spec.group_size, chunk, n_dev, batch.DEFAULT_CHUNK)
            fp = core.fingerprint(spec, sensitivity)
            if shard is not None:  # issue 34: checked before the folder is touched
                from . import shard as _shard
                _shard.check(spec, shard, chunk_ranges(spec, chunk * n_dev), several=jax.process_count() > 1)
            if writer:
                files.check_writable(out_dir)
                for name in output_names(spec, sensitivity):
                    files.check_name(out_dir, name, "output name")
                lock_fp = fp if shard is None else _shard.lock_fingerprint(fp, shard)
                folder = held if held is not None else stack.enter_context(
                    files.locked_output(out_dir, CMD, lock_fp, overwrite=overwrite, prefix="--resume: " if resume else "",
                                        other="a different spec, precision, --sensitivity setting or --shard"))
                if held is None:
                    folder.keep = lambda: _n_chunks(out_dir) > 0  # finished chunks stay for --resume
                plan = _plan(spec, out_dir, fp, resume, chunk * n_dev, warn)
                if shard is not None:
                    plan.update(skip=_shard.skipped(shard, len(chunk_ranges(spec, plan["rows"]))), shard=list(shard))
        except (ValueError, OSError) as e:
            err = e
        plan = dist.share(plan, err)  # process 0's refusal, or its plan, on every process
        return _run_held(spec, out_dir, folder, fp, writer, plan, devices=devices, chunk=chunk,
                         n_dev=n_dev, sensitivity=sensitivity, progress=progress, log=log, t_start=t_start,
                         shard=shard)


def _plan(spec, out_dir, fp, resume, default_rows, warn) -> dict:
    """Process 0, holding out_dir: the chunk layout and the chunks already done (resume), with
    chunks/state.json written and a fresh run's old chunks removed. {'rows', 'done'}."""
    for msg in spec.warnings if warn else ():  # after every check: bad input gives no warning first
        warn(msg)
    chunks_dir = os.path.join(out_dir, "chunks")
    meta_path = os.path.join(out_dir, "meta.json")
    if os.path.exists(meta_path):
        os.remove(meta_path)  # meta.json marks a finished run: not while this one runs
    state = None
    rows = None
    if resume:
        state, why = _read_state(out_dir)
        if state is not None and state.get("fingerprint") != fp:
            raise ValueError(f"--resume: {out_dir!r} holds a sweep of a different spec, precision or "
                             "--sensitivity setting; use another --out")
        if state is not None:
            rows = int(state["chunk_rows"])
        else:
            rows, n_found = _rebuild_rows(spec, out_dir, fp)
            if n_found and warn:
                warn(f"{os.path.join(chunks_dir, 'state.json')!r} {why}: rebuilt from the {n_found} "
                     "chunks already there")
    if rows is None:
        rows = default_rows
    files.ensure_dir(chunks_dir)
    if not resume:  # a fresh run of this same run (or after --overwrite): its own old chunks go
        for f in os.listdir(chunks_dir):  # files of the chunks' exact name only (chunk_NNNNNN.npz)
            path = os.path.join(chunks_dir, f)
            if files.CHUNK_RE.fullmatch(f) and os.path.isfile(path) and not os.path.islink(path):
                os.remove(path)
    if state is None:
        files.write_json(os.path.join(chunks_dir, "state.json"),
                         {"fingerprint": fp, "chunk_rows": rows, "n": spec.n})
    done = []
    if resume:
        for i, (a, z) in enumerate(chunk_ranges(spec, rows)):
            path = _chunk_file(out_dir, i)
            if not os.path.exists(path):
                continue
            c, why = _read_chunk(path)
            if c is not None and (c["__fingerprint"], c["__start"], c["__stop"]) == (fp, a, z):
                done.append(i)
            elif warn:
                warn(f"chunk {path!r} is damaged ({why or 'another layout'}); running it again")
    return {"rows": int(rows), "done": done}


def _run_held(spec, out_dir, folder, fp, writer, plan, *, devices, chunk, n_dev, sensitivity,
              progress, log, t_start, shard=None):
    import socket

    import jax
    from .. import batch
    from . import distributed as dist

    several = jax.process_count() > 1
    meta_path = os.path.join(out_dir, "meta.json")
    rows, done = plan["rows"], set(plan["done"])
    skip = set(plan.get("skip") or ())  # a shard's chunks of the other shards
    wrt = core.sensitivity_params(spec) if sensitivity else ()
    runner = batch.make_runner(spec.cfg, spec.swept, chunk, devices, wrt)
    if rows != runner.rows:  # a resumed run keeps the chunk boundaries (and shapes) of the first
        chunk = math.ceil(rows / n_dev)
        runner = batch.make_runner(spec.cfg, spec.swept, chunk, devices, wrt)
    n, samples = spec.n, core.sample_random(spec.random) if spec.random else None
    ranges = chunk_ranges(spec, rows)
    n_chunks = len(ranges)
    if done and log:
        log(f"resuming: {len(done)} of {n_chunks} chunks already done")
    t_run = time.perf_counter()
    computed, first = 0, None  # first: (rollouts, seconds) of the first chunk run (it compiles)
    mine = 0  # rollouts this process's devices ran
    todo = sum(z - a for i, (a, z) in enumerate(ranges) if i not in done and i not in skip)
    # progress only on a terminal (and never with --no-progress): the bar over the rollouts, and
    # one line for each stage the bar does not cover (the first chunk compiles; the dt/2 check
    # and the files come after the last chunk)
    show = bool(progress and writer and _progress.wanted())
    bar = _Bar(todo, show)

    def stage(what):
        if show:
            if bar.bar is not None:
                bar.bar.write(f"ukjax sweep: {what}", file=sys.stderr)
            else:
                messages.info(f"ukjax sweep: {what}")
    if todo:
        stage(f"compiling, then running {todo} rollouts x {spec.cfg.n_steps} steps in "
              f"{sum(1 for i in range(n_chunks) if i not in done and i not in skip)} chunk(s)")
    base = core.base_params(spec)
    size = spec.group_size
    step = 0  # chunks run so far, the same count in every process (the preemption sync point)
    try:
        for i, (start, stop) in enumerate(ranges):
            if i in done or i in skip:
                continue
            # one Config (and compile) per static group; the chunk's rows are its global
            # rollout indices, which key the measurement noise
            signals.checkpoint("compute")
            cfg_g = spec.groups[start // size]
            run_g = runner if cfg_g == spec.cfg else batch.make_runner(cfg_g, spec.swept, chunk, devices, wrt)
            try:
                outputs = batch.run_chunk(run_g, core.row_values(spec, start, stop, samples), base, start)
            except (ValueError, RuntimeError) as err:
                if not several:
                    raise
                # the runtime's words when a peer is gone (gloo: "connection reset by peer")
                raise dist.PeerLost(f"lost contact with another process ({messages.one_line(err)})") from None
            computed += stop - start
            mine += batch.local_rows(run_g, stop - start)
            bar.update(stop - start)
            if first is None:
                first = (computed, time.perf_counter() - t_run)
                if log and progress and todo > computed:  # an estimate: progress, on a terminal only
                    left = first[1] * (todo - computed) / computed
                    log(f"first chunk: {first[1]:.3g} s; at most about {left:.3g} s left "
                        "(the first chunk includes compiling)")
            err = None
            if writer:
                try:
                    outputs = {k: np.asarray(v) for k, v in outputs.items()}
                    extra = {"__fingerprint": np.array(fp), "__start": np.array(start), "__stop": np.array(stop),
                             "__sha256": np.array(_checksum(outputs))}
                    files.write_npz(_chunk_file(out_dir, i), **outputs, **extra)
                except OSError as e:  # a full disk: every process stops with process 0's words
                    err = e
            dist.settle(err)
            if dist.preempted(step):  # SIGTERM in any process: all stop here, this chunk kept
                raise dist.Terminated()
            step += 1
    finally:
        bar.close()
    run_s = time.perf_counter() - t_run
    # what each process ran (the evidence that the work was split, not repeated)
    per_process = dist.exchange(None, {"host": socket.gethostname(), "devices": len(jax.local_devices()),
                                       "mesh_devices": sum(d.process_index == jax.process_index()
                                                           for d in runner.mesh.devices.flat),
                                       "rollouts": mine})
    wall = time.perf_counter() - t_start
    if shard is not None:  # a shard: its chunks and shard.json, no results (ukjax merge)
        from . import shard as _shard
        info = _shard.finish(spec, out_dir, folder, fp, writer, plan, ranges, sensitivity=sensitivity,
                             computed=computed, wall=wall, run_s=run_s, versions=_versions())
        return SweepResult(spec, {}, info, [])
    steps = computed * spec.cfg.n_steps
    meta = {
        "spec": spec.resolved, "fingerprint": fp,
        "versions": _versions(), "dtype": core.dtype_name(),
        "devices": [str(d) for d in runner.mesh.devices.flat], "n_devices": int(runner.mesh.size),
        "platform": jax.devices()[0].platform, "processes": jax.process_count(),
        "rollouts_per_process": [p["rollouts"] for p in per_process],
        "per_process": per_process,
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
        "n_diverged": None, "n_chattering": None, "n_lost": None, "dt_check": [],
    }
    arrays, figures, err, plans = {}, [], None, None
    if writer:  # process 0 alone reads the chunks back and writes the results
        try:
            arrays = assemble(spec, out_dir, n_chunks, rows, samples)
            meta["n_diverged"] = int(np.count_nonzero(arrays["diverged"]))
            for f in ("chattering", "lost"):
                meta[f"n_{f}"] = int(np.count_nonzero(arrays[f])) if f in arrays else None
            plans = core.dt_check_plan(spec, arrays)
        except (ValueError, OSError) as e:
            err = e
    # the best cells again at dt/2, on every process (the runner spans the devices of all)
    n_check = sum(len(p.get("rows") or ()) for p in plans or ())
    if n_check and show:
        messages.info(f"ukjax sweep: the best cell(s) again at dt/2 ({n_check} rollouts, compiled once more)")
    t_check = time.perf_counter()
    meta["dt_check"] = dt_checks(spec, dist.share(plans, err), devices=devices, samples=samples)
    meta["dt_check_s"] = time.perf_counter() - t_check
    err = None
    if writer:
        names = output_names(spec, sensitivity)
        if show:
            messages.info("ukjax sweep: writing results.npz and results.csv")
        try:
            try:
                write_results(spec, out_dir, arrays, meta, samples)
                figures = write_heatmaps(spec, out_dir, arrays, sensitivity, checks=meta["dt_check"],
                                         note=(lambda m: messages.info(f"ukjax sweep: {m}")) if show else None)
                from . import dataset, explore  # issue 34: labelled results and the explorer
                dataset.write_sweep_nc(spec, out_dir, arrays, meta)
                explore.write_explorer(spec, out_dir, arrays, meta)
                meta["wall_s"] = time.perf_counter() - t_start
                if computed:
                    meta["rollout_steps_per_s"] = steps / meta["wall_s"]
                files.write_json(meta_path, meta)  # last: marks a finished run
            except BaseException:
                # no partial results: what this stage wrote goes (the chunks stay, for --resume)
                with signals.deferred():
                    for name in names:
                        p = os.path.join(out_dir, name)
                        if name != "chunks" and os.path.isfile(p):
                            os.remove(p)
                raise
            folder.finish(names)
        except (ValueError, OSError) as e:
            err = e
    dist.settle(err)
    return SweepResult(spec, arrays, meta, figures)


def read_results(out_dir: str) -> tuple:
    """(arrays, meta) of a finished sweep in out_dir; ValueError when meta.json (written last)
    is missing: the sweep did not finish (run it again with --resume)."""
    meta_path = os.path.join(out_dir, "meta.json")
    if not os.path.exists(meta_path):
        raise ValueError(f"{out_dir!r} holds no finished sweep (no meta.json); finish it with --resume")
    with open(meta_path, encoding="utf-8") as f:
        meta = json.load(f)
    return _load_npz(os.path.join(out_dir, "results.npz")), meta


# ---------------------------------------------------------------- results files and figures

def write_results(spec: core.Spec, out_dir: str, arrays: dict, meta: dict = None, samples=None) -> None:
    """results.npz, results.csv (one row per rollout) and the spec copy."""
    files.write_npz(os.path.join(out_dir, "results.npz"), **arrays)
    header = ",".join(core.table_columns(spec, arrays))
    path = os.path.join(out_dir, "results.csv")
    step = 65536
    with files.atomic_path(path, suffix=".csv") as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(header + "\n")
            for a in range(0, spec.n, step):
                np.savetxt(f, core.table_rows(spec, arrays, a, min(spec.n, a + step)), delimiter=",", fmt="%.10g")
    if spec.text is not None:
        files.write_text(os.path.join(out_dir, "spec.toml"), spec.text)
    else:
        files.write_json(os.path.join(out_dir, "spec.json"), spec.resolved)


def dt_checks(spec: core.Spec, plans: list, devices: Optional[int] = None, samples=None) -> list:
    """Run the dt/2 check of core.dt_check_plan: the rollouts of every best cell once more with
    the step halved (core.half_step of their static group's Config), through batch.make_runner
    and batch.run_chunk as the sweep runs them, in one small batch per static group. With
    measurement noise each contiguous run of rows keeps its global rollout indices (the same
    noise as in the sweep). Returns the records (core.dt_check_record) for meta.json; a group
    whose halved step Config refuses gives records with ``skipped``. Every process calls this
    with the same plans (several processes: the runner spans them all)."""
    from .. import batch
    todo = [p for p in plans or () if p.get("rows")]
    if not todo:
        return [core.dt_check_record(p) for p in plans or ()]
    rows = np.unique(np.concatenate([np.asarray(p["rows"], np.int64) for p in todo]))
    size = spec.group_size
    outputs, skipped, dt_half = {}, {}, {}
    for g in np.unique(rows // size):
        mine = rows[rows // size == g]
        try:
            cfg = core.half_step(spec.groups[int(g)])
        except ValueError as err:
            skipped[int(g)] = f"dt/2 is not a valid step: {messages.one_line(err)}"
            continue
        dt_half[int(g)] = cfg.step
        # without noise the rollout index changes nothing: one segment; with it, contiguous runs
        cuts = np.flatnonzero(np.diff(mine) != 1) + 1 if cfg.sensor_noise else []
        segments = np.split(mine, cuts)
        n_dev = batch.device_mesh(devices).size
        runner = batch.make_runner(cfg, spec.swept, core.even_chunk(max(map(len, segments)), None, n_dev,
                                                                     batch.DEFAULT_CHUNK), devices)
        base = core.base_params(spec)
        for seg in segments:
            for a in range(0, len(seg), runner.rows):
                part = seg[a:a + runner.rows]
                out = batch.run_chunk(runner, core.values_at(spec, part, samples), base, int(part[0]))
                for r, k in enumerate(part):
                    outputs[int(k)] = {name: v[r] for name, v in out.items()}
    records = []
    for p in plans:
        if not p.get("rows"):
            records.append(core.dt_check_record(p))
            continue
        groups = {int(r) // size for r in p["rows"]}
        why = next((skipped[g] for g in sorted(groups) if g in skipped), None)
        if why is not None:
            records.append(core.dt_check_record(p, skipped=why))
            continue
        names = outputs[int(p["rows"][0])].keys()
        out = {name: np.array([outputs[int(r)][name] for r in p["rows"]]) for name in names}
        records.append(core.dt_check_record(p, out, dt_half=dt_half[min(groups)]))
    return records


def write_heatmaps(spec: core.Spec, out_dir: str, arrays: dict, sensitivity: bool = False,
                   checks: Optional[list] = None, note=None) -> list:
    """One PNG per [[heatmap]] (and, with sensitivities, one per heatmap and grid parameter);
    ``checks``: the dt/2 records (dt_checks), whose moves the best cells' titles name; ``note``:
    called with a line before each figure is drawn (progress), or None."""
    from . import plots
    paths = []
    by_name = {c["heatmap"]: c for c in checks or ()}
    todo = [(h, stem, names) for h in spec.heatmaps for stem, names in core.heatmap_outputs(spec, h, sensitivity)]
    for i, (h, stem, names) in enumerate(todo):
        kw = dict(core.heatmap_axes(spec, h["x"], h["y"]), title=core.heatmap_title(spec, h))
        if note:
            note(f"drawing {stem}.png ({i + 1} of {len(todo)})")
        path = os.path.join(out_dir, stem + ".png")
        panels = core.heatmap_panels(spec, arrays, h, names, check=by_name.get(h["name"]))
        files.save_figure(plots.sweep_heatmaps(panels, **kw), path)
        paths.append(path)
    return paths


def figs_8_9(out_dir: str, *, T: Optional[float] = None, dt: Optional[float] = None,
             progress: bool = False, devices: Optional[int] = None, chunk: Optional[int] = None,
             sweep_dir: Optional[str] = None) -> dict:
    """Run the shipped fig8_9.toml and write fig08.png (alpha_max) and fig09.png (e_rms, e_ss_rms, e_max).

    Args:
      out_dir: where fig08.png and fig09.png go.
      T, dt: override the spec's horizon and step.
      sweep_dir: where the sweep's own files go (default out_dir/sweep_fig8_9).
    Returns:
      {'fig08': path, 'fig09': path, 'result': SweepResult}.
    """
    from . import plots
    spec = load_spec(spec_path("fig8_9.toml"), T=T, dt=dt)
    files.ensure_dir(out_dir)
    res = run_spec(spec, sweep_dir or os.path.join(out_dir, "sweep_fig8_9"), devices=devices,
                   chunk=chunk, progress=progress)
    # each panel as the spec's [[heatmap]] of its metric draws it (its mark of the paper's gains,
    # best cell, mask); a metric the spec has no heatmap of: the mean over nothing else
    plain = dict(x="k_a", y="k_b", reduce="mean", at={})
    by_metric = {h["metric"]: h for h in spec.heatmaps if (h["x"], h["y"]) == ("k_a", "k_b")}
    kw = core.heatmap_axes(spec, "k_a", "k_b")
    out = {"result": res}
    for fig, names, title in (("fig08", ["alpha_max"], r"Fig. 8: effect of $k_a$ and $k_b$ on max $\tilde\alpha$"),
                              ("fig09", ["e_rms", "e_ss_rms", "e_max"],
                               r"Fig. 9: effect of $k_a$ and $k_b$ on the tracking error")):
        checks = {c["heatmap"]: c for c in res.meta.get("dt_check") or ()}
        panels = [core.heatmap_panels(spec, res.arrays, h, [m], check=checks.get(h.get("name")))[0]
                  for m in names for h in [by_metric.get(m, dict(plain, metric=m))]]
        path = os.path.join(out_dir, f"{fig}.png")
        files.save_figure(plots.sweep_heatmaps(panels, title=f"{title}\n{core.heatmap_title(spec, plain)}", **kw),
                          path)
        out[fig] = path
    return out


# ---------------------------------------------------------------- the command

def _resume_hint(spec, out, devices, chunk, sensitivity, hardware, x32=False, launch=()) -> str:
    """What an interrupted sweep kept, and the exact command that finishes it (for several
    processes: this process's launch line with --resume; every process gets its own)."""
    import shlex
    folder = os.path.join(out, "chunks")
    kept = _n_chunks(out)
    if not kept:
        return "no chunk had finished: nothing kept"
    cmd = ["ukjax", "sweep", str(spec), "--out", str(out), "--resume"]
    if devices is not None:
        cmd += ["--devices", str(devices)]
    if chunk is not None:
        cmd += ["--chunk", str(chunk)]
    if x32:
        cmd += ["--x32"]
    if sensitivity:
        cmd += ["--sensitivity"]
    for k, v in hardware.items():
        if v is not None:
            cmd += ["--" + k.replace("_", "-"), str(v)]
    cmd += list(launch)
    return f"{kept} finished chunk{'s' if kept != 1 else ''} kept in {folder}; resume with: {shlex.join(cmd)}"


def run(spec, out, resume=False, devices=None, chunk=None, x32=False, sensitivity=False,
        no_progress=False, control_period=None, delay=None, saturation=None, anti_windup=None,
        overwrite=False, distributed=False, coordinator=None, num_processes=None, process_id=None,
        init_timeout=None, system=None, shard=None):
    """``ukjax sweep SPEC.toml --out DIR [--resume] [--devices N] [--chunk N] [--x32] [--sensitivity]
    [--control-period S] [--delay N] [--saturation hard|smooth] [--anti-windup none|freeze]
    [--distributed [--coordinator HOST:PORT --num-processes N --process-id I] [--init-timeout S]]``.

    x32 is applied by cli.py before JAX starts (accepted here so that every flag can be passed).
    The hardware flags override the spec's [sweep] keys of the same names (None: not given);
    system (--system) names the spec's system (a spec's own [sweep] system must agree).
    overwrite: replace another run's outputs in out (only the files ukjax writes).
    distributed: one of several processes running this same command (app/distributed.py);
    devices then counts the devices of each process.
    Returns None (exit 0); user errors raise ValueError or OSError with a one-line message,
    before any warning and any compute (on every process alike). SIGTERM stops the sweep like
    Ctrl-C (finished chunks kept, the resume command printed; exit 143).
    """
    from . import distributed as dist
    from .progress import wanted  # a bar on a terminal only

    hardware = {"control_period": control_period, "delay": delay, "saturation": saturation,
                "anti_windup": anti_windup, "system": system}
    if shard is not None:  # issue 34: a part of the grid (app/shard.py)
        from . import shard as _shard
        shard = _shard.parse(shard)
        if distributed:
            _shard.check(None, shard, [None] * shard[1], several=True)
    dist.check_flags(distributed, coordinator, num_processes, process_id, init_timeout)
    _check_flags(resume, overwrite, chunk, control_period)
    launch = dist.launch_flags(distributed, coordinator, num_processes, process_id, init_timeout)
    if shard is not None:
        launch = list(launch) + ["--shard", f"{shard[0]}/{shard[1]}"]

    def hint():
        return _resume_hint(spec, out, devices, chunk, sensitivity, hardware, x32, launch)

    try:
        with dist.on_sigterm(distributed):
            if distributed:
                dist.initialize(CMD, coordinator, num_processes, process_id, init_timeout=init_timeout)
            writer = dist.process_index() == 0
            err = parsed = None
            try:
                parsed = load_spec(spec, hardware=hardware,
                                   budget=sweep_budget(out, sensitivity, 4 if x32 else 8) if writer else None)
                if chunk is not None:
                    core.even_chunk(1, chunk, 1, 1)  # validate before anything is created
                if devices is not None:
                    from .. import batch
                    batch.device_mesh(devices)
            except ValueError as e:
                err = ValueError(_flag_words(str(e)))
            dist.settle(err)
            res = run_spec(parsed, out, resume=resume, devices=devices, chunk=chunk, sensitivity=sensitivity,
                           progress=wanted(no_progress), log=lambda msg: messages.info(f"ukjax {CMD}: {msg}"),
                           warn=lambda msg: messages.warn(CMD, msg), overwrite=overwrite, shard=shard)
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM (Terminated)
        raise type(err)(hint()) from None
    except dist.PeerLost as err:
        dist.abandon(f"ukjax {CMD}: error: {err}; {hint()}")
    if not writer:
        return None
    if shard is not None:
        m = res.meta
        print(f"shard {shard[0]}/{shard[1]}: chunks {m['chunks'][0]}..{m['chunks'][1] - 1} of {m['n_chunks']} "
              f"(rollouts {m['rows'][0]}..{m['rows'][1] - 1}; {m['computed_rollouts']} run) in {m['wall_s']:.1f} s; "
              f"wrote {out}; join the {shard[1]} shards with: ukjax merge DIR... --out DIR")
        return None
    m = res.meta
    rate_s = _rate(m["rollout_steps_per_s"])
    chat = "".join(f", {m[f'n_{f}']} {f}" for f in ("lost", "chattering") if m.get(f"n_{f}"))
    procs = f" on {m['processes']} processes" if m["processes"] > 1 else ""
    print(f"{m['rollouts']} rollouts ({m['computed_rollouts']} run, {m['n_diverged']} diverged{chat}) "
          f"x {m['n_steps']} steps in {m['wall_s']:.1f} s wall: {rate_s} "
          f"({m['n_devices']} {m['platform']} devices{procs} x chunk {m['chunk']}, {m['dtype']}); wrote {out}")
    return None


#: the largest --chunk taken (rollouts per device per chunk): far above what a device holds
MAX_CHUNK = 2 ** 24


def _check_flags(resume, overwrite, chunk, control_period) -> None:
    """The flags the spec does not check, refused in one line before anything starts."""
    if resume and overwrite:
        raise ValueError("--resume keeps a folder's finished chunks and --overwrite removes them: give one of the two")
    if chunk is not None and chunk > MAX_CHUNK:
        raise ValueError(f"--chunk must be at most {MAX_CHUNK} rollouts per device, got {chunk}")
    if control_period is not None and not (math.isfinite(control_period) and control_period >= 0):
        raise ValueError(f"--control-period must be a finite number of seconds >= 0, got {control_period}")


def _flag_words(msg: str) -> str:
    """The core names its parameters; on the command line chunk and devices are flags."""
    for name in ("chunk", "devices"):
        if msg.startswith(f"{name} must"):
            return f"--{msg}"
    return msg
