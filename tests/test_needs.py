"""A rollout that returns only some metrics (Config.metrics), as tune's loss runs it: the same
values as the full rollout for those metrics, nothing else computed or carried, the same
objective and the same gradient; and objective.needed, the metrics J reads for its weights."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ukjax import metrics as M
from ukjax import tune, xla
from ukjax.objective import Weights, needed, objective
from ukjax.params import default_params
from ukjax.sim import Config, rollout

_roll = xla.jit(rollout, static_argnums=0)

# one of each loop: continuous ARC, PID, sampled with delay and noise, a voltage limit
LOOPS = {
    "arc": (dict(), {}),
    "pid": (dict(controller="pid"), {}),
    "sampled": (dict(control_period=0.002, delay=1, sensor_noise=True), dict(noise_q=1e-4, noise_v=1e-3, U_max=30.0)),
    "limited": (dict(voltage_limit=True), dict(U_max=24.0)),
}


def _cfg_params(loop, **kw):
    ckw, pkw = LOOPS[loop]
    cfg = Config(T=1.5, **ckw, **kw)
    if cfg.sampled:
        cfg = dataclasses.replace(cfg, voltage_limit=True)
    return cfg, default_params("circle", t_s=0.5, **pkw)


@pytest.mark.parametrize("loop", list(LOOPS))
@pytest.mark.parametrize("keep", [("e_rms",), ("U_peak", "t_settle"), ("overshoot", "U_excess2", "e_max"),
                                  "objective"])
def test_kept_metrics_equal_the_full_rollout(loop, keep):
    """Exactly the asked metrics (and 'diverged', 'hardware') come back, each as the full rollout has it: bit
    for bit in most loops; the limited loop compiles into other fusions and moved U_A_rms by 1e-13."""
    cfg, p = _cfg_params(loop)
    keep = needed() if keep == "objective" else keep
    full, _ = _roll(cfg, p)
    some, _ = _roll(dataclasses.replace(cfg, metrics=keep), p)
    assert set(some) == set(keep) | set(M.ALWAYS)
    for k in keep:
        # U_tv sums differences of nearly equal voltages: the limited loop's 1e-13 moves it by up to 4e-12
        rtol = 1e-10 if k == "U_tv" else 1e-12
        np.testing.assert_allclose(float(some[k]), float(full[k]), rtol=rtol, atol=1e-300, err_msg=k)
    assert bool(some["diverged"]) == bool(full["diverged"])
    if set(needed()) <= set(keep):
        np.testing.assert_allclose(float(objective(some)), float(objective(full)), rtol=1e-12)


@pytest.mark.parametrize("limited", [False, True])
def test_only_the_accumulators_of_kept_metrics_are_carried(limited):
    """The observer's carry shrinks to what the kept metrics read (SERVES), so the loop neither
    updates nor, in reverse mode, stores or differentiates the rest."""
    p = default_params("circle", U_max=24.0)
    full = jax.tree.leaves(M.table2(p, 1e-3, limited=limited).init())
    lean = M.table2(p, 1e-3, limited=limited, needs=needed()).init()
    kept = {f for f in M.Acc._fields if getattr(lean, f) is not None}
    assert kept == ({"e2", "ess2", "u2", "tv"} | ({"lim"} if limited else set()))
    assert {f for f in M.Acc._fields if getattr(M.table2(p, 1e-3, limited=limited, needs=needed(hardware=False)).init(), f)
            is not None} == ({"e2", "ess2", "u2"} | ({"lim"} if limited else set()))
    assert len(jax.tree.leaves(lean)) < len(full)
    one = M.table2(p, 1e-3, limited=limited, needs=("t_settle",)).init()
    assert {f for f in M.Acc._fields if getattr(one, f) is not None} == {"t_out"}


def test_metrics_setting_is_checked():
    assert Config(metrics=["e_rms", "U_peak", "e_rms"]).metrics == ("U_peak", "e_rms")
    with pytest.raises(ValueError, match="unknown metric 'e_rmss'"):
        Config(metrics=("e_rmss",))
    with pytest.raises(ValueError, match="unknown metric 'diverged'"):
        Config(metrics=("diverged",))
    with pytest.raises(ValueError, match="tuple of metric names"):
        Config(metrics="e_rms")


def test_needed_follows_the_weights():
    assert needed() == ("U_A_rms", "U_B_rms", "U_C_rms", "U_excess2", "U_tv", "e_rms", "e_ss_rms")
    assert needed(hardware=False) == ("U_A_rms", "U_B_rms", "U_C_rms", "U_excess2", "e_rms", "e_ss_rms")
    assert needed(Weights(w_e=0.0, w_ss=0.0, w_u=0.0, w_sat=0.0, w_alpha=2.0, w_tv=0.0)) == ("alpha_max",)
    assert "U_peak" in needed(Weights(w_peak=1.0))
    assert needed(Weights(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) == ("e_rms",)


def test_objective_reads_only_weighted_terms():
    """J from needed(w)'s metrics alone equals J from them all; a weight-0 term is never read."""
    m = {k: 1.0 + i for i, k in enumerate(M.METRIC_NAMES)}
    m["hardware"] = True
    for w in (Weights(), Weights(w_alpha=0.5, w_peak=2.0, w_e=3.0), Weights(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)):
        assert objective({k: m[k] for k in needed(w) + M.ALWAYS}, w) == objective(m, w)
    assert objective({"e_rms": 2.0}, Weights(w_e=1.0, w_ss=0.0, w_u=0.0, w_sat=0.0)) == 2.0 / 1e-3


@pytest.mark.parametrize("mode", ["reverse", "forward"])
def test_tune_gradient_equals_the_full_rollout_gradient(mode):
    """tune.objective_fn keeps only needed(w); its gradient is that of the loss over the full
    rollout (the dropped metrics carry no cotangent into J). Central differences of the lean
    loss are checked in test_gradients.py."""
    cfg = Config(T=1.0)
    names = tune.DEFAULT_TUNED["arc"]
    p0 = default_params("circle", t_s=0.5)
    theta = jnp.asarray([float(getattr(p0, n)) for n in names])
    data = tune._as_arrays(p0)
    diff = jax.grad if mode == "reverse" else jax.jacfwd
    g = {}
    for full in (False, True):
        loss = tune.objective_fn(cfg, names, batched=False, full_metrics=full, remat_every=tune.remat_for(cfg, mode))
        g[full] = np.asarray(xla.jit(diff(lambda th, p: loss(th, p)[0]))(theta, data))
    assert np.all(np.isfinite(g[False])) and np.all(g[False] != 0)
    # the full rollout also carries U_tv's accumulator (a zero cotangent here: no hardware), which
    # XLA fuses into the backward pass differently: 2e-12 relative seen on d/d eps
    np.testing.assert_allclose(g[False], g[True], rtol=1e-11)
