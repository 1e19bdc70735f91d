"""Robot model (eqs. 1-7) against an independent wheel-by-wheel computation in NumPy."""
import numpy as np
import jax.numpy as jnp

from ukjax import robot
from ukjax.params import default_params

RNG = np.random.default_rng(0)


def test_jtj_is_diagonal():
    for th in RNG.uniform(-4, 4, 8):
        J = np.asarray(robot.wheel_jacobian(jnp.asarray(th), jnp.asarray(0.3)))
        np.testing.assert_allclose(J.T @ J, np.diag([1.5, 1.5, 3 * 0.3 ** 2]), atol=1e-13)


def test_jacobian_is_rotation_then_wheel_projection():
    # eq. (3) = eq. (2) @ eq. (1)
    phi, L = np.pi / 3, 0.3
    for th in RNG.uniform(-4, 4, 5):
        R = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th), np.cos(th), 0], [0, 0, 1]])
        W = np.array([[0, 1, L], [-np.sin(phi), -np.cos(phi), L], [np.sin(phi), -np.cos(phi), L]])
        np.testing.assert_allclose(np.asarray(robot.wheel_jacobian(jnp.asarray(th), jnp.asarray(L))), W @ R, atol=1e-13)


def test_voltages_solve_the_input_map():
    """U = voltages(tau) solves T1 J^T U = tau (a NumPy solve of eq. 7's input matrix)."""
    for th in RNG.uniform(-4, 4, 5):
        tau = RNG.normal(size=3) * 20
        U = np.asarray(jnp.stack(robot.voltages(jnp.asarray(tau), jnp.asarray(th), jnp.asarray(0.3), jnp.asarray(1.5))))
        B = 1.5 * np.asarray(robot.wheel_jacobian(jnp.asarray(th), jnp.asarray(0.3))).T
        np.testing.assert_allclose(U, np.linalg.solve(B, tau), rtol=1e-12, atol=1e-12)


def test_ideal_motor_force_is_the_motors_force_at_the_commanded_voltages():
    p = default_params("circle", dT1=0.13)
    for th in RNG.uniform(-4, 4, 5):
        tau = jnp.asarray(RNG.normal(size=3) * 20)
        U = robot.voltages(tau, jnp.asarray(th), p.L, p.T1)
        np.testing.assert_allclose(np.asarray(jnp.stack(robot.motor_force(p, jnp.asarray(th), U))),
                                   np.asarray(jnp.stack(robot.ideal_motor_force(p, tau))), rtol=1e-12, atol=1e-11)


def test_plant_from_wheel_forces():
    """q_ddot from F = T1 U - T2 V (eq. 4), torque (eq. 5) and forces resolved on X, Y (J^T F)."""
    p = default_params("circle", dT1=0.1, dT2=-0.2, fx=1.0, fy=-2.0, ftheta=0.3)
    phi = np.pi / 3
    for _ in range(5):
        t = RNG.uniform(0, 10)
        q, qd, U = RNG.normal(size=3), RNG.normal(size=3), RNG.normal(size=3) * 10
        th = q[2]
        J = np.array([[-np.sin(th), np.cos(th), p.L], [np.sin(th - phi), -np.cos(th - phi), p.L],
                      [np.sin(th + phi), -np.cos(th + phi), p.L]])
        F = (1 + p.dT1) * p.T1 * U - (1 + p.dT2) * p.T2 * (J @ qd)
        m = p.m + p.dm * np.sin(t)
        fX = -F[0] * np.sin(th) + F[1] * np.sin(th - phi) + F[2] * np.sin(th + phi)
        fY = F[0] * np.cos(th) - F[1] * np.cos(th - phi) - F[2] * np.cos(th + phi)
        torque = (F[0] + F[1] + F[2]) * p.L
        expect = np.array([(fX + p.fx) / m, (fY + p.fy) / m, (torque + p.ftheta) / p.I])
        force = robot.motor_force(p, jnp.asarray(th), jnp.asarray(U))
        got = jnp.stack(robot.plant_acceleration(p, jnp.asarray(t), jnp.asarray(qd), force))
        np.testing.assert_allclose(got, expect, rtol=1e-12, atol=1e-12)


def test_damping_matches_eq7():
    th, L, T2 = 0.7, 0.3, 38.0
    C = np.asarray(robot.damping_matrix(jnp.asarray(th), jnp.asarray(L), jnp.asarray(T2)))
    np.testing.assert_allclose(C, 1.5 * T2 * np.diag([1, 1, 2 * L ** 2]), atol=1e-12)
