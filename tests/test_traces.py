"""The trace cache (ukjax/traces.py): a kept trace gives the very numbers of a fresh trace, its
key changes with whatever the trace depends on, and a bad file or an unstable key only costs
the trace."""
import os
import stat
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ukjax import sim, traces
from ukjax import tune as T
from ukjax.app.files import TraceFolder
from ukjax.params import default_params

CFG = sim.Config(T=0.6)
BASE = default_params("circle", t_s=0.3)


@pytest.fixture
def cache(tmp_path):
    """The trace cache on in a fresh folder; afterwards as it was (the CLI tests turn it on)."""
    before = traces.store()
    traces.configure(TraceFolder(str(tmp_path / "traces")))
    yield tmp_path / "traces"
    traces.configure(before)


def _files(folder):
    return sorted(p.name for p in folder.glob("*.trace")) if folder.exists() else []


def _fresh_process_memo():
    """Forget this process's loaded traces: the next call reads the file, as a new run would."""
    traces._loaded.clear()


def _simulate():
    r = sim.simulate(CFG, BASE, record_every=50)
    return r.metrics, r.record


def _tune(steps=2):
    """The train step in reverse mode (every step checkpointed), as `ukjax tune` runs it on one
    plant, and in forward mode (`--grad forward`)."""
    out = []
    for mode in ("reverse", "forward"):
        res = T.tune(CFG, BASE, ("k_c",), steps=steps, lr=0.05, mode=mode)
        out.append((res.history.objective, res.history.theta, res.grad0))
    return out


def _evaluate():
    """A plant batch sharded over the devices (2 host devices in the tests)."""
    plants = T.sample_plants(jax.random.PRNGKey(3), BASE, 4, T.PlantDistribution())
    return T.evaluate_batch(CFG, plants)


def _same(a, b):
    """Equal to the last bit (arrays, floats, dicts of them, tuples)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_kept_traces_give_the_numbers_of_a_fresh_trace(cache):
    before = traces.store()
    traces.configure(None)
    off = _simulate(), _tune(), _evaluate()
    traces.configure(TraceFolder(str(cache)))
    cold = _simulate(), _tune(), _evaluate()  # exported now, then called through the export
    names = _files(cache)
    assert {n.split("-")[0] for n in names} == {"rollout", "train_step", "evaluate_batch"}, names
    _fresh_process_memo()
    warm = _simulate(), _tune(), _evaluate()  # loaded from the files
    assert _files(cache) == names  # nothing new was traced
    _same(cold, off)
    _same(warm, off)
    traces.configure(before)


def test_the_key_follows_source_config_arguments_and_settings(cache, monkeypatch):
    p = T._as_arrays(default_params("circle"))
    k = traces.key("rollout", CFG, (p,))
    assert traces.key("rollout", CFG, (p,)) == k
    assert traces.key("rollout", sim.Config(T=0.7), (p,)) != k
    assert traces.key("rollout", sim.Config(T=0.6, trajectory="square"), (p,)) != k
    assert traces.key("evaluate_batch", CFG, (p,)) != k
    batch = jax.tree.map(lambda v: jnp.stack([v, v]), p)
    assert traces.key("rollout", CFG, (batch,)) != k  # shapes
    assert traces.key("rollout", CFG, (jax.tree.map(lambda v: v.astype(jnp.float32), p),)) != k  # dtypes
    from ukjax.batch import device_mesh
    assert traces.stable_repr(device_mesh(1)) != traces.stable_repr(device_mesh(2))  # a Mesh names its devices
    monkeypatch.setattr(traces, "_source_digest", lambda: "an edited ukjax")
    assert traces.key("rollout", CFG, (p,)) != k


def test_the_config_key_is_the_same_in_a_new_process():
    code = ("import jax; jax.config.update('jax_enable_x64', True); from ukjax import sim, traces; "
            "from ukjax.params import default_params; from ukjax.tune import _as_arrays; "
            "print(traces.key('rollout', sim.Config(T=0.6), (_as_arrays(default_params('circle')),)))")
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", ""))
    keys = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                           check=True).stdout.strip() for _ in range(2)}
    assert len(keys) == 1 and len(keys.pop()) == 64


def test_a_function_from_outside_the_package_is_never_kept(cache):
    def mine(t):
        return t
    with pytest.raises(traces._Unstable):
        traces.stable_repr(mine)
    f = traces.cached("user", jax.jit(lambda x: x * 2.0), (mine,))
    assert float(f(jnp.asarray(1.5))) == 3.0
    assert _files(cache) == []


def _toy():
    return traces.cached("toy", jax.jit(lambda x, y: (jnp.sin(x) * y, x + y)), ("toy",))


def test_a_damaged_file_is_traced_afresh(cache):
    x, y = jnp.linspace(0.0, 1.0, 5), jnp.asarray(3.0)
    good = _toy()(x, y)
    (path,) = [cache / n for n in _files(cache)]
    for damaged in (b"not a pickle", path.read_bytes()[:20]):
        path.write_bytes(damaged)
        _fresh_process_memo()
        _same(_toy()(x, y), good)


def test_files_are_whole_and_readable_under_the_umask(cache):
    old = os.umask(0o027)
    try:
        _toy()(jnp.ones(3), jnp.ones(3))
    finally:
        os.umask(old)
    names = _files(cache)
    assert names and sorted(os.listdir(cache)) == names  # no temporary file left
    for n in names:
        assert stat.S_IMODE(os.stat(cache / n).st_mode) == 0o640


def test_a_bad_argument_is_raised_as_without_the_cache(cache):
    with pytest.raises(ValueError, match="record_every"):
        sim.simulate(sim.Config(T=0.6, record_every=10**6), BASE)
    assert _files(cache) == []


def test_the_first_call_of_each_program_hands_freed_memory_back(cache, monkeypatch):
    calls = []
    monkeypatch.setattr(traces, "release_freed_memory", lambda: calls.append(1))
    f = _toy()
    x = jnp.ones(3)
    f(x, x)
    f(x, x)
    f(jnp.ones(4), jnp.ones(4))  # another shape: another program
    assert len(calls) == 2


def test_release_freed_memory_finds_glibc_where_there_is_one():
    import platform
    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert traces._malloc_trim() is not None
    assert traces.release_freed_memory() is None  # and never raises (a no-op without glibc)


def test_the_process_memo_is_bounded(cache, monkeypatch):
    monkeypatch.setattr(traces, "MEMO_SIZE", 2)
    f = _toy()
    first = [f(jnp.ones(n), jnp.ones(n)) for n in (2, 3, 4)]
    assert len(traces._loaded) == 2
    _same(f(jnp.ones(2), jnp.ones(2)), first[0])  # the evicted one, loaded again from its file
