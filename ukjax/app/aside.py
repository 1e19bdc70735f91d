"""Figures drawn in a second process while this one computes (``ukjax reproduce``).

matplotlib holds Python's GIL while it lays out and renders a figure, so a thread cannot draw
beside the simulations (tried in issue 12's tenth round: no gain); a process can. ``Drawer`` runs
jobs, module-level functions of picklable arguments that write their own files (as
report.draw_rollout_figures does, through files.save_figure: atomic, the user's umask), in one
worker process, in the order given. Measured on the 2-core machine (benchmarks/RESULTS.md,
eleventh round): a warm ``ukjax reproduce`` 9.0-11.1 s against 11.4-12.5 s (median 9.5 against
12.1 s), a first one 22.0-23.5 s against 23.9-24.9 s, every figure the same bytes.

The worker is spawned, not forked (JAX's threads make a fork unsafe), when the Drawer is entered,
so that its start (Python, matplotlib: about a second of the other core) overlaps the caller's
work. Jobs go to it through a pipe, sent by a thread of this process (a job's arguments, a few
MiB of records, never block the caller). Leaving the ``with`` block waits for every job and
raises the first job's own exception; leaving it by an exception (Ctrl-C included: the worker
ignores SIGINT, the caller decides) stops the worker at once, so nothing is written after the
caller cleans up. A worker that dies (killed, say for memory) costs nothing but time: its jobs
not done run in this process. If this process dies, the worker reads the end of its pipe and
exits. With ``inline``, on a one-core machine, or where no process can be started, each job runs
in this process when it is submitted: the same files either way.

Spawning imports the caller's ``__main__`` module in the worker (multiprocessing's rule), which
runs a script's top level again unless it is guarded. So only the CLI uses a process, and only
when ``safe_main()``: its ``__main__`` is the ``ukjax`` script, pytest, or none (``python -c``);
the library functions draw in their own process unless given a Drawer.
"""
from __future__ import annotations

import os
import queue
import threading
from typing import Callable


#: scripts whose ``__main__`` a spawned worker may import: the console scripts (guarded by
#: ``if __name__ == "__main__"``, as pip writes them) of ukjax and pytest
SAFE_MAINS = ("ukjax", "pytest", "py.test")


def safe_main(main=None) -> bool:
    """Whether a spawned worker may import this process's ``__main__`` (default: sys.modules')."""
    import sys
    main = sys.modules.get("__main__") if main is None else main
    spec = getattr(main, "__spec__", None)
    if spec is not None:  # run with -m: the worker imports the module by name
        return spec.name.split(".")[0] in SAFE_MAINS
    path = getattr(main, "__file__", None)
    if path is None:  # python -c, an interactive session, an embedding: nothing is imported
        return True
    name = os.path.basename(path)
    for suffix in (".exe", "-script.py", "-script.pyw"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    return name in SAFE_MAINS


class Drawer:
    """Run figure jobs in a second process (see the module docstring); a context manager."""

    def __init__(self, inline: bool = False):
        self.inline = inline or (os.cpu_count() or 1) < 2
        self._proc = None
        self._pending = []  # jobs sent, in order, whose result has not been read

    def __enter__(self) -> "Drawer":
        if not self.inline:
            try:
                import multiprocessing
                ctx = multiprocessing.get_context("spawn")
                jobs_r, self._jobs_w = ctx.Pipe(duplex=False)
                self._results_r, results_w = ctx.Pipe(duplex=False)
                self._proc = ctx.Process(target=_serve, args=(jobs_r, results_w), name="ukjax-drawer", daemon=True)
                self._proc.start()
                jobs_r.close()
                results_w.close()
            except (OSError, ValueError, ImportError, RuntimeError):
                self._proc = None
                return self
            self._outbox = queue.Queue()
            self._sender = threading.Thread(target=self._send, name="ukjax-drawer-send", daemon=True)
            self._sender.start()
        return self

    @property
    def in_process(self) -> bool:
        """Whether jobs run in this process (no worker)."""
        return self._proc is None

    def submit(self, fn: Callable, *args) -> None:
        """Run fn(*args) in the worker (here, at once, without one)."""
        if self._proc is None:
            fn(*args)
            return
        self._pending.append((fn, args))
        self._outbox.put((fn, args))

    def _send(self) -> None:
        while True:
            job = self._outbox.get()
            if job is None:
                return
            try:
                self._jobs_w.send(job)
            except Exception:  # the worker is gone, or a job does not pickle: closing the pipe
                self._jobs_w.close()  # ends the worker after what it has; wait() draws the rest here
                return

    def wait(self) -> None:
        """Wait for every job submitted so far; raise the first job's own exception."""
        pending, self._pending = self._pending, []
        for i, (fn, args) in enumerate(pending):
            try:
                status, err = self._results_r.recv()
            except (EOFError, OSError):  # the worker died, not the jobs: draw the rest here
                for fn2, args2 in pending[i:]:
                    fn2(*args2)
                return
            if status != "ok":
                raise err

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._proc is None:
            return False
        graceful = False
        try:
            if exc_type is None:
                self.wait()
                graceful = True
        finally:
            self._stop(graceful)
        return False

    def _stop(self, graceful: bool) -> None:
        proc, self._proc = self._proc, None
        self._outbox.put(None)
        if graceful:  # every job is done: the worker leaves when its pipe closes
            self._sender.join()
            self._jobs_w.close()
            proc.join(10)
        if proc.is_alive():
            proc.terminate()
            proc.join(5)
        self._jobs_w.close()
        self._results_r.close()


def _serve(jobs, results) -> None:
    """The worker: import matplotlib, then run each job received; report ("ok", None) or
    ("error", exception) for each, in order, until the pipe closes."""
    import importlib
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the caller stops us
    importlib.import_module(f"{__package__}.plots")
    while True:
        try:
            fn, args = jobs.recv()
        except (EOFError, OSError):
            return
        try:
            fn(*args)
            out = ("ok", None)
        except BaseException as e:
            out = ("error", e)
        try:
            results.send(out)
        except Exception:  # an exception that does not pickle: its text
            results.send(("error", RuntimeError(f"{type(out[1]).__name__}: {out[1]}")))
