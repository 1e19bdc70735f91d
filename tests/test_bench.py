"""The benchmark peers (ukjax/bench/peers.py) against ukjax, and the bench plumbing.

The peers re-implement the closed loop without ukjax (NumPy over the batch, numba prange, scipy
solve_ivp on the NumPy peer's right-hand side), so agreement here checks both sides. numba and
scipy come with the test extra (pip install -e '.[test]'), so these run in CI rather than skip.
Short horizons, tiny batches; no timings are asserted (those are benchmarks, not tests).
"""
import ast
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ukjax import xla
from ukjax.bench import harness as bench
from ukjax.bench import peers
from ukjax.objective import objective
from ukjax.params import Params, default_params
from ukjax.sim import Config, rollout

T = 3.0   # past t_s = 2 s, so e_max and e_ss_rms cover a steady-state window
B = 16    # the 2 x 2 x 2 x 2 corners of the sweep box: the extreme gains of the benchmark
FLOAT_METRICS = [m for m in peers.METRICS if m != "diverged"]


def _params(values):
    p = dict(default_params("circle")._asdict())
    p.update(values)
    return p


def _ukjax(params, n, T=T, dt=1e-3):
    """ukjax metrics of n rollouts (vmap over every field given as an array)."""
    cfg = Config(T=T, dt=dt)
    axes = Params(*(0 if np.ndim(params[f]) else None for f in Params._fields))
    p = Params(*(jnp.asarray(params[f], jnp.float64) for f in Params._fields))
    out = xla.jit(jax.vmap(lambda q: rollout(cfg, q)[0], in_axes=(axes,)))(p)
    out = {k: np.asarray(v) for k, v in out.items()}
    out["objective"] = np.asarray(objective(out))  # J is computed from the metrics, outside the rollout
    return out


def _assert_agree(got, ref, rtol):
    for k in FLOAT_METRICS:
        np.testing.assert_allclose(np.asarray(got[k], float), ref[k], rtol=rtol, atol=0, err_msg=k)
    np.testing.assert_array_equal(np.asarray(got["diverged"], bool), ref["diverged"])


@pytest.fixture(scope="module")
def corners():
    params = _params(peers.sweep_values(B))
    return params, _ukjax(params, B)


def test_sweep_values_grid():
    v = peers.sweep_values(16384)
    assert peers.sweep_shape(16384) == (16, 16, 8, 8)
    for k, (lo, hi) in peers.SWEEP_BOX.items():
        assert v[k].shape == (16384,)
        assert np.isclose(v[k].min(), lo) and np.isclose(v[k].max(), hi)
    assert len({tuple(r) for r in np.stack(list(v.values()), 1)}) == 16384


def test_numpy_peer_matches_ukjax(corners):
    params, ref = corners
    assert not ref["diverged"].any() and (ref["e_ss_rms"] > 0).all()
    _assert_agree(peers.numpy_rollouts(params, B, T), ref, 1e-6)


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_numba_peer_matches_ukjax(corners):
    pytest.importorskip("numba")
    params, ref = corners
    _assert_agree(peers.numba_rollouts(params, B, T), ref, 1e-6)
    _assert_agree(peers.numba_rollouts(params, B, T, parallel=False), ref, 1e-6)  # the scalar kernel


def test_peers_flag_divergence_like_ukjax():
    """An unstable step (k_c dt far outside RK4's region) is flagged and frozen the same way."""
    params = _params({"k_c": np.array([8.0, 1e5]), "eps": np.array([1e-3, 1e-3])})
    ref = _ukjax(params, 2, T=0.5)
    assert list(ref["diverged"]) == [False, True]
    got = peers.numpy_rollouts(params, 2, 0.5)
    np.testing.assert_array_equal(got["diverged"], ref["diverged"])
    _assert_agree({k: np.asarray(v)[:1] for k, v in got.items()}, {k: v[:1] for k, v in ref.items()}, 1e-6)
    assert all(np.isfinite(got[k]).all() for k in FLOAT_METRICS)


