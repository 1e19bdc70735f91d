"""`ukjax bench`: the benchmark harness, shipped with the package.

  harness.py  the driver: agreement check, scaling, gradient cost, whole-process sweep; writes
              results.json, RESULTS.md and scaling.png (ukjax.app.files, ukjax.app.plots).
  runner.py   the worker process, one implementation per process (`python -m ukjax.bench.runner`).
  peers.py    the peers (NumPy, numba prange, scipy solve_ivp): the closed loop written again
              without ukjax; it imports nothing from ukjax.

The CLI's `bench` flags live in ukjax/cli.py like every command's; it calls harness.run. This
file imports nothing, so ``import ukjax.bench.peers`` loads the peers alone (no package cycle).
The measured record of the reference machine stays in the repository's benchmarks/ folder.
numba and scipy come with the optional extra: pip install 'ukjax[bench]'.
"""
