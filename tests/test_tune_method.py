"""`ukjax tune --method` (issue 29): the gradient check (informative in a continuous loop, not
under sampled control with a 24 V limit, where dJ/du is 1e17 and more), CMA-ES (evosax) chosen
by auto where the gradient is not informative, reproducible by --seed, the same on one device
and two, within its box; summary.json's method, method_reason, rollouts, gradient_check."""
import csv
import json
import math
import os

import jax
import numpy as np
import pytest

from ukjax import cli, tune
from ukjax.params import default_params
from ukjax.sim import Config, simulate

NAMES = tune.DEFAULT_TUNED["arc"]
#: the chattering row of issue 29's table (24 V, Tc 2 ms, delay 1, the paper's gains), shortened
HW = dict(control_period=0.002, delay=1)


def _load(d, name):
    with open(os.path.join(d, name)) as f:
        return json.load(f)


def _check(cfg, base, lr=0.05):
    """The gradient check as tune_and_evaluate runs it, on the nominal plant."""
    step, theta0, data, n = tune.train_setup(cfg, base, NAMES, lr)
    _, u0, state0 = tune.start_state(theta0, lr)
    first = step(u0, state0, data)
    cfg = tune.with_hardware(cfg, base)
    pop = tune._population_program(cfg, NAMES, False, "mean", None)
    return tune.gradient_check(pop, u0, first[3], data, tune.check_step(lr, len(NAMES)),
                               jax.random.fold_in(jax.random.PRNGKey(0), 2), n)


def test_gradient_check_informative_in_a_continuous_loop():
    """No limit, continuous control, T = 1 s: along every direction the secant over adam's first
    step (0.05 sqrt(6) = 0.12 in log gains) is within a few % of s g.d (measured: 3-4%)."""
    c = _check(Config(T=1.0), default_params("circle", t_s=0.5))
    assert c.informative and np.all(c.rel_error < 0.2), c
    assert c.step == pytest.approx(0.05 * math.sqrt(6)) and c.rollouts == 4
    assert np.allclose(np.linalg.norm(c.directions, axis=1), 1.0)
    np.testing.assert_allclose(c.observed, c.predicted, rtol=0.2)
    d = c.as_dict()
    assert d["informative"] is True and d["n_agree"] == 3 and d["threshold"]["rel_error_below"] == tune.CHECK_TOL


def test_gradient_check_not_informative_under_sampled_control_and_a_limit():
    """24 V, Tc 2 ms, delay 1, eps 1e-3 (the paper's gains), T = 2 s: the exact gradient is
    ~1e19 and predicts changes of 1e17 where J moves by about 1 (measured: no direction agrees)."""
    c = _check(Config(T=2.0, **HW), default_params("circle", t_s=1.0, U_max=24.0))
    assert not c.informative and np.sum(c.rel_error < tune.CHECK_TOL) < tune.CHECK_AGREE
    assert np.all(np.abs(c.predicted) > 1e6 * np.abs(c.observed))
    assert np.all(np.abs(c.observed) < 20) and math.isfinite(c.objective)
    assert "0 of 3" in c.reason
    method, why = tune.choose_method("auto", c)
    assert method == "cmaes" and why.startswith("auto:") and "CMA-ES" in why
    assert tune.choose_method("gradient", c)[0] == "gradient"


def _smooth(**kw):
    return tune.cmaes(Config(T=1.0), default_params("circle", t_s=0.5), NAMES, **kw)


