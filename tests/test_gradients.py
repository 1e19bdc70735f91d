"""Reverse-mode gradients of the tuning objective (checkpointed scan, as `ukjax tune` takes them)
against central differences in float64, for every tunable parameter of both controllers; also
at exactly zero tracking error, across the eps boundary layer of tau3, and with a rollout of a
robust batch that blows up (left out of the loss, gradient finite)."""
import numpy as np
import jax
import jax.numpy as jnp
import pytest

from ukjax import control, tune, xla
from ukjax.objective import objective
from ukjax.params import ARC_GAINS, PID_GAINS, default_params
from ukjax.sim import Config, rollout
from ukjax.trajectory import get as get_constraint
from ukjax.trajectory import second_order


def _grad_and_cd(cfg, p0, names, remat_every, rel=1e-4):
    """(reverse-mode gradient, central differences) of the objective w.r.t. ``names`` at p0, the
    gradient through rollouts checkpointed every ``remat_every`` steps (sim.rollout's).

    rel = 1e-4: the O(h^2) truncation error is about 1e-8 relative, while smaller steps run into
    the roundoff noise of J over thousands of RK4 steps (measured on the square: eps derivative
    off by 6e-5 at rel = 1e-5, 2e-3 at 1e-6).
    """
    names = tuple(names)
    loss = tune.objective_fn(cfg, names, batched=False, remat_every=remat_every)
    theta = jnp.asarray([getattr(p0, n) for n in names])
    g = np.asarray(xla.jit(jax.grad(lambda th, p: loss(th, p)[0]))(theta, tune._as_arrays(p0)))
    # forward rollouts of every +-h perturbation in one vmapped call (no checkpointing: the
    # values do not depend on it)
    fcfg = cfg
    h = rel * np.abs(np.asarray(theta))
    pert = np.repeat(np.asarray(theta)[None], 2 * len(names), axis=0)
    for i in range(len(names)):
        pert[2 * i, i] += h[i]
        pert[2 * i + 1, i] -= h[i]
    J = xla.jit(jax.vmap(lambda th: objective(rollout(fcfg, tune.with_gains(p0, names, th))[0])))(jnp.asarray(pert))
    J = np.asarray(J)
    cd = (J[0::2] - J[1::2]) / (2 * h)
    return g, cd


def _check(g, cd, names, rtol=1e-5, atol=1e-7):
    assert np.all(np.isfinite(g)), dict(zip(names, g))
    for i, n in enumerate(names):
        assert abs(g[i] - cd[i]) <= rtol * abs(cd[i]) + atol, f"{n}: reverse {g[i]!r} vs central {cd[i]!r}"


@pytest.mark.parametrize("controller,trajectory", [
    ("arc", "circle"), ("pid", "circle"), pytest.param("arc", "square", marks=pytest.mark.slow),
    pytest.param("pid", "square", marks=pytest.mark.slow)])
def test_reverse_mode_matches_central_differences(controller, trajectory):
    """Every tunable gain; T = 2 s with t_s = 1 s so the e_max / e_ss_rms terms are active; remat
    chunks of 128 steps do not divide the horizon, so the remainder scan is covered too."""
    names = ARC_GAINS if controller == "arc" else PID_GAINS
    dt = 1e-3 if trajectory == "circle" else 5e-4
    cfg = Config(trajectory=trajectory, controller=controller, T=2.0 if trajectory == "circle" else 1.0,
                 dt=dt)
    p0 = default_params(trajectory, t_s=0.5 if trajectory == "square" else 1.0)
    g, cd = _grad_and_cd(cfg, p0, names, remat_every=128)
    assert np.all(np.abs(cd) > 1e-6)  # every gain moves J: the comparison is not 0 == 0
    _check(g, cd, names)


def test_finite_and_correct_at_zero_error():
    """Start exactly on the circle with the exact plant (dm = 0): Upsilon = sigma = 0 and e = 0
    at t = 0 (||.|| at zero in tau3, the adaptive law and the metrics). Gradients stay finite.
    ARC then applies tau1 alone (tau2 = tau3 = 0 when Upsilon = 0), so J does not depend on its
    gains: both the gradient and the central differences must be ~0 (roundoff). PID has no
    feedforward: test_pid_correct_at_zero_error (slow)."""
    p0 = default_params("circle", dm=0.0, x0=1.0, y0=1.0, vx0=0.5, vy0=0.0, omega0=0.0, t_s=0.2)
    cfg = Config(T=0.5)
    m, _ = xla.jit(rollout, static_argnums=0)(cfg, p0)
    assert float(m["e_rms"]) < 1e-10  # roundoff only
    g, cd = _grad_and_cd(cfg, p0, ARC_GAINS, remat_every=100)
    _check(g, cd, ARC_GAINS, atol=1e-4)
    assert np.max(np.abs(g)) < 1e-4


