"""numerics.sincos (the vectorised sin/cos of the hot path) against NumPy's libm, and its derivatives."""
import jax
import jax.numpy as jnp
import numpy as np


from ukjax import xla
from ukjax.numerics import sincos


def test_values_match_libm():
    rng = np.random.default_rng(0)
    x = np.concatenate([np.linspace(-20.0, 20.0, 40001), rng.uniform(-1e6, 1e6, 20000),
                        np.pi / 4 * np.arange(-16, 17), [0.0, -0.0, 1e-300, 5e-324, -1e-8]])
    s, c = xla.jit(sincos)(x)
    # absolute error within 2 ulp of 1 (|sin|, |cos| <= 1); relative near zero for small x
    np.testing.assert_allclose(np.asarray(s), np.sin(x), rtol=0, atol=4.5e-16)
    np.testing.assert_allclose(np.asarray(c), np.cos(x), rtol=0, atol=4.5e-16)
    small = (np.abs(x) < 1e-3) & (np.abs(x) > 1e-307)  # XLA:CPU flushes subnormals to zero
    np.testing.assert_allclose(np.asarray(s)[small], np.sin(x[small]), rtol=2.3e-16, atol=0)


def test_derivatives_and_vmap():
    x = jnp.array([-3.0, -0.4, 0.0, 0.9, 2.5, 7.0])
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    np.testing.assert_allclose(ds, np.cos(x), rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(dc, -np.sin(x), rtol=1e-15, atol=1e-16)
    d2 = jax.vmap(jax.grad(jax.grad(lambda v: sincos(v)[0])))(x)
    np.testing.assert_allclose(d2, -np.sin(x), rtol=1e-15, atol=1e-16)
    _, t = jax.jvp(sincos, (x,), (jnp.ones_like(x),))
    np.testing.assert_allclose(t[0], np.cos(x), rtol=1e-15, atol=1e-16)


def test_float32_falls_back_to_jnp():
    x = jnp.linspace(-3, 3, 11, dtype=jnp.float32)
    s, c = sincos(x)
    assert s.dtype == jnp.float32
    np.testing.assert_allclose(s, np.sin(np.asarray(x)), rtol=1e-6, atol=1e-7)


def test_computed_once_is_exact_and_keeps_gradients():
    """numerics.computed_once (the materialisation that XLA:CPU's fusion cannot undo) changes no
    value, keeps NaN and inf where they are, and differentiates as the identity."""
    from ukjax.numerics import computed_once
    x = jnp.array([-3.0, -0.0, 0.0, 1e-300, 2.5, 1e300, jnp.inf, jnp.nan])
    s, c = xla.jit(lambda v: computed_once(sincos(v), v))(x)
    s0, c0 = xla.jit(sincos)(x)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(s0))  # bitwise, NaN where they are
    np.testing.assert_array_equal(np.asarray(c), np.asarray(c0))
    y = jnp.array([-2.0, 0.5, 7.0])
    g = jax.vmap(jax.grad(lambda v: computed_once((v * v,), v)[0]))(y)
    np.testing.assert_array_equal(np.asarray(g), 2.0 * np.asarray(y))


def test_few_swept_fields_give_the_per_rollout_numbers():
    """sim.rollout spreads the batch over every field (an exact zero); with only k_a, k_b
    batched the sampled, delayed, noisy, limited loop gives what each rollout gives alone."""
    from ukjax import default_params
    from ukjax.params import PARAM_NAMES, Params
    from ukjax.sim import Config, rollout
    base = default_params("circle", t_s=0.1)._replace(U_max=22.0, noise_q=1e-4, noise_v=1e-3)
    ka, kb = np.array([0.5, 2.0, 8.0]), np.array([0.01, 0.1, 1.0])
    axes = Params(*(0 if f in ("k_a", "k_b") else None for f in PARAM_NAMES))
    for cfg in (Config(T=0.2, dt=1e-3, control_period=2e-3, delay=1, sensor_noise=True, voltage_limit=True),):
        p = Params(*(jnp.asarray(v, jnp.float64) for v in base))._replace(k_a=jnp.asarray(ka), k_b=jnp.asarray(kb))
        batched = xla.jit(jax.vmap(lambda q, i: rollout(cfg, q, i)[0], in_axes=(axes, 0)))(p, jnp.arange(3))
        one = xla.jit(lambda q, i: rollout(cfg, q, i)[0])
        for i in range(3):
            m = one(base._replace(k_a=float(ka[i]), k_b=float(kb[i])), i)
            for k, v in m.items():
                np.testing.assert_allclose(np.asarray(batched[k])[i], np.asarray(v), rtol=1e-12, atol=0, err_msg=k)
