"""Output files and folders: atomic, durable writes; one writer per folder; no mixed runs.

Files: written to a temporary name in the same folder, fsync'ed, renamed, and the folder
fsync'ed, so that neither a crash, a Ctrl-C nor a power loss leaves a half-written (or empty)
file under its final name. Files are created with mode 0666 less the user's umask (0644 under
umask 022), like any ``open(path, "w")``. Every error names the final file.

Folders (``locked_output``): an exclusive ``fcntl.flock`` on DIR/.ukjax.lock for the whole
command (the kernel drops it when the process dies, SIGKILL included, so no stale lock is left);
DIR/.ukjax-run.json records which run the folder holds (command + configuration fingerprint),
so that a folder holding another run is refused unless --overwrite, which removes exactly the
files ukjax writes (``owned_files``) and nothing else.
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import secrets
import shutil
import stat
import time

import numpy as np

from . import signals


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
    if not str(path).strip():
        raise OSError("--out must name a folder, got an empty name")
    if "\x00" in str(path):
        raise OSError(f"output path {str(path)!r}: a folder name cannot hold a NUL character")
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


def fsync_dir(path: str) -> None:
    """fsync a folder (its entries: a rename inside it becomes durable); no-op where unsupported."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _named(err: OSError, path: str) -> OSError:
    """The same error, worded with the final file's name (not the temporary one, nor the
    staging folder's: DIR/.ukjax-staging-XXXXXXXX/x.png is DIR/x.png to the user)."""
    d, base = os.path.split(path)
    if STAGING_RE.fullmatch(os.path.basename(d)):
        path = os.path.join(os.path.dirname(d), base)
    new = OSError(f"cannot write {path!r}: {err.strerror or err}")
    new.errno = err.errno  # str(new) stays the message alone (no "[Errno 28]")
    return new


@contextlib.contextmanager
def atomic_path(path: str, suffix: str = ""):
    """Yield a temporary file name beside ``path``; fsync it and rename it to ``path`` on success
    (then fsync the folder), so the final name holds the whole file or the old one.

    The temporary file exists (empty) and has the umask's mode; write to it by name. However the
    block ends (an error, Ctrl-C, SIGTERM) the temporary file is removed: its creation and the
    rename are critical sections (signals.deferred), so no signal falls between them and the
    clean-up.
    Raises: OSError naming ``path`` (e.g. a full disk: "cannot write 'DIR/x.npz': No space left").
    """
    tmp = None
    try:
        with signals.deferred():  # the file, and the try that removes it, together
            try:
                tmp = _create_temp(path, suffix)
            except OSError as err:
                raise _named(err, path) from None
        try:
            yield tmp
            signals.checkpoint("written", os.path.basename(path))
            _fsync_file(tmp)
            with signals.deferred():
                os.replace(tmp, path)
                tmp = None
        except OSError as err:
            raise _named(err, path) from None
        fsync_dir(os.path.dirname(os.path.abspath(path)))
    finally:
        if tmp is not None:
            with signals.deferred(), contextlib.suppress(OSError):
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


def save_figure(fig, path: str, dpi: int = 120, crop: bool = True) -> None:
    """Save a matplotlib figure atomically (format from the final name's extension) and close it.

    crop: trim the margins to what is drawn (bbox_inches="tight", which draws the figure twice);
    False for a figure already laid out by tight_layout (compare.png: 0.6 s against 0.85 s).
    """
    from . import plots  # the one module that imports matplotlib
    ext = os.path.splitext(path)[1]
    with atomic_path(path, suffix=ext) as tmp:
        fig.savefig(tmp, dpi=dpi, format=ext.lstrip(".") or "png", **({"bbox_inches": "tight"} if crop else {}))
    plots.close(fig)


