"""Messages of the shell: warnings and progress go to stderr, data to stdout."""
from __future__ import annotations

import sys


def warn(cmd: str, msg: str) -> None:
    """One warning line on stderr: ``ukjax CMD: warning: MSG``."""
    print(f"ukjax {cmd}: warning: {msg}", file=sys.stderr)


def info(msg: str) -> None:
    """One progress or status line on stderr (stdout stays clean for data)."""
    print(msg, file=sys.stderr, flush=True)
