"""ukjax.xla: the XLA:CPU option ukjax sets before JAX starts (every time loop compiled whole)."""
import os
import subprocess
import sys

import pytest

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


def test_a_refused_option_is_dropped_and_the_call_retried(monkeypatch):
    """A jaxlib that does not know the option (before or after its time) runs the program
    without it: same numbers, no error, and no option for later programs."""
    import jax.numpy as jnp
    monkeypatch.setattr(xla, "COMPILE_OPTIONS", {"xla_no_such_option_here": True})
    monkeypatch.setattr(xla, "_options", None)
    f = xla.jit(lambda x: x * 2 + 1)
    assert f(jnp.arange(3.0)).tolist() == [1.0, 3.0, 5.0]
    assert xla._options == {} and xla.compile_options() is None
    # a Jit built with the options before the refusal is retried too
    monkeypatch.setattr(xla, "_options", {"xla_no_such_option_here": True})
    g = xla.jit(lambda x: x - 1)
    g.jitted()
    monkeypatch.setattr(xla, "_options", {})
    assert g(jnp.arange(2.0)).tolist() == [-1.0, 0.0]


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


# --- wide batches: 512-bit vectors (WIDE_OPTIONS) ---

def test_lanes_counts_the_rows_one_device_holds():
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    assert xla.lanes((1.0, jnp.float64(2.0), {"a": jnp.zeros(())})) == 1
    assert xla.lanes((np.zeros((300, 4)), jnp.zeros(6))) == 300
    devs = jax.devices()
    assert len(devs) == 2  # conftest: two host devices
    x = jax.device_put(jnp.zeros(256), NamedSharding(Mesh(np.array(devs), ("b",)), PartitionSpec("b")))
    assert xla.lanes(x) == 128  # a shard's rows, not the global batch


def _spy_compile_options(monkeypatch) -> list:
    """The compiler_options of every jax.jit built from now on, in order (a list, filled as it goes)."""
    import jax
    seen = []
    real = jax.jit

    def spy(fn, compiler_options=None, **kw):
        seen.append(compiler_options)
        return real(fn, compiler_options=compiler_options, **kw)

    monkeypatch.setattr(jax, "jit", spy)
    return seen


def test_wide_options_only_for_wide_calls_and_off_by_the_switch(monkeypatch):
    """A call with at least WIDE_LANES rows per device compiles with WIDE_OPTIONS; a narrower one
    (and one without the CPU defaults) without them."""
    import jax.numpy as jnp
    monkeypatch.setattr(xla, "_options", None)
    assert xla.compile_options({}, wide=True) == dict(xla.COMPILE_OPTIONS, **xla.WIDE_OPTIONS)
    monkeypatch.setattr(xla, "_options", None)
    assert xla.compile_options({"UKJAX_XLA_DEFAULTS": "0"}, wide=True) is None
    monkeypatch.setattr(xla, "_options", None)
    seen = _spy_compile_options(monkeypatch)
    f = xla.jit(lambda x: x * 3.0)
    assert f(jnp.ones(xla.WIDE_LANES - 1)).tolist() == [3.0] * (xla.WIDE_LANES - 1)
    assert f(jnp.ones(xla.WIDE_LANES)).tolist() == [3.0] * xla.WIDE_LANES
    f(jnp.ones(xla.WIDE_LANES + 1))  # the wide jit again: no third program
    assert seen == [xla.COMPILE_OPTIONS, dict(xla.COMPILE_OPTIONS, **xla.WIDE_OPTIONS)]


