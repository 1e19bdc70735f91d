"""The closed loop as named stages: sensor -> controller -> actuator -> plant (one vector field).

    meas = sensor(y)                                  ideal: the true q, q_dot
    tau, ctrl_dot = controller.apply(p, ctrl, t, meas)  e.g. ARC: tau1 (15) + tau2 (22) + tau3 (26-28), law (29)
    force = actuator(p, tau, meas)                    unlimited: T1_true J^T (T1 J^T)^-1 tau = (1 + dT1) tau
    q_ddot = plant(p, t, q_dot, force)                eqs. (5)-(7) with the true m(t), T2, f_ext

The plant, the inputs and the actuator's force come from the System (ukjax/system.py; the
default, the paper's omni robot, is ukjax/systems/omni.py): the loop names no robot.

By default the controller is evaluated inside the ODE right-hand side (continuous-time control,
as a solve_ivp reference does) and the inputs (the omni robot's wheel voltages U = (T1 J^T)^-1
tau) are formed only at grid points, for the metrics and records (``with_out``). With a voltage limit the actuator stage
clips the commanded voltages (actuator.py). Sampled-data control (``sampled_stages``) calls the
controller every Tc on a (delayed, noisy) measurement and holds the voltages in between.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import actuator, control, xla
from . import system as S
from . import trajectory as traj
from .metrics import GridPoint
from .numerics import computed_once, sincos


class LoopState(NamedTuple):
    """ODE state, one scalar per leaf (structure of arrays: under vmap each leaf is one (batch,)
    array, which XLA:CPU fuses and vectorises far better than (batch, 3) slices)."""
    q: tuple        # the system's coordinates (omni: X [m], Y [m], theta [rad])
    q_dot: tuple    # their rates
    ctrl: tuple     # the controller's state pytree (ARC: alpha_tilde; PID: the error integral)


def sensor(p, y: LoopState) -> control.Measurement:
    """What the controller measures: the true state (ideal sensors)."""
    return control.Measurement(y.q, y.q_dot)


def tracking_error(con, p, t, q, system=None) -> tuple:
    """e = output(q) - path(t) (omni: (X - x_d(t), Y - y_d(t)) [m]); against the start's output
    when the constraint has no path."""
    out = traj.tracked_output(con, q)
    if con.path is not None:
        ref = con.path(t)
    else:
        ref = traj.tracked_output(con, S.get(system or "omni").start_state(p)[0])
    return tuple(out[i] - ref[i] for i in range(len(out)))


def initial_state(ctrl: control.Controller, p, system=None) -> LoopState:
    """The start: the system's start fields (omni: x0..omega0) and the controller's init."""
    q0, v0 = S.get(system or "omni").start_state(p)
    return LoopState(q0, v0, ctrl.init(p))


def field_parts(ctrl: control.Controller, p, t, y: LoopState, system=None):
    """The field with the ideal actuator: (dy, tau). The controller's tau drives the plant through
    the system's ideal force (omni: F = (1 + dT1) tau); the inputs are left to the grid points."""
    system = S.get(system or "omni")
    tau, ctrl_dot = ctrl.apply(p, y.ctrl, t, sensor(p, y))
    q_ddot = system.acceleration(p, t, y.q, y.q_dot, system.ideal_force(p, y.q, tau))
    return LoopState(y.q_dot, q_ddot, ctrl_dot), tau


def _prepared(system, q):
    return system.prepare(q) if system.prepare is not None else None


def vector_field(con, ctrl: control.Controller, p, saturation=None, anti_windup: str = "none", system=None):
    """The closed-loop field (t, y, with_out) -> (dy, GridPoint or None) for the integrator.

    saturation: None for the ideal actuator (no limit: F = (1 + dT1) tau exactly, U formed only
    at grid points), else 'hard' or 'smooth': the actuator stage with the limit p.U_max.
    anti_windup: 'freeze' stops the controller's state while a wheel saturates.
    system: a System or name (None: the omni robot).
    """
    system = S.get(system or "omni")
    parts = functools.partial(field_parts, ctrl, system=system)
    # The four stages and the grid point call one jitted function of (p, t, y): JAX traces it,
    # and differentiates, batches and lowers its jaxpr, once instead of five times (a tune's train
    # step traces in half the time). XLA inlines the calls: the same program, the same values.

    @xla.jit
    def ideal_parts(p, t, y: LoopState):  # the ideal actuator: (dy, tau), as field_parts
        return parts(p, t, y)

    @xla.jit
    def limited_parts(p, t, y: LoopState):  # the actuator stage with the limit p.U_max
        meas = sensor(p, y)
        tau, ctrl_dot = ctrl.apply(p, y.ctrl, t, meas)
        # the measured state is the true one here: what inputs and force share, computed once
        aux = _prepared(system, y.q)
        U_cmd = system.to_inputs(p, meas.q, tau, aux)
        U = actuator.saturate(U_cmd, p.U_max, saturation)
        force = system.force(p, y.q, U, aux)
        if anti_windup == "freeze":
            ctrl_dot = _freeze(ctrl_dot, actuator.saturated(U_cmd, p.U_max))
        return LoopState(y.q_dot, system.acceleration(p, t, y.q, y.q_dot, force), ctrl_dot), U, U_cmd

    def field(t, y: LoopState, with_out: bool):
        if saturation is None:
            dy, tau = ideal_parts(p, t, y)
            if not with_out:
                return dy, None
            meas = sensor(p, y)
            U = system.to_inputs(p, meas.q, tau, _prepared(system, meas.q))
            return dy, GridPoint(tracking_error(con, p, t, y.q, system), U, ctrl.adaptive(p, y.ctrl), None)
        dy, U, U_cmd = limited_parts(p, t, y)
        if not with_out:
            return dy, None
        return dy, GridPoint(tracking_error(con, p, t, y.q, system), U, ctrl.adaptive(p, y.ctrl), U_cmd)
    return field


