"""Independent NumPy/SciPy reference of the robot on hardware limits (issue 10).

No JAX and no ukjax: the control laws come from tests/reference.py (``control``, itself written
from the model description), the rest is written here from the issue's semantics.

Actuator (both modes). The controller asks for U_cmd = (T1 J(theta_meas)^T)^-1 tau through the
nominal map; the wheels get U = clip(U_cmd, -U_max, U_max); the plant is driven by the motor
force (1 + dT1) T1 J(theta_true)^T U (plus the true damping and external force of
tests/reference.py).

Continuous control (``continuous_rollout``): the controller, the clip and the adaptive law live
in the ODE right-hand side, theta_meas = theta_true. Two integrators:
  - ``method="rk4"``: an own fixed-step RK4 at dt (the scheme ukjax uses; for the metric
    comparisons, where the clip's kink makes the right-hand side non-smooth);
  - any solve_ivp method (default DOP853, rtol 1e-10), piecewise between the square's corners
    like tests/reference.py. With the clip the field is continuous but its derivative jumps where
    a wheel enters or leaves saturation; DOP853 copes (rejected steps) in the cases of the tests,
    which saturate at start-up only (no chattering).
  The metrics are taken on the grid t_j = j dt; the voltages at a grid point are those of the
  grid state.

Sampled-data control (``sampled_rollout``), period Tc = n dt:
  - at t_k = k Tc (k = 0 .. N-1, N = T / Tc) the controller reads the measurement, the TRUE state
    at t_{max(0, k-d)} (delay d periods; the initial state while k < d), and computes tau with the
    desired path at t_k and the controller state alpha_k / z_k from BEFORE this sample's update;
    the PID's derivative uses the measured velocity;
  - U_cmd with the measured heading, U_k = clip(U_cmd), held on [t_k, t_{k+1}): the VOLTAGES are
    held, so within a hold the force (1 + dT1) T1 J(theta(t))^T U_k turns with the true heading
    (``hold="force"`` instead holds (1 + dT1) T1 J(theta_meas)^T U_k: the wrong model, kept so a
    test can tell the two apart);
  - the plant alone is integrated between samples by solve_ivp (DOP853, rtol 1e-10, atol 1e-12),
    one call per hold, dense output sampled on the dt grid inside the hold (``plant_method="rk4"``:
    fixed-step RK4 at dt instead, to measure the integrator's share of a difference);
  - forward Euler at the control rate: alpha_{k+1} = alpha_k + Tc (k_a Gamma_tilde_k ||Upsilon_k||
    - k_b alpha_k), z_{k+1} = z_k + Tc e_k (both from the measurement at t_k).

Metrics (the issue's item 5):
  - errors as Table 2 on the dt grid (trapezoid, t = 0 included; e_max, e_ss_rms over t >= t_s);
  - voltages on the APPLIED voltages. Continuous: trapezoid on the grid, U_peak / U_cmd_peak over
    the grid points, U_peak_ss over grid points with t >= t_s, sat_frac = fraction of the N + 1
    grid points where any |U_cmd| > U_max. Sampled: U_i_rms = sqrt(sum_k U_i,k^2 Tc / T),
    U_peak = max |U_i,k|, U_peak_ss over holds with t_k >= t_s, U_cmd_peak over the holds,
    sat_frac = fraction of the N control periods where any |U_cmd| > U_max;
  - alpha_max: continuous, max over the grid; sampled, max over alpha_0 .. alpha_N (alpha_N is
    the value after the last update, i.e. the controller state at t = T).
Noise is not modelled (ukjax draws it from its own PRNG): only noise_q = noise_v = 0.

The square's path at t = 0 (sin t = 0): the branch just after (``path_sgn``), where
tests/reference.py takes sign(0) = 0; only the t = 0 voltage differs (145.5 V there vs 140.3 V).
Measured self-consistency (tests/test_hardware_reference.py): U_max = inf, Tc = 0 reproduces
tests/reference.py to 1e-9; under start-up saturation the own RK4 and DOP853 agree to <= 3e-6
(circle) and 1.2e-4 (square ARC, dt 2.5e-4); the piecewise DOP853 plant and an RK4 plant at dt
agree to ~1e-12 in the sampled cases, except where the sampled loop limit-cycles against the limit
(there the held voltages depend on round-off: 2.7e-3 in U_rms at T = 1.5 s, up to 0.45% over 20 s).
"""
import math

