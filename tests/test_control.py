"""Control law: tau1 makes the nominal plant obey the constraint (eq. 15), the Lyapunov identities
(36) and (38) hold, and tau1 is the UKFE constraint force."""
import numpy as np
import jax
import jax.numpy as jnp

from ukjax import xla
from ukjax import control, robot, trajectory as traj
from ukjax.numerics import safe_norm
from ukjax.params import default_params
from ukjax.sim import Config, rollout
from ukjax.ukfe import nominal_constraint_force, robust_map, udwadia_kalaba

RNG = np.random.default_rng(3)


def _random_state():
    return jnp.asarray(RNG.normal(size=3)), jnp.asarray(RNG.normal(size=3)), jnp.asarray(RNG.uniform(0, 10))


def test_tau1_enforces_constraint_on_nominal_plant():
    for name in ("circle", "square", "unicycle"):
        p = default_params(name, dm=0.0)
        con = traj.get(name)
        for _ in range(4):
            q, qd, t = _random_state()
            A, b, _ = traj.second_order(con, q, qd, t, p)
            meas = control.Measurement(tuple(q), tuple(qd))
            K = traj.geometry(con).terms(con, meas.q, meas.q_dot, t, p)
            tau = control.tau1(con, K, robot.nominal_mass(p), robot.damping_force(qd, p.L, p.T2))
            # drive the plant through the voltages: U = (T1 J^T)^-1 tau, F = T1 J^T U (dT1 = 0)
            U = robot.voltages(tau, q[2], p.L, p.T1)
            qdd = jnp.stack(robot.plant_acceleration(p, jnp.asarray(0.0), qd, robot.motor_force(p, q[2], U)))
            np.testing.assert_allclose(A @ qdd, b, atol=1e-10)


def test_tau1_equals_moore_penrose_eq15_and_ukfe():
    p = default_params("circle")
    con = traj.get("circle")
    q, qd, t = _random_state()
    A, b, _ = traj.second_order(con, q, qd, t, p)
    M = np.diag([p.m, p.m, p.I])
    Cq = np.asarray(jnp.stack(robot.damping_force(qd, p.L, p.T2)))
    tau = np.asarray(nominal_constraint_force(A, b, jnp.diag(jnp.asarray(M)), jnp.asarray(Cq)))
    Ms, Mis = np.sqrt(M), np.diag(1 / np.sqrt(np.diag(M)))
    tau_mp = Ms @ np.linalg.pinv(np.asarray(A) @ Mis) @ (np.asarray(b) + np.asarray(A) @ np.linalg.solve(M, Cq))
    np.testing.assert_allclose(tau, tau_mp, rtol=1e-10, atol=1e-10)
    # M q_ddot = -C q_dot + tau1 is the UKFE's constrained motion
    qdd = np.linalg.solve(M, -Cq + tau)
    np.testing.assert_allclose(qdd, udwadia_kalaba(jnp.asarray(M), jnp.asarray(-Cq), A, b), rtol=1e-9, atol=1e-10)


def test_lyapunov_identities_36_38():
    p = default_params("circle", Omega=1.7, k_c=3.0)
    con = traj.get("circle")
    q, qd, t = _random_state()
    A, b, ups = traj.second_order(con, q, qd, t, p)
    mbar = jnp.stack([p.m, p.m, p.I])
    P = np.diag(1 / np.asarray(mbar))
    tau2 = -robust_map(A, mbar, p.Omega, p.k_c * ups)
    lhs = np.asarray(ups) @ (p.Omega * np.asarray(A) @ P @ np.asarray(tau2))
    np.testing.assert_allclose(lhs, -p.k_c * np.sum(np.asarray(ups) ** 2), rtol=1e-10)   # (36)
    Gamma = 0.7
    sigma = ups * Gamma
    mu = 1 / max(float(safe_norm(sigma)), p.eps)
    tau3 = -robust_map(A, mbar, p.Omega, mu * sigma * Gamma)
    lhs3 = np.asarray(ups) @ (p.Omega * np.asarray(A) @ P @ np.asarray(tau3))
    np.testing.assert_allclose(lhs3, -mu * np.sum(np.asarray(sigma) ** 2), rtol=1e-10)    # (38)


def test_constraint_held_over_time_on_nominal_plant():
    """Start on the path with the path's velocity, no uncertainty: the error stays ~0."""
    p = default_params("circle", dm=0.0, x0=1.0, y0=1.0, vx0=0.5, vy0=0.0, omega0=0.0)
    m, _ = xla.jit(rollout, static_argnums=0)(Config(T=3.0), p)
    assert float(m["e_max"]) < 1e-10 and float(m["e_rms"]) < 1e-10


def test_nonholonomic_constraint_obeyed():
    """Unicycle: ARC drives the lateral velocity V_y = -sin(th) X_dot + cos(th) Y_dot to 0."""
    p = default_params("unicycle", vy0=0.05, dm=0.5)
    cfg = Config(trajectory="unicycle", T=3.0, record_every=10)
    _, rec = xla.jit(rollout, static_argnums=0)(cfg, p)
    th, qd = np.asarray(rec.q[:, 2]), np.asarray(rec.q_dot)
    vy = -np.sin(th) * qd[:, 0] + np.cos(th) * qd[:, 1]
    vx = np.cos(th) * qd[:, 0] + np.sin(th) * qd[:, 1]
    t = np.asarray(rec.t)
    assert abs(vy[0]) > 0.04
    late = t > 1.5
    assert np.max(np.abs(vy[late])) < 1e-4
    np.testing.assert_allclose(vx[late], 0.5, atol=1e-3)
    np.testing.assert_allclose(qd[late, 2], 1.0, atol=1e-3)


