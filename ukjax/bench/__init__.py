"""`ukjax bench`: the benchmark harness, shipped with the package.

  harness.py  the driver: agreement check, scaling, gradient cost, whole-process sweep; writes
              results.json, RESULTS.md and scaling.png (ukjax.app.files, ukjax.app.plots).
  runner.py   the worker process, one implementation per process (`python -m ukjax.bench.runner`).
  peers.py    the peers (NumPy, numba prange, scipy solve_ivp): the closed loop written again
              without ukjax; it imports nothing from ukjax.

The measured record of the reference machine stays in the repository's benchmarks/ folder.
numba and scipy come with the optional extra: pip install 'ukjax[bench]'.
"""
from .harness import EXTRA_HINT, Worker, host_devices, require_extra, run, run_bench, run_bench_cli

__all__ = ["EXTRA_HINT", "Worker", "host_devices", "require_extra", "run", "run_bench", "run_bench_cli"]
