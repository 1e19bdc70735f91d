"""Theorem 1 as numbers (ukjax/bounds.py): rho_c against closed forms, the decomposition of
Upsilon_dot (eq. 34) against the simulator's plant, T(d_bar, r) against the comparison ODE, and
the bounds against rollouts on two gain sets."""
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ukjax import xla
from ukjax import bounds, default_params
from ukjax import trajectory as traj
from ukjax.params import Params


def _arr(p):
    return Params(*(jnp.asarray(v, jnp.float64) for v in p))


# --- Assumption 3: rho_c of eq. (21) ---

@pytest.mark.parametrize("m,dm,dT1", [(60.0, 0.5, 0.0), (60.0, -0.5, 0.0), (10.0, 4.0, 0.0),
                                      (60.0, 5.0, 0.3), (60.0, 0.5, -0.4)])
def test_rho_c_circle_closed_form(m, dm, dT1):
    # min over t of (1 + dT1) mbar / (mbar + dm sin t) - 1, on a fine independent t grid
    p = default_params("circle", m=m, dm=dm, dT1=dT1)
    t = np.linspace(0.0, 2 * np.pi, 200001)
    expected = np.min((1 + dT1) * m / (m + dm * np.sin(t))) - 1
    assert bounds.rho_c(p, "circle") == pytest.approx(expected, abs=1e-9)
    assert bounds.rho_c(p, "circle") == pytest.approx((1 + dT1) * m / (m + abs(dm)) - 1, abs=1e-12)


def test_rho_c_unicycle_closed_form():
    # A(theta) is orthogonal, so H = A D A^T has the eigenvalues of D = diag(r - 1, r - 1, dT1)
    p = default_params("unicycle", dm=2.0, dT1=-0.1)
    expected = min((1 - 0.1) * 60.0 / 62.0 - 1, -0.1)
    assert bounds.rho_c(p, "unicycle") == pytest.approx(expected, abs=1e-12)


def test_h_matrix_random_constraint_against_numpy():
    # eq. (20) built in NumPy from the paper's definitions: P_tilde = M^-1 - M_bar^-1, D with P D = P_tilde
    rng = np.random.default_rng(0)
    A0 = rng.normal(size=(2, 3))
    con = traj.Constraint("rand_h", lambda q, t, p: jnp.asarray(A0), lambda q, t, p: jnp.zeros(2))
    p = default_params("circle", Omega=2.5, dT1=0.2, I=3.0)
    mass = 61.0
    M = np.diag([mass, mass, 3.0]) / 1.2
    Mbar = np.diag([60.0, 60.0, 3.0])
    P = np.linalg.inv(Mbar)
    P_tilde = np.linalg.inv(M) - P
    D = np.linalg.solve(P, P_tilde)
    Om = 2.5 * np.eye(2)
    H = Om @ A0 @ P @ D @ Mbar @ A0.T @ np.linalg.inv(A0 @ A0.T) @ np.linalg.inv(Om)
    got = np.asarray(bounds.h_matrix(_arr(p), con, jnp.zeros(3), jnp.zeros(()), jnp.asarray(mass)))
    np.testing.assert_allclose(got, H, rtol=1e-12, atol=1e-14)
    lam = float(bounds.h_lambda_min(_arr(p), con, jnp.zeros(3), jnp.zeros(()), jnp.asarray(mass)))
    assert lam == pytest.approx(0.5 * np.linalg.eigvalsh(H + H.T)[0], abs=1e-12)


def test_sym_lambda_min_matches_eigvalsh():
    rng = np.random.default_rng(1)
    for k in (1, 2, 3):
        S = rng.normal(size=(k, k))
        S = S + S.T
        assert float(bounds.sym_lambda_min(jnp.asarray(S))) == pytest.approx(np.linalg.eigvalsh(S)[0], abs=1e-12)


# --- eq. (34): the decomposition behind (23), against the simulator's plant ---

PHI = np.pi / 3


def _np_wheel_jacobian(theta, L):
    """J(theta) of eq. (3), written out (rows: wheels A, B, C)."""
    return np.array([[-np.sin(theta), np.cos(theta), L],
                     [np.sin(theta - PHI), -np.cos(theta - PHI), L],
                     [np.sin(theta + PHI), -np.cos(theta + PHI), L]])


