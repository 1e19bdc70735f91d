"""Hardware stages (issue 10) in the core: validation, determinism of the noise, gradients in
sampled mode against central differences, the anti-windup's effect. The fidelity against an
independent piecewise solve_ivp reference is in test_hardware_reference.py."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ukjax import xla
from ukjax import actuator, sim
from ukjax.objective import objective
from ukjax.params import default_params
from ukjax.sim import Config, rollout, simulate

run = xla.jit(rollout, static_argnums=0)


def _m(cfg, p):
    m, _ = run(sim.with_hardware(cfg, p), p)
    return {k: float(v) for k, v in m.items()}


@pytest.mark.parametrize("kw,msg", [
    (dict(control_period=1.5e-3), "whole multiple of the step"),
    (dict(control_period=0.3, T=1.0), "T must be a whole multiple of control_period"),
    (dict(control_period=-1e-3), "control_period must be"),
    (dict(delay=1), "delay needs sampled control"),
    (dict(control_period=1e-3, delay=-1), "delay must be"),
    (dict(saturation="soft"), "unknown saturation"),
    (dict(anti_windup="clamp"), "unknown anti_windup"),
    (dict(sensor_noise=True), "noise needs sampled control"),
])
def test_bad_hardware_config(kw, msg):
    with pytest.raises(ValueError, match=msg):
        Config(**dict(dict(T=1.0), **kw))


@pytest.mark.parametrize("over,msg", [(dict(U_max=0.0), "U_max must be > 0"), (dict(U_max=float("nan")), "U_max"),
                                      (dict(noise_q=-1.0), "noise_q must be >= 0"), (dict(noise_seed=1.5), "noise_seed")])
def test_bad_hardware_params(over, msg):
    with pytest.raises(ValueError, match=msg):
        default_params("circle", **over)


def test_noise_needs_sampled_control():
    with pytest.raises(ValueError, match="need sampled control"):
        simulate(Config(T=1.0), default_params("circle", t_s=0.5, noise_q=1e-4))


def test_unlimited_defaults_compile_no_actuator():
    cfg = sim.with_hardware(Config(T=1.0), default_params("circle"))
    assert not cfg.actuated and not cfg.voltage_limit
    assert math.isinf(default_params("circle").U_max)
    cfg = sim.with_hardware(Config(T=1.0), default_params("circle", U_max=24.0))
    assert cfg.voltage_limit and cfg.actuated


def test_noise_is_seeded_and_zero_noise_is_the_noiseless_run():
    cfg = Config(T=0.5, control_period=2e-3)
    base = default_params("circle", t_s=0.2)
    quiet = _m(cfg, base)
    zero = _m(Config(T=0.5, control_period=2e-3, sensor_noise=True), base)  # noise stage in, std 0
    # the same numbers to the last few bits, not bitwise: with the noise stage in, the loop is
    # another program, and XLA:CPU, compiling each time loop whole (ukjax/xla.py), may round
    # the controller's sums differently (measured: 3 of 18 metrics differ, by at most 3 ulps)
    assert zero.keys() == quiet.keys()
    for k in quiet:
        np.testing.assert_allclose(zero[k], quiet[k], rtol=4e-15, atol=0, err_msg=k)
    p = base._replace(noise_q=1e-4, noise_v=1e-3, noise_seed=3.0)
    a, b = _m(cfg, p), _m(cfg, p)
    c = _m(cfg, p._replace(noise_seed=4.0))
    assert a == b
    assert a["e_ss_rms"] != c["e_ss_rms"] and a["e_ss_rms"] != quiet["e_ss_rms"]
    # the global rollout index keys the noise too (resumed or re-chunked sweeps draw the same)
    cfg_n = sim.with_hardware(cfg, p)
    m1, _ = xla.jit(rollout, static_argnums=0)(cfg_n, p, 7)
    m2, _ = xla.jit(rollout, static_argnums=0)(cfg_n, p, 8)
    assert float(m1["e_ss_rms"]) != float(m2["e_ss_rms"])


def test_sampled_at_the_step_is_close_to_continuous():
    """Tc = dt: the controller holds its voltages for one RK4 step; the errors stay within a few
    percent of the continuous loop (a consistency check, not a fidelity test)."""
    p = default_params("circle", t_s=0.5)
    c = _m(Config(T=1.0), p)
    s = _m(Config(T=1.0, control_period=1e-3), p)
    for k in ("e_rms", "U_A_rms", "U_B_rms", "alpha_max"):
        assert abs(s[k] / c[k] - 1) < 0.02, (k, s[k], c[k])
    assert s["sat_frac"] == 0.0 and not s["chattering"]


def test_sampled_voltage_metrics_are_exact_for_the_holds():
    """U_rms = sqrt(sum_k U_k^2 Tc / T) and U_peak = max |U_k| over the holds, from the record."""
    cfg = Config(T=0.4, control_period=4e-3, record_every=4)
    p = default_params("circle", t_s=0.2, U_max=30.0)
    m, rec = run(sim.with_hardware(cfg, p), p)
    U = np.asarray(rec.U)[:-1]  # one record per hold (t_N shows no hold)
    assert U.shape[0] == 100
    np.testing.assert_allclose(float(m["U_A_rms"]), np.sqrt(np.sum(U[:, 0] ** 2) * 4e-3 / 0.4), rtol=1e-12)
    np.testing.assert_allclose(float(m["U_peak"]), np.max(np.abs(U)), rtol=1e-12)
    assert float(m["U_peak"]) <= 30.0 + 1e-12 and float(m["U_cmd_peak"]) > 30.0
    t = np.asarray(rec.t)[:-1]
    np.testing.assert_allclose(float(m["U_peak_ss"]), np.max(np.abs(U[t >= 0.2 - 1e-9])), rtol=1e-12)


def test_freeze_anti_windup_stops_the_wind_up():
    """U_max = 20 V on the default circle winds the leakage law up (alpha_tilde ~ 1.9 against
    0.24 unlimited, MEASURED.md); freezing the adaptation while a wheel saturates keeps it near alpha0."""
    p = default_params("circle", U_max=20.0, t_s=1.0)
    wound = _m(Config(T=3.0), p)
    frozen = _m(Config(T=3.0, anti_windup="freeze"), p)
    assert wound["alpha_max"] > 1.0 and frozen["alpha_max"] < 0.5 * wound["alpha_max"]


def test_smooth_saturation_is_a_close_differentiable_clip():
    u = jnp.linspace(-60.0, 60.0, 241)
    hard = jnp.stack(actuator.saturate((u,), 24.0, "hard"))
    soft = jnp.stack(actuator.saturate((u,), 24.0, "smooth"))
    assert float(jnp.max(jnp.abs(hard - soft))) <= actuator.SMOOTH_WIDTH * math.log(2) * 24.0 + 1e-12
    g = jax.vmap(jax.grad(lambda x: actuator.saturate((x,), 24.0, "smooth")[0]))(u)
    assert bool(jnp.all((g >= -1e-12) & (g <= 1 + 1e-12)))
    inf = jnp.stack(actuator.saturate((u,), jnp.inf, "smooth"))
    np.testing.assert_array_equal(np.asarray(inf), np.asarray(u)[None])


@pytest.mark.parametrize("controller,names", [("arc", ("k_c", "k_a", "U_max")), ("pid", ("Kp", "Kd", "U_max"))])
def test_sampled_gradients_match_central_differences(controller, names):
    """d J / d(gains, U_max) through the sampled, saturated, delayed loop (smooth saturation)."""
    cfg = Config(T=0.6, control_period=2e-3, delay=1, saturation="smooth", voltage_limit=True,
                 controller=controller)
    p0 = default_params("circle", U_max=40.0, t_s=0.3)
    x0 = jnp.array([getattr(p0, n) for n in names])

    def J(x):
        m, _ = rollout(cfg, p0._replace(**{n: x[i] for i, n in enumerate(names)}), remat_every=100)
        return objective(m)

    g = np.asarray(xla.jit(jax.grad(J))(x0))
    Jj = xla.jit(J)
    for i in range(len(names)):
        h = 1e-5 * float(x0[i])
        e = jnp.zeros_like(x0).at[i].set(h)
        cd = (float(Jj(x0 + e)) - float(Jj(x0 - e))) / (2 * h)
        assert np.isfinite(g[i])
        assert abs(g[i] - cd) <= 2e-3 * abs(cd) + 1e-6, (names[i], g[i], cd)


def test_noise_draws_are_standard_normal_and_independent():
    from ukjax import loop
    k = loop.noise_key(default_params("circle"), 3)
    z = np.asarray(jax.vmap(lambda j: jnp.stack(loop.normals(k, j, 6, jnp.float64)))(jnp.arange(40000)))
    n = z.size
    assert abs(z.mean()) < 5 / np.sqrt(n) and abs(z.std() - 1) < 5 / np.sqrt(2 * n)
    assert abs(np.mean(z ** 4) - 3) < 0.1  # Gaussian tails, not uniform
    c = np.corrcoef(z.T)
    assert np.max(np.abs(c - np.eye(6))) < 0.03  # components independent
    assert abs(np.corrcoef(z[:-1, 0], z[1:, 0])[0, 1]) < 0.03  # samples independent
    k2 = loop.noise_key(default_params("circle"), 4)
    z2 = np.asarray(jnp.stack(loop.normals(k2, 0, 6, jnp.float64)))
    assert not np.allclose(z2, z[0])
