"""Quick self-checks of the NumPy/SciPy reference (tests/reference.py)."""
import functools

import numpy as np
import pytest

from reference import (DEFAULTS, INITIAL, UNI_V, UNI_W, J_matrix, control, desired, nominal,
                       reference_rollout, rhs, unicycle_constraint)

METRICS = ["e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max",
           "U_A_rms", "U_B_rms", "U_C_rms", "U_peak", "alpha_max"]
PID = dict(Kp=100.0, Ki=100.0, Kd=20.0)
UNCERTAIN = dict(dT1=0.1, dT2=-0.1, fx=2.0, fy=-1.0, ftheta=0.3)
T_SHORT = 2.5  # > t_s = 2 s, and past the square's first corner at pi/2


def test_JtJ_is_diagonal():
    rng = np.random.default_rng(0)
    for theta in rng.uniform(-10, 10, 20):
        for L in (0.3, 0.7):
            J = J_matrix(theta, L)
            np.testing.assert_allclose(J.T @ J, np.diag([1.5, 1.5, 3 * L * L]), atol=1e-14)


@pytest.mark.parametrize("traj", ["circle", "square", "unicycle"])
def test_desired_derivatives_by_finite_differences(traj):
    h = 1e-6
    for t in np.linspace(0.1, 6.0, 13):
        if traj == "square" and np.min(np.abs(t - np.pi / 2 * np.arange(5))) < 1e-3:
            continue
        x, xd, xdd = desired(traj, t)
        xp, xdp, _ = desired(traj, t + h)
        xm, xdm, _ = desired(traj, t - h)
        np.testing.assert_allclose((xp - xm) / (2 * h), xd, atol=1e-8)
        np.testing.assert_allclose((xdp - xdm) / (2 * h), xdd, atol=1e-7)


def test_tau1_matches_udwadia_kalaba_pseudoinverse():
    """With k_c = 0 and alpha = 0 the control is tau1 alone; compare with the
    Moore-Penrose form tau1 = Mbar^1/2 (A Mbar^-1/2)^+ (b + A Mbar^-1 Cbar q_dot)."""
    p = dict(DEFAULTS, **INITIAL["circle"], k_c=0.0)
    rng = np.random.default_rng(1)
    A = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    Mh = np.diag(np.sqrt([p["m"], p["m"], p["I"]]))
    for _ in range(5):
        t, q, qd = rng.uniform(0, 6), rng.normal(size=3), rng.normal(size=3)
        U = control(t, q, qd, np.zeros(1), np.zeros(3), "circle", "arc", p)[0]
        J = J_matrix(q[2], p["L"])
        xd, xd_dot, xd_ddot = desired("circle", t)
        b = xd_ddot - p["lam"] * (qd[:2] - xd_dot)
        Cq = p["T2"] * J.T @ J @ qd
        Mih = np.linalg.inv(Mh)
        tau1 = Mh @ np.linalg.pinv(A @ Mih) @ (b + A @ Mih @ Mih @ Cq)
        np.testing.assert_allclose(p["T1"] * J.T @ U, tau1, rtol=1e-10, atol=1e-9)


def test_tau1_alone_keeps_constraint_on_exact_model():
    """dm = 0, only tau1, start with Upsilon(0) = 0: Upsilon stays ~0, so
    e_dot = -lam e and e(t) = e(0) exp(-lam t)."""
    lam = 4.0
    x0, y0 = 1.05, 0.95
    xd, xd_dot, _ = desired("circle", 0.0)
    v0 = xd_dot - lam * (np.array([x0, y0]) - xd)
    params = dict(dm=0.0, k_c=0.0, alpha0=0.0, k_a=0.0, lam=lam, vx0=v0[0], vy0=v0[1])
    r = reference_rollout("circle", "arc", params, T=3.0, dt=1e-2)
    t = r["t"]
    xd = np.array([desired("circle", tk)[0] for tk in t])
    xd_dot = np.array([desired("circle", tk)[1] for tk in t])
    e = r["q"][:, :2] - xd
    ups = r["q_dot"][:, :2] - xd_dot + lam * e
    assert np.max(np.abs(ups)) < 1e-8
    np.testing.assert_allclose(e, e[:1] * np.exp(-lam * t)[:, None], atol=1e-9)


@functools.lru_cache(maxsize=None)
def _run(traj, ctrl, gamma="eq51", rtol=1e-10, method="DOP853", uncertain=False):
    params = dict(PID if ctrl == "pid" else {}, **(UNCERTAIN if uncertain else {}))
    return reference_rollout(traj, ctrl, params, T=T_SHORT, gamma=gamma, rtol=rtol,
                             atol=rtol * 1e-2, method=method)


def _assert_metrics_close(a, b, rel):
    for k in METRICS:
        assert a[k] == pytest.approx(b[k], rel=rel), k


@pytest.mark.parametrize("traj,ctrl,gamma,uncertain", [
    ("circle", "arc", "eq51", False), ("square", "arc", "eq51", False), ("circle", "pid", "eq51", False),
    ("circle", "arc", "eq50", False), ("circle", "arc", "eq51", True), ("circle", "pid", "eq51", True),
    ("unicycle", "arc", "eq51", True)])
