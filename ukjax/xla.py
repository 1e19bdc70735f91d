"""XLA:CPU settings of ukjax (issue 12): one before JAX starts, one on each program it compiles.

XLA:CPU runs a while loop (our ``lax.scan`` over time) as a sequence of separately dispatched
kernels, about 64 per RK4 step, unless the loop is "small": then SmallWhileLoopHoistingPass
compiles the whole loop into one function. "Small" is a threshold on the bytes the loop
accesses, 1024 by default, an XLA backend option (``xla_cpu_small_while_loop_byte_threshold``,
only settable through ``XLA_FLAGS``'s ``--xla_backend_extra_options``, not per compile). ukjax
raises it so that every loop is compiled whole. Measured on the 2-core reference machine, ratios
in one run (benchmarks/RESULTS.md, "Added by hand: issue 12"): one rollout 3-7x faster, B = 16
about 3x, B = 256 about 2x, B >= 1024 1.0-1.5x; no batch size slower. Metrics agree with the
kernel-by-kernel program to a few ulps (not bitwise: the loop's code is generated differently).

ukjax also compiles its own programs with XLA:CPU's older fusion code generator
(``COMPILE_OPTIONS``: ``xla_cpu_use_fusion_emitters=False``, a per-program compile option, so a
jaxlib that no longer knows it costs nothing; ``jit`` below). The newer MLIR fusion emitters,
this jaxlib's default, spend most of a compile generating the fused kernels (6.1 of 11 s for a
small reverse-mode gradient); the older ones compile the same programs in 0.5-0.8x the time at
the same speed (benchmarks/RESULTS.md, "issue 12, fourth round"). Rollouts come out bit for bit
the same; reverse-mode gradients within an ulp.

A program whose batch is wide (``lanes``: at least WIDE_LANES rows per device in an argument's
first axis) is compiled with WIDE_OPTIONS as well: XLA:CPU's LLVM then vectorises with 512-bit
registers where the CPU has them (AVX-512; elsewhere the preference is capped at what the CPU
has), instead of its default of 256. Measured on the 2-core reference machine (an AVX-512 Xeon;
both builds in one process, benchmarks/RESULTS.md, seventh round): rollouts 1.0-1.2x faster from
32 rows per device up, reverse-mode gradients 1.16-1.30x from 16 up; at 8-16 rows per device
rollouts ran 0.87-0.93x, hence the threshold. Every rollout comes out bit for bit the same (its
arithmetic is elementwise per lane); a sum over the batch may differ in its last bit.

XLA reads XLA_FLAGS once, when JAX creates its first backend, so ``apply()`` only works before
any array exists; ``import ukjax`` calls it (and so does the CLI, before it configures JAX). It
leaves alone an XLA_FLAGS that already sets backend extra options, and does nothing when the
environment has ``UKJAX_XLA_DEFAULTS=0`` (or off/no/false).
"""
from __future__ import annotations

import os
import sys

#: the backend option and its value: far above any loop's size, so every while loop is hoisted
#: (one rule for every batch size keeps a rollout's bits independent of its batch)
OPTION = "xla_cpu_small_while_loop_byte_threshold"
VALUE = 2 ** 62
FLAG = f"--xla_backend_extra_options={OPTION}={VALUE}"
OFF = ("0", "off", "no", "false")


def _backends_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # a JAX without this private name: assume the worst (too late)
        return True


def apply(environ=os.environ) -> bool:
    """Add FLAG to XLA_FLAGS in ``environ`` unless it is turned off, the user set backend extra
    options already, or JAX has started a backend (too late to matter). True when FLAG is in
    effect for the backends JAX will create."""
    flags = environ.get("XLA_FLAGS", "")
    if FLAG in flags.split():
        return not _backends_started()
    if environ.get("UKJAX_XLA_DEFAULTS", "").strip().lower() in OFF:
        return False
    if "xla_backend_extra_options" in flags or _backends_started():
        return False
    environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return True


def active(environ=os.environ) -> bool:
    """Whether XLA_FLAGS holds FLAG (what a process reports in benchmarks and meta.json)."""
    return FLAG in environ.get("XLA_FLAGS", "").split()


#: compile options for every program ukjax compiles itself (module docstring)
COMPILE_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
#: and for a program with a wide batch (module docstring): lanes() >= WIDE_LANES
WIDE_OPTIONS = {"xla_cpu_prefer_vector_width": 512}
WIDE_LANES = 32
#: what XLA says of an option it does not know (a jaxlib before or after the option's time)
REFUSED = "No such compile option"
_options: dict | None = None  # resolved at the first compile; {} where they do not apply
_wide_ok = True  # False once XLA has refused a WIDE_OPTIONS key (the others are kept)


