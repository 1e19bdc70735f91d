"""batch.py: chunked, sharded, vmapped rollouts against single rollouts; one compile; forward-mode
sensitivities against central differences; divergence flags."""
import jax
import numpy as np
import pytest

from ukjax import batch
from ukjax.params import default_params
from ukjax.sim import METRIC_NAMES, Config, simulate

CFG = Config(T=0.5)
BASE = default_params("circle", t_s=0.2)
SWEPT = ("k_a", "k_b")
VALUES = np.array([[0.5, 0.01], [2.0, 0.1], [8.0, 1.0], [1.0, 0.5], [4.0, 0.05]])


def _loop(cfg, values, swept):
    """The independent path: one jitted single rollout (sim.simulate) per row."""
    out = {k: [] for k in METRIC_NAMES}
    for row in values:
        m = simulate(cfg, BASE._replace(**dict(zip(swept, map(float, row))))).metrics
        for k in METRIC_NAMES:
            out[k].append(m[k])
    return {k: np.array(v) for k, v in out.items()}


def _run(values, **kw):
    outs = list(batch.run_batch(CFG, BASE, lambda a, b: values[a:b], len(values), SWEPT, **kw))
    return outs, {k: np.concatenate([o.outputs[k] for o in outs]) for k in outs[0].outputs}


def test_conftest_gives_two_devices():
    assert len(jax.devices()) == 2


def test_sharded_equals_unsharded_equals_loop():
    # 5 rollouts in chunks of 2 per device x 2 devices: the last chunk is padded
    chunks2, sharded = _run(VALUES, chunk=2, devices=2)
    assert [(c.start, c.stop) for c in chunks2] == [(0, 4), (4, 5)]
    _, single = _run(VALUES, chunk=3, devices=1)
    loop = _loop(CFG, VALUES, SWEPT)
    for k in METRIC_NAMES:
        np.testing.assert_allclose(sharded[k], single[k], rtol=1e-12, atol=0, err_msg=k)
        np.testing.assert_allclose(sharded[k], loop[k], rtol=1e-12, atol=0, err_msg=k)
    assert sharded["e_rms"].shape == (5,)
    assert len(set(np.round(sharded["alpha_max"], 12))) == 5  # the rows really differ


def test_output_is_sharded_over_the_batch_axis():
    runner = batch.make_runner(CFG, SWEPT, chunk=2, devices=2)
    x = batch._to_device(runner, VALUES[:4])
    assert len(x.sharding.device_set) == 2
    assert x.addressable_shards[0].data.shape == (2, 2)
    out = runner.fn(x, BASE, batch._to_device(runner, np.arange(4, dtype=np.int32)))
    assert len(out["e_rms"].sharding.device_set) == 2


def test_one_compile_for_all_chunks():
    runner = batch.make_runner(CFG, SWEPT, chunk=1, devices=2)
    chunks = list(batch.run_batch(CFG, BASE, lambda a, b: VALUES[a:b], len(VALUES), SWEPT, runner=runner))
    assert len(chunks) == 3
    assert runner.fn._cache_size() == 1
    # a later sweep with the same settings reuses the same compiled function
    assert batch.make_runner(CFG, SWEPT, chunk=1, devices=2) is runner


def test_skip_and_chunk_rows():
    _, full = _run(VALUES, chunk=2, devices=2, chunk_rows=3)
    done, part = _run(VALUES, chunk=2, devices=2, chunk_rows=3, skip=lambda i: i == 0)
    assert [(c.start, c.stop) for c in done] == [(3, 5)]
    np.testing.assert_array_equal(part["e_rms"], full["e_rms"][3:])


def test_sensitivity_matches_central_differences():
    wrt = ("k_a", "k_b")
    x0 = np.array([[2.0, 0.1], [0.7, 0.4]])
    _, out = _run(x0, chunk=1, devices=2, wrt=wrt)
    for r, row in enumerate(x0):
        for j, name in enumerate(wrt):
            h = 1e-4 * row[j]
            up, dn = row.copy(), row.copy()
            up[j] += h
            dn[j] -= h
            mu = simulate(CFG, BASE._replace(**dict(zip(wrt, map(float, up))))).metrics
            md = simulate(CFG, BASE._replace(**dict(zip(wrt, map(float, dn))))).metrics
            # U_A_rms (about 20 V, small slope) goes through the boundary-layer switch of tau3,
            # so its differences wobble at the 1e-4 level whatever h; the others are smooth
            for metric, rel, abs_ in (("alpha_max", 1e-6, 0), ("e_rms", 1e-6, 0), ("U_A_rms", 1e-3, 1e-8)):
                fd = (mu[metric] - md[metric]) / (2 * h)
                ad = out[batch.sens_name(metric, name)][r]
                assert ad == pytest.approx(fd, rel=rel, abs=abs_), (metric, name, r)
    # the derivative outputs sit beside the metrics, and the metrics are unchanged by them
    _, plain = _run(x0, chunk=1, devices=2)
    np.testing.assert_allclose(out["e_rms"], plain["e_rms"], rtol=1e-13)


def test_sensitivity_only_for_swept_parameters():
    with pytest.raises(ValueError, match="not swept"):
        batch.batched_fn(CFG, SWEPT, wrt=("eps",))


def test_divergence_is_flagged_and_metrics_stay_finite():
    cfg = Config(T=0.5, max_state=3.0)  # a start at X = 5 m is out of bounds at once
    vals = np.array([[1.05], [5.0]])
    out = dict(batch.run_all(cfg, BASE, {"x0": vals[:, 0]}, chunk=1, devices=2))
    assert out["diverged"].tolist() == [False, True]
    for k in METRIC_NAMES:
        assert np.all(np.isfinite(out[k].astype(float))), k


def test_bad_arguments():
    with pytest.raises(ValueError, match="devices must be between"):
        batch.make_runner(CFG, SWEPT, devices=3)
    with pytest.raises(ValueError, match="chunk must be"):
        batch.make_runner(CFG, SWEPT, chunk=0)
    with pytest.raises(ValueError, match="unknown parameter"):
        batch.in_axes_for(("k_z",))