@pytest.mark.slow  # PID's gradients against central differences: also test_reverse_mode_...[pid-circle]
def test_pid_correct_at_zero_error():
    """The start of test_finite_and_correct_at_zero_error, for PID: it has no feedforward, its
    error grows at once and its gradients match central differences closely."""
    p0 = default_params("circle", dm=0.0, x0=1.0, y0=1.0, vx0=0.5, vy0=0.0, omega0=0.0, t_s=0.2)
    gp, cdp = _grad_and_cd(Config(T=0.5, controller="pid"), p0, PID_GAINS, remat_every=100)
    assert np.min(np.abs(cdp)) > 1e-3
    _check(gp, cdp, PID_GAINS)


def _sigma_norm(cfg, p, rec):
    """||sigma(t)|| = ||Upsilon|| Gamma along a recorded ARC rollout (eqs. 27, 51)."""
    con = get_constraint(cfg.trajectory)
    out = []
    for t, q, qd, a in zip(rec.t, rec.q, rec.q_dot, rec.alpha):
        _, _, ups = second_order(con, q, qd, t, p)
        gamma = float(np.sum(np.asarray(a) * np.asarray(control.gamma_tilde(qd, "eq51"))))
        out.append(float(np.linalg.norm(np.asarray(ups))) * gamma)
    return np.asarray(out)


def test_gradient_across_the_eps_boundary_layer():
    """For eps from 3e-4 to 2e-2, ||sigma|| starts above eps (initial offset) and ends inside the
    boundary layer (checked on the record): tau3's mu(sigma) switches between sigma / ||sigma||
    and sigma / eps during the rollout. Gradients w.r.t. every ARC gain, one vmapped reverse
    pass over the eps values, stay finite and match central differences. At eps = 2e-2 the
    rollout lingers near ||sigma|| = eps, where mu(sigma) has a kink: J is only piecewise smooth
    there (central differences converge slowly: 3e-3 at h = 1e-3, 6e-4 at h = 1e-4, measured), so
    its tolerance is looser."""
    eps = np.array([3e-4, 3e-3, 2e-2])
    cfg = Config(T=1.0)
    base = default_params("circle", t_s=0.5)
    rec_cfg = Config(T=1.0, record_every=25)
    run = xla.jit(jax.vmap(lambda e: rollout(rec_cfg, base._replace(eps=e))[1]))
    recs = jax.device_get(run(jnp.asarray(eps)))
    for i, e in enumerate(eps):
        rec = type(recs)(*(leaf[i] for leaf in recs))
        s = _sigma_norm(cfg, base._replace(eps=float(e)), rec)
        assert s[0] > e and s[-1] < e, (e, s[0], s[-1])
    names = ARC_GAINS
    loss = tune.objective_fn(cfg, names, batched=False, remat_every=200)
    thetas = np.array([[e if n == "eps" else getattr(base, n) for n in names] for e in eps])
    grad = xla.jit(jax.vmap(jax.grad(lambda th: loss(th, tune._as_arrays(base))[0])))
    g = np.asarray(grad(jnp.asarray(thetas)))
    fcfg = Config(T=1.0)
    J = xla.jit(jax.vmap(lambda th: objective(rollout(fcfg, tune.with_gains(base, names, th))[0])))
    h = 1e-4 * np.abs(thetas)
    for i in range(len(eps)):
        pert = np.concatenate([thetas[i] + np.diag(h[i]), thetas[i] - np.diag(h[i])])
        Jp = np.asarray(J(jnp.asarray(pert)))
        cd = (Jp[: len(names)] - Jp[len(names):]) / (2 * h[i])
        _check(g[i], cd, names, rtol=3e-5 if eps[i] < 1e-2 else 2e-3)


