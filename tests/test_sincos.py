"""numerics.sincos (the vectorised sin/cos of the hot path) against NumPy's libm, and its derivatives."""
import jax
import jax.numpy as jnp
import numpy as np

import pytest

from ukjax.numerics import sincos, sincos_fused


@pytest.mark.parametrize("sincos", [sincos, sincos_fused], ids=["materialised", "fused"])
def test_values_match_libm(sincos):
    rng = np.random.default_rng(0)
    x = np.concatenate([np.linspace(-20.0, 20.0, 40001), rng.uniform(-1e6, 1e6, 20000),
                        np.pi / 4 * np.arange(-16, 17), [0.0, -0.0, 1e-300, 5e-324, -1e-8]])
    s, c = jax.jit(sincos)(x)
    # absolute error within 2 ulp of 1 (|sin|, |cos| <= 1); relative near zero for small x
    np.testing.assert_allclose(np.asarray(s), np.sin(x), rtol=0, atol=4.5e-16)
    np.testing.assert_allclose(np.asarray(c), np.cos(x), rtol=0, atol=4.5e-16)
    small = (np.abs(x) < 1e-3) & (np.abs(x) > 1e-307)  # XLA:CPU flushes subnormals to zero
    np.testing.assert_allclose(np.asarray(s)[small], np.sin(x[small]), rtol=2.3e-16, atol=0)


@pytest.mark.parametrize("sincos", [sincos, sincos_fused], ids=["materialised", "fused"])
def test_derivatives_and_vmap(sincos):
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