def test_cmaes_reproducible_same_on_one_and_two_devices_and_within_its_box(monkeypatch):
    """Continuous, no limit (smooth): the same seed gives the same gains and history bit for bit;
    another seed other gains; the population sharded over the two test devices gives what one
    device gives; every candidate stays within start/box .. start*box."""
    a = _smooth(generations=3, population=6, box=2.0, seed=1)
    b = _smooth(generations=3, population=6, box=2.0, seed=1)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.history.objective, b.history.objective)
    np.testing.assert_array_equal(a.history.theta, b.history.theta)
    assert a.best_step > 0 and a.history.objective[-1] < a.history.objective[0]
    assert len(a.history.step) == 4 and list(a.history.step) == [0, 1, 2, 3]
    assert np.all(np.diff(a.history.objective) <= 0)  # best so far
    c = _smooth(generations=3, population=6, box=2.0, seed=2)
    assert not np.array_equal(a.theta, c.theta)
    theta0 = np.asarray([getattr(default_params("circle"), n) for n in NAMES])
    r = a.history.theta / theta0
    assert np.all(r <= 2.0 * (1 + 1e-12)) and np.all(r >= 0.5 * (1 - 1e-12))
    # one device: no mesh, programs built afresh
    assert tune._batch_mesh(6) is not None  # two devices in the tests (conftest)
    tune._cma_program.cache_clear()
    tune._population_program.cache_clear()
    monkeypatch.setattr(tune, "_batch_mesh", lambda n: None)
    one = _smooth(generations=3, population=6, box=2.0, seed=1)
    tune._cma_program.cache_clear()
    tune._population_program.cache_clear()
    np.testing.assert_array_equal(a.theta, one.theta)
    np.testing.assert_array_equal(a.history.objective, one.history.objective)


def test_auto_runs_cmaes_where_the_gradient_lies(tmp_path, capsys):
    """The CLI at 24 V, Tc 2 ms, delay 1, T = 2 s: auto picks CMA-ES with one stderr line saying
    why; J goes down; summary.json and history.csv (one row per generation); `simulate --gains`
    reproduces the tuned nominal J within 1e-6."""
    out = str(tmp_path / "hw")
    rc = cli.main(["tune", "--T", "2", "--set", "t_s=1", "--set", "U_max=24", "--control-period", "0.002",
                   "--delay", "1", "--steps", "3", "--population", "8", "--seed", "0", "--out", out])
    _, err = capsys.readouterr()
    assert rc == 0, err
    lines = [ln for ln in err.splitlines() if "not informative" in ln]
    assert len(lines) == 1 and "CMA-ES" in lines[0], err
    s = _load(out, "summary.json")
    assert s["gradient_informative"] is False and s["method"] == "cmaes" and s["method_reason"].startswith("auto:")
    assert s["rollouts"] == 8 * 3
    g = s["gradient_check"]
    assert len(g["directions"]) == 3 and len(g["predicted"]) == 3 and len(g["observed"]) == 3
    assert g["threshold"]["rel_error_below"] == 0.5 and g["n_agree"] < 2
    assert set(s["gradient"]) == set(NAMES)  # dJ/d gain at the start, whatever the method
    assert s["after"]["nominal"]["objective"] < s["before"]["nominal"]["objective"]
    run = _load(out, "run.json")
    assert run["method"] == "cmaes" and run["population"] == 8 and run["box"] == pytest.approx(math.exp(3))
    rows = list(csv.DictReader(open(os.path.join(out, "history.csv"))))
    assert [int(r["step"]) for r in rows] == [0, 1, 2, 3]
    J = [float(r["objective"]) for r in rows]
    assert all(b <= a for a, b in zip(J, J[1:]))
    sim_out = str(tmp_path / "sim")
    assert cli.main(["simulate", "--gains", os.path.join(out, "gains.json"), "--T", "2", "--out", sim_out]) == 0
    m = _load(sim_out, "metrics.json")
    assert m["objective"] == pytest.approx(s["after"]["nominal"]["objective"], rel=1e-6)
    # the tuned gains as CMA-ES found them (the best candidate, evaluated alone by simulate)
    gains = _load(out, "gains.json")["params"]
    p = default_params("circle", t_s=1.0, U_max=24.0)._replace(**{n: gains[n] for n in NAMES})
    ref = simulate(Config(T=2.0, **HW, voltage_limit=True), p).metrics["objective"]
    assert ref == pytest.approx(s["after"]["nominal"]["objective"], rel=1e-6)


