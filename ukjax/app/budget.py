"""Estimates of a command's memory and disk before anything runs; refusals of what cannot fit.

No JAX, no core imports: the commands pass the sizes they know (steps, records, rollouts,
outputs) and get one-line refusals (ValueError) naming the estimate and what the machine has.

Estimates are deliberately simple upper-ish bounds (what the arrays hold, times the copies the
run makes of them); they refuse what cannot fit, not what is merely slow.
``UKJAX_MEMORY_BYTES`` (env) overrides the available memory, for tests and shared machines.
"""
from __future__ import annotations

import os
import shutil

#: the step counter of a rollout is int32 (integrate.Carry.k)
MAX_STEPS = 2 ** 31 - 1
#: what one recorded sample holds (sim.Record: t, q, q_dot, alpha (up to 3), U, e, ref)
RECORD_FLOATS = 17
#: copies of the record a simulate run makes: scan output, the final concatenation, the host copy
RECORD_COPIES = 3
#: bounds --check and report: the rollout records every step, then Sigma on 4 N_SIGMA + 1 phase
#: points per step; measured about 2.5 kB per step in float64 (bounds --T 1e5: 254 GB)
BOUNDS_BYTES_PER_STEP = 2600
#: a sweep's results: the flat arrays, the results.npz write and the CSV block (bytes per value)
SWEEP_MEMORY_COPIES = 2
CSV_BYTES_PER_VALUE = 18


def fmt_bytes(n: float) -> str:
    for unit, k in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{int(n)} B"


def available_memory() -> int:
    """Bytes of memory available to a new allocation (MemAvailable; UKJAX_MEMORY_BYTES overrides)."""
    env = os.environ.get("UKJAX_MEMORY_BYTES")
    if env:
        try:
            return int(float(env))
        except ValueError:
            pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 1 << 62  # unknown: do not refuse


def free_disk(path: str) -> int:
    """Free bytes on the file system that holds (or will hold) ``path``."""
    p = os.path.abspath(path)
    while not os.path.exists(p):
        p = os.path.dirname(p)
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return 1 << 62


def check(what: str, memory: float = 0.0, disk: float = 0.0, path: str | None = None,
          hint: str = "") -> None:
    """Raise ValueError (one line) when ``memory`` bytes exceed the available memory or ``disk``
    bytes the free disk at ``path``."""
    have = available_memory()
    if memory > have:
        raise ValueError(f"{what} needs about {fmt_bytes(memory)} of memory, and {fmt_bytes(have)} is "
                         f"available{'; ' + hint if hint else ''}")
    if disk and path is not None:
        free = free_disk(path)
        if disk > free:
            raise ValueError(f"{what} writes about {fmt_bytes(disk)}, and {path!r} has {fmt_bytes(free)} "
                             f"free{'; ' + hint if hint else ''}")


def check_steps(n_steps: int, what: str = "the run") -> None:
    """A rollout's steps must fit the int32 step counter."""
    if n_steps > MAX_STEPS:
        raise ValueError(f"{what} has {n_steps:.3g} steps, more than one rollout can count "
                         f"({MAX_STEPS:.3g}); raise --dt or shorten --T")


def simulate_bytes(n_steps: int, record_every: int, itemsize: int = 8) -> int:
    """Memory of one recorded rollout: the record's samples times its copies."""
    if not record_every:
        return 0
    samples = n_steps // record_every + 2
    return samples * RECORD_FLOATS * itemsize * RECORD_COPIES


def bounds_bytes(n_steps: int, check_rollout: bool = True) -> int:
    """Memory of ``ukjax bounds`` (its rollout records every step)."""
    return (n_steps + 1) * BOUNDS_BYTES_PER_STEP


def sweep_bytes(n_rollouts: int, n_outputs: int, n_columns: int, itemsize: int = 8) -> tuple:
    """(memory, disk) of a sweep's results: the flat outputs held while assembling and writing
    (plus a CSV block), and on disk the chunks, results.npz and results.csv."""
    values = n_rollouts * n_outputs * itemsize
    memory = values * SWEEP_MEMORY_COPIES  # the CSV is written in blocks of 65536 rows
    disk = 2 * values + n_rollouts * n_columns * CSV_BYTES_PER_VALUE
    return memory, disk
