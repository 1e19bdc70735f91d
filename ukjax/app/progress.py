"""Progress lines for long commands: one line per stage on stderr, only on a terminal.

stdout stays clean for data. Quiet with ``--no-progress`` or when stderr is not a terminal (as
pip and tqdm users expect).
"""
from __future__ import annotations

import sys
import time

from . import messages


def wanted(no_progress: bool = False, stream=None) -> bool:
    """Progress is shown unless --no-progress, and only when the stream (stderr) is a terminal."""
    stream = sys.stderr if stream is None else stream
    if no_progress:
        return False
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def stages(cmd: str, total: int, enabled: bool = True):
    """A callback ``stage(what)`` that prints ``ukjax CMD: [i/total] what (12.3 s)`` on stderr.

    The time is the elapsed time since the callback was made, at the start of the stage. Returns
    None when not enabled, so callers can write ``if progress: progress("...")``.
    """
    if not enabled:
        return None
    t0 = time.perf_counter()
    count = [0]

    def stage(what: str) -> None:
        count[0] += 1
        messages.info(f"ukjax {cmd}: [{count[0]}/{total}] {what} ({time.perf_counter() - t0:.1f} s)")
    return stage


def tqdm_bar(total: int, desc: str, unit: str, enabled: bool = True, **kw):
    """A tqdm bar on stderr when enabled and stderr is a terminal (and tqdm is installed), else None."""
    if not (enabled and sys.stderr.isatty()):
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, **kw)
