"""XLA:CPU settings ukjax applies before JAX starts (issue 12: small batches and gradients).

XLA:CPU runs a while loop (our ``lax.scan`` over time) as a sequence of separately dispatched
kernels, about 64 per RK4 step, unless the loop is "small": then SmallWhileLoopHoistingPass
compiles the whole loop into one function. "Small" is a threshold on the bytes the loop
accesses, 1024 by default, an XLA backend option (``xla_cpu_small_while_loop_byte_threshold``,
only settable through ``XLA_FLAGS``'s ``--xla_backend_extra_options``, not per compile). ukjax
raises it so that every loop is compiled whole. Measured on the 2-core reference machine, ratios
in one run (benchmarks/RESULTS.md, "Added by hand: issue 12"): one rollout 3-7x faster, B = 16
about 3x, B = 256 about 2x, B >= 1024 1.0-1.5x; no batch size slower. Metrics agree with the
kernel-by-kernel program to a few ulps (not bitwise: the loop's code is generated differently).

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