def check_name(folder: str, name: str, what: str = "output name") -> None:
    """Raise ValueError unless ``name`` can be a file name in ``folder`` (no separator, no NUL or
    control character, not hidden, short enough for the file system), before anything is computed."""
    if not isinstance(name, str) or not name or name.startswith(".") or any(c in name for c in "/\\"):
        raise ValueError(f"{what} {name!r} must be a plain file name")
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise ValueError(f"{what} {name!r} holds a control character")
    try:
        limit = os.pathconf(_existing_parent(folder), "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    # room for the temporary name's prefix and suffix (atomic_path)
    if len(os.fsencode(name)) + 24 > limit:
        raise ValueError(f"{what} {name[:40]!r}... is too long ({len(name)} characters; the file system "
                         f"allows {limit - 24} here)")


def _existing_parent(path: str) -> str:
    p = os.path.abspath(path)
    while not os.path.exists(p):
        p = os.path.dirname(p)
    return p


# ---------------------------------------------------------------- output folders

LOCK_NAME = ".ukjax.lock"
MARK_NAME = ".ukjax-run.json"
STAGING_PREFIX = ".ukjax-staging-"

#: the names ukjax commands write at the top of an output folder, as regular expressions that
#: must match the whole name (a trailing "/" is a folder). Nothing is ever removed by a pattern
#: of the user's: --overwrite removes, in a folder whose run marker ukjax wrote, the names of
#: these forms, the plain names the marker lists, the heatmaps a sweep's meta.json names, and
#: ukjax's own temporary files (TEMP_RE, STAGING_RE) of those names; nothing else.
KNOWN_OUTPUTS = {
    "simulate": ("metrics.json", "trajectory.npz", "path.png", "x.png", "y.png", "voltages.png",
                 "error.png", "alpha.png"),
    "reproduce": ("table2.json", "table2.md", "report.md", r"fig\d\d\.png", "hardware.json",
                  "fig_hw_voltages.png", "sweep_fig8_9/"),
    "sweep": ("results.npz", "results.csv", "meta.json", "spec.toml", "spec.json", "chunks/", "results.nc",
              "explore.html", "shard.json"),
    "chunks": (r"chunk_\d+\.npz", "state.json"),
    "tune": ("history.csv", "run.json", "gains.json", "summary.json", "loss.png", "compare.png",
             "compare.csv", "compare.md", "comparison.md", "comparison.png"),
    "compare": ("compare.png", "compare.csv", "compare.md"),
    "front": ("front.csv", "front.png", "summary.json", "run.json", "points/"),
    "points": (r"p\d+\.json",),  # inside a front's points/
}
#: a temporary file of atomic_path: "." + the final name + "." + 8 hex digits + ".tmp" + suffix
TEMP_RE = re.compile(r"\.(?P<base>.+)\.[0-9a-f]{8}\.tmp(?:\.[A-Za-z0-9]+)?")
#: a chunk file of a sweep (app/sweep.py writes chunk_NNNNNN.npz)
CHUNK_RE = re.compile(r"chunk_\d+\.npz")
#: a staging folder of OutputFolder.staging
STAGING_RE = re.compile(re.escape(STAGING_PREFIX) + r"[0-9a-f]{8}")
#: a name that can be one of ukjax's outputs: no glob character, separator, space or control
#: character, not hidden (a marker that lists anything else is damaged)
PLAIN_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+=,-]*")


def _read_marker(folder: str):
    try:
        with open(os.path.join(folder, MARK_NAME), encoding="utf-8") as f:
            m = json.load(f)
        return m if isinstance(m, dict) else None
    except (OSError, ValueError):
        return None


def _forms(extra=()) -> list:
    """(regex, is_dir) of every output form: KNOWN_OUTPUTS and ``extra`` (exact names, or
    (regex,) 1-tuples from _meta_heatmaps)."""
    out = []
    for p in [p for v in KNOWN_OUTPUTS.values() for p in v]:
        out.append((re.compile(p[:-1] if p.endswith("/") else p), p.endswith("/")))
    for p in extra:
        if isinstance(p, tuple):
            out.append((re.compile(p[0]), False))
        elif isinstance(p, str):
            out.append((re.compile(re.escape(p[:-1] if p.endswith("/") else p)), p.endswith("/")))
    return out