def test_forward_mode_train_step_equals_reverse_mode():
    """`--grad forward` and reverse mode (the default) give the same log-space gradient, each
    under the checkpoints tune runs it with (tune.remat_for)."""
    cfg = Config(T=0.5)
    p0 = default_params("circle", t_s=0.2)
    u = jnp.log(jnp.asarray([getattr(p0, n) for n in ARC_GAINS]))
    opt = tune.make_optimizer(0.05)
    out = {m: tune.make_train_step(tune.objective_fn(cfg, ARC_GAINS, batched=False,
                                               remat_every=tune.remat_for(cfg, m)), opt, m)(
        u, opt.init(u), tune._as_arrays(p0)) for m in tune.GRAD_MODES}
    np.testing.assert_allclose(np.asarray(out["forward"][3]), np.asarray(out["reverse"][3]), rtol=1e-9)
    assert float(out["forward"][2]) == pytest.approx(float(out["reverse"][2]), rel=1e-13)
    np.testing.assert_allclose(np.asarray(out["forward"][0]), np.asarray(out["reverse"][0]), rtol=1e-9)


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_blown_up_plant_left_out_of_the_robust_loss_with_finite_gradients():
    """One plant of a batch of three starts 29 m off the path: the loop blows up between
    t = 0.01 s and 0.05 s (measured) and the rollout is flagged diverged. The mean loss and its
    reverse-mode gradient equal the mean of the other two plants' own (one-plant programs, a
    loop), the gradient is finite, and the aux counts it. (The other flavours mask the same way: test_tune's reduce_batch tests.)"""
    cfg = Config(T=0.3)
    base = default_params("circle", t_s=0.1)
    plants = tune._as_arrays(tune.sample_plants(jax.random.PRNGKey(4), base, 3))
    plants = plants._replace(x0=plants.x0.at[1].set(30.0))
    names = ("k_c", "k_a", "Omega", "eps")
    theta = jnp.asarray([getattr(base, n) for n in names])
    vg = xla.jit(jax.value_and_grad(tune.objective_fn(cfg, names, batched=True, remat_every=100), has_aux=True))
    (v3, n3), g3 = vg(theta, plants)
    assert int(n3) == 1  # the runaway diverged
    assert np.all(np.isfinite(np.asarray(g3)))
    # the mean over the two others, each taken alone (a loop of one-plant programs)
    one = xla.jit(jax.value_and_grad(lambda th, p: tune.objective_fn(cfg, names, batched=False, remat_every=100)(th, p)[0]))
    per = [one(theta, tune._as_arrays(base._replace(**{f: float(getattr(plants, f)[i]) for f in tune.SAMPLED})))
           for i in (0, 2)]
    assert float(v3) == pytest.approx(np.mean([float(v) for v, _ in per]), rel=1e-12)
    np.testing.assert_allclose(np.asarray(g3), np.mean([np.asarray(g) for _, g in per], axis=0), rtol=1e-10)


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
@pytest.mark.parametrize("hardware", [False, True])
def test_reverse_mode_is_the_same_gradient_whatever_the_checkpoints(hardware):
    """Reverse mode through every step checkpointed (remat_every >= the steps, what tune runs for
    a few plants), through checkpointed chunks of checkpointed steps with a shorter last chunk
    and with none (50): the same gradient as
    forward mode (jacfwd) to roundoff, for the continuous loop and the sampled one (Tc = 2 ms,
    a sample of delay, 24 V, where a chunk is made of whole samples)."""
    names = tune.DEFAULT_TUNED["arc"]
    p0 = default_params("circle", t_s=0.1)
    kw = dict(T=0.3)
    if hardware:
        p0 = p0._replace(U_max=24.0)
        kw.update(control_period=2e-3, delay=1, voltage_limit=True)
    theta = jnp.asarray([getattr(p0, n) for n in names])
    pp = tune._as_arrays(p0)

    def grad(remat, mode):
        loss = tune.objective_fn(Config(**kw), names, batched=False, remat_every=remat)
        f = (jax.grad if mode == "reverse" else jax.jacfwd)(lambda th: loss(th, pp)[0])
        return np.asarray(xla.jit(f)(theta))
    ref = grad(0, "forward")
    assert np.sum(np.abs(ref) > 1e-8) >= 5  # the gains move J (eps not in the 24 V sampled run)
    assert tune.remat_steps(Config(**kw)) == 300  # a few plants: every step alone
    # a shorter last chunk: 7 steps (300 = 42 x 7 + 6); sampled, 9 steps = 4 samples (150 = 37 x 4 + 2)
    for remat in (300, 9 if hardware else 7, 50):
        np.testing.assert_allclose(grad(remat, "reverse"), ref, rtol=1e-11, atol=1e-13 * np.max(np.abs(ref)),
                                   err_msg=f"remat_every={remat}")
