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
