"""``ukjax merge DIR... --out DIR`` (issue 34): the shards of a job array into one sweep folder.

Every check comes first, before anything is written: each DIR holds a finished shard
(shard.json, app/shard.py), all of one sweep (the same fingerprint: spec, precision,
--sensitivity; the same chunk layout) and together each of the N shards exactly once (none
missing, none repeated), and every chunk of every shard is whole (zip CRC, the stored sha256
of its outputs, its global start and stop). Then the chunks are linked (or copied) into
DIR/chunks and the sweep is finished as a ``--resume`` finishes it (app/sweep.run_spec): no
rollout runs again but the dt/2 check of the best cells; results.npz, results.csv,
results.nc, the heatmaps, explore.html and meta.json are those of one uninterrupted run of the
same layout, bit for bit (the same chunks, assembled and written by the same code).
meta.json also lists the shards (``merged_from``).
"""
from __future__ import annotations

import json
import os
import shutil
import time

from . import dataset, files, messages
from . import shard as _shard

CMD = "merge"


def _read_info(d: str) -> dict:
    if not os.path.isdir(d):
        raise ValueError(f"{d!r} is not a folder")
    p = os.path.join(d, _shard.NAME)
    if not os.path.exists(p):
        raise ValueError(f"{d!r} holds no finished shard (no {_shard.NAME}); run its `ukjax sweep SPEC --out {d} "
                         "--shard I/N --resume` again")
    try:
        with open(p, "rb") as f:
            info = json.loads(f.read().decode("utf-8"))
        i, n = info["shard"]
        ok = (isinstance(info["fingerprint"], str) and isinstance(info["chunk_rows"], int)
              and isinstance(info["n_chunks"], int) and isinstance(info["spec"], dict)
              and all(isinstance(v, int) and not isinstance(v, bool) for v in (i, n, *info["chunks"])))
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        ok = False
    if not ok:
        raise ValueError(f"{p!r} is damaged (not a shard.json of ukjax sweep --shard)")
    return info


def check(dirs) -> tuple:
    """(spec, infos in shard order, layout ranges) of shards that merge; ValueError (one line) else."""
    from . import sweep as app_sweep
    if not dirs:
        raise ValueError("no shard folders given")
    infos = [dict(_read_info(str(d)), _dir=str(d)) for d in dirs]
    first = infos[0]
    for inf in infos[1:]:
        if inf["fingerprint"] != first["fingerprint"]:
            raise ValueError(f"{first['_dir']!r} and {inf['_dir']!r} hold shards of different sweeps "
                             f"(fingerprints {first['fingerprint']} and {inf['fingerprint']}: spec, precision or "
                             "--sensitivity)")
        if inf["shard"][1] != first["shard"][1]:
            raise ValueError(f"{first['_dir']!r} is one of {first['shard'][1]} shards, {inf['_dir']!r} one of "
                             f"{inf['shard'][1]}")
        if (inf["chunk_rows"], inf["n_chunks"]) != (first["chunk_rows"], first["n_chunks"]):
            raise ValueError(f"{first['_dir']!r} and {inf['_dir']!r} were run with different chunk layouts "
                             f"({first['chunk_rows']} and {inf['chunk_rows']} rollouts per chunk): give every "
                             "shard the same --chunk and --devices")
    n = first["shard"][1]
    seen = {}
    for inf in infos:
        i = inf["shard"][0]
        if not 1 <= i <= n:
            raise ValueError(f"{os.path.join(inf['_dir'], _shard.NAME)!r} is damaged (shard {i}/{n})")
        if i in seen:
            raise ValueError(f"shard {i}/{n} is given twice ({seen[i]!r} and {inf['_dir']!r})")
        seen[i] = inf["_dir"]
    missing = [i for i in range(1, n + 1) if i not in seen]
    if missing:
        raise ValueError(f"shard{'s' if len(missing) > 1 else ''} {', '.join(f'{i}/{n}' for i in missing)} "
                         f"{'are' if len(missing) > 1 else 'is'} missing (given: "
                         f"{', '.join(f'{i}/{n}' for i in sorted(seen))})")
    spec = dataset.spec_of_folder(first, first["_dir"])
    rows, fp = first["chunk_rows"], first["fingerprint"]
    ranges = app_sweep.chunk_ranges(spec, rows)
    if len(ranges) != first["n_chunks"]:
        raise ValueError(f"{os.path.join(first['_dir'], _shard.NAME)!r} is damaged (its chunk layout does not fit its spec)")
    infos.sort(key=lambda inf: inf["shard"][0])
    for inf in infos:
        block = _shard.chunk_block(tuple(inf["shard"]), len(ranges))
        where = f"shard {inf['shard'][0]}/{n} in {inf['_dir']!r}"
        if list(inf["chunks"]) != [block.start, block.stop]:
            raise ValueError(f"{where}: {_shard.NAME} is damaged (its chunks are not the shard's)")
        again = f"; run it again: ukjax sweep SPEC --out {inf['_dir']} --shard {inf['shard'][0]}/{n} --resume"
        for k in block:
            path = app_sweep._chunk_file(inf["_dir"], k)
            if not os.path.exists(path):
                raise ValueError(f"{where}: chunk file {os.path.basename(path)} is missing" + again)
            z, why = app_sweep._read_chunk(path)
            if z is None or (z["__fingerprint"], z["__start"], z["__stop"]) != (fp, *ranges[k]):
                raise ValueError(f"{where}: chunk file {os.path.basename(path)} is damaged "
                                 f"({why or 'another sweep or layout'})" + again)
    return spec, infos, ranges