def _np_arc_terms(p, con, t, q, v, alpha):
    """tau1 (15), tau2 (22), tau3 (26-28) and the pieces of eq. (34), each from its own formula in
    NumPy: W = M_bar A^T (A A^T)^-1 Omega^-1, sigma = Upsilon Gamma, mu sigma = sigma / max(||sigma||,
    eps), tau3 = -W mu(sigma) Gamma, Gamma = alpha (||q_dot|| + 1)^2 (eq. 51)."""
    P_ = {k: float(x) for k, x in p._asdict().items()}
    A = np.asarray(con.A(jnp.asarray(q), jnp.asarray(t), p))
    c = np.asarray(con.c(jnp.asarray(q), jnp.asarray(t), p))
    _, b, _ = traj.second_order(con, jnp.asarray(q), jnp.asarray(v), jnp.asarray(t), p)
    b = np.asarray(b)
    ups = A @ v - c
    mbar = np.array([P_["m"], P_["m"], P_["I"]])
    Mbar, P = np.diag(mbar), np.diag(1.0 / mbar)
    J = _np_wheel_jacobian(q[2], P_["L"])
    C = P_["T2"] * J.T @ J
    h_bar = C @ v
    tau1 = A.T @ np.linalg.solve(A @ P @ A.T, b + A @ P @ h_bar)
    W = Mbar @ A.T @ np.linalg.inv(A @ A.T) / P_["Omega"]
    tau2 = -P_["k_c"] * W @ ups
    Gamma = alpha * (np.linalg.norm(v) + 1.0) ** 2
    sigma = ups * Gamma
    mu = sigma / max(np.linalg.norm(sigma), P_["eps"])
    tau3 = -W @ mu * Gamma
    # the true plant: M(t) q_dd = (1 + dT1) tau - (1 + dT2) C q_dot + f (eqs. 5-7)
    mt = P_["m"] + P_["dm"] * np.sin(t)
    Mt = np.diag([mt, mt, P_["I"]])
    f = np.array([P_["fx"], P_["fy"], P_["ftheta"]])
    g = 1.0 + P_["dT1"]
    M_eff = Mt / g                                   # eq. (8), dT1 folded into M
    h = ((1.0 + P_["dT2"]) * C @ v - f) / g          # C_tilde q_dot + G_tilde of (8)
    Pt = np.linalg.inv(M_eff) - P
    X = P_["Omega"] * A @ (Pt @ (-h + tau1 + tau2) - P @ (h - h_bar))  # eq. (23)'s vector
    q_dd = np.linalg.solve(Mt, g * (tau1 + tau2 + tau3) - (1.0 + P_["dT2"]) * C @ v + f)
    return dict(A=A, b=b, ups=ups, P=P, M_eff=M_eff, tau1=tau1, tau2=tau2, tau3=tau3, X=X,
                ups_d=A @ q_dd - b, Omega=P_["Omega"], k_c=P_["k_c"])


