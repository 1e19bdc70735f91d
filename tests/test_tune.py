"""`ukjax tune`: argument checks, plant sampling, robust reductions (diverged plants left out),
the optimiser loop (skipped non-finite steps), and end to end: outputs, lower objective,
`simulate --gains` reproduces the "after" metrics, summary gradient vs central differences,
diverged training rollouts counted in history.csv and summary.json."""
import csv
import json
import os

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from ukjax import cli, tune, xla
from ukjax.app import tune as app_tune
from ukjax.app.common import read_gains
from ukjax.objective import Weights, objective
from ukjax.params import PID_GAINS, default_params
from ukjax.sim import METRIC_NAMES, Config, simulate


def _run(argv, capsys):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


# --- bad input ---

@pytest.mark.parametrize("extra,msg", [
    (["--params", "k_c,bogus"], "unknown parameter 'bogus'"),
    (["--params", "Kp"], "Kp is a gain of pid, not tunable for arc"),
    (["--params", "dm"], "dm is not a gain"),
    (["--params", "k_c,k_c"], "k_c is given twice"),
    (["--params", ","], "--params is empty"),
    (["--steps", "-1"], "--steps must be >= 0"),
    (["--lr", "0"], "--lr must be a positive number"),
    (["--lr", "-0.1"], "--lr must be a positive number"),
    (["--lr", "nan"], "--lr must be a positive number"),
    (["--robust", "0"], "--robust must be >= 1"),
    (["--worst", "median", "--robust", "4"], "--worst must be one of"),
    (["--worst", "cvar"], "--worst cvar needs --robust"),
    (["--grad", "sideways"], "--grad must be auto, reverse or forward"),
    (["--controller", "lqr"], "unknown controller"),
    (["--set", "lam=0", "--params", "lam"], "cannot tune lam from 0.0"),
    (["--set", "k_c=-1"], "k_c must be > 0"),
    (["--set", "t_s=0.1"], "t_s must be smaller than T"),
    (["--population", "1"], "--population must be an integer >= 2"),
    (["--method", "foo"], "--method must be auto, gradient or cmaes, got 'foo'"),
    (["--box", "0.5"], "--box must be a factor > 1"),
    (["--box", "nan"], "--box must be a factor > 1"),
    (["--noise-seeds", "0"], "--noise-seeds must be an integer >= 1, got 0"),
    (["--noise-seeds", "2"], "--noise-seeds 2 needs measurement noise"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, extra, msg):
    out = tmp_path / "run"
    rc, _, err = _run(["tune", "--T", "0.1", "--set", "t_s=0.05", "--steps", "1", "--out", str(out), *extra], capsys)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and msg in err, err
    assert "Traceback" not in err
    assert not out.exists()


def test_gains_file_for_the_other_controller(tmp_path, capsys):
    f = tmp_path / "g.json"
    f.write_text(json.dumps({"controller": "pid", "params": {"Kp": 100.0}}))
    rc, _, err = _run(["tune", "--controller", "arc", "--gains", str(f), "--steps", "0",
                       "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "is for controller 'pid', but --controller is 'arc'" in err
    assert not (tmp_path / "o").exists()


def test_gains_file_controller_is_used_without_controller(tmp_path, capsys):
    """controller=None (no --controller): the gains file's controller, here pid, is tuned."""
    f = tmp_path / "g.json"
    # T and t_s as in test_steps_0_summary_...: the same programs, compiled once (one worker per file)
    f.write_text(json.dumps({"controller": "pid", "params": {"Kp": 100.0, "t_s": 0.3}}))
    out = tmp_path / "o"
    assert app_tune.run(str(out), controller=None, gains=str(f), T=0.6, steps=0) is None
    run = _load(str(out), "run.json")
    assert run["controller"] == "pid" and run["tuned"] == list(PID_GAINS) and run["start"]["Kp"] == 100.0
    assert _load(str(out), "gains.json")["controller"] == "pid"


def test_tuned_names_defaults_and_params_parsing():
    assert tune.tuned_names(None, "arc") == ("Omega", "k_c", "eps", "k_a", "k_b", "lam")
    assert tune.tuned_names(None, "pid") == PID_GAINS
    assert tune.tuned_names(app_tune.parse_params(" k_a , alpha0"), "arc") == ("k_a", "alpha0")
    # the core names its own argument, the shell its flag
    with pytest.raises(tune.SettingError, match=r"^names: k_c is given twice$"):
        tune.tuned_names(("k_c", "k_c"), "arc")
    with pytest.raises(tune.SettingError, match=r"^n_plants must be >= 1, got 0$"):
        tune.check_settings(1, 0.1, 0, "mean", "auto")


# --- pieces ---

def test_sample_plants_within_the_documented_distribution():
    base = default_params("circle", dT1=0.1)
    d = tune.PlantDistribution()
    p = tune.sample_plants(jax.random.PRNGKey(0), base, 500, d)
    dm, dT1, dT2 = np.asarray(p.dm), np.asarray(p.dT1), np.asarray(p.dT2)
    assert dm.shape == (500,) and 0 <= dm.min() and dm.max() <= d.dm_max
    assert np.all(np.abs(dT1 - 0.1) <= d.dT_half) and np.all(np.abs(dT2) <= d.dT_half)
    for f, h in [("x0", d.pos_half), ("y0", d.pos_half), ("vx0", d.vel_half), ("vy0", d.vel_half)]:
        v = np.asarray(getattr(p, f)) - getattr(base, f)
        assert np.all(np.abs(v) <= h) and v.std() > 0.4 * h, f  # U(-h, h) has std h / sqrt(3)
    assert p.m == base.m and p.k_c == base.k_c  # everything else is the base plant
    # the same seed gives the same plants, a folded key others
    q = tune.sample_plants(jax.random.PRNGKey(0), base, 500, d)
    r = tune.sample_plants(jax.random.fold_in(jax.random.PRNGKey(0), 1), base, 500, d)
    assert np.array_equal(np.asarray(q.dm), dm) and not np.allclose(np.asarray(r.dm), dm)


def test_sample_plants_draws_as_seven_separate_uniform_calls():
    """sample_plants draws in one program (one vmapped uniform over seven keys); its bits are
    those of seven jax.random.uniform calls and one randint made one by one, in f64 and f32."""
    base = default_params("circle", dT1=0.1, x0=0.3)
    d = tune.PlantDistribution(dm_max=0.7, dT_half=0.1, pos_half=0.02, vel_half=0.03)
    for x64 in (True, False):
        with jax.enable_x64(x64):
            key = jax.random.fold_in(jax.random.PRNGKey(11), 1)
            p = tune.sample_plants(key, base, 37, d)
            folded = tune.sample_plants(jax.random.PRNGKey(11), base, 37, d, fold=1)
            assert all(np.array_equal(np.asarray(getattr(folded, f)), np.asarray(getattr(p, f))) for f in tune.SAMPLED)
            dtype = jnp.result_type(float)
            k = jax.random.split(key, 7)
            half = [d.dT_half] * 2 + [d.pos_half] * 2 + [d.vel_half] * 2
            want = {"dm": jax.random.uniform(k[0], (37,), dtype, 0.0, d.dm_max)}
            for i, (f, h) in enumerate(zip(tune.SAMPLED[1:-1], half), start=1):
                want[f] = getattr(base, f) + jax.random.uniform(k[i], (37,), dtype, -h, h)
            want["noise_seed"] = jax.random.randint(jax.random.fold_in(key, 7), (37,), 0, 2 ** 24).astype(dtype)
            for f, w in want.items():
                got = np.asarray(getattr(p, f))
                assert got.dtype == np.asarray(w).dtype and np.array_equal(got, np.asarray(w)), (x64, f)


def test_dt_check_rows_are_the_rollouts_at_dt_and_half_dt():
    """tune_and_evaluate's dt check (its dt / 2 rollout runs in whichever thread is free first,
    J at dt is the nominal evaluation's): before and after, simulate at dt and at dt / 2."""
    base, cfg = default_params("circle", t_s=0.2), Config(T=0.5)
    rep = tune.tune_and_evaluate(cfg, base, ("k_c", "lam"), steps=2, lr=0.1)
    assert rep.result.best_step > 0
    for when, p in (("before", base), ("after", rep.params)):
        J = simulate(cfg, p).metrics["objective"]
        J2 = simulate(Config(T=0.5, dt=5e-4), p).metrics["objective"]
        row = rep.dt_check[when]
        assert row["objective"] == pytest.approx(J, rel=1e-12) and row["objective_half_dt"] == pytest.approx(J2, rel=1e-12)
        assert row["rel_diff"] == pytest.approx(abs(J - J2) / J2, rel=1e-9)
    assert rep.dt_check["before"]["objective"] == rep.before.nominal["objective"]
    assert rep.dt_check == tune.dt_check(cfg, base, rep.params)


def test_reduce_batch_against_numpy():
    J = np.random.default_rng(1).gamma(2.0, size=23)
    k = int(np.ceil(tune.CVAR_FRACTION * 23))
    assert float(tune.reduce_batch(jnp.asarray(J), "mean")) == pytest.approx(J.mean(), rel=1e-12)
    assert float(tune.reduce_batch(jnp.asarray(J), "max")) == pytest.approx(J.max(), rel=1e-12)
    assert float(tune.reduce_batch(jnp.asarray(J), "cvar")) == pytest.approx(np.sort(J)[-k:].mean(), rel=1e-12)


@pytest.mark.parametrize("flavour", tune.FLAVOURS)
def test_reduce_batch_leaves_plants_out(flavour):
    """Left-out plants (here with J = inf, nan and a huge finite value) change neither the value
    nor, through a NaN, the gradient; none kept gives NaN with a finite gradient."""
    rng = np.random.default_rng(2)
    J = rng.gamma(2.0, size=23)
    keep = np.ones(23, bool)
    keep[[3, 7, 11]] = False
    Jb = J.copy()
    Jb[[3, 7, 11]] = [np.inf, np.nan, 1e300]
    kept = J[keep]
    k = int(np.ceil(tune.CVAR_FRACTION * kept.size))
    want = {"mean": kept.mean(), "max": kept.max(), "cvar": np.sort(kept)[-k:].mean()}[flavour]
    f = lambda x: tune.reduce_batch(x, flavour, jnp.asarray(keep))  # noqa: E731
    assert float(f(jnp.asarray(Jb))) == pytest.approx(want, rel=1e-12)
    g = np.asarray(jax.grad(f)(jnp.asarray(Jb)))
    assert np.all(np.isfinite(g)) and np.all(g[~keep] == 0)
    assert g.sum() == pytest.approx(1.0, rel=1e-12)  # every flavour is an average of kept entries
    none = lambda x: tune.reduce_batch(x, flavour, jnp.zeros(23, bool))  # noqa: E731
    assert np.isnan(float(none(jnp.asarray(Jb))))
    assert np.all(np.asarray(jax.grad(none)(jnp.asarray(Jb))) == 0)


def _toy_step(flag=None):
    """Train step on J(theta) = sum (log theta - log target)^2 (minimum at target); with a
    `flag` callback, the loss is multiplied by flag() (nan to make a step non-finite)."""
    target = jnp.asarray([2.0, 0.5])

    def loss(theta, data):
        J = jnp.sum((jnp.log(theta) - jnp.log(target)) ** 2)
        if flag is not None:
            J = J * jax.pure_callback(flag, jax.ShapeDtypeStruct((), J.dtype))
        return J, jnp.zeros((), jnp.int32)

    return tune.make_train_step(loss, tune.make_optimizer(0.1))


def test_optimise_converges_on_a_toy_loss():
    res = tune.optimise(_toy_step(), [1.0, 1.0], None, steps=150, lr=0.1)
    np.testing.assert_allclose(res.theta, [2.0, 0.5], rtol=2e-2)
    assert res.stop_reason == "" and len(res.history.step) == 151
    assert res.history.objective[res.best_step] == res.history.objective.min()


def test_non_finite_steps_are_skipped_and_persistent_ones_stop():
    calls = []

    def flag():
        calls.append(1)
        return np.float64(np.nan if len(calls) in (3, 4) else 1.0)

    res = tune.optimise(_toy_step(flag), [1.0, 1.0], None, steps=10, lr=0.1)
    h = res.history
    assert list(h.skipped[:6]) == [False, False, True, True, False, False]
    assert list(h.note[2:4]) == ["non-finite", "non-finite"]
    # a skipped step's update is not applied: the gains retreat towards the last good point
    # (step 1's), never beyond the good ones, and stay finite
    assert np.all(np.isfinite(h.theta))
    d = lambda i: np.abs(np.log(h.theta[i]) - np.log(h.theta[1]))  # noqa: E731
    assert np.all(d(3) < d(2)) and res.stop_reason == ""
    assert res.best_step not in (2, 3)

    res = tune.optimise(_toy_step(lambda: np.float64(np.nan) if len(calls) > 0 else 1.0), [1.0, 1.0], None, 10, 0.1)
    assert "at the starting gains" in res.stop_reason and len(res.history.step) == 1
    calls.clear()

    def late():
        calls.append(1)
        return np.float64(np.nan if len(calls) > 2 else 1.0)

    res = tune.optimise(_toy_step(late), [1.0, 1.0], None, steps=50, lr=0.1)
    assert f"{tune.MAX_BAD_STEPS} consecutive" in res.stop_reason
    assert len(res.history.step) == 2 + tune.MAX_BAD_STEPS and res.best_step == 1


# --- end to end ---

def _load(d, name):
    with open(os.path.join(d, name)) as f:
        return json.load(f)


def test_tune_end_to_end_and_simulate_reproduces(tmp_path, capsys):
    """ARC on the circle: outputs, a lower objective, and `ukjax simulate --gains` gives the
    summary's "after" nominal metrics."""
    out = str(tmp_path / "arc")
    rc, stdout, err = _run(["tune", "--T", "1", "--set", "t_s=0.5", "--steps", "4", "--lr", "0.05",
                            "--params", "k_c,lam,eps", "--out", out], capsys)
    assert rc == 0, err
    for f in ("gains.json", "history.csv", "loss.png", "compare.png", "compare.csv", "compare.md",
              "summary.json", "run.json"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    s = _load(out, "summary.json")
    assert set(s) == {"before", "after", "gradient", "objective", "diverged", "flags", "gradient_informative",
                      "gradient_check", "method", "method_reason", "rollouts"}
    # continuous, no limit: the gradient check passes and auto follows the gradient (issue 29)
    assert s["gradient_informative"] is True and s["method"] == "gradient" and s["rollouts"] == 5
    assert s["diverged"] == {"plants": 1, "per_step": [0] * 5, "steps_with_diverged": 0}
    for when in ("before", "after"):  # the nominal run's flags and the held-out plants flagged
        assert s["flags"][when] == {f: {"nominal": s[when]["nominal"][f], "held_out_fraction": s[when]["held_out"][f]}
                                    for f in ("lost", "chattering")}
    # no voltage limit: one warning exactly when the tuned gains peak above 100 V
    assert ("add --set U_max=V" in err) == (s["after"]["nominal"]["U_peak"] > 100.0)
    run = _load(out, "run.json")  # the default gradient: reverse mode, every one of the 1000 steps checkpointed
    assert run["gradient_mode"] == "reverse" and run["remat_every"] == 1000
    keys = set(METRIC_NAMES) | {"objective"}
    for when in ("before", "after"):
        assert set(s[when]) == {"nominal", "held_out"}
        assert set(s[when]["nominal"]) == keys and set(s[when]["held_out"]) == keys
    assert set(s["gradient"]) == {"k_c", "lam", "eps"}
    assert s["objective"]["w_e"] == Weights().w_e and "formula" in s["objective"]
    # tuning lowered the objective, nominal (trained on) and held-out
    assert s["after"]["nominal"]["objective"] < s["before"]["nominal"]["objective"]
    assert s["after"]["held_out"]["objective"] < s["before"]["held_out"]["objective"]
    # before = the untouched defaults, as simulate computes them; objective = objective(metrics)
    ref = simulate(Config(T=1.0, record_every=10), default_params("circle", t_s=0.5)).metrics
    for k in keys:
        assert s["before"]["nominal"][k] == pytest.approx(ref[k], rel=1e-12, abs=1e-15), k
    assert s["after"]["nominal"]["objective"] == pytest.approx(float(objective(s["after"]["nominal"])), rel=1e-12)
    # history: one row per evaluation, the tuned gains in columns
    rows = list(csv.DictReader(open(os.path.join(out, "history.csv"))))
    assert len(rows) == 5 and {"step", "objective", "k_c", "lam", "eps", "grad_norm", "diverged"} <= set(rows[0])
    assert float(rows[0]["objective"]) == pytest.approx(s["before"]["nominal"]["objective"], rel=1e-12)
    # gains.json loads for arc (not for pid) and simulate reproduces "after"
    ctrl, g = read_gains(os.path.join(out, "gains.json"))
    assert ctrl == "arc" and g["k_c"] != default_params("circle").k_c and g["t_s"] == 0.5
    sim_out = str(tmp_path / "sim")
    rc, _, err = _run(["simulate", "--gains", os.path.join(out, "gains.json"), "--T", "1", "--out", sim_out], capsys)
    assert rc == 0, err
    m = _load(sim_out, "metrics.json")
    for k in keys:
        assert m[k] == pytest.approx(s["after"]["nominal"][k], rel=1e-9, abs=1e-15), k


def test_tune_without_a_limit_warns_once_of_a_voltage_peak_above_100_v(tmp_path, capsys):
    out = str(tmp_path / "hot")
    rc, _, err = _run(["tune", "--T", "1", "--set", "t_s=0.5", "--steps", "4", "--lr", "0.3",
                       "--params", "k_c,lam,eps", "--out", out], capsys)
    assert rc == 0, err
    peak = _load(out, "summary.json")["after"]["nominal"]["U_peak"]
    assert peak > 100.0
    lines = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(lines) == 1 and f"{peak:.4g} V" in lines[0] and "--set U_max=V" in lines[0]


def test_steps_0_summary_and_gradient_vs_central_differences(tmp_path, capsys):
    """--steps 0 writes everything with after == before; the summary's gradient (natural units,
    nominal plant) matches central differences of simulate's objective. PID, with --set."""
    out = str(tmp_path / "pid0")
    rc, _, err = _run(["tune", "--controller", "pid", "--T", "0.6", "--steps", "0", "--set", "dm=0.8", "--set", "t_s=0.3",
                       "--out", out], capsys)
    assert rc == 0, err
    s = _load(out, "summary.json")
    assert s["after"] == s["before"]
    g = _load(out, "gains.json")
    assert g["controller"] == "pid" and g["params"]["dm"] == 0.8  # --set values travel with the gains
    cfg = Config(controller="pid", T=0.6)
    p0 = default_params("circle", dm=0.8, t_s=0.3)
    for n in PID_GAINS:
        v = getattr(p0, n)
        h = 1e-4 * v
        Jp = simulate(cfg, p0._replace(**{n: v + h})).metrics["objective"]
        Jm = simulate(cfg, p0._replace(**{n: v - h})).metrics["objective"]
        cd = (Jp - Jm) / (2 * h)
        assert s["gradient"][n] == pytest.approx(cd, rel=1e-6), n
    # the README's comparison table from tune folders: a shared start is listed once
    md = app_tune.write_comparison([out, out], str(tmp_path / "cmp"))
    lines = md.splitlines()
    assert len(lines) == 5 and lines[2].startswith("| circle PID default |")
    assert [ln.split(" | ")[0] for ln in lines[3:]] == ["| circle PID tuned"] * 2
    assert (tmp_path / "cmp" / "comparison.png").stat().st_size > 0


@pytest.mark.slow  # robust masking is also covered by test_gradients and the masked-reduction tests
def test_robust_cvar_pid_on_the_square(tmp_path, capsys):
    """Robust mode: a batch of 4 plants, CVaR; PID on the square; the objective goes down."""
    out = str(tmp_path / "rob")
    rc, _, err = _run(["tune", "--controller", "pid", "--trajectory", "square", "--T", "0.5", "--dt", "5e-4", "--steps", "3", "--set", "t_s=0.25",
                       "--lr", "0.1", "--robust", "4", "--worst", "cvar", "--seed", "3", "--out", out], capsys)
    assert rc == 0, err
    s, run = _load(out, "summary.json"), _load(out, "run.json")
    assert run["robust"] == 4 and run["worst"] == "cvar" and run["dt"] == pytest.approx(5e-4)
    assert run["gradient_mode"] == "reverse" and run["remat_every"] == 1000  # 4 plants x 1000 steps fit
    rows = list(csv.DictReader(open(os.path.join(out, "history.csv"))))
    J = [float(r["objective"]) for r in rows]
    assert J[run["best_step"]] < J[0]
    assert s["after"]["held_out"]["objective"] < s["before"]["held_out"]["objective"]
    # robust training, but the summary's gradient is still the nominal plant's (forward mode):
    # compare with reverse mode there, the other method (both checked against central
    # differences in test_gradients.py)
    cfg = Config(trajectory="square", controller="pid", T=0.5, dt=5e-4)
    p0 = default_params("square", t_s=0.25)
    loss = tune.objective_fn(cfg, PID_GAINS, batched=False)
    theta = jnp.asarray([getattr(p0, n) for n in PID_GAINS], jnp.float64)
    g = xla.jit(jax.grad(lambda th, p: loss(th, p)[0]))(theta, tune._as_arrays(p0))
    np.testing.assert_allclose([s["gradient"][n] for n in PID_GAINS], np.asarray(g), rtol=1e-9)


@pytest.mark.slow  # robust masking is also covered by test_gradients and the masked-reduction tests
def test_diverged_training_plant_left_out_and_counted(tmp_path, capsys, monkeypatch):
    """A training plant that diverges at once (it starts 1e5 m away) is left out of the robust
    loss and counted per step in history.csv and summary.json; the others are still tuned."""
    sample = tune.sample_plants

    def with_a_runaway(key, base, n, dist=tune.PlantDistribution(), fold=None):
        p = sample(key, base, n, dist, fold)
        if n == 3:  # the training batch (the held-out batch has N_HELD_OUT plants)
            p = p._replace(x0=p.x0.at[1].set(1e5))
        return p

    monkeypatch.setattr(tune, "sample_plants", with_a_runaway)
    out = str(tmp_path / "div")
    assert app_tune.run(out, T=0.5, set=["t_s=0.2"], params="k_c,lam", steps=2, lr=0.1, robust=3) is None
    err = capsys.readouterr().err
    assert "left out of the loss" in err
    rows = list(csv.DictReader(open(os.path.join(out, "history.csv"))))
    assert [int(r["diverged"]) for r in rows] == [1, 1, 1] and all(r["note"] == "" for r in rows)
    s = _load(out, "summary.json")
    assert s["diverged"] == {"plants": 3, "per_step": [1, 1, 1], "steps_with_diverged": 3}
    # step 0's loss is the mean objective of the two other plants alone
    keep = with_a_runaway(jax.random.fold_in(jax.random.PRNGKey(0), 0), default_params("circle", t_s=0.2), 3)
    cfg = Config(T=0.5)
    J = [simulate(cfg, default_params("circle", t_s=0.2)._replace(**{f: float(getattr(keep, f)[i]) for f in tune.SAMPLED}))
         .metrics["objective"] for i in (0, 2)]
    assert float(rows[0]["objective"]) == pytest.approx(np.mean(J), rel=1e-10)
    # every row had the runaway: the best is the lowest loss among them, not the start
    run = _load(out, "run.json")
    assert run["best_step"] == int(np.argmin([float(r["objective"]) for r in rows])) > 0


def test_all_training_plants_diverged_is_a_bad_step():
    """Every plant of the batch left out: the loss is NaN, the step is skipped as 'diverged',
    and at the starting gains tuning stops."""
    base = default_params("circle", t_s=0.2)
    plants = tune.sample_plants(jax.random.PRNGKey(1), base, 2)
    plants = plants._replace(x0=jnp.full((2,), 1e5))
    res = tune.tune(Config(T=0.5), base, ("k_c", "lam"), steps=3, plants=plants)
    assert len(res.history.step) == 1 and res.history.note[0] == "diverged" and res.history.diverged[0] == 2
    assert np.isnan(res.history.objective[0]) and res.best_step == 0
    assert "every training rollout diverged at the starting gains" in res.stop_reason


def test_nothing_tuned_returns_1_and_writes_no_gains(tmp_path, capsys):
    """The nominal plant diverges at the starting gains: a bad first step, nothing tuned; run()
    returns 1 (exit status 1) with one line saying why, and writes no gains.json (issue 14)."""
    out = str(tmp_path / "bad")
    assert app_tune.run(out, T=0.3, set=["t_s=0.1", "x0=1e5"], params="k_c", steps=3) == 1
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "every training rollout diverged" in lines[0] and "no gains were written" in lines[0], err
    assert not os.path.exists(os.path.join(out, "gains.json"))


def test_huge_learning_rate_stays_finite_and_writes_nothing(tmp_path, capsys):
    """--lr 1e9 (issue 14): the updates stay within e^LOG_RANGE of the start (finite), no
    RuntimeWarning, and a run without one usable step exits 1 with one line and no gains.json.
    The gradient's loop (--method gradient): over a step of 1e9 the gradient check finds the
    gradient uninformative (auto would run CMA-ES) and says so in one line of its own."""
    import warnings
    out = str(tmp_path / "lr")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        # the settings of test_nothing_tuned_...: the same train step, compiled once
        code = app_tune.run(out, T=0.3, set=["t_s=0.1"], params="k_c", steps=2, lr=1e9, method="gradient")
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 2 and "no gains were written" in err[1], err
    assert "the gradient is not informative here" in err[0] and "--method gradient" in err[0], err
    assert not os.path.exists(os.path.join(out, "gains.json"))


def test_remat_steps_keeps_every_step_while_it_fits_and_chunks_beyond():
    """tune.remat_steps: the whole horizon (every step checkpointed alone) while its carries fit
    REMAT_BYTES; beyond, chunks of about sqrt(steps) that divide the steps when a divisor lies
    within [ceil sqrt, 2 ceil sqrt], so that far fewer carries are kept."""
    cfg = Config(T=20.0)  # 20000 steps
    n = cfg.n_steps
    fit = tune.REMAT_BYTES // (n * tune.CARRY_BYTES)  # plants whose whole horizon fits
    assert fit >= 1
    assert tune.remat_steps(cfg, 1) == tune.remat_steps(cfg, fit) == n
    assert tune.remat_bytes(cfg, fit) == n * fit * tune.CARRY_BYTES
    R = tune.remat_steps(cfg, fit + 1)
    assert R < n and n % R == 0 and 142 <= R <= 284  # ceil(sqrt(20000)) = 142
    assert tune.remat_bytes(cfg, fit + 1) < tune.remat_bytes(cfg, fit) / 50
    # nothing to chunk; a one-step Config is refused since dt must be smaller than T and divide it
    # (sim.Config), so one step is a stand-in with what remat_steps reads
    from types import SimpleNamespace
    for short in (SimpleNamespace(n_steps=1, delay=0), Config(T=2e-3, dt=1e-3)):
        m = short.n_steps
        assert m in (1, 2) and tune.remat_steps(short, 10 ** 9) == m
    odd = Config(T=19.997)  # a prime number of steps: no divisor, ceil(sqrt) with a shorter last chunk
    assert odd.n_steps == 19997 and tune.remat_steps(odd, 10 ** 4) == 142
    delayed = Config(T=20.0, control_period=2e-3, delay=3)
    assert tune.remat_bytes(delayed, 1) == n * (tune.CARRY_BYTES + 3 * tune.DELAY_BYTES)
    # tune's checkpoints for each mode (None: tune's choice; forward mode runs none)
    assert tune.remat_for(cfg, "reverse", 256) == R
    assert tune.remat_for(cfg, "reverse", 1) == n
    assert tune.remat_for(cfg, "forward", 256) == 0 == tune.remat_for(cfg, "forward", 256, 40)
    assert tune.remat_for(cfg, "reverse", 256, 40) == 40  # the caller's
    assert tune.remat_for(cfg, "reverse", 256, 0) == 0  # none: every residual kept
    for bad in (-1, True, 2.0):
        with pytest.raises(ValueError, match="remat_every must be None"):
            tune.remat_for(cfg, "reverse", 1, bad)
    with pytest.raises(ValueError, match="unknown gradient mode"):
        tune.remat_for(cfg, "sideways", 1)


@pytest.mark.parametrize("controller", ["arc", "pid"])
def test_carry_bytes_bound_the_loop_carry(controller, monkeypatch):
    """CARRY_BYTES + DELAY_BYTES * delay bounds the time loop's carry per plant (what reverse mode
    keeps per step), measured on the carry that integrate hands to lax.scan: continuous control,
    the voltage limit, and sampled control with 0-3 samples of delay and sensor noise."""
    from ukjax.sim import rollout
    seen = []
    scan = jax.lax.scan

    def spy(f, init, *a, **k):
        seen.append(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(init)))
        return scan(f, init, *a, **k)
    monkeypatch.setattr(jax.lax, "scan", spy)
    p = default_params("circle", t_s=0.05)
    cases = [(Config(T=0.1, controller=controller), p),
             (Config(T=0.1, controller=controller, voltage_limit=True), p._replace(U_max=24.0))]
    for d in range(4):
        cases.append((Config(T=0.1, controller=controller, control_period=2e-3, delay=d, sensor_noise=True),
                      p._replace(U_max=24.0, noise_q=1e-3, noise_v=1e-3)))
    for cfg, pc in cases:
        seen.clear()
        jax.eval_shape(lambda q: rollout(cfg, q)[0], pc)
        assert seen and max(seen) <= tune._carry_bytes(cfg), (cfg, seen)
        assert max(seen) > tune._carry_bytes(cfg) / 3  # the bound is not vacuous


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_reverse_mode_keeps_at_most_carry_bytes_per_step():
    """What reverse mode keeps grows by at most CARRY_BYTES per step (XLA's memory analysis of the
    compiled gradient, T = 0.5 s against 1 s, every step checkpointed as tune runs one plant).
    Without the per-step checkpoint it kept every intermediate: about 1.6 kB per step."""
    names = ("k_c", "k_a")
    p = tune._as_arrays(default_params("circle", t_s=0.1))

    def temp(T, remat=None):
        cfg = Config(T=T)
        loss = tune.objective_fn(cfg, names, batched=False, remat_every=tune.remat_for(cfg, "reverse", 1, remat))
        compiled = jax.jit(jax.grad(lambda th: loss(th, p)[0])).lower(jnp.asarray([8.0, 2.0])).compile()
        m = compiled.memory_analysis()
        if m is None or not hasattr(m, "temp_size_in_bytes"):
            pytest.skip("this jaxlib has no memory analysis")
        return m.temp_size_in_bytes
    assert tune.remat_for(Config(T=1.0), "reverse", 1) == 1000  # every step alone
    per_step = (temp(1.0) - temp(0.5)) / 500
    assert 0 < per_step <= tune.CARRY_BYTES, per_step
    # inside checkpointed chunks too: a chunk of 100 steps keeps 50 more carries than one of 50
    per_step = (temp(1.0, 100) - temp(1.0, 50)) / 50
    assert 0 < per_step <= tune.CARRY_BYTES, per_step