def test_numba_peer_flags_divergence_like_ukjax():
    pytest.importorskip("numba")
    params = _params({"k_c": np.array([8.0, 1e5]), "eps": np.array([1e-3, 1e-3])})
    ref = _ukjax(params, 2, T=0.5)
    got = peers.numba_rollouts(params, 2, 0.5)
    np.testing.assert_array_equal(got["diverged"], ref["diverged"])
    _assert_agree({k: np.asarray(v)[:1] for k, v in got.items()}, {k: v[:1] for k, v in ref.items()}, 1e-6)


def test_c_roofline_matches_ukjax(corners):
    """The C roofline kernel (gcc -O3 -march=native -ffast-math, OpenMP) gives ukjax's metrics;
    skipped where no C compiler is present (the bench then skips it with a note)."""
    from ukjax.bench import cpeer
    if not cpeer.available():
        pytest.skip("no C compiler")
    params, ref = corners
    _assert_agree(cpeer.c_rollouts(params, B, T), ref, 1e-6)


def test_c_roofline_flags_divergence_like_ukjax():
    """-ffast-math may drop isfinite: the kernel tests the exponent bits, and freezes the rollout."""
    from ukjax.bench import cpeer
    if not cpeer.available():
        pytest.skip("no C compiler")
    params = _params({"k_c": np.array([8.0, 1e5, 8.0]), "eps": np.array([1e-3, 1e-3, 2e-3])})
    ref = _ukjax(params, 3, T=0.5)
    got = cpeer.c_rollouts(params, 3, 0.5)
    np.testing.assert_array_equal(got["diverged"], [False, True, False])
    assert all(np.isfinite(got[k]).all() for k in FLOAT_METRICS)
    keep = np.array([0, 2])
    _assert_agree({k: np.asarray(v)[keep] for k, v in got.items()}, {k: v[keep] for k, v in ref.items()}, 1e-6)


def test_scipy_peer_matches_ukjax():
    """solve_ivp (LSODA, rtol 1e-10) on the reference model against RK4 at dt 1 ms."""
    pytest.importorskip("scipy")
    params = _params(peers.sweep_values(B))
    one = {k: (v[0] if np.ndim(v) else v) for k, v in params.items()}
    ref = _ukjax({k: (v[:1] if np.ndim(v) else v) for k, v in params.items()}, 1, T=2.5)
    got = peers.scipy_rollout(one, 2.5)
    _assert_agree({k: np.atleast_1d(v) for k, v in got.items()}, {k: np.atleast_1d(v) for k, v in ref.items()}, 1e-5)


def test_runner_worker_answers_like_the_library():
    """The bench's worker process (python -m ukjax.bench.runner serve) returns the peer's metrics."""
    base = dict(default_params("circle")._asdict())
    w = bench.Worker("numpy-vec", {"impl": "numpy"})
    try:
        a = w.ask({"op": "metrics", "B": 16, "T": 0.05, "base": base, "first": 3})
        t = w.ask({"op": "throughput", "B": 4, "T": 0.01, "base": base, "repeats": 2, "min_time": 100})
    finally:
        w.close()
    assert a["ok"] and t["ok"], (a, t)
    params = _params({k: v[:3] for k, v in peers.sweep_values(16).items()})
    direct = peers.numpy_rollouts(params, 3, 0.05)
    for k in FLOAT_METRICS:
        np.testing.assert_allclose(a["metrics"][k], direct[k], rtol=1e-12)
    assert len(t["times"]) == 2 and t["steps"] == 10 and t["maxrss_mb"] > 0