def test_wide_false_never_compiles_the_wide_options(monkeypatch, tmp_path):
    """xla.jit(fn, wide=False) (tune's held-out evaluation): a wide call compiles without
    WIDE_OPTIONS, and so does the call through its kept trace (traces.cached)."""
    import jax.numpy as jnp
    from ukjax import traces
    from ukjax.app.files import TraceFolder
    monkeypatch.setattr(xla, "_options", None)
    seen = _spy_compile_options(monkeypatch)
    f = xla.jit(lambda x: x * 5.0, wide=False)
    assert f.wide is False and xla.jit(lambda x: x).wide is None
    assert f(jnp.ones(xla.WIDE_LANES)).tolist() == [5.0] * xla.WIDE_LANES
    assert seen == [xla.COMPILE_OPTIONS]
    monkeypatch.setattr(traces, "_store", None)
    traces.configure(TraceFolder(str(tmp_path / "traces")))
    try:
        g = traces.cached("wide_false_test", xla.jit(lambda x: x * 7.0, wide=False))
        assert g(jnp.ones(2 * xla.WIDE_LANES)).tolist() == [7.0] * (2 * xla.WIDE_LANES)
    finally:
        traces.configure(None)
    assert all(o == xla.COMPILE_OPTIONS for o in seen if o is not None) and len(seen) >= 2
    with pytest.raises(ValueError, match="wide must be None or False"):
        xla.jit(lambda x: x, wide=True)


def test_a_refused_wide_option_drops_only_itself(monkeypatch):
    """A jaxlib that does not know the wide option runs wide calls without it, and keeps the
    other options for every call."""
    import jax.numpy as jnp
    monkeypatch.setattr(xla, "WIDE_OPTIONS", {"xla_no_such_wide_option": 1})
    monkeypatch.setattr(xla, "_options", None)
    monkeypatch.setattr(xla, "_wide_ok", True)
    f = xla.jit(lambda x: x + 1.0)
    assert f(jnp.zeros(xla.WIDE_LANES)).tolist() == [1.0] * xla.WIDE_LANES
    assert not xla._wide_ok and xla.compile_options() == xla.COMPILE_OPTIONS
    assert xla.compile_options(wide=True) == xla.COMPILE_OPTIONS
    assert f(jnp.zeros(2)).tolist() == [1.0, 1.0]


def test_wide_vectors_reach_llvm(tmp_path):
    """The option is XLA's: the generated LLVM functions of a wide call prefer 512-bit vectors,
    those of a narrow call XLA's default of 256 (XLA's own dump of the code it compiled)."""
    code = ("import ukjax, jax.numpy as jnp\n"
            "f = ukjax.xla.jit(lambda x: jnp.sin(x) * x + 1.0)\n"
            f"f(jnp.zeros({xla.WIDE_LANES})).block_until_ready(); f(jnp.zeros(3)).block_until_ready()\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                   env=dict(os.environ, XLA_FLAGS=f"--xla_dump_to={tmp_path}"))
    import re
    widths = {}
    for ll in tmp_path.glob("*jit__lambda*ir-with-opt.ll"):
        widths[ll.name] = set(re.findall(r'"prefer-vector-width"="(\d+)"', ll.read_text()))
    assert sorted(w for ws in widths.values() for w in ws) == ["256", "512"], widths


def test_a_wide_batch_has_the_bits_of_the_narrow_code():
    """512-bit vectors change speed, not a rollout's numbers: every metric of a batch of plants
    equal to the last bit to the same program without WIDE_OPTIONS (so a rollout's bits still
    do not depend on the batch it runs in)."""
    import jax
    import numpy as np
    from ukjax import sim, tune
    from ukjax.params import default_params
    cfg = sim.Config(T=0.3, trajectory="square")
    plants = tune._as_arrays(tune.sample_plants(jax.random.PRNGKey(2), default_params("square", t_s=0.1),
                                                2 * xla.WIDE_LANES))
    fn = jax.vmap(lambda p: sim._rollout_and_objective(cfg, p)[0], in_axes=(tune.plant_axes(),))
    assert xla.lanes(plants) >= xla.WIDE_LANES
    wide = xla.jit(fn)(plants)
    narrow = jax.jit(fn, compiler_options=xla.compile_options())(plants)
    for k in wide:
        np.testing.assert_array_equal(np.asarray(wide[k]), np.asarray(narrow[k]), err_msg=k)
