"""Sweeps as job arrays (issue 34): ``ukjax sweep SPEC --out DIR --shard I/N``.

A sweep's rollouts are cut into chunks (app/sweep.chunk_ranges: ``rows`` rollouts each, cut at
the static groups); shard I of N runs the chunks [floor((I-1) C / N), floor(I C / N)) of the C
chunks, a contiguous block, the same for any machine with the same chunk rows (the same --chunk
and device count). Its folder holds chunks/ (those chunks, as a sweep writes them: global start,
stop, fingerprint and checksum in each), the spec copy and shard.json (written last: a folder
without it holds no finished shard). A shard can be run again alone (--resume keeps its
finished chunks). ``ukjax merge`` (app/merge.py) joins the N folders into one sweep folder.

Each chunk is computed exactly as in one uninterrupted run of the same layout (the same
runner shape, the same rows, the same global rollout indices for the measurement noise), so
the merged results are those of that run, bit for bit.
"""
from __future__ import annotations

import os
import re

from .. import sweep as core
from . import files

NAME = "shard.json"
_SHARD_RE = re.compile(r"\s*(\d{1,9})\s*/\s*(\d{1,9})\s*")


def parse(text) -> tuple:
    """'I/N' -> (I, N), 1 <= I <= N; ValueError (one line) for anything else ('3/2', '0/0', 'a/b')."""
    if isinstance(text, tuple):
        i, n = text
    else:
        m = _SHARD_RE.fullmatch(str(text))
        if not m:
            raise ValueError(f"--shard must be I/N (whole numbers, 1 <= I <= N; SLURM: "
                             f"--shard $SLURM_ARRAY_TASK_ID/N with --array=1-N), got {text!r}")
        i, n = int(m.group(1)), int(m.group(2))
    if n < 1 or not 1 <= i <= n:
        raise ValueError(f"--shard {i}/{n}: I must be from 1 to N (N >= 1)")
    return int(i), int(n)


def chunk_block(shard: tuple, n_chunks: int) -> range:
    """The chunk indices of shard (I, N) among n_chunks: a contiguous block; the N blocks cover
    every chunk exactly once."""
    i, n = shard
    return range((i - 1) * n_chunks // n, i * n_chunks // n)


def skipped(shard: tuple, n_chunks: int) -> list:
    """The chunk indices the shard does not run."""
    mine = chunk_block(shard, n_chunks)
    return [k for k in range(n_chunks) if k not in mine]


def check(spec: core.Spec, shard: tuple, ranges: list, several: bool = False) -> None:
    """Refuse (ValueError, one line) a shard that cannot be run: more shards than chunks, or
    several processes (a shard is one job of an array; --distributed is the other way)."""
    i, n = shard
    if several:
        raise ValueError("--shard and --distributed do not go together: a shard is one task of a job "
                         "array, alone; --distributed is one job over several processes")
    if n > len(ranges):
        raise ValueError(f"--shard {i}/{n}: the sweep has {len(ranges)} chunk{'s' if len(ranges) != 1 else ''} "
                         f"({spec.n} rollouts); use at most {len(ranges)} shards, or a smaller --chunk")


def lock_fingerprint(fp: str, shard: tuple) -> str:
    """The fingerprint a shard's folder marker records (one folder, one shard)."""
    return f"{fp}-shard-{shard[0]}-of-{shard[1]}"


def output_names(spec: core.Spec) -> list:
    return ["spec.toml" if spec.text is not None else "spec.json", "chunks", NAME]


def finish(spec, out_dir, folder, fp, writer, plan, ranges, *, sensitivity, computed, wall, run_s, versions):
    """After a shard's chunks (``ranges``: the sweep's chunk layout): the spec copy and
    shard.json (last), the folder marked complete. Returns shard.json's content."""
    from . import distributed as dist
    rows = plan["rows"]
    shard = plan["shard"]
    block = chunk_block(shard, len(ranges))
    info = {"shard": list(shard), "fingerprint": fp, "spec": spec.resolved, "sensitivity": bool(sensitivity),
            "dtype": core.dtype_name(), "versions": versions, "n": spec.n, "chunk_rows": rows,
            "n_chunks": len(ranges), "chunks": [block.start, block.stop],
            "rows": [ranges[block.start][0], ranges[block.stop - 1][1]],
            "computed_rollouts": computed, "wall_s": wall, "run_s": run_s}
    err = None
    if writer:
        try:
            if spec.text is not None:
                files.write_text(os.path.join(out_dir, "spec.toml"), spec.text)
            else:
                files.write_json(os.path.join(out_dir, "spec.json"), spec.resolved)
            files.write_json(os.path.join(out_dir, NAME), info)  # last: marks a finished shard
            folder.finish(output_names(spec))
        except (ValueError, OSError) as e:
            err = e
    dist.settle(err)
    return info
