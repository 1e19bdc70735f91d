"""ukjax.xla: the XLA:CPU option ukjax sets before JAX starts (every time loop compiled whole)."""
import os
import subprocess
import sys


from ukjax import xla


def test_apply_adds_the_flag_once_and_keeps_the_users_flags(monkeypatch):
    env = {}
    monkeypatch.setattr(xla, "_backends_started", lambda: False)  # as in a fresh process (undone after)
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


# --- the compile options of ukjax's own programs (xla.jit) ---

def test_compile_options_on_the_cpu_and_off_by_the_switch(monkeypatch):
    monkeypatch.setattr(xla, "_options", None)
    assert xla.compile_options({"UKJAX_XLA_DEFAULTS": "0"}) is None
    monkeypatch.setattr(xla, "_options", None)
    assert xla.compile_options({}) == xla.COMPILE_OPTIONS  # the tests run on JAX's CPU backend


def test_an_option_this_jaxlib_does_not_know_is_left_out(monkeypatch):
    """A jaxlib that does not know the option (before or after its time) compiles without it:
    same numbers, no error."""
    import jax.numpy as jnp
    monkeypatch.setattr(xla, "COMPILE_OPTIONS", {"xla_no_such_option_here": True})
    monkeypatch.setattr(xla, "_options", None)
    f = xla.jit(lambda x: x * 2 + 1)
    assert f(jnp.arange(3.0)).tolist() == [1.0, 3.0, 5.0]
    assert xla._options == {} and xla.compile_options() is None


def test_a_rollout_has_the_bits_of_the_default_code_generator():
    """The older fusion code generator (COMPILE_OPTIONS) changes compile time, not a rollout's
    numbers: every metric equal to the last bit to the same program under plain jax.jit."""
    import jax
    import numpy as np
    from ukjax import sim
    from ukjax.params import default_params
    from ukjax.tune import _as_arrays
    cfg, p = sim.Config(T=0.5, trajectory="square"), _as_arrays(default_params("square", t_s=0.2))
    assert xla.compile_options() == xla.COMPILE_OPTIONS
    ours = sim._rollout_jit(cfg, p)[0]
    plain = jax.jit(sim._rollout_and_objective, static_argnums=0)(cfg, p)[0]
    assert ours.keys() == plain.keys()
    for k in ours:
        np.testing.assert_array_equal(np.asarray(ours[k]), np.asarray(plain[k]), err_msg=k)


def test_every_program_of_the_package_goes_through_xla_jit():
    """No bare jax.jit in ukjax/ (outside xla.py and text) but the one jax.export traces through
    (an export compiles nothing): each program ukjax compiles gets the compile options."""
    import pathlib
    import re
    root = pathlib.Path(xla.__file__).parent
    bare = [f"{p.relative_to(root)}:{i}" for p in root.rglob("*.py") if p.name != "xla.py"
            for i, line in enumerate(p.read_text().splitlines(), 1)
            if re.search(r"(?<!`)\bjax\.jit\(", line.split("#")[0]) and "jax.export.export(" not in line]
    assert bare == []


def test_inside_another_trace_it_is_a_plain_nested_jit():
    """JAX refuses compile options on a nested jit: under a user's jit, vmap or grad, an xla.jit
    function is traced into the caller's program."""
    import jax
    import jax.numpy as jnp
    f = xla.jit(lambda x: jnp.sin(x) * 2)
    x = jnp.arange(3.0)
    assert jax.jit(lambda y: f(y) + 1)(x).tolist() == (f(x) + 1).tolist()
    assert jax.vmap(f)(x).tolist() == f(x).tolist()
    assert float(jax.grad(lambda y: f(y).sum())(x)[0]) == 2.0
