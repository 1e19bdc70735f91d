"""Traced programs kept between runs: the trace cache, beside JAX's compilation cache.

JAX's persistent compilation cache (cli._configure_cache) skips XLA's compile on a second run,
but not Python's trace of the function that produces the program: for `ukjax tune` that trace
(the train step's gradient through 20 000 RK4 steps, the nominal and held-out rollouts) costs
more than the cache load. Here a jitted function's trace is exported once (jax.export, the
StableHLO module with its argument and result structure) and kept in a file; a later run with
the same key loads it and calls it through jit (``xla.jit(exported.call)``, with
ukjax.xla.COMPILE_OPTIONS), so it skips the trace, and its compile is a hit in the compilation
cache. The program is the one the trace would produce, so every number is the same, bit for bit
(tests/test_traces.py).

The key of a kept trace is a SHA-256 of everything the trace can depend on:
- the source of every module of the installed ukjax package (any edit is a new key);
- the versions of Python, jax, jaxlib, numpy and optax, the backend, the device and process
  count, and the JAX settings that change what a trace produces (x64, matmul precision, the
  PRNG implementation);
- the caller's static key (the function's name, its Config and other Python arguments);
- the arguments' tree structure, shapes, dtypes, weak types and shardings.
A file that cannot be read, is not a trace of this key, or a trace that cannot be exported is
no error: the function is then traced and called as it would be without this cache.

The trace cache is on where the compilation cache is (the CLI: ``UKJAX_CACHE_DIR``, folder
``traces/`` inside it, app.files.TraceFolder); a library user turns it on with
``configure(app.files.TraceFolder(folder))``. It is not used across several processes
(jax.distributed), where every process traces for itself. This module holds no files itself:
the store it is given reads and writes them (the core does no I/O).

Entries are pickles of ``jax.export.Exported`` (its serialize() needs the flatbuffers package,
which ukjax does not depend on); only this package's own cache folder is read, so they carry
the same trust as the compiled programs JAX keeps there.
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import pickle
import sys
import threading
from pathlib import Path
from typing import Callable, Optional, Protocol

import jax
import numpy as np

from . import xla

#: version of the file layout and key recipe (a change here is a new key)
FORMAT = 1

_store: Optional["Store"] = None
#: this process's loaded programs, most recent last; at most MEMO_SIZE are held (each holds
#: its compiled program, tens of MiB), as jit's own caches are bounded
_loaded: "collections.OrderedDict" = collections.OrderedDict()
MEMO_SIZE = 64
_lock = threading.Lock()


class Store(Protocol):
    """Where kept traces live (the shell's: app.files.TraceFolder). Neither method raises for a
    missing or unwritable entry: read returns None, write keeps nothing."""
    def read(self, name: str) -> Optional[bytes]: ...
    def write(self, name: str, data: bytes) -> None: ...


def configure(store: Optional[Store]) -> None:
    """Keep traces in ``store``; None turns the trace cache off (the default)."""
    global _store
    _store = store
    _loaded.clear()


def store() -> Optional[Store]:
    """Where traces are kept now (None: the trace cache is off)."""
    return _store


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """SHA-256 of every .py file of the ukjax package (path and content)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _environment() -> tuple:
    import jaxlib
    import optax
    cfg = jax.config
    return (FORMAT, _source_digest(), sys.version, jax.__version__, jaxlib.__version__, np.__version__,
            optax.__version__, jax.default_backend(), jax.device_count(), jax.process_count(),
            tuple(str(d) for d in jax.devices()),
            bool(cfg.jax_enable_x64), str(cfg.jax_default_matmul_precision), str(cfg.jax_default_prng_impl),
            bool(cfg.jax_threefry_partitionable))


class _Unstable(Exception):
    """A static value without a representation that is the same in every run."""


def stable_repr(x) -> str:
    """A representation of a static value that is the same in every run, or _Unstable.

    Python values, tuples (NamedTuples with their type), dicts, dataclasses (Config, Constraint)
    and arrays by content; a function of this package by its qualified name, its defaults and
    the values its closure holds (its code is in the source digest). Any other function (a
    user's trajectory) or an object with only the default repr (which holds an address) is
    _Unstable: such a call is traced as usual.
    """
    if x is None or isinstance(x, (bool, int, float, complex, str, bytes)):
        return repr(x)
    t = type(x)
    name = f"{t.__module__}.{t.__qualname__}"
    if isinstance(x, (tuple, list)):
        return f"{name}({', '.join(stable_repr(v) for v in x)})"
    if isinstance(x, dict):
        return f"{name}{{{', '.join(stable_repr(k) + ': ' + stable_repr(v) for k, v in sorted(x.items(), key=repr))}}}"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return f"{name}({', '.join(f.name + '=' + stable_repr(getattr(x, f.name)) for f in dataclasses.fields(x))})"
    if isinstance(x, (np.ndarray, np.generic, jax.Array)):
        a = np.asarray(x)
        return f"array({a.dtype}, {a.shape}, {hashlib.sha256(a.tobytes()).hexdigest()})"
    if isinstance(x, jax.sharding.Mesh):  # its repr leaves out the devices
        return f"Mesh({stable_repr(np.asarray(x.device_ids))}, {x.axis_names!r}, {tuple(map(str, x.axis_types))!r})"
    if isinstance(x, functools.partial):
        return f"partial({stable_repr(x.func)}, {stable_repr(x.args)}, {stable_repr(x.keywords)})"
    if callable(x) and hasattr(x, "__code__"):
        module = getattr(x, "__module__", "") or ""
        if not (module == "ukjax" or module.startswith("ukjax.")):
            raise _Unstable(x)
        cells = tuple(c.cell_contents for c in (x.__closure__ or ()))
        return f"{module}.{x.__qualname__}({stable_repr(x.__defaults__)}, {stable_repr(x.__kwdefaults__)}, {stable_repr(cells)})"
    if t.__repr__ is object.__repr__ or callable(x):
        raise _Unstable(x)
    return f"{name}:{x!r}"


def _leaf_signature(x) -> tuple:
    aval = jax.typeof(x)
    sharding = getattr(x, "sharding", None)
    return (type(x).__name__, tuple(aval.shape), str(aval.dtype), bool(getattr(aval, "weak_type", False)),
            None if sharding is None else repr(sharding))


def key(name: str, static, args: tuple) -> str:
    """The hex key of ``name``'s trace with Python arguments ``static`` at ``args``."""
    leaves, tree = jax.tree.flatten(args)
    text = repr((_environment(), name, stable_repr(static), str(tree), tuple(_leaf_signature(x) for x in leaves)))
    return hashlib.sha256(text.encode()).hexdigest()


def _load(blob: bytes, args: tuple, wide=None):
    try:
        exp = pickle.loads(blob)
        leaves, tree = jax.tree.flatten((args, {}))  # Exported keeps (args, kwargs)
        if exp.in_tree != tree or tuple(exp.in_avals) != tuple(jax.typeof(x) for x in leaves):
            return None
        return xla.jit(exp.call, wide=wide)
    except Exception:  # truncated or foreign: trace afresh
        return None


def _dump(exp) -> Optional[bytes]:
    try:
        # the vjp rule is a closure (not picklable) and unused: these programs are not differentiated
        return pickle.dumps(dataclasses.replace(exp, _get_vjp=None), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:
        return None


def _committed(args: tuple) -> tuple:
    """args with every leaf placed on the one device they share (device 0 when none is placed).

    jit compiles a program for uncommitted arguments (a fresh jnp array) apart from one for
    committed ones (a jitted function's results); the exported call would then load its
    program twice. Arguments spread over several devices (a sharded batch) stay as they are.
    """
    leaves = jax.tree.leaves(args)
    if all(isinstance(x, jax.Array) and x.committed for x in leaves):
        return args  # the usual case after the first call: a jitted function's results stay committed
    devices = set()
    for x in leaves:
        if isinstance(x, jax.Array) and x.committed:
            devices |= x.devices()
    if len(devices) > 1:
        return args
    return jax.device_put(args, devices.pop() if devices else jax.devices()[0])


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    try:
        import ctypes
        import ctypes.util
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc.malloc_trim
    except (OSError, AttributeError):  # not glibc (macOS, musl): nothing to do
        return None


def release_freed_memory() -> None:
    """Hand the heap's free pages back to the system (glibc's malloc_trim; elsewhere a no-op).

    Loading or compiling one of our programs allocates and frees a few hundred MiB (XLA's HLO
    module is ~2 MB of text, each loaded program keeps ~50 MiB); glibc keeps the freed pages,
    so the process's RSS ratchets up with each program. Trimming after each first call is what
    bounds ``tune --robust 256``'s peak (measured in benchmarks/RESULTS.md)."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _quick(x):
    if isinstance(x, jax.Array):
        return (x.shape, x.dtype, x.weak_type, x.sharding)
    return (type(x), jax.typeof(x))


def _find(name: str, fn: Callable, static, args: tuple) -> Callable:
    """The kept trace of this call (loaded, or exported now and kept), else fn itself."""
    try:
        k = key(name, static, args)
    except Exception:  # a static value that differs between runs, an argument without an abstract value
        return fn
    entry = f"{name}-{k[:40]}.trace"
    blob = _store.read(entry)
    wide = fn.wide if isinstance(fn, xla.Jit) else None  # the call through the trace compiles as fn would
    f = None if blob is None else _load(blob, args, wide)
    if f is None:
        try:
            exp = jax.export.export(_as_jitted(fn))(*args)
        except Exception:  # fn's own error (a bad argument) is raised when fn itself is called
            return fn
        blob = _dump(exp)
        if blob is not None:
            _store.write(entry, blob)
        f = xla.jit(exp.call, wide=wide)
    return f


def _as_jitted(fn: Callable):
    """What jax.export takes (a jax.jit function): fn's own, else fn jitted here."""
    if hasattr(fn, "trace") and not isinstance(fn, xla.Jit):
        return fn
    return (fn if isinstance(fn, xla.Jit) else xla.jit(fn)).jitted()


def cached(name: str, fn: Callable, static=()) -> Callable:
    """``fn`` (a jitted function of array pytrees) with its trace kept between runs.

    Args:
      name: what the function is (part of the key and of the file name).
      fn: the function (jitted, or jitted here for the export); it must be fully determined by ``static`` (hashable Python
        values with a stable repr: Configs, names, flags), the package source and its arguments.
      static: everything else ``fn`` was built from.
    Returns:
      call(*args): fn(*args), through a kept trace where there is one. With the trace cache off,
      or across several processes, fn itself.
    """
    def call(*args):
        if _store is None or jax.process_count() > 1:
            return fn(*args)
        args = _committed(args)
        leaves, tree = jax.tree.flatten(args)
        try:  # this process's own memo: hashable, cheaper than the key (0.02 against 0.4 ms)
            memo = (name, static, tree, tuple(_quick(x) for x in leaves))
            with _lock:
                f = _loaded.get(memo)
                if f is not None:
                    _loaded.move_to_end(memo)
        except TypeError:  # an unhashable static value
            memo, f = None, None
        if f is None:
            f = _find(name, fn, static, args)
            if memo is not None:
                with _lock:
                    _loaded[memo] = f
                    while len(_loaded) > MEMO_SIZE:
                        _loaded.popitem(last=False)
            out = f(*args)  # the first call loads (or compiles) the program
            release_freed_memory()
            return out
        return f(*args)

    return call
