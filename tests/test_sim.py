"""Rollout vs an independent solve_ivp reference, transforms (vmap, jit cache), divergence,
gradients vs central differences, also at exactly zero error."""

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from ukjax import xla
from ukjax import sim
from ukjax.objective import objective
from ukjax.params import DEFAULT_DT, Params, default_params, PARAM_NAMES
from ukjax.sim import Config, rollout, simulate

from reference import reference_rollout

KEYS = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms", "alpha_max")
run = xla.jit(rollout, static_argnums=0)


def _metrics(cfg, p):
    m, _ = run(cfg, p)
    return {k: float(v) for k, v in m.items()}


@pytest.mark.parametrize("trajectory,controller,gamma", [
    ("circle", "arc", "eq51"), ("circle", "pid", "eq51"), ("square", "arc", "eq51"), ("circle", "arc", "eq50")])
def test_matches_solve_ivp_reference(trajectory, controller, gamma):
    T = 3.0
    p = default_params(trajectory)
    dt = DEFAULT_DT[trajectory]
    ours = _metrics(Config(trajectory=trajectory, controller=controller, gamma=gamma, T=T, dt=dt), p)
    ref = reference_rollout(trajectory, controller, params=dict(p._asdict()), T=T, dt=dt, gamma=gamma)
    smooth = trajectory == "circle"
    for k in KEYS:
        tol = 1e-6 if smooth else (5e-2 if k in ("e_max", "e_ss_rms") else 1e-2)
        np.testing.assert_allclose(ours[k], ref[k], rtol=tol, err_msg=k)


def test_record_matches_reference_trajectory():
    p = default_params("circle")
    _, rec = run(Config(T=1.0, record_every=50), p)
    ref = reference_rollout("circle", "arc", params=dict(p._asdict()), T=1.0, dt=1e-3)
    idx = np.arange(0, 1001, 50)
    np.testing.assert_allclose(np.asarray(rec.t), ref["t"][idx], atol=1e-12)
    np.testing.assert_allclose(np.asarray(rec.q), ref["q"][idx], atol=1e-8)
    np.testing.assert_allclose(np.asarray(rec.U), ref["U"][idx], rtol=1e-5, atol=2e-3)


def test_peak_voltage_matches_reference_record():
    """U_peak = max over the grid of max_i |U_i|, against the solve_ivp reference's voltages."""
    p = default_params("circle")
    m = _metrics(Config(T=1.0), p)
    ref = reference_rollout("circle", "arc", params=dict(p._asdict()), T=1.0, dt=1e-3)
    np.testing.assert_allclose(m["U_peak"], np.max(np.abs(ref["U"])), rtol=1e-6)
    assert m["U_peak"] > max(m["U_A_rms"], m["U_B_rms"], m["U_C_rms"])


def test_vmap_equals_loop_and_no_recompile():
    cfg = Config(T=0.5)
    base = default_params("circle", t_s=0.2)
    ks = jnp.array([0.5, 2.0, 6.0])
    axes = Params(*[0 if f == "k_a" else None for f in PARAM_NAMES])
    batched = xla.jit(jax.vmap(lambda p: rollout(cfg, p)[0], in_axes=(axes,)))(base._replace(k_a=ks))
    for i, k in enumerate(ks):
        single = _metrics(cfg, base._replace(k_a=float(k)))
        for name in KEYS:
            np.testing.assert_allclose(float(batched[name][i]), single[name], rtol=1e-12)
    before = sim._rollout_jit._cache_size()
    simulate(cfg, base._replace(k_a=1.0))
    simulate(cfg, base._replace(k_a=3.0, k_b=0.2))
    assert sim._rollout_jit._cache_size() - before <= 1


def test_divergence_flagged_and_finite():
    """k_c / Omega * dt = 7 is outside RK4's stability region (|lambda dt| < 2.8): the state blows up."""
    p = default_params("circle", k_c=1e4)
    m = _metrics(Config(T=1.0, dt=1e-3), p)
    assert m["diverged"] == 1.0
    assert all(np.isfinite(m[k]) for k in KEYS)
    assert _metrics(Config(T=2.0), default_params("circle"))["diverged"] == 0.0


GRAD_FIELDS = [f for f in PARAM_NAMES if f != "t_s"]  # t_s only moves the grid index: piecewise constant


