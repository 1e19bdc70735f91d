"""Simulations side by side: groups of runs over two worker threads (`ukjax reproduce`'s Table 2
and its hardware section). A first run's simulations are mostly XLA compiles, which release
Python's lock, so two at a time keep both cores busy."""
from __future__ import annotations

import jax

from ..sim import simulate


def simulate_groups(groups, progress=None) -> dict:
    """{key: simulate(cfg, p)} for ``groups`` = [(what, [(key, cfg, p), ...]), ...].

    The groups run in two threads when this is the only process: on a first run each compiles
    its own programs while the other's compile or run, on two cores (a first `reproduce`'s
    simulations are mostly compiles). The jobs of one group run one after the other, so put the
    runs that share a program (a Config) in one group: it is compiled once. ``what`` (None: no
    line) goes to ``progress`` as its group starts. The results, and their order, are those of
    running the jobs one by one in the order given.
    """
    import threading
    lock = threading.Lock()

    def run(what, jobs):
        if progress and what:
            with lock:  # one line at a time (app/progress.py's counter)
                progress(what)
        return [(k, simulate(cfg, p)) for k, cfg, p in jobs]

    if jax.process_count() > 1 or len(groups) < 2:
        done = [run(what, jobs) for what, jobs in groups]
    else:  # two daemon workers taking the groups in order (Ctrl-C does not wait for them)
        import queue
        todo, done, errors = queue.SimpleQueue(), [None] * len(groups), []
        for i in range(len(groups)):
            todo.put(i)

        def worker():
            while not errors:
                try:
                    i = todo.get_nowait()
                except queue.Empty:
                    return
                try:
                    done[i] = run(*groups[i])
                except BaseException as e:  # raised below, in the caller's thread
                    errors.append(e)
        workers = [threading.Thread(target=worker, name=f"ukjax-sim-{j}", daemon=True) for j in range(2)]
        for t in workers:
            t.start()
        for t in workers:
            t.join()
        if errors:
            raise errors[0]
    return {k: res for pairs in done for k, res in pairs}
