"""Ctrl-C and SIGTERM in the shell: one line and the documented exit status, never half a file.

* ``handled()``: for the whole of a command (cli.main), SIGINT raises KeyboardInterrupt (exit
  130) and SIGTERM raises ``Terminated``, a KeyboardInterrupt (exit 143), so both unwind the
  same ``finally`` blocks (staging folders and temporary files removed, the folder lock
  released) and cli.main prints one line. The handlers in place before are put back after.
* ``deferred()``: a critical section (creating a temporary file and entering the ``try`` that
  removes it, the renames of a commit, the clean-up after a failure). A signal that arrives
  inside is held and raised when the section ends, so the section is never cut in two.
* ``checkpoint(stage)``: a test hook. With UKJAX_TEST_PAUSE=STAGE[:N] the N-th arrival (default
  the first) at STAGE creates the file UKJAX_TEST_PAUSE_FILE and waits there (at most
  UKJAX_TEST_PAUSE_S seconds, default 120), so that a test can send a signal at that exact
  point; without UKJAX_TEST_PAUSE it does nothing. The stages: ``start`` (flags parsed),
  ``locked`` (the output folder held), ``compute`` (before a command's compute: simulate's
  rollout, each chunk of a sweep, each tuning step), ``written`` (a file written under its
  temporary name, before the rename; STAGE:NAME pauses at the file NAME), ``commit`` (every
  output staged, before the renames).

Only the main thread can take signals; elsewhere (a library caller's thread) nothing changes.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

#: exit status after Ctrl-C (SIGINT) and SIGTERM: 128 + the signal's number, as a shell reports it
SIGINT_EXIT = 128 + signal.SIGINT
SIGTERM_EXIT = 128 + signal.SIGTERM
_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Terminated(KeyboardInterrupt):
    """SIGTERM: the run stops like an interruption (what a command keeps, it keeps); exit 143."""
    what = "terminated (SIGTERM)"
    exit_code = SIGTERM_EXIT


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _raise_for(signum, frame=None):
    if signum == signal.SIGTERM:
        raise Terminated()
    raise KeyboardInterrupt()


class handled:
    """Within the block, SIGINT raises KeyboardInterrupt and SIGTERM raises Terminated.

    A signal handler runs between any two bytecodes of the main thread, a finaliser's
    (``__del__``, a weakref callback) included, and there Python prints "Exception ignored in
    ..." with a traceback and drops the exception. So within the block such a dropped
    interruption is sent again (sys.unraisablehook), quietly, until it lands in the command's
    own code."""

    def __enter__(self):
        self.old, self.hook = {}, None
        if _main_thread():
            for s in _SIGNALS:
                try:
                    self.old[s] = signal.signal(s, _raise_for)
                except (ValueError, OSError):
                    pass
            if self.old:
                self.hook = sys.unraisablehook
                sys.unraisablehook = self._unraisable
        return self

    def _unraisable(self, u):
        if u.exc_type is not None and issubclass(u.exc_type, KeyboardInterrupt):
            # again in a moment, from another thread (raised here, it would be dropped again)
            t = threading.Timer(0.01, os.kill, (os.getpid(), signal.SIGTERM if issubclass(u.exc_type, Terminated)
                                                 else signal.SIGINT))
            t.daemon = True
            t.start()
            return
        self.hook(u)

    def __exit__(self, *exc):
        if self.hook is not None:
            sys.unraisablehook = self.hook
        for s, h in self.old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        return False


class deferred:
    """Within the block SIGINT and SIGTERM are held; the first one that came is raised (by the
    handler that was in place) when the block ends (``drop``: forgotten instead: the last words
    of a command already stopping). Nests."""

    def __init__(self, drop: bool = False):
        self.drop = drop

    def __enter__(self):
        self.old, self.pending = {}, []
        if _main_thread():
            for s in _SIGNALS:
                try:
                    self.old[s] = signal.signal(s, lambda signum, frame: self.pending.append(signum))
                except (ValueError, OSError):
                    pass
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        if self.pending and not self.drop:
            signum = self.pending[0]
            old = self.old.get(signum)
            if callable(old):
                old(signum, None)  # raises KeyboardInterrupt / Terminated, or holds it in an outer block
            elif old == signal.SIG_DFL:
                os.kill(os.getpid(), signum)  # what it would have done, a moment later
        return False


_arrivals: dict = {}


def checkpoint(stage: str, what: str | None = None) -> None:
    """The test hook (see the module's docstring): nothing unless UKJAX_TEST_PAUSE names ``stage``
    (STAGE, STAGE:N for its N-th arrival, or STAGE:WHAT for the arrival about WHAT: the file's
    name at ``written``)."""
    want = os.environ.get("UKJAX_TEST_PAUSE")
    if not want:
        return
    name, _, which = want.partition(":")
    if name != stage:
        return
    if which and not which.isdigit():
        if which != what:
            return
    else:
        _arrivals[stage] = _arrivals.get(stage, 0) + 1
        if _arrivals[stage] != (int(which) if which else 1):
            return
    marker = os.environ.get("UKJAX_TEST_PAUSE_FILE")
    if marker:
        with open(marker, "w", encoding="utf-8") as f:
            f.write(f"{os.getpid()} {stage}\n")
    deadline = time.monotonic() + float(os.environ.get("UKJAX_TEST_PAUSE_S", "120"))
    while time.monotonic() < deadline:
        time.sleep(0.02)