import numpy as np
from scipy.integrate import solve_ivp

from reference import DEFAULTS, INITIAL, J_matrix, breakpoints, control, desired, nominal

__all__ = ["continuous_rollout", "sampled_rollout", "plant_rhs", "make_params"]


def make_params(trajectory, params=None):
    """tests/reference.py's defaults and initial state of ``trajectory`` with ``params`` on top."""
    p = dict(DEFAULTS, **INITIAL[trajectory])
    p.update(params or {})
    p["_nominal"] = nominal(p)
    return p


def _y0(p, controller, gamma):
    if controller == "pid" and not all(k in p for k in ("Kp", "Ki", "Kd")):
        raise ValueError("PID needs Kp, Ki, Kd in params")
    na = 3 if gamma == "eq50" else 1
    return np.concatenate([[p["x0"], p["y0"], p["theta0"], p["vx0"], p["vy0"], p["omega0"]],
                           np.full(na, p["alpha0"]), np.zeros(3)]), na


def motor_force(theta, U, p):
    """The true motors' generalised force (1 + dT1) T1 J(theta)^T U."""
    return (1 + p["dT1"]) * p["T1"] * J_matrix(theta, p["L"]).T @ U


def plant_rhs(t, x, force, p):
    """Plant q_ddot for x = [q, q_dot]; ``force`` is the motor force (3,) or a callable of x."""
    q, qd = x[:3], x[3:6]
    J = J_matrix(q[2], p["L"])
    F = force(x) if callable(force) else force
    mt = p["m"] + p["dm"] * np.sin(t)
    total = (F - (1 + p["dT2"]) * p["T2"] * J.T @ J @ qd
             + np.array([p["fx"], p["fy"], p["ftheta"]]))
    return np.concatenate([qd, total / np.array([mt, mt, p["I"]])])


def path_sgn(traj, t):
    """The square's branch at t: (sign(cos t), sign(sin t)) with sign(0) = +1, i.e. the value just
    after t (at t = 0, sin t = 0 and the acceleration of the path is that of the segment that
    starts there; a controller that holds its output on [t_k, t_k+1) needs that one). Elsewhere the
    sign is never exactly 0. None for the other paths."""
    if traj != "square":
        return None
    c, s = np.cos(t), np.sin(t)
    return (1.0 if c >= 0 else -1.0, 1.0 if s >= 0 else -1.0)


def _trapz(f, dt):
    return dt * (np.sum(f) - 0.5 * (f[0] + f[-1]))


def _error_metrics(traj, t, q, p, dt, T):
    xd = np.array([desired(traj, tk)[0] for tk in t])
    e = q[:, :2] - xd
    N = len(t) - 1
    e_x_rms = math.sqrt(_trapz(e[:, 0] ** 2, dt) / T)
    e_y_rms = math.sqrt(_trapz(e[:, 1] ** 2, dt) / T)
    ks = math.ceil(p["t_s"] / dt - 1e-6)
    en2 = np.sum(e ** 2, axis=1)
    return dict(
        e_x_rms=e_x_rms, e_y_rms=e_y_rms, e_rms=math.hypot(e_x_rms, e_y_rms),
        e_ss_rms=math.sqrt(_trapz(en2[ks:], dt) / ((N - ks) * dt)) if ks < N else math.nan,
        e_max=float(np.sqrt(en2[ks:].max())) if ks <= N else math.nan)


def _grid(T, dt):
    N = int(round(T / dt))
    step = T / N
    return N, step, np.arange(N + 1) * step