def test_noise_seeds_batch_is_plants_times_seeds_and_its_loss_the_mean_of_simulate():
    """--noise-seeds: the training batch is every plant x N seeds (plant-major, the same seeds
    for each plant), and its loss is the mean of simulate's J over the seeds."""
    base = default_params("circle", t_s=0.5, noise_q=1e-4, noise_v=1e-3)
    key = jax.random.PRNGKey(5)
    b = tune.with_noise_seeds(key, base, 3)
    assert b.noise_seed.shape == (3,) and len(set(np.asarray(b.noise_seed).tolist())) == 3
    assert np.all(np.asarray(b.dm) == base.dm) and np.all(np.asarray(b.x0) == base.x0)
    plants = tune.sample_plants(key, base, 2)
    bp = tune.with_noise_seeds(key, base, 3, plants)
    np.testing.assert_array_equal(bp.noise_seed, np.tile(b.noise_seed, 2))
    np.testing.assert_array_equal(bp.dm, np.repeat(plants.dm, 3))
    cfg = tune.with_hardware(Config(T=1.0, control_period=0.002), base)
    theta = np.asarray([[getattr(base, n) for n in NAMES]])
    J, left = tune._population_program(cfg, NAMES, True, "mean", None)(theta, tune._as_arrays(b))
    ref = [simulate(Config(T=1.0, control_period=0.002), base._replace(noise_seed=float(s))).metrics["objective"]
           for s in np.asarray(b.noise_seed)]
    assert int(left[0]) == 0 and len(set(ref)) == 3  # the seeds do change J
    assert float(J[0]) == pytest.approx(np.mean(ref), rel=1e-9)
    with pytest.raises(tune.SettingError, match="needs measurement noise"):
        tune.check_noise_seeds(2, default_params("circle"))
    tune.check_noise_seeds(1, default_params("circle"))  # one seed: the plant's own noise, allowed


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_cli_noise_seeds_budget_and_outputs(tmp_path, capsys):
    """`tune --noise-seeds 2 --method cmaes --population 2 --steps 1`: rollouts = population x
    seeds x generations, recorded in summary.json and run.json."""
    out = str(tmp_path / "noise")
    rc = cli.main(["tune", "--T", "1", "--set", "t_s=0.5", "--set", "noise_q=1e-4", "--control-period", "0.002",
                   "--noise-seeds", "2", "--method", "cmaes", "--population", "2", "--steps", "1", "--out", out])
    _, err = capsys.readouterr()
    assert rc == 0, err
    s, run = _load(out, "summary.json"), _load(out, "run.json")
    assert s["method"] == "cmaes" and s["method_reason"] == "--method cmaes" and s["rollouts"] == 2 * 2 * 1
    assert s["diverged"]["plants"] == 2 and run["noise_seeds"] == 2 and s["gradient_check"]["rollouts"] == 4 * 2


def test_population_objective_on_a_plant_batch_is_the_training_loss_per_candidate():
    """--robust with CMA-ES: each candidate's J over the population x plants batch is what the
    gradient's training loss (objective_fn) gives at those gains, reduced the same way."""
    base = default_params("circle", t_s=0.25)
    cfg = Config(T=0.5)
    plants = tune.sample_plants(jax.random.PRNGKey(3), base, 3)
    names = ("k_c", "lam")
    theta = np.asarray([[8.0, 4.0], [4.0, 6.0]])
    for flavour in ("mean", "max"):
        J, left = tune._population_program(cfg, names, True, flavour, None)(theta, tune._as_arrays(plants))
        loss = jax.jit(tune.objective_fn(cfg, names, True, flavour))
        ref = [float(loss(th, tune._as_arrays(plants))[0]) for th in theta]
        np.testing.assert_allclose(np.asarray(J), ref, rtol=1e-12)
        assert np.all(np.asarray(left) == 0)
