"""The system interface (issue 31): the shipped differential drive and carts against
independent SciPy references (tests/reference_systems.py), the input-level UK law, the
registries, and the state-dependent leakage law against the omni reference."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference_systems as R
from reference import reference_rollout
from ukjax import control, system
from ukjax import trajectory as traj
from ukjax.params import default_params
from ukjax.sim import Config, simulate

jax.config.update("jax_enable_x64", True)


@pytest.mark.parametrize("name", ["diffdrive", "carts"])
def test_closed_loop_matches_scipy_reference(name):
    """Each system at its default step: states to 1e-8, inputs to 1e-5 (the start's transient),
    metrics to 1e-5 relative (measured: diffdrive 2e-6, carts 6e-8)."""
    T = 2.0
    cfg = Config(system=name, T=T)
    every = int(round(0.1 / cfg.dt))
    p = default_params(system=name, t_s=1.0)
    r = simulate(cfg, p, record_every=every)
    t, q, u, alpha, m = R.rollout(name, T=T, dt=cfg.dt)
    np.testing.assert_allclose(r.record["q"], q[::every], rtol=0, atol=1e-8)
    np.testing.assert_allclose(r.record["U"], u[::every], rtol=0, atol=1e-5)
    for k, v in m.items():
        assert r.metrics[k] == pytest.approx(v, rel=1e-5, abs=1e-10), k


def test_diffdrive_keeps_its_no_slip_constraint():
    r = simulate(Config(system="diffdrive", T=2.0), default_params(system="diffdrive", t_s=1.0), record_every=10)
    th, qd = r.record["q"][:, 2], r.record["q_dot"]
    lateral = -np.sin(th) * qd[:, 0] + np.cos(th) * qd[:, 1]
    assert np.max(np.abs(lateral)) < 1e-9


def test_underactuated_law_meets_the_constraint_on_the_nominal_plant():
    """The input-level law's tau1 alone makes the nominal plant satisfy A q_ddot = b:
    A M^-1 (B u - h) = b with u = B^+ tau (checked by NumPy on the returned force)."""
    sys_ = system.get("carts")
    p = default_params(system="carts")._replace(k_c=0.0, alpha0=0.0)
    con = traj.get("carts")
    q, qd, t = jnp.array([0.03, -0.01]), jnp.array([0.2, -0.1]), jnp.asarray(0.4)
    tau, _, _ = control.arc(p, con, "eq51", t, q, qd, jnp.zeros(1), system="carts")
    A, b, _ = traj.second_order(con, q, qd, t, p)
    mbar, h = sys_.nominal(p, tuple(q), tuple(qd))
    B = np.asarray(sys_.input_matrix(p, tuple(q)))
    u = np.asarray(sys_.to_inputs(p, tuple(q), tuple(tau)))
    acc = (B @ u - np.asarray(h)) / np.asarray(mbar)
    np.testing.assert_allclose(np.asarray(A) @ acc, np.asarray(b), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["diffdrive", "carts"])
def test_system_tracks_and_reports_its_own_metric_names(name):
    sys_ = system.get(name)
    r = simulate(Config(system=name, T=2.0), default_params(system=name, t_s=1.0))
    for i in sys_.inputs:
        assert f"U_{i}_rms" in r.metrics
    for e in sys_.errors:
        assert f"e_{e}_rms" in r.metrics
    assert "U_A_rms" not in r.metrics
    assert not r.metrics["diverged"] and not r.metrics["lost"]


def test_refusals():
    with pytest.raises(ValueError, match="fully actuated"):
        Config(system="carts", controller="pid")
    with pytest.raises(ValueError, match="follows the trajectories"):
        Config(system="carts", trajectory="circle")
    with pytest.raises(ValueError, match="takes CartsParams"):
        simulate(Config(system="carts", T=2.0), default_params(t_s=1.0))
    with pytest.raises(ValueError, match="unknown system"):
        Config(system="tricycle")
    with pytest.raises(ValueError, match="unknown adaptive law"):
        Config(law="nope")


def test_state_leakage_with_zero_k_e_is_eq29():
    """k_b + 0 exp(-|ups|) = k_b exactly; the programs differ, so XLA may round differently."""
    cfg = Config(T=1.0)
    p = default_params(t_s=0.5)
    a = simulate(cfg, p).metrics
    b = simulate(Config(T=1.0, law="state-leakage"), p).metrics
    assert a.keys() == b.keys()
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-12, abs=1e-300), k


def test_state_leakage_matches_the_omni_reference():
    params = {"k_e": 3.0, "t_s": 0.5}
    r = simulate(Config(T=1.0, law="state-leakage"), default_params(**params))
    ref = reference_rollout("circle", "arc", params, T=1.0, law="state-leakage")
    for k in ("e_rms", "alpha_max", "U_A_rms", "U_C_rms"):
        assert r.metrics[k] == pytest.approx(ref[k], rel=1e-6), k
    plain = simulate(Config(T=1.0), default_params(**params)).metrics
    assert r.metrics["alpha_max"] < plain["alpha_max"]  # more leakage, smaller alpha


def test_state_leakage_law_closed_form():
    p = default_params(k_e=2.0)
    ups = (jnp.asarray(0.3), jnp.asarray(-0.4))
    (ad,) = control.state_leakage_law(p, (jnp.asarray(0.5),), (jnp.asarray(1.7),), ups)
    assert float(ad) == pytest.approx(p.k_a * 1.7 * 0.5 - (p.k_b + 2.0 * math.exp(-0.5)) * 0.5, rel=1e-14)


def test_registering_a_controller_works_through_simulate():
    """A user controller registered from Python runs in Config/simulate with no edit to ukjax:
    a P-only law on the omni robot (tau = M_bar Kp e), compared with the PID at Ki = Kd = 0."""
    def factory(cfg):
        pid = control.pid_controller(cfg.constraint, cfg.system)
        return control.Controller(pid.init, lambda p, z, t, meas: pid.apply(p._replace(Ki=0.0 * p.Ki, Kd=0.0 * p.Kd), z, t, meas),
                                  pid.adaptive)
    control.register(control.ControllerSpec("p_only", factory, ("Kp",), {"Kp": "1/s^2"}, ("Kp",), ("Kp",),
                                            needs_path=True, fully_actuated=True))
    try:
        p = default_params(t_s=0.5)
        a = simulate(Config(T=1.0, controller="p_only"), p).metrics
        b = simulate(Config(T=1.0, controller="pid"), p._replace(Ki=0.0, Kd=0.0)).metrics
        assert a["e_rms"] == pytest.approx(b["e_rms"], rel=1e-12)
    finally:
        control.CONTROLLERS.pop("p_only")


# --- a user's system, defined here in Python only (no edit to ukjax) ---

def _oscillator():
    """A mass on a spring and damper, one force: m x_dd = F - k x - c x_dot (fully actuated)."""
    from ukjax.paramtypes import make_params
    OscParams = make_params("OscParams", {"m": 2.0, "kspring": 5.0, "c": 0.3}, {"x0": 0.1, "v0": 0.0})

    def nominal(p, q, qd):
        return (p.m,), (p.kspring * q[0] + p.c * qd[0],)

    def acceleration(p, t, q, qd, F):
        return ((F[0] - p.kspring * q[0] - p.c * qd[0]) / p.m,)

    con = traj.Constraint(
        "osc_sine", lambda q, t, p: jnp.eye(1, dtype=q.dtype),
        lambda q, t, p: jnp.stack([0.2 * jnp.cos(t) - p.lam * (q[0] - 0.2 * jnp.sin(t))]),
        lambda t: jnp.stack([0.2 * jnp.sin(t)]), output=lambda q: (q[0],))
    traj.register(con)
    return system.register(system.System(
        name="osc", description="a mass on a spring", coords=("x",), inputs=("F",), input_unit="N",
        errors=("x",), params=OscParams, info={}, start=(("x0",), ("v0",)), trajectories=("osc_sine",),
        default_dt={}, initial_state={"osc_sine": {"x0": 0.1, "v0": 0.0}}, nominal=nominal,
        acceleration=acceleration, to_inputs=lambda p, q, tau, aux=None: (tau[0],),
        force=lambda p, q, u, aux=None: (u[0],), ideal_force=lambda p, q, tau: (tau[0],)))


def _closed_form_error(t, p):
    """With alpha0 = 0 and k_a ~ 0 (no robust term) on the nominal plant, Upsilon = e_dot + lam e obeys
    Upsilon_dot = -(k_c / Omega) Upsilon, so e(t) is a sum of two exponentials."""
    a, lam = p.k_c / p.Omega, p.lam
    e0 = p.x0 - 0.0
    ups0 = (p.v0 - 0.2) + lam * e0
    return (e0 - ups0 / (lam - a)) * np.exp(-lam * t) + ups0 / (lam - a) * np.exp(-a * t)


def test_user_system_through_simulate_sweep_and_tune():
    from ukjax import batch, sweep, tune
    sys_ = _oscillator()
    try:
        p = default_params(system="osc", alpha0=0.0, k_a=1e-300, t_s=0.5)  # k_a > 0: alpha stays ~0
        r = simulate(Config(system="osc", T=1.0), p, record_every=10)
        np.testing.assert_allclose(r.record["e"][:, 0], _closed_form_error(r.record["t"], p), rtol=0, atol=1e-9)
        assert "U_F_rms" in r.metrics and "e_x_rms" in r.metrics
        # a sweep over k_c: each cell's error is the closed form's
        spec = sweep.parse_spec({"sweep": {"system": "osc", "T": 1.0},
                                 "fixed": {"alpha0": 0.0, "k_a": 1e-300, "t_s": 0.5},
                                 "grid": {"k_c": [1.0, 2.0, 4.0]}})
        out = batch.run_all(spec.cfg, sweep.base_params(spec), {"k_c": np.array([1.0, 2.0, 4.0])})
        for i, kc in enumerate((1.0, 2.0, 4.0)):
            one = simulate(Config(system="osc", T=1.0), p._replace(k_c=kc)).metrics
            assert out["e_rms"][i] == pytest.approx(one["e_rms"], rel=1e-12)
        # tune: two gradient steps on the nominal plant lower J
        rep = tune.tune_and_evaluate(Config(system="osc", T=1.0), p, ("k_c", "lam"), steps=2, lr=0.05,
                                     method="gradient")
        assert rep.after.nominal["objective"] <= rep.before.nominal["objective"]
    finally:
        system.SYSTEMS.pop(sys_.name)
        traj.TRAJECTORIES.pop("osc_sine")
