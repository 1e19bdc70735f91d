"""XLA:CPU workarounds of ukjax: the ones that pay, each with its evidence (one number apiece,
measured on the 2-core reference machines; the rounds are in benchmarks/JOURNAL.md).

1. Loops compiled whole (``apply``, at ``import ukjax``): XLA:CPU runs a while loop (our
   ``lax.scan`` over time) as separately dispatched kernels, about 64 per RK4 step, unless it is
   "small" (``xla_cpu_small_while_loop_byte_threshold``, settable only through XLA_FLAGS's
   ``--xla_backend_extra_options``). ukjax raises the threshold: one rollout 3-7x faster, no
   batch size slower. Opt out with ``UKJAX_XLA_DEFAULTS=0``.
2. The older fusion code generator (``COMPILE_OPTIONS``, per program, ``jit`` below): the MLIR
   fusion emitters spend most of a compile generating kernels; the older ones compile the same
   programs in 0.5-0.8x the time at the same speed (rollouts bit for bit the same).
3. Values materialised once (``numerics.computed_once``): XLA:CPU copies cheap producers (sin/cos
   polynomials, the noise hash) into every kernel that reads them; a division by an exact 1 it
   cannot fold stops that: the noisy sampled loop 23% faster.
4. Every parameter batched (``sim._spread_zero``): with only a few swept fields the scalar terms
   fuse differently; the sampled loop ran at 0.51-0.64x the continuous loop, 0.95-1.05x with it.
5. RK4 stages computed once (``integrate.rk4_step(materialise=True)``): the forward-mode
   gradient 1.7x faster.
6. Vectorised sin/cos (``numerics.sincos``): XLA:CPU calls scalar libm for float64 sin/cos, about
   30% of the batched step.
7. Counter-based measurement noise (``loop.normals``): jax.random per sample was 20x slower than
   the whole sampled loop.

XLA reads XLA_FLAGS once, when JAX creates its first backend, so ``apply()`` only works before
any array exists; ``import ukjax`` calls it (and so does the CLI, before it configures JAX). It
leaves alone an XLA_FLAGS that already sets backend extra options.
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


#: compile options for every program ukjax compiles itself (module docstring, 2)
COMPILE_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
_options: dict | None = None  # resolved at the first compile; {} where they do not apply


def compile_options(environ=os.environ) -> dict | None:
    """COMPILE_OPTIONS where they apply, else None: JAX's default backend is the CPU (a GPU's
    programs are compiled as JAX compiles them), UKJAX_XLA_DEFAULTS is not off, and this jaxlib
    knows the options (a probe compile, once per process: a jaxlib that dropped them costs
    nothing). Asks JAX for its backend, so call it when a program is about to run."""
    global _options
    if _options is None:
        import jax
        on = environ.get("UKJAX_XLA_DEFAULTS", "").strip().lower() not in OFF
        _options = dict(COMPILE_OPTIONS) if on and jax.default_backend() == "cpu" else {}
        if _options:
            try:
                jax.jit(lambda x: x + 1.0, compiler_options=_options).lower(1.0).compile()
            except Exception:  # this jaxlib does not know them
                _options = {}
    return dict(_options) or None


class Jit:
    """``jax.jit(fn, compiler_options=compile_options(), **kw)``, built at its first use, so a
    module can define its jitted functions at import without starting JAX's backend. Called
    inside another trace, it is a plain nested jax.jit (JAX takes compile options at the top
    only). Anything else (``lower``, ``trace``, ``_cache_size``) is the jitted function's own."""

    def __init__(self, fn, kw):
        self._fn, self._kw, self._jitted, self._nested = fn, kw, None, None

    def jitted(self):
        if self._jitted is None:
            import jax
            self._jitted = jax.jit(self._fn, compiler_options=compile_options(), **self._kw)
        return self._jitted

    def __call__(self, *args, **kwargs):
        import jax
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((args, kwargs))):
            if self._nested is None:
                self._nested = jax.jit(self._fn, **self._kw)
            return self._nested(*args, **kwargs)
        return self.jitted()(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("__") or name in ("_fn", "_kw", "_jitted", "_nested"):
            raise AttributeError(name)
        return getattr(self.jitted(), name)


def jit(fn, **kw):
    """jax.jit for ukjax's own programs: the same, with COMPILE_OPTIONS where they apply."""
    return Jit(fn, kw)