def _link_or_copy(src: str, dst: str) -> None:
    with files.atomic_path(dst, suffix=".npz") as tmp:
        os.remove(tmp)
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)


def merge(dirs, out: str, *, overwrite: bool = False, devices=None, progress: bool = False, log=None, warn=None):
    """Join shard folders into the sweep folder ``out`` (see the module). Returns the SweepResult."""
    import jax
    from . import sweep as app_sweep
    t0 = time.perf_counter()
    spec, infos, ranges = check(dirs)
    real_out = os.path.realpath(out)
    for inf in infos:
        if os.path.realpath(inf["_dir"]) == real_out:
            raise ValueError(f"--out {out!r} is one of the shard folders; merge into another folder")
    fp, rows = infos[0]["fingerprint"], infos[0]["chunk_rows"]
    dtype, sensitivity = infos[0]["dtype"], bool(infos[0]["sensitivity"])
    if dtype not in ("float32", "float64"):
        raise ValueError(f"{os.path.join(infos[0]['_dir'], _shard.NAME)!r} is damaged (dtype {dtype!r})")
    jax.config.update("jax_enable_x64", dtype == "float64")  # the shards' precision (before any array)
    files.check_writable(out)
    for name in app_sweep.output_names(spec, sensitivity):
        files.check_name(out, name, "output name")
    with files.locked_output(out, app_sweep.CMD, fp, overwrite=overwrite,
                             other="a different spec, precision or --sensitivity setting") as folder:
        chunks = files.ensure_dir(os.path.join(out, "chunks"))
        for inf in infos:
            for k in _shard.chunk_block(tuple(inf["shard"]), len(ranges)):
                _link_or_copy(app_sweep._chunk_file(inf["_dir"], k), app_sweep._chunk_file(out, k))
        files.write_json(os.path.join(chunks, "state.json"), {"fingerprint": fp, "chunk_rows": rows, "n": spec.n})
        t_copy = time.perf_counter() - t0
        res = app_sweep.run_spec(spec, out, resume=True, held=folder, devices=devices, sensitivity=sensitivity,
                                 progress=progress, log=None, warn=warn)
        meta = dict(res.meta, merged_from=[{"dir": inf["_dir"], "shard": inf["shard"],
                                            "computed_rollouts": inf.get("computed_rollouts"),
                                            "wall_s": inf.get("wall_s")} for inf in infos],
                    merge_s=time.perf_counter() - t0, merge_check_copy_s=t_copy)
        files.write_json(os.path.join(out, "meta.json"), meta)
    if log:
        log(f"merged {len(infos)} shards ({spec.n} rollouts) in {meta['merge_s']:.1f} s")
    return res._replace(meta=meta)


def run(dirs, out, overwrite=False, devices=None, no_progress=False):
    """``ukjax merge DIR... --out DIR [--overwrite] [--devices N]``."""
    res = merge(list(dirs), out, overwrite=overwrite, devices=devices, progress=not no_progress,
                log=None, warn=lambda msg: messages.warn(CMD, msg))
    m = res.meta
    print(f"merged {len(m['merged_from'])} shards: {m['rollouts']} rollouts ({m['n_diverged']} diverged) "
          f"in {m['merge_s']:.1f} s; wrote {out}")