def _is_known(name: str, is_dir: bool, extra=()) -> bool:
    """Whether ``name`` is of one of ukjax's output forms, or a temporary file or staging folder
    of ukjax's making (of such a name). Whole-name matches only, never the user's patterns."""
    forms = _forms(extra)

    def output(n, d):
        return any(rx.fullmatch(n) and (d == want or not want) for rx, want in forms)
    if output(name, is_dir):
        return True
    if is_dir and STAGING_RE.fullmatch(name):
        return True
    m = TEMP_RE.fullmatch(name)
    return bool(m) and not is_dir and (output(m.group("base"), False) or m.group("base") == MARK_NAME)


def _meta_heatmaps(folder: str) -> list:
    """The heatmap PNGs a sweep's meta.json names (their names come from the spec, checked as
    plain names): (regex,) of NAME.png and NAME_d_PARAM.png."""
    try:
        with open(os.path.join(folder, "meta.json"), encoding="utf-8") as f:
            meta = json.load(f)
        names = [h["name"] for h in meta["spec"]["heatmap"]]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return [(re.escape(n) + suffix,) for n in names if isinstance(n, str) and PLAIN_NAME_RE.fullmatch(n)
            for suffix in (r"\.png", r"_d_[A-Za-z0-9_]+\.png")]


def damaged_marker(marker) -> str | None:
    """Why a run marker cannot be ukjax's (None: it can): its file list must hold plain names
    (PLAIN_NAME_RE) only."""
    if marker is None:
        return None
    files_ = marker.get("files", [])
    if not isinstance(files_, list):
        return "its file list is not a list"
    bad = [n for n in files_ if not isinstance(n, str) or not PLAIN_NAME_RE.fullmatch(n)]
    if bad:
        return f"it lists {bad[0]!r}, which is no name ukjax writes"
    return None


def owned_files(folder: str, outputs=()) -> list:
    """The entries of ``folder`` that ukjax wrote (see KNOWN_OUTPUTS), as names."""
    if not os.path.isdir(folder):
        return []
    marker = _read_marker(folder) or {}
    listed = [n for n in marker.get("files", []) if isinstance(n, str)]
    extra = list(outputs) + listed + _meta_heatmaps(folder)
    out = []
    for name in sorted(os.listdir(folder)):
        if name in (LOCK_NAME, MARK_NAME):
            continue
        if _is_known(name, os.path.isdir(os.path.join(folder, name)), extra):
            out.append(name)
    return out


def _remove_owned(folder: str, outputs=()) -> None:
    """Remove what ukjax wrote in ``folder`` (recursively in its known subfolders), nothing else."""
    for name in owned_files(folder, outputs):
        path = os.path.join(folder, name)
        if os.path.isdir(path) and not os.path.islink(path):
            if name.startswith(STAGING_PREFIX):
                shutil.rmtree(path, ignore_errors=True)
                continue
            sub_outputs = KNOWN_OUTPUTS[name] if name in ("chunks", "points") else ()
            _remove_owned(path, sub_outputs)
            for f in (MARK_NAME, LOCK_NAME):
                with contextlib.suppress(FileNotFoundError):
                    os.remove(os.path.join(path, f))
            with contextlib.suppress(OSError):
                os.rmdir(path)  # only when empty: foreign files inside stay
        else:
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)


def _foreign(folder: str, outputs=()) -> list:
    owned = set(owned_files(folder, outputs))
    return [n for n in sorted(os.listdir(folder)) if n not in owned and n not in (LOCK_NAME, MARK_NAME)]


def _lock_holder(fd) -> str:
    try:
        os.lseek(fd, 0, 0)
        info = json.loads(os.read(fd, 4096).decode("utf-8") or "{}")
        return f"pid {int(info['pid'])} (ukjax {info['command']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