@pytest.mark.parametrize("trajectory", ["circle", "unicycle"])
def test_upsilon_dot_decomposition(trajectory):
    """Omega Upsilon_dot = X(delta(t)) + Omega A P tau2 + Omega A M^-1 tau3 (eqs. 34-37).

    Every term is computed independently in NumPy (_np_arc_terms): tau3 from its own formula
    (26-28), not as tau - tau1 - tau2, so a wrong law, plant or X fails. Upsilon_dot and tau come
    from the library (bounds.upsilon_dot: control.arc and the simulator's plant), X from
    bounds.eq23_vector at the true mass.
    """
    p = _arr(default_params(trajectory, dT1=0.15, dT2=-0.2, fx=3.0, fy=-2.0, ftheta=0.5, dm=3.0))
    con = traj.get(trajectory)
    rng = np.random.default_rng(2)
    for _ in range(5):
        t = rng.uniform(0, 6)
        q, v = rng.normal(size=3), rng.normal(size=3)
        alpha = rng.uniform(0.01, 1.0)
        n = _np_arc_terms(p, con, t, q, v, alpha)
        ups, ups_d, _, tau = (np.asarray(x) for x in bounds.upsilon_dot(
            p, con, jnp.asarray(t), jnp.asarray(q), jnp.asarray(v), jnp.asarray([alpha])))
        np.testing.assert_allclose(ups, n["ups"], rtol=1e-12, atol=1e-12)
        # eq. (25): the library's law is tau1 + tau2 + tau3 of their own formulas
        np.testing.assert_allclose(tau, n["tau1"] + n["tau2"] + n["tau3"], rtol=1e-10, atol=1e-9)
        # the library's plant gives the NumPy plant's Upsilon_dot
        np.testing.assert_allclose(ups_d, n["ups_d"], rtol=1e-10, atol=1e-9)
        mass = float(p.m) + float(p.dm) * np.sin(t)  # the true mass m(t)
        X = np.asarray(bounds.eq23_vector(p, con, jnp.asarray(t), jnp.asarray(q), jnp.asarray(v),
                                          jnp.asarray(mass)))
        np.testing.assert_allclose(X, n["X"], rtol=1e-10, atol=1e-9)
        m_diag, _ = bounds.effective_plant(p, jnp.asarray(t), jnp.asarray(q), jnp.asarray(v), jnp.asarray(mass))
        np.testing.assert_allclose(np.asarray(m_diag), np.diag(n["M_eff"]), rtol=1e-14)
        # eq. (34), with the library's Upsilon_dot and X and the independent tau2, tau3
        Om, A = n["Omega"], n["A"]
        rhs = X + Om * A @ n["P"] @ n["tau2"] + Om * A @ np.linalg.solve(n["M_eff"], n["tau3"])
        np.testing.assert_allclose(Om * ups_d, rhs, rtol=1e-9, atol=1e-9)
        # eq. (36): Upsilon^T Omega A P tau2 = -k_c ||Upsilon||^2
        assert ups @ (Om * A @ n["P"] @ n["tau2"]) == pytest.approx(-n["k_c"] * ups @ ups, rel=1e-10)


def test_decomposition_check_can_fail():
    """The eq. (34) check above is not vacuous: a tau3 off by 1% breaks it."""
    p = _arr(default_params("circle", dT1=0.15, dm=3.0))
    con = traj.get("circle")
    t, q, v, alpha = 1.3, np.array([0.9, 0.4, 0.2]), np.array([0.3, -0.2, 0.1]), 0.4
    n = _np_arc_terms(p, con, t, q, v, alpha)
    ups_d = np.asarray(bounds.upsilon_dot(p, con, jnp.asarray(t), jnp.asarray(q), jnp.asarray(v),
                                          jnp.asarray([alpha]))[1])
    Om, A = n["Omega"], n["A"]
    rhs = n["X"] + Om * A @ n["P"] @ n["tau2"] + Om * A @ np.linalg.solve(n["M_eff"], 1.01 * n["tau3"])
    assert not np.allclose(Om * ups_d, rhs, rtol=1e-9, atol=1e-9)


def test_tau12_is_the_law_without_tau3():
    p = _arr(default_params("unicycle", dm=2.0))
    con = traj.get("unicycle")
    t, q, v = 0.7, np.array([1.0, 0.4, 0.3]), np.array([0.2, 0.1, -0.4])
    n = _np_arc_terms(p, con, t, q, v, 0.5)
    got = np.asarray(bounds.tau12(p, con, jnp.asarray(t), jnp.asarray(q), jnp.asarray(v)))
    np.testing.assert_allclose(got, n["tau1"] + n["tau2"], rtol=1e-10, atol=1e-10)


# --- eqs. (47)-(49): constants and the ultimate time ---

def _constants(**kw):
    p = default_params("circle", **kw)
    return p, bounds.theorem1_constants(p, -0.01, 0.05, 0.3)


def test_R_is_the_root_and_d_r():
    p, c = _constants()
    R = c["R"]
    assert c["kappa_1"] * R * R - c["kappa_2"] * R - c["kappa_3"] == pytest.approx(0.0, abs=1e-15)
    assert c["d_r"] == pytest.approx(math.sqrt(c["xi_2"] / c["xi_1"]) * max(0.3, R))
    # xi1 ||psi||^2 <= V <= xi2 ||psi||^2 for V of eq. (30), random psi
    rng = np.random.default_rng(3)
    for _ in range(20):
        ups, da = rng.normal(size=2), rng.normal()
        V = p.Omega * ups @ ups + (1 - 0.01) / p.k_a * da * da
        n2 = ups @ ups + da * da
        assert c["xi_1"] * n2 <= V * (1 + 1e-12) and V <= c["xi_2"] * n2 * (1 + 1e-12)


