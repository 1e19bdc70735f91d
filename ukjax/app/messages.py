"""Messages of the shell: warnings and progress go to stderr, data to stdout."""
from __future__ import annotations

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
