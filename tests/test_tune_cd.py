"""benchmarks/tune_cd.py (the no-autodiff peer of `ukjax tune`): its J is objective.py's J, its
settings are ukjax.tune's, and its central-difference gradient on numba rollouts agrees with
ukjax's exact gradient (T = 2 s)."""
import importlib.util
import inspect
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("numba")

from ukjax import Config, default_params, objective, simulate, tune  # noqa: E402
from ukjax.objective import E_REF, ESS_REF, U_PEAK_REF, U_REF, Weights  # noqa: E402

T, T_S = 2.0, 1.0  # t_s < T (sim.check_run)


@pytest.fixture(scope="module")
def cd():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "tune_cd.py"
    spec = importlib.util.spec_from_file_location("tune_cd", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_settings_are_ukjax_tunes(cd):
    assert cd.NAMES == tune.DEFAULT_TUNED["arc"]
    assert (cd.CLIP_NORM, cd.LOG_RANGE, cd.GRAD_LIMIT, cd.MAX_BAD_STEPS) == (
        tune.CLIP_NORM, tune.LOG_RANGE, tune.GRAD_LIMIT, tune.MAX_BAD_STEPS)
    assert cd.LR == inspect.signature(tune.tune_and_evaluate).parameters["lr"].default
    assert cd.WEIGHTS == Weights()._asdict()
    assert (cd.E_REF, cd.ESS_REF, cd.U_REF, cd.U_PEAK_REF) == (E_REF, ESS_REF, U_REF, U_PEAK_REF)
    ref = default_params("circle")._asdict()
    assert {k: ref[k] for k in cd.CIRCLE} == pytest.approx(cd.CIRCLE, rel=1e-15)
    assert math.isinf(ref["U_max"]) and ref["noise_q"] == ref["noise_v"] == 0  # U_excess2 = 0


def test_objective_is_ukjax_objective(cd):
    m = {k: float(v) for k, v in simulate(Config(T=T, dt=1e-3), default_params("circle", t_s=T_S)).metrics.items()}
    assert cd.objective(m) == pytest.approx(float(objective(m)), rel=1e-14)
    w = Weights(w_e=0.5, w_ss=2.0, w_u=3.0, w_alpha=0.7, w_peak=0.3, w_sat=1.5)
    m2 = dict(m, U_peak=37.0, U_excess2=4.0, alpha_max=0.2)
    assert cd.objective(m2, w._asdict()) == pytest.approx(float(objective(m2, w)), rel=1e-14)


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_central_differences_match_the_exact_gradient(cd):
    # the exact gradient on the nominal plant, in log space: the train step in forward mode (`--grad
    # forward`; the default reverse mode equals it to roundoff, tests/test_gradients.py)
    p = default_params("circle", t_s=T_S)
    names = tune.DEFAULT_TUNED["arc"]
    step = tune.make_train_step(tune.objective_fn(Config(T=T, dt=1e-3), names, batched=False),
                                tune.make_optimizer(cd.LR), "forward")
    u = jnp.log(jnp.asarray([getattr(p, n) for n in names]))
    _, _, J_exact, exact, _, _ = step(u, tune.make_optimizer(cd.LR).init(u), p)
    exact = np.asarray(exact)
    J, g = cd.loss_and_grad(np.asarray(u), dict(cd.CIRCLE, t_s=T_S), T, 1e-3, 1e-4)
    assert J == pytest.approx(float(J_exact), rel=1e-9)
    # measured: 4e-6 at most (eps, k_b); h = 1e-3 gives 1e-4 on Omega (truncation), 1e-5 about the same
    np.testing.assert_allclose(g, exact, rtol=1e-4, atol=1e-4 * np.abs(exact).max())