def _comparison_time(c, r, d_bar):
    """Worst case of V_dot <= -kappa1 s^2 + kappa2 s + kappa3 with s = sqrt(V / xi2), by solve_ivp:
    the time V needs to fall from xi2 r^2 to xi1 d_bar^2 (then ||psi|| <= d_bar for good)."""
    def f(t, V):
        s = math.sqrt(max(V[0], 0.0) / c["xi_2"])
        return [-c["kappa_1"] * s * s + c["kappa_2"] * s + c["kappa_3"]]
    target = c["xi_1"] * d_bar ** 2
    V0 = c["xi_2"] * r * r
    if V0 <= target:
        return 0.0
    ev = lambda t, V: V[0] - target
    ev.terminal = True
    sol = solve_ivp(f, (0, 1e6), [V0], events=ev, rtol=1e-10, atol=1e-14)
    return float(sol.t_events[0][0])


@pytest.mark.parametrize("kw,r_factor,d_factor", [({}, 2.0, 1.2), ({"k_a": 0.5, "k_b": 5.0}, 1.1, 1.5),
                                                  ({"k_c": 2.0, "eps": 0.05}, 10.0, 3.0)])
def test_ultimate_time_bounds_the_comparison_ode(kw, r_factor, d_factor):
    p = default_params("circle", **kw)
    c = bounds.theorem1_constants(p, -0.01, 0.05, 0.0)
    d_bar = d_factor * c["d_underline"]
    r = r_factor * d_bar
    t_cmp = _comparison_time(c, r, d_bar)
    T = bounds.ultimate_time(c, r, d_bar, "derived")
    T_cl = bounds.ultimate_time(c, r, d_bar, "corless_leitmann")
    assert 0 < t_cmp <= T * (1 + 1e-9)
    assert T <= T_cl


def test_ultimate_time_as_printed_claims_zero_wrongly():
    # r in (d_bar, d_bar sqrt(xi2/xi1)): the printed (49) says T = 0, yet ||psi(t0)|| = r > d_bar
    p, c = _constants()
    d_bar = 1.1 * c["d_underline"]
    r = 1.05 * d_bar
    assert r < d_bar * math.sqrt(c["xi_2"] / c["xi_1"])
    assert bounds.ultimate_time(c, r, d_bar, "as_printed") == 0.0
    assert bounds.ultimate_time(c, r, d_bar, "derived") > 0.0


def test_d_bar_below_underline_is_explained():
    p, c = _constants()
    with pytest.raises(ValueError, match="underline-d"):
        bounds.ultimate_time(c, 0.3, 0.99 * c["d_underline"])


# --- the certificate against rollouts ---

GAIN_SETS = {
    # T(d_bar = 2 R, r) is ~354 s: the ultimate bound cannot be tested on 3 s, and the printed
    # (49) claims T = 0 although ||psi(0)|| > d_bar
    "default": ({}, None),
    # strong leakage: T(d_bar, r) short enough to be tested on a 3 s rollout
    "leaky": ({"k_a": 0.5, "k_b": 5.0}, 0.15),
}


@pytest.fixture(scope="module", params=list(GAIN_SETS))
def certified(request):
    kw, d_bar = GAIN_SETS[request.param]
    p = default_params("circle", **kw)
    return request.param, p, bounds.compute_bounds(p, "circle", T=3.0, dt=1e-3, d_bar=d_bar, check=True)


def test_bounds_hold_on_rollouts(certified):
    name, p, b = certified
    ck, th = b["check"], b["theorem_1"]
    assert not ck["diverged"]
    assert b["assumption_3"]["holds"]
    assert ck["lyapunov_47_holds"], ck["lyapunov_47_max_excess"]
    assert ck["max_psi"] <= th["d_r"]
    assert ck["ub_holds"] and ck["ub_holds_from_every_t0"]
    if name == "leaky":
        # the ultimate bound is tested on this rollout and must hold; so must the settling
        assert th["T_d_bar_r"] < 3.0 and ck["uub"] == "holds"
        assert ck["t_settle"] is not None and ck["t_settle"] <= th["T_d_bar_r"]
        assert ck["final_psi"] <= th["d_bar"]
    else:
        # T(d_bar, r) lies beyond the horizon: the check must say so (not claim "holds"), and the
        # printed (49), whose T is 0 here, must be caught out by psi(0) itself
        assert th["T_d_bar_r"] > 3.0
        assert ck["uub"] == f"untested: T(d_bar, r) = {th['T_d_bar_r']:.4g} s is beyond the simulated 3 s"
        assert th["T_as_printed"] == 0.0 and ck["r"] > th["d_bar"]
        assert ck["uub_as_printed"].startswith("violated: ||psi(0 s)||")