class OutputFolder:
    """An output folder held by this process (see ``locked_output``)."""

    def __init__(self, path: str, cmd: str, fingerprint: str, previous: list, outputs=()):
        self.path, self.cmd, self.fingerprint = path, cmd, fingerprint
        self.previous = previous  # the files the folder's last run of this same run listed
        self.outputs = tuple(outputs)
        #: whether the work of a run that fails or is interrupted stays for a resume (the sweep
        #: sets it: finished chunks stay); otherwise a folder that held nothing before is left
        #: as it was (locked_output)
        self.keep = lambda: False

    def mark(self, files_=None, complete: bool = False) -> None:
        """Write the run marker: command, fingerprint, the files written, complete or not."""
        write_json(os.path.join(self.path, MARK_NAME),
                   {"command": self.cmd, "fingerprint": self.fingerprint, "complete": bool(complete),
                    "files": sorted(set(files_ if files_ is not None else self.previous)),
                    "pid": os.getpid(), "time": time.strftime("%Y-%m-%dT%H:%M:%S")})

    def finish(self, names) -> None:
        """The run is complete with the top-level entries ``names``: remove the files the same
        run wrote before and did not write now (e.g. a heatmap renamed), then mark complete."""
        names = [os.path.basename(os.path.normpath(n)) for n in names]
        for old in set(self.previous) - set(names):
            if _is_known(old, os.path.isdir(os.path.join(self.path, old)), self.previous):
                p = os.path.join(self.path, old)
                if os.path.isfile(p):
                    with contextlib.suppress(FileNotFoundError):
                        os.remove(p)
        self.mark(names, complete=True)

    @contextlib.contextmanager
    def staging(self):
        """A fresh staging folder inside the output folder; ``commit(staging)`` moves its files
        into place. On an error the staging folder is removed: nothing partial is left."""
        stage = os.path.join(self.path, STAGING_PREFIX + secrets.token_hex(4))
        try:
            with signals.deferred():  # the folder, and the try that removes it, together
                os.mkdir(stage)
            yield stage
        finally:
            with signals.deferred():
                shutil.rmtree(stage, ignore_errors=True)

    def commit(self, stage: str, extra=()) -> list:
        """Move every file of ``stage`` into the folder (renames: no space needed, no partial
        file), fsync, and mark the run complete. Returns the names."""
        signals.checkpoint("commit")
        names = sorted(os.listdir(stage))
        with signals.deferred():  # Ctrl-C or SIGTERM waits for the renames: no half set of outputs
            self.mark(sorted(set(self.previous) | set(names)), complete=False)
            for n in names:
                os.replace(os.path.join(stage, n), os.path.join(self.path, n))
            fsync_dir(self.path)
            self.finish(names + list(extra))
        return names