# ----------------------------------------------------------------------------- continuous control
def closed_loop_rhs(t, y, traj, controller, p, U_max, gamma="eq51", sgn=None):
    """Continuous control against the limit: the controller and the clip inside the ODE."""
    na = 3 if gamma == "eq50" else 1
    q, qd, alpha, z = y[:3], y[3:6], y[6:6 + na], y[6 + na:]
    J = J_matrix(q[2], p["L"])
    U_cmd, alpha_dot, z_dot = control(t, q, qd, alpha, z, traj, controller, p, gamma, sgn, J)
    U = np.clip(U_cmd, -U_max, U_max)
    x_dot = plant_rhs(t, y[:6], motor_force(q[2], U, p), p)
    return np.concatenate([x_dot, alpha_dot, z_dot])


def continuous_rollout(trajectory="circle", controller="arc", params=None, T=2.0, dt=1e-3,
                       U_max=math.inf, gamma="eq51", method="DOP853", rtol=1e-10, atol=1e-12):
    """Continuous control with a per-wheel voltage limit; metrics on the dt grid.

    method: "rk4" (own fixed-step RK4 at dt, the desired path evaluated at each stage time) or a
    solve_ivp method (piecewise between the square's corners).
    """
    p = make_params(trajectory, params)
    y0, na = _y0(p, controller, gamma)
    N, dt, t = _grid(T, dt)
    Y = np.empty((N + 1, y0.size))
    if method == "rk4":
        f = lambda tt, yy: closed_loop_rhs(tt, yy, trajectory, controller, p, U_max, gamma,
                                           path_sgn(trajectory, tt))
        Y[0] = y = y0
        for j in range(N):
            tj = t[j]
            k1 = f(tj, y)
            k2 = f(tj + dt / 2, y + dt / 2 * k1)
            k3 = f(tj + dt / 2, y + dt / 2 * k2)
            k4 = f(tj + dt, y + dt * k3)
            Y[j + 1] = y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        edges = [0.0] + breakpoints(trajectory, t[-1]) + [t[-1]]
        k0 = 0
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            last = i == len(edges) - 2
            k1 = N + 1 if last else int(np.searchsorted(t, b, side="left"))
            mid = 0.5 * (a + b)
            sgn = (np.sign(np.cos(mid)), np.sign(np.sin(mid))) if trajectory == "square" else None
            t_seg = t[k0:k1] if last else np.append(t[k0:k1], b)
            sol = solve_ivp(closed_loop_rhs, (a, b), y0, method=method, rtol=rtol, atol=atol,
                            t_eval=t_seg, args=(trajectory, controller, p, U_max, gamma, sgn))
            if not sol.success:
                raise RuntimeError(sol.message)
            Y[k0:k1] = sol.y.T[:k1 - k0]
            y0 = sol.y[:, -1]
            k0 = k1
    q, qd, alpha, z = Y[:, :3], Y[:, 3:6], Y[:, 6:6 + na], Y[:, 6 + na:]
    U_cmd = np.array([control(tk, q[k], qd[k], alpha[k], z[k], trajectory, controller, p, gamma,
                              path_sgn(trajectory, tk))[0] for k, tk in enumerate(t)])
    U = np.clip(U_cmd, -U_max, U_max)
    out = _error_metrics(trajectory, t, q, p, dt, T)
    ks = math.ceil(p["t_s"] / dt - 1e-6)
    out.update(
        alpha_max=float(alpha.max()), U_peak=float(np.abs(U).max()),
        U_peak_ss=float(np.abs(U[ks:]).max()), U_cmd_peak=float(np.abs(U_cmd).max()),
        sat_frac=float(np.mean(np.any(np.abs(U_cmd) > U_max, axis=1))),
        t=t, q=q, q_dot=qd, alpha=alpha, U=U, U_cmd=U_cmd)
    for i, name in enumerate("ABC"):
        out[f"U_{name}_rms"] = math.sqrt(_trapz(U[:, i] ** 2, dt) / T)
    return out