def test_tolerance_convergence(traj, ctrl, gamma, uncertain):
    """Default tolerance (rtol 1e-10) vs 10x looser: metrics agree to 1e-6.
    (rtol 1e-9 rather than 1e-8: position errors are ~1e-5 m on coordinates ~1 m,
    so at rtol 1e-8 e_ss_rms on the square is off by ~3e-6 relative.)"""
    hi = _run(traj, ctrl, gamma, uncertain=uncertain)
    _assert_metrics_close(_run(traj, ctrl, gamma, rtol=1e-9, uncertain=uncertain), hi, 1e-6)
    n = int(round(T_SHORT / 1e-3)) + 1
    assert hi["alpha"].shape == (n, 3 if gamma == "eq50" else 1)
    assert hi["U"].shape == hi["q"].shape == hi["q_dot"].shape == (n, 3)
    assert hi["t"][-1] == pytest.approx(T_SHORT)


@pytest.mark.parametrize("traj,ctrl,uncertain", [("circle", "arc", False), ("square", "arc", False),
                                                 ("circle", "pid", True), ("unicycle", "arc", True)])
def test_integrators_agree(traj, ctrl, uncertain):
    """Explicit DOP853 (default) and implicit Radau give the same metrics."""
    _assert_metrics_close(_run(traj, ctrl, method="Radau", uncertain=uncertain),
                          _run(traj, ctrl, uncertain=uncertain), 1e-6)


def test_unicycle_b_by_finite_differences():
    """The hand-derived b = dc/dt - (dA/dt) q_dot equals the central difference of
    -A(q(t)) q_dot along the motion q(t) = q + t q_dot (c is constant)."""
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(10):
        q, qd = rng.normal(size=3), rng.normal(size=3)
        A, c, b = unicycle_constraint(q, qd)
        Ap, Am = unicycle_constraint(q + h * qd, qd)[0], unicycle_constraint(q - h * qd, qd)[0]
        np.testing.assert_allclose(b, -(Ap - Am) @ qd / (2 * h), atol=1e-8)
        np.testing.assert_allclose(c, [UNI_V, 0.0, UNI_W])
        np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-14)  # a rotation: full rank


def test_unicycle_path_satisfies_the_constraint():
    """The ideal path (with theta = W t from theta0 = 0) has A q_dot = c at every t and starts
    at the unicycle's initial state."""
    s0 = INITIAL["unicycle"]
    x, xd, _ = desired("unicycle", 0.0)
    np.testing.assert_allclose(x, [s0["x0"], s0["y0"]])
    np.testing.assert_allclose(xd, [s0["vx0"], s0["vy0"]])
    for t in np.linspace(0, 7, 15):
        x, xd, _ = desired("unicycle", t)
        q, qd = np.array([x[0], x[1], UNI_W * t]), np.array([xd[0], xd[1], UNI_W])
        A, c, _ = unicycle_constraint(q, qd)
        np.testing.assert_allclose(A @ qd, c, atol=1e-14)


def test_unicycle_tau1_matches_udwadia_kalaba_pseudoinverse():
    """The general law with k_c = 0, alpha = 0 is tau1 alone; compare with the Moore-Penrose form
    tau1 = Mbar^1/2 (A Mbar^-1/2)^+ (b + A Mbar^-1 Cbar q_dot) at random states."""
    p = dict(DEFAULTS, **INITIAL["unicycle"], k_c=0.0)
    rng = np.random.default_rng(4)
    Mh = np.diag(np.sqrt([p["m"], p["m"], p["I"]]))
    Mih = np.linalg.inv(Mh)
    for _ in range(5):
        t, q, qd = rng.uniform(0, 6), rng.normal(size=3), rng.normal(size=3)
        U = control(t, q, qd, np.zeros(1), np.zeros(3), "unicycle", "arc", p)[0]
        J = J_matrix(q[2], p["L"])
        A, _, b = unicycle_constraint(q, qd)
        Cq = p["T2"] * J.T @ J @ qd
        tau1 = Mh @ np.linalg.pinv(A @ Mih) @ (b + A @ Mih @ Mih @ Cq)
        np.testing.assert_allclose(p["T1"] * J.T @ U, tau1, rtol=1e-10, atol=1e-9)


def test_unicycle_tau1_alone_follows_the_ideal_path():
    """Exact model (dm = 0), tau1 only, started on the constraint: Upsilon stays ~0, so the
    robot drives the ideal path exactly; this checks b, tau1 and the path together."""
    r = reference_rollout("unicycle", "arc", dict(dm=0.0, k_c=0.0, alpha0=0.0, k_a=0.0), T=3.0, dt=1e-2)
    assert r["e_max"] < 1e-8
    np.testing.assert_allclose(r["q"][:, 2], UNI_W * r["t"], atol=1e-8)


def test_uncertain_plant_acceleration():
    """rhs: q_ddot = ((1 + dT1) tau - (1 + dT2) T2 J^T J q_dot + f) / diag(m(t), m(t), I), where
    tau = T1 J^T U is the force the controller asked for with its nominal T1."""
    p = dict(DEFAULTS, **INITIAL["circle"], **UNCERTAIN, **PID)
    p["_nominal"] = nominal(p)
    rng = np.random.default_rng(5)
    for _ in range(5):
        t, y = rng.uniform(0, 6), rng.normal(size=10)
        q, qd, z = y[:3], y[3:6], y[7:]
        U = control(t, q, qd, y[6:7], z, "circle", "pid", p)[0]
        J = J_matrix(q[2], p["L"])
        tau = p["T1"] * J.T @ U
        mt = p["m"] + p["dm"] * np.sin(t)
        damp = 0.9 * p["T2"] * np.array([1.5, 1.5, 3 * p["L"] ** 2]) * qd
        f = np.array([2.0, -1.0, 0.3])
        want = (1.1 * tau - damp + f) / np.array([mt, mt, p["I"]])
        np.testing.assert_allclose(rhs(t, y, "circle", "pid", p)[3:6], want, rtol=1e-12, atol=1e-12)