def compile_options(environ=os.environ, wide: bool = False) -> dict | None:
    """COMPILE_OPTIONS (with WIDE_OPTIONS when ``wide``) where they apply, else None: JAX's
    default backend is the CPU (a GPU's programs are compiled as JAX compiles them),
    UKJAX_XLA_DEFAULTS is not off, and this jaxlib has not refused them. Asks JAX for its
    backend, so call it when a program is about to run."""
    global _options
    if _options is None:
        import jax
        on = environ.get("UKJAX_XLA_DEFAULTS", "").strip().lower() not in OFF
        _options = dict(COMPILE_OPTIONS) if on and jax.default_backend() == "cpu" else {}
    if wide and _options and _wide_ok:
        return dict(_options, **WIDE_OPTIONS)
    return dict(_options) or None


def lanes(args) -> int:
    """Rows per device of the widest batched argument: the longest first axis among the array
    leaves of ``args``, as one device holds it (a sharded array's shard), 1 for scalars."""
    import jax
    n = 1
    for x in jax.tree.leaves(args):
        shape = getattr(x, "shape", ())
        if not shape:
            continue
        if isinstance(x, jax.Array):
            try:
                shape = x.sharding.shard_shape(shape)
            except Exception:  # a sharding without shard_shape: take the whole array
                pass
        n = max(n, int(shape[0]))
    return n


class Jit:
    """``jax.jit(fn, compiler_options=compile_options(wide=...), **kw)``, built at its first use,
    so a module can define its jitted functions at import without starting JAX's backend; a call
    whose arguments are wide (``lanes``) goes to a jit with the wide options, one built alike.
    Anything else (``lower``, ``trace``, ``_cache_size``) is the narrow jitted function's own.
    Called inside another trace, it is a plain nested jax.jit (JAX takes compile options at the
    top only). If XLA refuses the options (REFUSED), they are dropped for the rest of the process
    and the call is retried without them: the same program, compiled as JAX compiles it (a
    refused WIDE_OPTIONS key drops only WIDE_OPTIONS)."""

    def __init__(self, fn, kw, wide=None):
        self._fn, self._kw, self._nested, self._wide = fn, kw, None, wide
        self._jitted, self._options = {}, {}  # by wide (bool)

    @property
    def wide(self):
        """None: wide options by the arguments' lanes (the default); False: never."""
        return self._wide

    def jitted(self, wide: bool = False):
        if wide not in self._jitted:
            import jax
            self._options[wide] = compile_options(wide=wide)
            self._jitted[wide] = jax.jit(self._fn, compiler_options=self._options[wide], **self._kw)
        return self._jitted[wide]

    def __call__(self, *args, **kwargs):
        import jax
        leaves = jax.tree.leaves((args, kwargs))
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            # inside another trace (a user's jit, jax.export): JAX refuses compile options on
            # a nested jit, and the outer program is compiled as its caller says anyway
            if self._nested is None:
                self._nested = jax.jit(self._fn, **self._kw)
            return self._nested(*args, **kwargs)
        wide = self._wide is None and lanes(leaves) >= WIDE_LANES
        while True:  # at most twice more: without the refused wide option, then without any
            try:
                return self.jitted(wide)(*args, **kwargs)
            except Exception as e:
                if not (self._options.get(wide) and REFUSED in str(e)):
                    raise
                _drop_refused(str(e))
            self._jitted, self._options = {}, {}

    def __getattr__(self, name):
        if name.startswith("__") or name in ("_fn", "_kw", "_jitted", "_options", "_nested", "_wide"):
            raise AttributeError(name)
        return getattr(self.jitted(), name)


def _drop_refused(message: str) -> None:
    """After XLA refused an option: drop WIDE_OPTIONS if the message names one of them (the
    other options stay), else every option, for the rest of the process."""
    global _options, _wide_ok
    if _wide_ok and any(f"'{k}'" in message for k in WIDE_OPTIONS):
        _wide_ok = False
    else:
        _options = {}


def jit(fn, wide=None, **kw):
    """jax.jit for ukjax's own programs: the same, with COMPILE_OPTIONS where they apply.
    wide=False: never WIDE_OPTIONS (a program run once or twice, whose compile would cost more
    than the wider vectors save)."""
    if wide not in (None, False):
        raise ValueError(f"wide must be None or False, got {wide!r}")
    return Jit(fn, kw, wide)