def test_gamma_tilde_forms():
    v = jnp.array([0.3, -0.4, 0.0])
    np.testing.assert_allclose(control.gamma_tilde(v, "eq51"), [(0.5 + 1) ** 2])
    np.testing.assert_allclose(control.gamma_tilde(v, "eq50"), [0.25, 0.5, 1.0], atol=1e-15)
    # eq. (51) bounds eq. (50): alpha . (v^2, v, 1) <= max(a1, a2/2, a3) (v + 1)^2
    a = np.array([0.2, 0.5, 0.1])
    assert a @ np.asarray(control.gamma_tilde(v, "eq50")) <= max(a[0], a[1] / 2, a[2]) * float(control.gamma_tilde(v, "eq51")[0])


def _general(con):
    """The same constraint without its closed forms: the general law (jvp b, m x m solves)."""
    return traj.Constraint(con.name + "-general", con.A, con.c, con.path)


def test_planar_closed_forms_equal_the_general_law_on_random_states():
    """One law, two geometries: PLANAR's closed-form A, b, W against GENERAL on random states."""
    for name in ("circle", "square"):
        con = traj.get(name)
        assert con.planar and not _general(con).planar
        for i in range(6):
            p = default_params(name, lam=float(RNG.uniform(0, 5)), k_c=float(RNG.uniform(1, 10)),
                               eps=float(10 ** RNG.uniform(-4, -1)), Omega=float(RNG.uniform(0.5, 2)))
            q, qd, t = _random_state()
            alpha = jnp.asarray(RNG.uniform(0.05, 1.0, size=1 if i % 2 else 3))
            gamma = "eq51" if i % 2 else "eq50"
            a = control.arc(p, con, gamma, t, q, qd, alpha)
            b = control.arc(p, _general(con), gamma, t, q, qd, alpha)
            for x, y in zip(a, b):
                np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-10)


def test_arc_law_is_the_sum_of_its_equations():
    """tau = tau1 + tau2 + tau3 (25) and the leakage law (29), rebuilt here from eqs. (15), (22),
    (26)-(28) in NumPy with the autodiff second-order form."""
    p = default_params("unicycle", k_a=1.3, k_b=0.4)
    con = traj.get("unicycle")
    q, qd, t = _random_state()
    alpha = 0.6
    tau, alpha_dot, ups = control.arc(p, con, "eq51", t, q, qd, jnp.asarray([alpha]))
    A, b, u = (np.asarray(x) for x in traj.second_order(con, q, qd, t, p))
    M = np.diag([p.m, p.m, p.I])
    h = 1.5 * p.T2 * np.asarray(qd) * np.array([1, 1, 2 * p.L ** 2])
    Mi = np.linalg.inv(M)
    tau1 = A.T @ np.linalg.solve(A @ Mi @ A.T, b + A @ Mi @ h)
    W = M @ A.T @ np.linalg.inv(A @ A.T) / p.Omega
    G = alpha * (np.linalg.norm(qd) + 1) ** 2
    sigma = u * G
    tau3 = -W @ (sigma / max(np.linalg.norm(sigma), p.eps)) * G
    np.testing.assert_allclose(np.asarray(ups), u, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(tau), tau1 - p.k_c * W @ u + tau3, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(float(alpha_dot[0]),
                               p.k_a * (np.linalg.norm(qd) + 1) ** 2 * np.linalg.norm(u) - p.k_b * alpha, rtol=1e-12)


def test_general_and_planar_rollouts_agree():
    """The whole closed loop with the general geometry equals the planar fast path."""
    p = default_params("circle", t_s=0.5)
    con = traj.get("circle")
    run = xla.jit(rollout, static_argnums=0)
    a, _ = run(Config(trajectory=con, T=1.0), p)
    b, _ = run(Config(trajectory=_general(con), T=1.0), p)
    for k in a:
        np.testing.assert_allclose(float(a[k]), float(b[k]), rtol=1e-10, err_msg=k)


def test_pid_is_an_init_apply_pair():
    p = default_params("circle", Kp=2.0, Ki=3.0, Kd=5.0)
    ctrl = control.pid_controller(traj.get("circle"))
    z = ctrl.init(p)
    assert all(float(zi) == 0.0 for zi in z)
    q, qd = (1.1, 0.9, 0.2), (0.1, -0.2, 0.05)
    t = 0.3
    tau, z_dot = ctrl.apply(p, (0.01, -0.02, 0.03), jnp.asarray(t), control.Measurement(q, qd))
    xd = np.array([0.5 * np.sin(t) + 1, 0.5 * np.cos(t) + 0.5])
    vd = np.array([0.5 * np.cos(t), -0.5 * np.sin(t)])
    e = np.array([xd[0] - q[0], xd[1] - q[1], p.theta0 - q[2]])
    ed = np.array([vd[0] - qd[0], vd[1] - qd[1], -qd[2]])
    expect = np.array([p.m, p.m, p.I]) * (2.0 * e + 3.0 * np.array([0.01, -0.02, 0.03]) + 5.0 * ed)
    np.testing.assert_allclose(np.asarray(jnp.stack(tau)), expect, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jnp.stack(z_dot)), e, rtol=1e-12)