def test_gradients_match_central_differences():
    """d(metric)/d(param) for every metric and every parameter, forward mode vs central differences."""
    cfg = Config(T=2.5)
    p0 = default_params("circle", dT1=0.05, dT2=-0.05, fx=0.5, fy=0.2, ftheta=0.01)
    x0 = jnp.array([getattr(p0, f) for f in GRAD_FIELDS])

    def metrics_vec(x):
        p = p0._replace(**{f: x[i] for i, f in enumerate(GRAD_FIELDS)})
        m, _ = rollout(cfg, p)
        return jnp.stack([m[k] for k in KEYS])

    jac = np.asarray(xla.jit(jax.jacfwd(metrics_vec))(x0))
    f = xla.jit(metrics_vec)
    for i, name in enumerate(GRAD_FIELDS):
        h = 1e-6 * max(1.0, abs(float(x0[i])))
        e = jnp.zeros_like(x0).at[i].set(h)
        cd = (np.asarray(f(x0 + e)) - np.asarray(f(x0 - e))) / (2 * h)
        assert np.all(np.isfinite(jac[:, i])), name
        scale = np.maximum(np.abs(cd), 1e-6 * np.abs(np.asarray(f(x0))) + 1e-12)
        bad = np.abs(jac[:, i] - cd) > 2e-4 * scale + 1e-9
        assert not bad.any(), f"{name}: {[KEYS[j] for j in np.where(bad)[0]]} jac={jac[bad, i]} cd={cd[bad]}"


@pytest.mark.slow  # also test_gradients.test_finite_and_correct_at_zero_error, against central differences
def test_reverse_mode_finite_at_zero_error():
    """Start exactly on the path with no uncertainty: Upsilon = 0, e = 0; gradients stay finite."""
    p0 = default_params("circle", dm=0.0, x0=1.0, y0=1.0, vx0=0.5, vy0=0.0, omega0=0.0)
    cfg = Config(T=0.5)

    def loss(gains):
        p = p0._replace(k_c=gains[0], eps=gains[1], k_a=gains[2], k_b=gains[3], lam=gains[4])
        m, _ = rollout(cfg, p, remat_every=100)
        return objective(m) + m["e_max"] + m["e_ss_rms"]

    g = xla.jit(jax.grad(loss))(jnp.array([8.0, 1e-3, 2.0, 0.1, 4.0]))
    assert np.all(np.isfinite(np.asarray(g)))
    m, _ = run(cfg, p0)
    assert float(m["e_max"]) == 0.0 or float(m["e_max"]) < 1e-12


def test_remat_and_record_do_not_change_results():
    p = default_params("square")
    base = _metrics(Config(trajectory="square", T=1.05), p)
    remat = xla.jit(rollout, static_argnums=0, static_argnames="remat_every")
    for cfg, R in ((Config(trajectory="square", T=1.05), 100),
                   (Config(trajectory="square", T=1.05, record_every=100), 0),
                   (Config(trajectory="square", T=1.05, record_every=40), 40)):
        other = {k: float(v) for k, v in remat(cfg, p, remat_every=R)[0].items()}
        for k in KEYS:
            np.testing.assert_allclose(other[k], base[k], rtol=1e-12, err_msg=f"{cfg} remat_every={R} {k}")


def test_bad_config():
    for kw, msg in [(dict(controller="lqr"), "unknown controller"), (dict(T=-1.0), "T must"),
                    (dict(dt=0.5, T=0.1), "dt must be smaller"), (dict(trajectory="x"), "unknown trajectory"),
                    (dict(gamma="eq49"), "unknown gamma"), (dict(dt=float("nan")), "dt must")]:
        with pytest.raises(ValueError, match=msg):
            Config(**kw)


def test_remat_every_is_rollouts_keyword_not_the_configs():
    """Reverse mode's checkpoints are an argument of the rollout (an int >= 0), not a Config field."""
    p = default_params("circle")
    for bad in (-1, True, 2.0, None):
        with pytest.raises(ValueError, match="remat_every must be an integer >= 0"):
            rollout(Config(T=0.1), p, remat_every=bad)
    with pytest.raises(TypeError):
        Config(T=0.1, remat_every=10)


