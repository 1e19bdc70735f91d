"""ukjax.xla: the XLA:CPU option ukjax sets before JAX starts (every time loop compiled whole)."""
import os
import subprocess
import sys

from ukjax import xla


def test_apply_adds_the_flag_once_and_keeps_the_users_flags():
    env = {}
    xla._backends_started = lambda: False  # as in a fresh process  # noqa: E731
    try:
        assert xla.apply(env) and env["XLA_FLAGS"] == xla.FLAG
        assert xla.apply(env) and env["XLA_FLAGS"] == xla.FLAG  # not twice
        env = {"XLA_FLAGS": "--foo=1"}
        assert xla.apply(env) and env["XLA_FLAGS"].split() == ["--foo=1", xla.FLAG]
        # the user's own backend options win: left alone
        env = {"XLA_FLAGS": "--xla_backend_extra_options=xla_cpu_disable_slp_vectorizer=true"}
        assert not xla.apply(env) and xla.FLAG not in env["XLA_FLAGS"]
        for off in ("0", "off", "No", "false"):
            env = {"UKJAX_XLA_DEFAULTS": off}
            assert not xla.apply(env) and "XLA_FLAGS" not in env
    finally:
        del xla._backends_started


def _fresh(code: str, **env) -> str:
    full = dict(os.environ, **env)
    full.pop("XLA_FLAGS", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=full,
                          check=True).stdout


PROBE = ("import ukjax, jax, jax.numpy as jnp\n"
         "f = jax.jit(lambda x: jax.lax.scan(lambda c, _: (jnp.sin(c) / 1.1 + 1, None), x, None, length=9)[0])\n"
         "print(ukjax.xla.active(), 'xla_cpu_small_call' in f.lower(jnp.zeros(1000)).compile().as_text())\n")


def test_import_ukjax_compiles_time_loops_whole_in_a_fresh_process():
    # the option reaches XLA: the while loop (4 kB carried, above XLA's default of 1 kB) becomes one
    # hoisted call (SmallWhileLoopHoistingPass)
    assert _fresh(PROBE).split() == ["True", "True"]
    assert _fresh(PROBE, UKJAX_XLA_DEFAULTS="0").split() == ["False", "False"]


def test_too_late_after_jax_started_is_reported_not_claimed():
    code = ("import jax, jax.numpy as jnp; jnp.zeros(1).block_until_ready()\n" + PROBE)
    assert _fresh(code).split() == ["False", "False"]
