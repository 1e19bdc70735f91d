"""The `ukjax sweep` command: spec files, chunk files, resume, results files, heatmaps, Figs. 8-9.

The spec itself is parsed and validated by the core (ukjax/sweep.py); this module reads the
file, runs the chunks through batch.run_chunk with a progress bar (one Config per static group:
a grid over control_period or delay), and writes. Each finished
chunk is written atomically to DIR/chunks/, so an interrupted sweep keeps its work and
``--resume`` finishes it with results identical to an uninterrupted run.

Outputs in DIR: results.npz, results.csv, meta.json, one PNG per heatmap, a copy of the spec
(spec.toml, or spec.json for a spec given as a dict).

Library use: ``run_spec(spec_or_path, out_dir)`` returns a SweepResult (arrays as in
results.npz, meta as in meta.json, figure paths); ``figs_8_9(out_dir)`` runs the shipped
fig8_9.toml and writes fig08.png and fig09.png (``ukjax reproduce``); ``spec_path(name)`` finds
a shipped spec; ``run(...)`` is the command.
"""
from __future__ import annotations

import math
import os
import platform
import sys
import time
from typing import NamedTuple, Optional

import numpy as np

from .. import specs
from .. import sweep as core
from . import files, messages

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
    """The text of a spec file; a bare name that is not a file here is looked up among the shipped specs."""
    p = str(path)
    if not os.path.exists(p) and os.path.basename(p) == p and p.endswith(".toml"):
        try:
            p = spec_path(p)
        except ValueError:
            pass  # report the name as given
    try:
        with open(p, "rb") as f:
            raw = f.read()
    except OSError as err:
        raise ValueError(f"cannot read spec {str(path)!r}: {err.strerror or err}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"spec {str(path)!r} is not valid TOML: {err}") from None


def load_spec(spec, T: Optional[float] = None, dt: Optional[float] = None,
              hardware: Optional[dict] = None) -> core.Spec:
    """A validated Spec from a TOML file path, a dict of the same tables, or a Spec (returned as is).

    Args:
      T, dt: override [sweep] T and dt (used by ``ukjax reproduce``).
      hardware: {control_period, delay, saturation, anti_windup} overriding [sweep] (the
        command's flags; None values are ignored).
    Raises:
      ValueError: one line naming the problem.
    """
    if isinstance(spec, core.Spec):
        return spec
    if isinstance(spec, dict):
        return core.parse_spec(spec, T=T, dt=dt, hardware=hardware)
    return core.parse_toml(read_spec_text(spec), source=f"spec {str(spec)!r}", T=T, dt=dt, hardware=hardware)


# ---------------------------------------------------------------- chunk files and resume

def _chunk_file(out_dir, i):
    return os.path.join(out_dir, "chunks", f"chunk_{i:06d}.npz")


def _load_npz(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _read_state(out_dir):
    import json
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


def assemble(spec: core.Spec, out_dir: str, n_chunks: int, rows: int, samples=None) -> dict:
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


def run_spec(spec, out_dir: str, *, resume: bool = False, devices: Optional[int] = None,
             chunk: Optional[int] = None, sensitivity: bool = False, progress: bool = True,
             T: Optional[float] = None, dt: Optional[float] = None, log=None,
             hardware: Optional[dict] = None) -> SweepResult:
    """Run a sweep spec and write results.npz, results.csv, meta.json, heatmaps and the spec copy.

    Args:
      spec: TOML path, dict, or a Spec from ``load_spec`` / ``core.parse_spec``.
      out_dir: output folder (created).
      resume: skip the chunks already in out_dir/chunks (same spec required).
      devices, chunk: devices to shard over and rollouts per device per chunk (batch.py).
      sensitivity: also d metric / d grid parameter at every point (forward mode).
      progress: tqdm bar on stderr.
      T, dt: override the spec's horizon and step.
      log: callable for one-line messages (default: none).
      hardware: {control_period, delay, saturation, anti_windup} overriding the spec's [sweep].
    Returns:
      SweepResult(spec, arrays, meta, figures).
    """
    import jax
    from .. import batch

    t_start = time.perf_counter()
    spec = load_spec(spec, T=T, dt=dt, hardware=hardware)
    n_dev = batch.device_mesh(devices).size
    chunk = core.even_chunk(spec.group_size, chunk, n_dev, batch.DEFAULT_CHUNK)
    files.check_writable(out_dir)
    fp = core.fingerprint(spec, sensitivity)
    state = _read_state(out_dir) if resume else None
    if state is not None and state.get("fingerprint") != fp:
        raise ValueError(f"--resume: {out_dir!r} holds a sweep of a different spec, precision or "
                         "--sensitivity setting; use another --out")
    wrt = core.sensitivity_params(spec) if sensitivity else ()
    runner = batch.make_runner(spec.cfg, spec.swept, chunk, devices, wrt)
    rows = int(state["chunk_rows"]) if state is not None else runner.rows
    if rows != runner.rows:  # a resumed run keeps the chunk boundaries (and shapes) of the first
        chunk = math.ceil(rows / n_dev)
        runner = batch.make_runner(spec.cfg, spec.swept, chunk, devices, wrt)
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
    n, samples = spec.n, core.sample_random(spec.random) if spec.random else None
    ranges = chunk_ranges(spec, rows)
    n_chunks = len(ranges)
    done = {i for i, (a, z) in enumerate(ranges) if resume and _chunk_done(out_dir, i, fp, a, z)}
    if done and log:
        log(f"resuming: {len(done)} of {n_chunks} chunks already done")
    t_run = time.perf_counter()
    computed, first = 0, None  # first: (rollouts, seconds) of the first chunk run (it compiles)
    bar = _Bar(sum(z - a for i, (a, z) in enumerate(ranges) if i not in done), progress)
    base = core.base_params(spec)
    size = spec.group_size
    try:
        for i, (start, stop) in enumerate(ranges):
            if i in done:
                continue
            # one Config (and compile) per static group; the chunk's rows are its global
            # rollout indices, which key the measurement noise
            cfg_g = spec.groups[start // size]
            run_g = runner if cfg_g == spec.cfg else batch.make_runner(cfg_g, spec.swept, chunk, devices, wrt)
            outputs = batch.run_chunk(run_g, core.row_values(spec, start, stop, samples), base, start)
            computed += stop - start
            bar.update(stop - start)
            if first is None:
                first = (computed, time.perf_counter() - t_run)
            if writer:
                extra = {"__fingerprint": np.array(fp), "__start": np.array(start), "__stop": np.array(stop)}
                files.write_npz(_chunk_file(out_dir, i), **outputs, **extra)
    finally:
        bar.close()
    run_s = time.perf_counter() - t_run
    # on several hosts every process runs every chunk; process 0 alone writes and reads files
    arrays = assemble(spec, out_dir, n_chunks, rows, samples) if writer else {}
    wall = time.perf_counter() - t_start
    steps = computed * spec.cfg.n_steps
    meta = {
        "spec": spec.resolved, "fingerprint": fp,
        "versions": _versions(), "dtype": core.dtype_name(),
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
        "n_chattering": (int(np.count_nonzero(arrays["chattering"])) if writer and "chattering" in arrays
                         else None),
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


def write_heatmaps(spec: core.Spec, out_dir: str, arrays: dict, sensitivity: bool = False) -> list:
    """One PNG per [[heatmap]] (and, with sensitivities, one per heatmap and grid parameter)."""
    from . import plots
    paths = []
    for h in spec.heatmaps:
        kw = dict(core.heatmap_axes(spec, h["x"], h["y"]), title=core.heatmap_title(spec, h))
        for stem, names in core.heatmap_outputs(spec, h, sensitivity):
            path = os.path.join(out_dir, stem + ".png")
            files.save_figure(plots.sweep_heatmaps(core.heatmap_panels(spec, arrays, h, names), **kw), path)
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
    h = dict(x="k_a", y="k_b", reduce="mean", at={})
    kw = core.heatmap_axes(spec, "k_a", "k_b")
    out = {"result": res}
    for fig, names, title in (("fig08", ["alpha_max"], "Fig. 8: effect of k_a and k_b on max alpha"),
                              ("fig09", ["e_rms", "e_ss_rms", "e_max"], "Fig. 9: effect of k_a and k_b on the tracking error")):
        path = os.path.join(out_dir, f"{fig}.png")
        files.save_figure(plots.sweep_heatmaps(core.heatmap_panels(spec, res.arrays, h, names),
                                               title=f"{title}\n{core.heatmap_title(spec, h)}", **kw), path)
        out[fig] = path
    return out


# ---------------------------------------------------------------- the command

def run(spec, out, resume=False, devices=None, chunk=None, x32=False, sensitivity=False,
        no_progress=False, control_period=None, delay=None, saturation=None, anti_windup=None):
    """``ukjax sweep SPEC.toml --out DIR [--resume] [--devices N] [--chunk N] [--x32] [--sensitivity]
    [--control-period S] [--delay N] [--saturation hard|smooth] [--anti-windup none|freeze]``.

    x32 is applied by cli.py before JAX starts (accepted here so that every flag can be passed).
    The hardware flags override the spec's [sweep] keys of the same names (None: not given).
    Returns None (exit 0); user errors raise ValueError or OSError with a one-line message.
    """
    hardware = {"control_period": control_period, "delay": delay, "saturation": saturation,
                "anti_windup": anti_windup}
    try:
        parsed = load_spec(spec, hardware=hardware)
        if chunk is not None:
            core.even_chunk(1, chunk, 1, 1)  # validate before anything is created
        if devices is not None:
            from .. import batch
            batch.device_mesh(devices)
    except ValueError as err:
        raise ValueError(_flag_words(str(err))) from None
    for msg in parsed.warnings:
        messages.warn(CMD, msg)
    res = run_spec(parsed, out, resume=resume, devices=devices, chunk=chunk, sensitivity=sensitivity,
                   progress=not no_progress, log=lambda msg: messages.info(f"ukjax {CMD}: {msg}"))
    m = res.meta
    rate = m["rollout_steps_per_s"]
    rate_s = f"{rate / 1e6:.2f} M rollout-steps/s" if rate else "nothing left to run"
    chat = f", {m['n_chattering']} chattering" if m.get("n_chattering") else ""
    print(f"{m['rollouts']} rollouts ({m['computed_rollouts']} run, {m['n_diverged']} diverged{chat}) "
          f"x {m['n_steps']} steps in {m['wall_s']:.1f} s wall: {rate_s} "
          f"({m['n_devices']} {m['platform']} devices x chunk {m['chunk']}, {m['dtype']}); wrote {out}")
    return None


def _flag_words(msg: str) -> str:
    """The core names its parameters; on the command line chunk and devices are flags."""
    for name in ("chunk", "devices"):
        if msg.startswith(f"{name} must"):
            return f"--{msg}"
    return msg