def _freeze(ctrl_dot, sat):
    return jax.tree.map(lambda d: jnp.where(sat, jnp.zeros_like(d), d), ctrl_dot)


def _mix32(x):
    """A 32-bit integer hash (lowbias32, Wellons): a bijection with good avalanche."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def normals(key, j, n: int, dtype):
    """n standard normal draws for sample j of the rollout whose noise key is ``key``.

    Counter-based: uniforms from a 32-bit hash of (key, j, component), then Box-Muller. The
    draws depend only on (key, j), so resumed or re-chunked runs get the same noise. (jax.random
    per sample was 20x slower than the whole sampled loop on CPU; the rollout's key still comes
    from jax.random: ``noise_key``.)
    """
    data = jax.random.key_data(key).astype(jnp.uint32)
    base = _mix32(_mix32(data[..., 0] ^ _mix32(jnp.asarray(j).astype(jnp.uint32))) ^ data[..., 1])
    m = (n + 1) // 2
    out = []
    for i in range(m):
        h1 = _mix32(base + jnp.uint32((2 * i + 1) * 0x9E3779B9 & 0xFFFFFFFF))
        h2 = _mix32(base + jnp.uint32((2 * i + 2) * 0x9E3779B9 & 0xFFFFFFFF))
        u1 = (h1.astype(dtype) + 0.5) / 4294967296.0  # in (0, 1)
        u2 = (h2.astype(dtype) + 0.5) / 4294967296.0
        r = jnp.sqrt(-2.0 * jnp.log(u1))
        s, c = sincos(2.0 * jnp.pi * u2)
        out += [r * c, r * s]
    return list(computed_once(tuple(out[:n]), u1))  # each draw once, not once per consumer


def noisy(p, meas: control.Measurement, key, j) -> control.Measurement:
    """The measurement plus Gaussian noise: std noise_q on the coordinates (omni: X, Y, theta),
    noise_v on the velocities (2n draws per sample)."""
    k = len(meas.q)
    n = normals(key, j, 2 * k, jnp.result_type(meas.q[0]))
    return control.Measurement(tuple(x + p.noise_q * n[i] for i, x in enumerate(meas.q)),
                               tuple(v + p.noise_v * n[k + i] for i, v in enumerate(meas.q_dot)))


def noise_key(p, index):
    """The noise key of a rollout: fold_in(PRNGKey(noise_seed), global rollout index)."""
    seed = jnp.asarray(p.noise_seed).astype(jnp.uint32)
    return jax.random.fold_in(jax.random.PRNGKey(seed), jnp.asarray(index).astype(jnp.uint32))


def sampled_stages(con, ctrl: control.Controller, p, Tc: float, saturation: str, anti_windup: str,
                   noise: bool, index=0, system=None):
    """The stages of sampled-data control, for integrate.solve_sampled.

    Returns (control_at_sample, hold_field, grid_point):
      control_at_sample(j, t_j, meas_state, cs) -> (U, (U, U_cmd), cs_next): the controller reads the
        (delayed) true state plus noise, computes tau with the path at t_j and its state before
        this sample's update, U_cmd = (T1 J(theta_meas)^T)^-1 tau, U = sat(U_cmd); its state is
        stepped by forward Euler, cs + Tc cs_dot (frozen while a wheel saturates, if asked).
      hold_field(U)(t, x, with_out): the plant with the voltages U held (the force turns with
        the true theta(t)); x = LoopState(q, q_dot, ()).
      grid_point(t, x, cs): what the metrics see on the dt grid.
    """
    key = noise_key(p, index) if noise else None
    system = S.get(system or "omni")

    def control_at_sample(j, t_j, x, cs):
        meas = sensor(p, x)
        if noise:
            meas = noisy(p, meas, key, j)
        tau, cs_dot = ctrl.apply(p, cs, t_j, meas)
        U_cmd = system.to_inputs(p, meas.q, tau)
        U = actuator.saturate(U_cmd, p.U_max, saturation)
        if anti_windup == "freeze":
            cs_dot = _freeze(cs_dot, actuator.saturated(U_cmd, p.U_max))
        cs_next = jax.tree.map(lambda c, d: c + Tc * d, cs, cs_dot)
        return U, (U, U_cmd), cs_next

    def hold_field(U):
        def field(t, x: LoopState, with_out: bool):
            force = system.force(p, x.q, U)
            return LoopState(x.q_dot, system.acceleration(p, t, x.q, x.q_dot, force), ()), None
        return field

    def grid_point(t, x, cs):
        return GridPoint(tracking_error(con, p, t, x.q, system), None, ctrl.adaptive(p, cs))

    return control_at_sample, hold_field, grid_point
