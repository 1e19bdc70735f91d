"""Atomic output files: write to a temporary name in the same folder, then rename.

A crash or Ctrl-C never leaves a half-written file under its final name. Files are created
with mode 0666 less the user's umask (0644 under umask 022), like any ``open(path, "w")``.
"""
from __future__ import annotations

import contextlib
import json
import os
import secrets

import numpy as np


def ensure_dir(path: str) -> str:
    """Create the output folder (and parents); raise OSError with a clear message if impossible."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        raise OSError(f"cannot create output folder {path!r}: {err.strerror or err}") from None
    if not os.access(path, os.W_OK):
        raise OSError(f"output folder {path!r} is not writable")
    return path


def check_writable(path: str) -> None:
    """Raise OSError if ``path`` cannot become a writable folder, creating nothing."""
    p = os.path.abspath(path)
    if os.path.exists(p):
        if not os.path.isdir(p):
            raise OSError(f"output path {path!r} exists and is not a folder")
        if not os.access(p, os.W_OK):
            raise OSError(f"output folder {path!r} is not writable")
        return
    parent = os.path.dirname(p)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK):
        raise OSError(f"cannot create output folder {path!r}: {parent!r} is not a writable folder")


def _create_temp(path: str, suffix: str) -> str:
    """Create an empty, new file beside ``path`` and return its name.

    os.open with mode 0o666 lets the kernel apply the umask (tempfile.mkstemp would force 0600,
    so a colleague could not read the results); O_EXCL makes the name ours alone.
    """
    d = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    for _ in range(100):
        tmp = os.path.join(d, f".{base}.{secrets.token_hex(4)}.tmp{suffix}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise OSError(f"cannot create a temporary file beside {path!r}")


@contextlib.contextmanager
def atomic_path(path: str, suffix: str = ""):
    """Yield a temporary file name beside ``path``; rename it to ``path`` on success.

    The temporary file exists (empty) and has the umask's mode; write to it by name.
    """
    tmp = _create_temp(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_text(path: str, text: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if np.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def write_json(path: str, obj) -> None:
    write_text(path, json.dumps(_jsonable(obj), indent=2, sort_keys=False) + "\n")


def write_npz(path: str, **arrays) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **{k: np.asarray(v) for k, v in arrays.items()})


def save_figure(fig, path: str, dpi: int = 120) -> None:
    """Save a matplotlib figure atomically (format from the final name's extension) and close it."""
    from . import plots  # the one module that imports matplotlib
    ext = os.path.splitext(path)[1]
    with atomic_path(path, suffix=ext) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=ext.lstrip(".") or "png")
    plots.close(fig)
