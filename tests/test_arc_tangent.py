"""The written-out tangent of the continuous ARC loop (arc_tangent.py) against the tangent JAX
derives from the stages themselves (jax.jvp of loop.field_parts): in random directions of every
input, at ordinary points and on each norm's floor, for both Gamma_tilde forms and both planar
paths; then whole reverse-mode gradients with and without it, and where it must not apply.
tests/test_gradients.py's central differences check tune's gradients, which run through it."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ukjax import arc_tangent, control, loop, tune, xla
from ukjax import trajectory as traj
from ukjax.params import Params, default_params
from ukjax.sim import Config, rollout


def _random_point(key, con, kind):
    """(p, t, y) near the paper's values, perturbed; kind puts a norm on its floor."""
    ks = iter(jax.random.split(key, 40))
    base = default_params(con.name)
    p = Params(*(jnp.asarray(v, jnp.float64) * (1.0 + 0.3 * jax.random.uniform(next(ks), (), minval=-1, maxval=1))
                 for v in base))
    p = p._replace(dT1=jnp.asarray(0.1), dT2=jnp.asarray(-0.2), dm=jnp.asarray(0.5), fx=jnp.asarray(0.3),
                   fy=jnp.asarray(-0.2), ftheta=jnp.asarray(0.05))
    t = jnp.asarray(1.3, jnp.float64) if kind != "corner" else jnp.asarray(0.7, jnp.float64)
    q = tuple(jax.random.normal(next(ks), ()) for _ in range(3))
    qd = tuple(jax.random.normal(next(ks), ()) for _ in range(3))
    n_alpha = 1
    if kind == "still":        # q_dot = 0: ||q_dot|| on its floor
        qd = tuple(jnp.zeros(()) for _ in range(3))
    x_d, xd_dot, _ = traj.path_and_derivatives(con.path, t)
    if kind == "on_path":      # Upsilon = 0: ||Upsilon|| and ||sigma|| on their floors
        q = (x_d[0], x_d[1], q[2])
        qd = (xd_dot[0], xd_dot[1], qd[2])
    alpha = jnp.asarray(2.0) if kind != "eps" else jnp.asarray(1e-9)  # eps: ||sigma|| < eps
    return p, t, loop.LoopState(q, qd, (alpha,) * n_alpha)


def _directions(key, primals):
    leaves, tdef = jax.tree.flatten(primals)
    ks = jax.random.split(key, len(leaves))
    return jax.tree.unflatten(tdef, [jax.random.normal(k, jnp.shape(v)) for k, v in zip(ks, leaves)])


def _both(con, gamma):
    ctrl = control.make(con, "arc", gamma)
    parts = functools.partial(loop.field_parts, ctrl)
    return parts, arc_tangent.with_tangent(con, ctrl, parts)


def _close(a, b, rtol=1e-12):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        scale = max(1.0, float(np.max(np.abs(np.asarray(y)))))
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=rtol * scale)


@pytest.mark.parametrize("name", ["circle", "square"])
@pytest.mark.parametrize("gamma", ["eq51", "eq50"])
@pytest.mark.parametrize("kind", ["ordinary", "still", "on_path", "eps", "corner"])
def test_written_tangent_is_the_derived_one(name, gamma, kind):
    """jax.jvp through the written tangent equals jax.jvp through the stages, in a random
    direction of every input (all Params fields, t, the state), on each floor too."""
    con = traj.get(name)
    plain, written = _both(con, gamma)
    p, t, y = _random_point(jax.random.PRNGKey(hash((name, gamma, kind)) % 2**31), con, kind)
    if gamma == "eq50":
        y = y._replace(ctrl=(y.ctrl[0], 0.5 * y.ctrl[0], 2.0 * y.ctrl[0]))
    if kind == "eps":
        p = p._replace(eps=jnp.asarray(0.05))
    for seed in range(3):
        d = _directions(jax.random.PRNGKey(seed), (p, t, y))
        out0, tan0 = jax.jvp(plain, (p, t, y), d)
        out1, tan1 = jax.jvp(written, (p, t, y), d)
        _close(out1, out0, 0.0)  # the primal is the stages' own code: the same bits
        _close(tan1, tan0)


def test_written_tangent_under_vmap_and_its_transpose():
    """Batched (as every rollout runs it) and transposed (reverse mode): jax.vjp through the
    written tangent equals jax.vjp through the stages for a batch of states."""
    con = traj.get("circle")
    plain, written = _both(con, "eq51")
    p, t, y = _random_point(jax.random.PRNGKey(3), con, "ordinary")
    ys = jax.tree.map(lambda a: a + 0.1 * jnp.arange(8.0), y)
    cot = _directions(jax.random.PRNGKey(4), jax.vmap(plain, (None, None, 0))(p, t, ys))
    for f in (plain, written):
        out, vjp = jax.vjp(lambda p_, y_, f=f: jax.vmap(f, (None, None, 0))(p_, t, y_), p, ys)
        if f is plain:
            ref = vjp(cot)
        else:
            _close(vjp(cot), ref)


def test_applies_only_to_what_it_covers():
    """The tangent is written for ARC on a planar constraint with the ideal actuator only."""
    circle, unicycle = traj.get("circle"), traj.get("unicycle")
    assert arc_tangent.applies(circle, control.make(circle, "arc", "eq51"), None)
    assert arc_tangent.applies(circle, control.make(circle, "arc", "eq50"), None)
    assert not arc_tangent.applies(circle, control.make(circle, "pid"), None)
    assert not arc_tangent.applies(circle, control.make(circle, "arc", "eq51"), "hard")
    assert not arc_tangent.applies(unicycle, control.make(unicycle, "arc", "eq51"), None)


_roll = xla.jit(rollout, static_argnums=0)


@pytest.mark.parametrize("name,gamma", [("circle", "eq51"), ("square", "eq50")])
def test_rollout_gradient_with_and_without_the_written_tangent(name, gamma, monkeypatch):
    """A checkpointed reverse-mode gradient (what tune takes) is the same with the written
    tangent and with JAX's derived one (1e-9 relative: the two round differently, and the steps
    add it up: 2e-12 seen on the circle, 5e-10 on the square's d/d eps, where the corners and the
    boundary layer amplify round-off); the rollout's values are the same bits."""
    cfg = Config(trajectory=name, gamma=gamma, T=1.0, remat_every=50)
    p0 = default_params(name, t_s=0.5, dT1=0.1, dm=0.5)
    names = ("Omega", "k_c", "eps", "k_a", "k_b", "lam")

    def J(theta):
        m, _ = rollout(cfg, p0._replace(**dict(zip(names, theta))))
        return m["e_rms"] + 0.01 * m["U_A_rms"] + m["e_ss_rms"]

    theta = jnp.asarray([float(getattr(p0, n)) for n in names])
    v1, g1 = jax.jit(jax.value_and_grad(J))(theta)
    monkeypatch.setattr(arc_tangent, "applies", lambda *a: False)
    v0, g0 = jax.jit(jax.value_and_grad(J))(theta)
    assert float(v1) == float(v0)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g0), rtol=1e-9)
    # forward mode through the same (checkpointed) rollout still works and agrees
    monkeypatch.undo()
    g_fwd = jax.jit(jax.jacfwd(J))(theta)
    np.testing.assert_allclose(np.asarray(g_fwd), np.asarray(g0), rtol=1e-9)