@contextlib.contextmanager
def locked_output(out: str, cmd: str, fingerprint: str, *, overwrite: bool = False, outputs=(),
                  other: str = "another configuration", prefix: str = ""):
    """Hold the output folder ``out`` for command ``cmd`` of configuration ``fingerprint``.

    Creates the folder, takes an exclusive flock on out/.ukjax.lock (released by the kernel when
    the process ends, however it ends) and checks what the folder holds:
      * empty, or the same run (same command and fingerprint, e.g. a --resume): go on;
      * another run, or files ukjax did not write: ValueError saying why, unless ``overwrite``,
        which removes exactly the files ukjax writes (``owned_files``) and nothing else.
    Leftover temporary files and staging folders of an interrupted run of this same run are
    removed (and, for a sweep, the temporary chunk files in its chunks/: _remove_chunk_temps).
    Yields an OutputFolder (``mark``, ``finish``, ``staging``, ``commit``).

    A run that ends by an exception (an error, Ctrl-C, SIGTERM) in a folder that held nothing
    when it was taken leaves it as it was found: what the run wrote, its marker and lock file
    go, and the folder too if this call created it; unless ``folder.keep()`` says the work
    stays for a resume (a sweep with finished chunks). A refused or interrupted call removes
    the lock file it created. No signal falls between creating the lock file and the ``try``
    that removes it (signals.deferred).

    Args:
      outputs: extra file names (patterns) the command writes, counted as ukjax's own.
      other, prefix: wording of a refusal ("holds a `ukjax CMD` run of OTHER"; PREFIX before it).
    Raises:
      OSError: the folder cannot be created, or another process holds it (naming its pid and command).
      ValueError: the folder holds another run (without ``overwrite``).
    """
    check_writable(out)
    if os.path.isdir(out):  # a refusal that needs no lock touches nothing (checked again, held)
        _precheck(out, cmd, fingerprint, overwrite, outputs, other, prefix)
    created_dir = not os.path.isdir(out)
    ensure_dir(out)
    lock_path = os.path.join(out, LOCK_NAME)
    fd, created, accepted = None, False, False  # created: this call made the lock file
    try:
        with signals.deferred():  # the lock file, and the try that removes it, together
            fd, created = _take_lock(out, lock_path, cmd)
        marker = _read_marker(out)
        why = damaged_marker(marker)
        if why:
            raise ValueError(f"output folder {out!r} has a damaged run marker {MARK_NAME} ({why}); "
                             "ukjax will not delete anything there: use another --out")
        same = (marker is not None and marker.get("command") == cmd
                and marker.get("fingerprint") == fingerprint)
        # leftovers of an interrupted run of this same run: only after the ownership check, only
        # in a folder whose marker ukjax wrote, and only temporary files and staging folders of
        # ukjax's own names (a folder without a marker keeps everything: it is not ours)
        if same:
            for name in os.listdir(out):
                p = os.path.join(out, name)
                if (STAGING_RE.fullmatch(name) and os.path.isdir(p) and not os.path.islink(p)) or \
                        (TEMP_RE.fullmatch(name) and not os.path.isdir(p) and _is_known(name, False, outputs)):
                    shutil.rmtree(p, ignore_errors=True) if os.path.isdir(p) else os.remove(p)
            if "chunks/" in KNOWN_OUTPUTS.get(cmd, ()):
                _remove_chunk_temps(os.path.join(out, "chunks"))
        present = [n for n in os.listdir(out) if n not in (LOCK_NAME, MARK_NAME)]
        fresh = not present  # nothing to keep: a run that fails leaves the folder as it found it
        previous = [n for n in (marker or {}).get("files", []) if isinstance(n, str)] if same else []
        if present and not same:
            if not overwrite:
                raise ValueError(prefix + _refusal(out, cmd, marker, present, outputs, other))
            if marker is not None:  # --overwrite removes ukjax's files only where its marker is
                _remove_owned(out, outputs)
        elif overwrite and same:
            _remove_owned(out, outputs)
            previous = []
        folder = OutputFolder(out, cmd, fingerprint, previous, outputs)
        try:
            folder.mark(previous, complete=False)
            accepted = True  # the lock file stays beside the marker
            signals.checkpoint("locked")
            yield folder
        except BaseException:
            # an error, Ctrl-C or SIGTERM: a folder that held nothing is left as it was found
            # (unless the command keeps its work for a resume: folder.keep)
            if fresh and not folder.keep():
                with signals.deferred():
                    _discard(out, outputs, lock_path, created_dir)
            raise
    except BaseException:
        if not accepted and created:  # refused or interrupted first: leave the folder as it was
            with signals.deferred(), contextlib.suppress(OSError):
                os.remove(lock_path)
                if created_dir:
                    os.rmdir(out)
        raise
    finally:
        if fd is not None:
            os.close(fd)  # releases the flock


def _precheck(out, cmd, fingerprint, overwrite, outputs, other, prefix) -> None:
    """The refusals of locked_output that can be told without the lock (a damaged marker,
    another run's outputs, another's files), before the lock file is made: a refused folder is
    not touched at all, not even its time stamps. Held, locked_output checks again."""
    try:
        names = os.listdir(out)
    except OSError:
        return  # the held check says why
    marker = _read_marker(out)
    why = damaged_marker(marker)
    if why:
        raise ValueError(f"output folder {out!r} has a damaged run marker {MARK_NAME} ({why}); "
                         "ukjax will not delete anything there: use another --out")
    same = marker is not None and marker.get("command") == cmd and marker.get("fingerprint") == fingerprint
    present = [n for n in names if n not in (LOCK_NAME, MARK_NAME)]
    if present and not same and not overwrite:
        raise ValueError(prefix + _refusal(out, cmd, marker, present, outputs, other))