def test_empirical_alpha_and_v_dot_against_finite_differences(certified):
    """Recompute along the rollout with the library's pieces, one state at a time (a loop, not
    vmap): lhs(23) <= alpha Gamma_tilde with equality at the maximiser; the V_dot of the check
    equals central differences of V along the recorded trajectory."""
    from ukjax import sim
    name, p, b = certified
    alpha = b["assumption_4"]["alpha"]
    rc = b["assumption_3"]["rho_c"]
    cfg = sim.Config(T=3.0, dt=1e-3, record_every=1)
    _, rec = xla.jit(sim.rollout, static_argnums=0)(cfg, _arr(p))
    t, q, v, a = (np.asarray(x) for x in (rec.t, rec.q, rec.q_dot, rec.alpha))
    pa = _arr(p)
    con = traj.get("circle")
    masses = p.m + p.dm * np.array([-1.0, 1.0])  # the norm is convex in 1/mass: extremes suffice
    lhs_fn = xla.jit(lambda tt, qq, vv, mm: jnp.linalg.norm(bounds.eq23_vector(pa, con, tt, qq, vv, mm)))
    idx = np.unique(np.r_[0, np.linspace(0, len(t) - 1, 25).astype(int)])
    ratios = [max(float(lhs_fn(t[i], q[i], v[i], m)) for m in masses) / (1 + rc) / (np.linalg.norm(v[i]) + 1) ** 2
              for i in idx]
    assert max(ratios) <= alpha * (1 + 1e-12)
    assert b["assumption_4"]["t_of_max"] == 0.0 and ratios[0] == pytest.approx(alpha, rel=1e-10)
    # V of eq. (30) along the record, central differences (one state at a time, jitted)
    ud_fn = xla.jit(lambda tt, qq, vv, aa: bounds.upsilon_dot(pa, con, tt, qq, vv, aa)[:2])
    n = 300
    ups, ups_d = (np.stack(x) for x in zip(*[[np.asarray(y) for y in ud_fn(t[i], q[i], v[i], a[i])]
                                              for i in range(n)]))
    V = p.Omega * np.sum(ups ** 2, axis=1) + (1 + rc) / p.k_a * (a[:n, 0] - alpha) ** 2
    h = t[1] - t[0]
    fd = (V[2:] - V[:-2]) / (2 * h)
    s = slice(1, n - 1)
    adot = p.k_a * (np.linalg.norm(v[s], axis=1) + 1) ** 2 * np.linalg.norm(ups[s], axis=1) - p.k_b * a[s, 0]
    vdot = 2 * p.Omega * np.sum(ups[s] * ups_d[s], axis=1) + 2 * (1 + rc) / p.k_a * (a[s, 0] - alpha) * adot
    np.testing.assert_allclose(vdot, fd, rtol=1e-3, atol=1e-4 * np.max(np.abs(fd)))


# --- the core alone: no command line, no default but params.default_dt, t_s < T ---

def test_core_imports_no_shell():
    import ast
    import inspect
    tree = ast.parse(inspect.getsource(bounds))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if "cli" in n or "app" in n or n in ("argparse", "matplotlib")], names
    calls = [n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)]
    assert "print" not in calls
    assert "--" not in "".join(n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
                               and isinstance(n.value, str) and "\n" not in n.value)


def test_t_s_not_below_T_is_an_error():
    p = default_params("circle")
    with pytest.raises(ValueError, match="t_s must be smaller than T"):
        bounds.compute_bounds(p, "circle", T=2.0, dt=1e-3)


def test_default_dt_is_params_default_dt():
    from ukjax.params import default_dt
    p = default_params("square", t_s=0.2)
    b = bounds.compute_bounds(p, "square", T=0.5)
    assert b["dt"] == default_dt("square") == 2.5e-4
