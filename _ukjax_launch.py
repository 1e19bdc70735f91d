"""The ``ukjax`` command's first lines: its console script's entry point (pyproject.toml).

Loading ukjax (JAX, NumPy and their friends) takes about a second, before any of ukjax's own
code could catch a signal: Ctrl-C there would print Python's traceback (or an ImportError's,
when it lands in a C extension's start), and SIGTERM would end the process without a word.
This module lives outside the ukjax package, so that importing it loads nothing: it takes both
signals first, then loads ukjax.cli and runs it. A Ctrl-C or SIGTERM while ukjax loads (and
until ukjax.cli.main takes over, ukjax/app/signals.py) prints the same one line and exits with
the same status (130, 143) as one later; nothing has been written by then. ``python -m _ukjax_launch ...``
is the ``ukjax`` command.
"""
import os
import re
import signal
import sys


def _early(signum, frame):
    """Ctrl-C or SIGTERM before ukjax.cli handles signals: nothing is written yet, so stop now.
    (Raising KeyboardInterrupt instead could land inside a C extension's initialisation, which
    turns it into an ImportError with a traceback.)"""
    word = sys.argv[1] if len(sys.argv) > 1 and re.fullmatch(r"[a-z]{2,20}", sys.argv[1]) else ""
    what = "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted"
    os.write(2, f"ukjax{' ' + word if word else ''}: {what}\n".encode())
    os._exit(128 + signum)


def entry():
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _early)
    from ukjax.cli import entry as run
    run()


if __name__ == "__main__":
    entry()
