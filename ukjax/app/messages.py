"""Messages of the shell: warnings and progress go to stderr, data to stdout."""
from __future__ import annotations

import re
import sys


def warn(cmd: str, msg: str) -> None:
    """One warning line on stderr: ``ukjax CMD: warning: MSG``."""
    print(f"ukjax {cmd}: warning: {msg}", file=sys.stderr)


def info(msg: str) -> None:
    """One progress or status line on stderr (stdout stays clean for data)."""
    print(msg, file=sys.stderr, flush=True)


def one_line(err: BaseException) -> str:
    """An error as one line: the first line of its text, else its type's name."""
    return (str(err).splitlines() or [""])[0] or type(err).__name__


_T_S_REFUSAL = re.compile(r"t_s must be smaller than T, got t_s=(?P<t_s>\S+), T=(?P<T>[^\s,;]+)")


def way_out(cmd: str, msg: str) -> str:
    """``msg`` with the way out appended, where a refusal has one the user can type: a run shorter
    than the settling time t_s (default 2 s) needs a smaller t_s, set where the command takes
    parameters (--set, a sweep's [fixed] table; reproduce takes none, so a longer --T)."""
    m = _T_S_REFUSAL.search(msg)
    if not m:
        return msg
    try:
        T = float(m.group("T"))
    except ValueError:
        return msg
    suggest = f"{T / 2:.3g}" if T > 0 else "a smaller value"
    if cmd in ("simulate", "tune", "bounds"):
        return f"{msg}: pass a smaller one with --set t_s={suggest} (or a longer --T)"
    if cmd == "sweep":
        return f"{msg}: give the spec's [fixed] table a smaller t_s (e.g. t_s = {suggest}), or a longer T"
    if cmd == "reproduce":
        return f"{msg}: reproduce keeps the paper's t_s = {m.group('t_s')} s, so give it a --T above {m.group('t_s')}"
    return msg