def test_bench_bad_out_is_one_line_exit_2(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = subprocess.run([sys.executable, "-m", "ukjax.cli", "bench", "--quick", "--out", str(f)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "not a folder" in r.stderr
    assert f.read_text() == "x"


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_ukjax_worker_gets_its_device_count_and_precision():
    """A ukjax worker runs with the host-device count and float type of its spec (set in its
    environment before JAX starts), and its metrics match this process's float64 rollouts."""
    base = dict(default_params("circle")._asdict())
    w = bench.Worker("ukjax-f64-2dev", {"impl": "ukjax", "x64": True, "devices": 2})
    try:
        a = w.ask({"op": "metrics", "B": 16, "T": 0.05, "base": base})
        t = w.ask({"op": "throughput", "B": 16, "T": 0.05, "base": base, "repeats": 1, "min_time": 0})
        s = w.ask({"op": "single", "B": 3, "T": 2.1, "base": base, "repeats": 2, "min_time": 100})
        g = w.ask({"op": "grad", "what": "grad", "remat": "auto", "B": 4, "T": 0.05, "base": base,
                   "repeats": 2, "min_time": 100})
    finally:
        w.close()
    assert a["ok"] and t["ok"] and s["ok"] and g["ok"], (a, t, s, g)
    # the gradient job times the executable it compiled: no pass compiles (one that did was the
    # figure: 2.7-5.1 s for a 0.57 s gradient), and its gradient is the library's
    assert g["compiles_while_timed"] == 0 and len(g["times"]) == 2
    from ukjax import tune
    from ukjax.bench.runner import GRAD_PARAMS
    p0 = default_params("circle")
    cfg = Config(T=0.05, dt=1e-3)
    assert g["remat_every"] == tune.remat_for(cfg, "reverse", 4) == 50  # tune's choice, as the worker ran it
    loss = tune.objective_fn(cfg, GRAD_PARAMS, batched=True, remat_every=50)
    plants = tune._as_arrays(tune.sample_plants(jax.random.PRNGKey(0), p0, 4))
    (J, _), dJ = jax.value_and_grad(loss, has_aux=True)(jnp.asarray([getattr(p0, k) for k in GRAD_PARAMS]), plants)
    np.testing.assert_allclose(g["value"], float(J), rtol=1e-12)
    np.testing.assert_allclose([g["grad"][k] for k in GRAD_PARAMS], np.asarray(dJ), rtol=1e-9)
    assert t["rows"] == 16 and t["steps"] == 50  # 8 rollouts on each of 2 devices (batch.device_mesh(2) fails on 1)
    assert t["compile_s"] == 0.0  # the same compiled runner as the metrics job
    ref = _ukjax(_params(peers.sweep_values(16)), 16, T=0.05)
    for k in FLOAT_METRICS:
        np.testing.assert_allclose(a["metrics"][k], ref[k], rtol=1e-12, err_msg=k)
    # the single job runs the same grid one rollout at a time through ukjax.simulate (T > t_s)
    ref = _ukjax(_params(peers.sweep_values(3)), 3, T=2.1)
    for k in FLOAT_METRICS:
        np.testing.assert_allclose(s["metrics"][k], ref[k], rtol=1e-12, err_msg=k)
    assert len(s["times"]) == 2 and s["rows"] == 3 and s["steps"] == 2100


def test_peers_import_no_ukjax():
    """The peers are an independent implementation: peers.py imports nothing from ukjax."""
    tree = ast.parse(Path(peers.__file__).read_text(encoding="utf-8"))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert names and not [m for m in names if m.split(".")[0] == "ukjax" or m == ""], names


def test_bench_without_the_extra_names_it(tmp_path, monkeypatch):
    """No numba: bench.run raises one ValueError naming the extra, and writes nothing."""
    monkeypatch.setitem(sys.modules, "numba", None)  # find_spec("numba") is None, as when not installed
    out = tmp_path / "b"
    with pytest.raises(ValueError, match=r"numba .*pip install 'ukjax\[bench\]'") as err:
        bench.run(out=str(out), quick=True)
    assert "\n" not in str(err.value)
    assert not out.exists()


def test_bench_without_the_extra_is_one_line_exit_2(tmp_path):
    code = ("import sys; sys.modules['numba'] = None; from ukjax.cli import main; "
            f"sys.exit(main(['bench', '--quick', '--out', {str(tmp_path / 'b')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "pip install 'ukjax[bench]'" in r.stderr, r.stderr
    assert not (tmp_path / "b").exists()