@pytest.mark.parametrize("name", ["circle", "square"])
def test_planar_field_equals_general_field_and_voltage_driven_plant(name):
    """The closed-loop field with the planar closed forms vs the general geometry (second_order's
    autodiff b, m x m solves), and the plant driven by the voltages themselves."""
    from ukjax import control, loop, robot, trajectory as traj
    con = traj.get(name)
    general = traj.Constraint(name + "_general", con.A, con.c, con.path)
    rng = np.random.default_rng(5)
    p = default_params(name, dT1=0.1, dT2=-0.1, fx=0.3, ftheta=0.02)
    p = Params(*(jnp.asarray(v) for v in p))
    for gamma in ("eq51", "eq50"):
        fast = loop.vector_field(con, control.make(con, "arc", gamma), p)
        gen = loop.vector_field(general, control.make(general, "arc", gamma), p)
        for _ in range(4):
            q, qd, t = rng.normal(size=3), rng.normal(size=3), rng.uniform(0.1, 10)
            alpha = rng.uniform(0.1, 1.0, size=1 if gamma == "eq51" else 3)
            y = loop.LoopState(tuple(jnp.asarray(q)), tuple(jnp.asarray(qd)), tuple(jnp.asarray(alpha)))
            dy_fast, g_fast = fast(jnp.asarray(t), y, True)
            dy_gen, g_gen = gen(jnp.asarray(t), y, True)
            np.testing.assert_allclose(jnp.stack(jax.tree.leaves(dy_fast)), jnp.stack(jax.tree.leaves(dy_gen)), rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(jnp.stack(g_fast.U), jnp.stack(g_gen.U), rtol=1e-10, atol=1e-9)
            tau, _, _ = control.arc(p, general, gamma, jnp.asarray(t), jnp.asarray(q), jnp.asarray(qd), jnp.asarray(alpha))
            U = robot.voltages(tau, jnp.asarray(q[2]), p.L, p.T1)
            qdd = robot.plant_acceleration(p, jnp.asarray(t), jnp.asarray(qd), robot.motor_force(p, jnp.asarray(q[2]), U))
            np.testing.assert_allclose(jnp.stack(dy_fast.q_dot), jnp.stack(qdd), rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(jnp.stack(g_fast.U), jnp.stack(U), rtol=1e-10, atol=1e-9)


def test_config_holds_the_constraint_and_the_default_dt():
    from ukjax import trajectory as traj
    from ukjax.params import default_dt
    for name in ("circle", "square", "unicycle"):
        cfg = Config(trajectory=name)
        assert cfg.constraint is traj.get(name) and cfg.trajectory_name == name
        assert cfg.dt == default_dt(name) == DEFAULT_DT[name]
    assert Config(trajectory="square") == Config(trajectory="square", dt=DEFAULT_DT["square"])


def test_reregistered_path_compiles_anew():
    """jit caches are keyed by the Constraint itself: a new path under an old name is a new run."""
    import ukjax
    def reg(offset):
        return ukjax.register_trajectory(ukjax.path_constraint(
            "test-moving", lambda t: jnp.stack([0.5 * jnp.sin(t) + offset, 0.5 * jnp.cos(t)])))
    try:
        reg(0.0)
        a = simulate(Config(trajectory="test-moving", T=1.0), default_params("test-moving", t_s=0.5)).metrics
        reg(0.3)
        p = default_params("test-moving", t_s=0.5)
        assert abs(p.x0 - 0.3) < 1e-12  # starts on the new path
        b = simulate(Config(trajectory="test-moving", T=1.0), p).metrics
        # same shape relative to its path, so identical errors; but a stale cache would have
        # used the old path with the new start point: an error of 0.3 m
        np.testing.assert_allclose(b["e_rms"], a["e_rms"], rtol=1e-9, atol=1e-12)
        assert b["e_rms"] < 1e-3
    finally:
        del ukjax.TRAJECTORIES["test-moving"]


def test_user_path_starts_on_the_path_with_its_velocity():
    import ukjax
    con = ukjax.path_constraint("test-eight", lambda t: jnp.stack([jnp.sin(t), jnp.sin(t) * jnp.cos(t)]))
    ukjax.register_trajectory(con)
    try:
        p = default_params("test-eight")
        np.testing.assert_allclose([p.x0, p.y0, p.vx0, p.vy0, p.theta0, p.omega0], [0, 0, 1, 1, 0, 0], atol=1e-12)
        m = simulate(Config(trajectory="test-eight", T=1.0), p._replace(t_s=0.5, dm=0.0)).metrics
        assert m["e_max"] < 1e-9 and m["U_peak"] < 60  # no start-up spike (the old start gave 495 V)
    finally:
        del ukjax.TRAJECTORIES["test-eight"]


def test_settling_time_must_be_inside_the_run():
    with pytest.raises(ValueError, match="t_s must be smaller than T"):
        simulate(Config(T=2.0), default_params("circle"))
    with pytest.raises(ValueError, match="t_s must be smaller than T"):
        sim.check_run(Config(T=1.0), default_params("circle", t_s=1.5))
    sim.check_run(Config(T=2.5), default_params("circle"))


def test_result_code_says_diverged():
    from ukjax import integrate
    cfg = Config(T=0.5, max_state=3.0)
    m, _ = run(cfg, default_params("circle", x0=5.0))
    assert bool(m["diverged"]) and integrate.RESULTS.diverged == 1
    assert all(np.isfinite(float(v)) for v in m.values())


@pytest.mark.slow
@pytest.mark.parametrize("trajectory,controller", [("circle", "arc"), ("square", "arc"), ("circle", "pid"), ("square", "pid")])
def test_full_horizon_matches_reference(trajectory, controller):
    """The reproduction's own runs (T = 20 s, default dt) vs solve_ivp (DOP853, rtol 1e-10):
    within 1%, e_max and e_ss_rms within 5% (the issue's acceptance figures)."""
    p = default_params(trajectory)
    dt = DEFAULT_DT[trajectory]
    ours = _metrics(Config(trajectory=trajectory, controller=controller, T=20.0, dt=dt), p)
    ref = reference_rollout(trajectory, controller, params=dict(p._asdict()), T=20.0, dt=dt)
    for k in KEYS:
        tol = 5e-2 if k in ("e_max", "e_ss_rms") else 1e-2
        np.testing.assert_allclose(ours[k], ref[k], rtol=tol, err_msg=k)


def test_peak_weight_in_objective():
    from ukjax.objective import Weights, objective, U_PEAK_REF
    m = simulate(Config(T=0.5), default_params("circle", t_s=0.2)).metrics
    base = objective(m)
    np.testing.assert_allclose(base, m["objective"], rtol=1e-12)
    np.testing.assert_allclose(objective(m, Weights(w_peak=2.0)) - base, 2.0 * m["U_peak"] / U_PEAK_REF, rtol=1e-12)


@pytest.mark.parametrize("materialise", [False, True])
def test_rk4_step_is_the_rk4_polynomial_with_or_without_materialised_stages(materialise):
    """integrate.rk4_step on a linear field y' = A y equals the closed form of one classical RK4
    step, (I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24) y, whether or not its stage derivatives are
    materialised (computed_once, as the continuous loop does): with a traced time, a state
    pytree with an empty field (as LoopState's ctrl in the sampled loop), under vmap over
    initial states and with its jvp (the same matrix applied to the tangent)."""
    from typing import NamedTuple
    from ukjax import integrate

    class State(NamedTuple):
        a: jax.Array
        b: jax.Array
        ctrl: tuple

    A = np.array([[0.0, 1.0], [-4.0, -0.3]])
    h = 0.05
    hA = h * A
    P = np.eye(2) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24

    def field(t, y, with_out):
        dy = State(A[0, 0] * y.a + A[0, 1] * y.b, A[1, 0] * y.a + A[1, 1] * y.b, ())
        return dy, (y.a + 0.0 * t if with_out else None)

    def step(t, v):
        y = integrate.rk4_step(field, t, State(v[0], v[1], ()), h, materialise=materialise)[0]
        assert y.ctrl == ()
        return jnp.stack([y.a, y.b])

    t = jnp.asarray(0.3)
    y0 = np.array([[0.7, -1.1], [-0.2, 0.4], [1.5, 0.0]])
    got = xla.jit(jax.vmap(step, in_axes=(None, 0)))(t, jnp.asarray(y0))
    np.testing.assert_allclose(np.asarray(got), y0 @ P.T, rtol=1e-14, atol=1e-15)
    dv = jnp.asarray([0.3, -0.9])
    _, tangent = xla.jit(lambda v: jax.jvp(lambda x: step(t, x), (v,), (dv,)))(jnp.asarray(y0[0]))
    np.testing.assert_allclose(np.asarray(tangent), P @ np.asarray(dv), rtol=1e-14, atol=1e-15)