# --------------------------------------------------------------------------- sampled-data control
def _rk4_plant(t0, x0, force, p, dt, n):
    xs = [x0]
    x = x0
    for j in range(n):
        tj = t0 + j * dt
        k1 = plant_rhs(tj, x, force, p)
        k2 = plant_rhs(tj + dt / 2, x + dt / 2 * k1, force, p)
        k3 = plant_rhs(tj + dt / 2, x + dt / 2 * k2, force, p)
        k4 = plant_rhs(tj + dt, x + dt * k3, force, p)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
    return np.array(xs)


def sampled_rollout(trajectory="circle", controller="arc", params=None, T=2.0, dt=1e-3,
                    control_period=1e-3, delay=0, U_max=math.inf, gamma="eq51", hold="voltage",
                    plant_method="DOP853", rtol=1e-10, atol=1e-12):
    """Sampled-data control (zero-order hold of the voltages, delay in whole periods)."""
    p = make_params(trajectory, params)
    y0, na = _y0(p, controller, gamma)
    N, dt, t = _grid(T, dt)
    n_sub = int(round(control_period / dt))
    if n_sub < 1 or abs(n_sub * dt - control_period) > 1e-9 * control_period or N % n_sub:
        raise ValueError("control_period must be a whole multiple of the step and T of it")
    if hold not in ("voltage", "force"):
        raise ValueError(f"unknown hold {hold!r}")
    Tc = n_sub * dt
    Nc = N // n_sub
    X = np.empty((N + 1, 6))            # true plant state on the dt grid
    X[0] = y0[:6]
    alpha, z = y0[6:6 + na].copy(), y0[6 + na:].copy()
    alphas = [alpha.copy()]
    U_cmds, Us = np.empty((Nc, 3)), np.empty((Nc, 3))
    for k in range(Nc):
        j0 = k * n_sub
        tk = t[j0]
        xm = X[max(0, k - delay) * n_sub]   # the true state d periods ago (initial while k < d)
        U_cmd, alpha_dot, z_dot = control(tk, xm[:3], xm[3:], alpha, z, trajectory, controller, p,
                                          gamma, path_sgn(trajectory, tk))
        U = np.clip(U_cmd, -U_max, U_max)
        U_cmds[k], Us[k] = U_cmd, U
        if hold == "voltage":
            force = lambda x, U=U: motor_force(x[2], U, p)   # turns with the true heading
        else:
            force = motor_force(xm[2], U, p)                  # frozen at the sample
        if plant_method == "rk4":
            X[j0:j0 + n_sub + 1] = _rk4_plant(tk, X[j0], force, p, dt, n_sub)
        else:
            t1 = t[j0 + n_sub]
            sol = solve_ivp(plant_rhs, (tk, t1), X[j0], method=plant_method, rtol=rtol, atol=atol,
                            t_eval=t[j0:j0 + n_sub + 1], args=(force, p))
            if not sol.success:
                raise RuntimeError(sol.message)
            X[j0 + 1:j0 + n_sub + 1] = sol.y.T[1:]
        alpha = alpha + Tc * alpha_dot       # forward Euler at the control rate
        z = z + Tc * z_dot
        alphas.append(alpha.copy())
    alphas = np.array(alphas)
    out = _error_metrics(trajectory, t, X[:, :3], p, dt, T)
    kc = math.ceil(p["t_s"] / Tc - 1e-6)     # first hold with t_k >= t_s
    out.update(
        alpha_max=float(alphas.max()), U_peak=float(np.abs(Us).max()),
        U_peak_ss=float(np.abs(Us[kc:]).max()) if kc < Nc else math.nan,
        U_cmd_peak=float(np.abs(U_cmds).max()),
        sat_frac=float(np.mean(np.any(np.abs(U_cmds) > U_max, axis=1))),
        t=t, q=X[:, :3], q_dot=X[:, 3:], alpha=alphas, U=Us, U_cmd=U_cmds, t_k=t[::n_sub][:Nc])
    for i, name in enumerate("ABC"):
        out[f"U_{name}_rms"] = math.sqrt(np.sum(Us[:, i] ** 2) * Tc / T)
    return out