def _take_lock(out: str, lock_path: str, cmd: str) -> tuple:
    """(fd, created): out's lock file opened (created if missing) and flock'ed, with this
    process's pid and command in it. A lock file that another process removed (a failed run
    leaving its folder as it found it) while this one waited is taken again, from its new file.
    Raises OSError: the folder is in use (naming the holder), or the file cannot be made."""
    import fcntl
    for _ in range(20):
        created = False
        try:
            try:
                fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
                created = True
            except FileExistsError:
                fd = os.open(lock_path, os.O_RDWR, 0o666)
        except FileNotFoundError:
            continue  # removed between the two opens
        except OSError as err:
            raise OSError(f"cannot create the lock file {lock_path!r}: {err.strerror or err}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            holder = _lock_holder(fd)
            os.close(fd)
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OSError(f"cannot lock {lock_path!r}: {err.strerror or err}") from None
            raise OSError(f"output folder {out!r} is in use by {holder}; wait for it to "
                          "finish or use another --out") from None
        try:
            same_file = os.path.samestat(os.fstat(fd), os.stat(lock_path))
        except OSError:
            same_file = False
        if not same_file:  # the holder removed it as we opened it: this file locks nothing
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "command": cmd}).encode())
        return fd, created
    raise OSError(f"cannot lock {lock_path!r}: it keeps being removed; is another program cleaning {out!r}?")


def _discard(out: str, outputs, lock_path: str, created_dir: bool) -> None:
    """Take back what a failed or interrupted run wrote in a folder that held nothing before:
    its outputs (owned_files), then, when nothing else is there, its marker and lock file, and
    the folder itself if the run created it."""
    with contextlib.suppress(OSError):
        _remove_owned(out, outputs)
        if [n for n in os.listdir(out) if n not in (LOCK_NAME, MARK_NAME)]:
            return  # something of someone else's appeared meanwhile: the marker stays with it
        os.remove(os.path.join(out, MARK_NAME))
        os.remove(lock_path)
        if created_dir:
            os.rmdir(out)


def _remove_chunk_temps(chunks: str) -> None:
    """Remove the temporary files an interrupted sweep left in its chunks/ folder (a SIGTERM
    between a chunk's write and its rename): regular files of atomic_path's exact form whose
    final name is one of the chunk folder's own (KNOWN_OUTPUTS["chunks"]: chunk_NNNNNN.npz,
    state.json). Called only for a folder whose run marker is this same run; a chunks/ that is
    a link, or anything else in it, is left alone."""
    try:
        if not stat.S_ISDIR(os.lstat(chunks).st_mode):
            return
        names = os.listdir(chunks)
    except OSError:
        return
    forms = [re.compile(p) for p in KNOWN_OUTPUTS["chunks"]]
    for name in names:
        m = TEMP_RE.fullmatch(name)
        if not m or not any(rx.fullmatch(m.group("base")) for rx in forms):
            continue
        p = os.path.join(chunks, name)
        with contextlib.suppress(OSError):
            if stat.S_ISREG(os.lstat(p).st_mode):
                os.remove(p)


def _refusal(out, cmd, marker, present, outputs, other="another configuration") -> str:
    tail = "; use another --out, or --overwrite to replace the files ukjax wrote there"
    if marker is not None and isinstance(marker.get("command"), str):
        if marker["command"] != cmd:
            return f"output folder {out!r} holds the outputs of `ukjax {marker['command']}`" + tail
        return (f"output folder {out!r} holds a `ukjax {cmd}` run of {other} "
                f"(fingerprint {marker.get('fingerprint')})" + tail)
    foreign = _foreign(out, outputs)
    owned = [n for n in present if n not in foreign]
    if owned:
        return (f"output folder {out!r} holds ukjax outputs of an unrecorded run ({', '.join(owned[:3])}"
                f"{', ...' if len(owned) > 3 else ''}); use another --out, or --overwrite to write over them "
                "(without a run marker ukjax deletes nothing there)")
    return (f"output folder {out!r} is not empty ({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}) "
            "and holds no ukjax run; use another --out, or --overwrite to write beside these files")
