"""Independent NumPy/SciPy reference of the closed-loop omnidirectional robot.

Written from the model description only (no JAX). The control is continuous in
time (evaluated inside the ODE right-hand side) and the ODE is solved with
scipy's solve_ivp at tight tolerance, then sampled on the grid t_k = k dt.

State vector y = [q (3), q_dot (3), alpha (1 or 3), z (3)].

Trajectories: "circle" and "square" are planar servo constraints A = [I2 0],
c = xd_dot - lam (x - x_d) (closed forms, constant nominal matrices); "unicycle" is a
non-planar constraint A(theta) q_dot = c (drive forward at V, no lateral slip, yaw rate W)
that goes through the general law with its b derived by hand (``unicycle_constraint``).
The true plant has m(t) = m + dm sin t, T1 (1 + dT1), T2 (1 + dT2) and a constant external
generalised force (fx, fy, ftheta); the controller knows m, T1, T2 only.
"""
import math

import numpy as np
from scipy.integrate import solve_ivp

PHI = np.pi / 3

DEFAULTS = dict(
    m=60.0, dm=0.5, I=2.0, L=0.3, T1=1.5, T2=38.0, dT1=0.0, dT2=0.0,
    fx=0.0, fy=0.0, ftheta=0.0, Omega=1.4, k_c=8.0, eps=1e-3, k_a=2.0,
    k_b=0.1, lam=4.0, alpha0=0.15, t_s=2.0,
)
INITIAL = {
    "circle": dict(x0=1.05, y0=0.95, theta0=np.pi / 6, vx0=0.1, vy0=0.06, omega0=-0.02),
    "square": dict(x0=1.1, y0=0.1, theta0=np.pi / 6, vx0=0.1, vy0=0.1, omega0=-0.02),
    # starts on the unicycle constraint: heading 0, forward speed V, yaw rate W
    "unicycle": dict(x0=1.0, y0=0.5, theta0=0.0, vx0=0.5, vy0=0.0, omega0=1.0),
}
UNI_V, UNI_W = 0.5, 1.0  # unicycle forward speed [m/s] and yaw rate [rad/s]
A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def J_matrix(theta, L):
    """Wheel-speed matrix of eq. (3): V = J(theta) q_dot."""
    return np.array([
        [-np.sin(theta), np.cos(theta), L],
        [np.sin(theta - PHI), -np.cos(theta - PHI), L],
        [np.sin(theta + PHI), -np.cos(theta + PHI), L],
    ])


def desired(traj, t, sgn=None):
    """Desired path (x_d, xd_dot, xd_ddot), each shape (2,).

    For the square, `sgn` = (sign(cos t), sign(sin t)) may be given to pick the
    one-sided branch on a segment between corners (used during integration).
    """
    s, c = np.sin(t), np.cos(t)
    if traj == "circle":
        return (np.array([0.5 * s + 1.0, 0.5 * c + 0.5]),
                np.array([0.5 * c, -0.5 * s]),
                np.array([-0.5 * s, -0.5 * c]))
    if traj == "square":
        sc, ss = (np.sign(c), np.sign(s)) if sgn is None else sgn
        return (np.array([sc * c * c, ss * s * s]),
                np.array([-2 * sc * s * c, 2 * ss * s * c]),
                np.array([-2 * sc * (c * c - s * s), 2 * ss * (c * c - s * s)]))
    if traj == "unicycle":
        # the ideal motion from (1, 0.5, 0): theta = W t, (X, Y)_dot = V (cos theta, sin theta)
        r, w = UNI_V / UNI_W, UNI_W
        return (np.array([1.0 + r * np.sin(w * t), 0.5 + r * (1.0 - np.cos(w * t))]),
                np.array([UNI_V * np.cos(w * t), UNI_V * np.sin(w * t)]),
                np.array([-UNI_V * w * np.sin(w * t), UNI_V * w * np.cos(w * t)]))
    raise ValueError(f"unknown trajectory {traj!r}")


def unicycle_constraint(q, qd):
    """(A, c, b) of the unicycle constraint A(theta) q_dot = c at (q, q_dot).

    A = [[cos, sin, 0], [-sin, cos, 0], [0, 0, 1]] (body-frame velocity), c = (V, 0, W).
    By hand: dc/dt = 0 and dA/dt = theta_dot [[-sin, cos, 0], [-cos, -sin, 0], [0, 0, 0]], so
    b = dc/dt - (dA/dt) q_dot = theta_dot (sin u - cos v, cos u + sin v, 0).
    """
    s, c = np.sin(q[2]), np.cos(q[2])
    u, v, w = qd
    A_ = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return A_, np.array([UNI_V, 0.0, UNI_W]), np.array([w * (s * u - c * v), w * (c * u + s * v), 0.0])


def nominal(p):
    """Constant matrices of the nominal model: Mbar, Mbar^-1, (A Mbar^-1 A^T)^-1, W."""
    Mbar = np.diag([p["m"], p["m"], p["I"]])
    Minv = np.linalg.inv(Mbar)
    return dict(Mbar=Mbar, Minv=Minv, S=np.linalg.inv(A @ Minv @ A.T),
                W=Mbar @ A.T @ np.linalg.inv(A @ A.T) / p["Omega"])


def control(t, q, qd, alpha, z, traj, controller, p, gamma="eq51", sgn=None, J=None, law="eq29"):
    """Return (U, alpha_dot, z_dot) of the chosen controller."""
    J = J_matrix(q[2], p["L"]) if J is None else J
    K = p["_nominal"] if "_nominal" in p else nominal(p)  # cached by reference_rollout
    Mbar, Minv, W = K["Mbar"], K["Minv"], K["W"]
    Cbar = p["T2"] * J.T @ J
    xd, xd_dot, xd_ddot = desired(traj, t, sgn)
    alpha_dot = np.zeros_like(alpha)
    z_dot = np.zeros(3)
    if controller == "arc" and traj == "unicycle":
        # the general law: A depends on q, so every matrix is formed and solved here
        A_, c, b = unicycle_constraint(q, qd)
        ups = A_ @ qd - c
        tau1 = A_.T @ np.linalg.solve(A_ @ Minv @ A_.T, b + A_ @ Minv @ (Cbar @ qd))  # eq. (15)
        W = Mbar @ A_.T @ np.linalg.inv(A_ @ A_.T) / p["Omega"]  # Omega = Omega I (eq. 20)
    elif controller == "arc":
        # planar servo constraint A = [I2 0]: the nominal matrices are constant (cached)
        lam = p["lam"]
        c = xd_dot - lam * (q[:2] - xd)
        b = xd_ddot - lam * (qd[:2] - xd_dot)
        ups = A @ qd - c
        tau1 = A.T @ K["S"] @ (b + A @ Minv @ (Cbar @ qd))  # eq. (15), full-rank form
    if controller == "arc":
        tau2 = -p["k_c"] * W @ ups  # eq. (22)
        nq = math.sqrt(qd @ qd)
        if gamma == "eq51":
            gt = (nq + 1.0) ** 2
            Gam = alpha[0] * gt
        elif gamma == "eq50":
            gt = np.array([nq * nq, nq, 1.0])
            Gam = alpha @ gt
        else:
            raise ValueError(f"unknown gamma {gamma!r}")
        sigma = ups * Gam
        tau3 = -W @ sigma * Gam / max(math.sqrt(sigma @ sigma), p["eps"])  # eqs. (26)-(28)
        tau = tau1 + tau2 + tau3
        nu = math.sqrt(ups @ ups)
        leak = p["k_b"] + (p.get("k_e", 0.0) * math.exp(-nu) if law == "state-leakage" else 0.0)
        alpha_dot = p["k_a"] * gt * nu - leak * alpha  # eq. (29); 'state-leakage': k_b + k_e e^-|ups|
    elif controller == "pid":
        e = np.array([xd[0] - q[0], xd[1] - q[1], p["theta0"] - q[2]])
        e_dot = np.array([xd_dot[0] - qd[0], xd_dot[1] - qd[1], -qd[2]])
        tau = Mbar @ (p["Kp"] * e + p["Ki"] * z + p["Kd"] * e_dot)
        z_dot = e
    else:
        raise ValueError(f"unknown controller {controller!r}")
    U = np.linalg.solve(p["T1"] * J.T, tau)
    return U, alpha_dot, z_dot


def rhs(t, y, traj, controller, p, gamma="eq51", sgn=None, law="eq29"):
    """Closed-loop ODE right-hand side on the true (uncertain) plant."""
    na = 3 if gamma == "eq50" else 1
    q, qd, alpha, z = y[:3], y[3:6], y[6:6 + na], y[6 + na:]
    J = J_matrix(q[2], p["L"])
    U, alpha_dot, z_dot = control(t, q, qd, alpha, z, traj, controller, p, gamma, sgn, J, law)
    mt = p["m"] + p["dm"] * np.sin(t)
    force = ((1 + p["dT1"]) * p["T1"] * J.T @ U
             - (1 + p["dT2"]) * p["T2"] * J.T @ J @ qd
             + np.array([p["fx"], p["fy"], p["ftheta"]]))
    qdd = force / np.array([mt, mt, p["I"]])
    return np.concatenate([qd, qdd, alpha_dot, z_dot])


def breakpoints(traj, T):
    """Times in (0, T) where the desired acceleration jumps (square: k pi/2)."""
    if traj != "square":  # x_ddot jumps at pi/2 + k pi, y_ddot at k pi
        return []
    return [k * np.pi / 2 for k in range(1, int(T / (np.pi / 2)) + 1) if k * np.pi / 2 < T]


def _trapz(f, dt):
    return dt * (np.sum(f) - 0.5 * (f[0] + f[-1]))


def reference_rollout(trajectory="circle", controller="arc", params=None, T=20.0,
                      dt=1e-3, gamma="eq51", rtol=1e-10, atol=1e-12, method="DOP853", law="eq29"):
    """Closed-loop rollout; metrics from the solve_ivp solution sampled on t_k = k dt.

    DOP853 is the default: its 7th-order dense output keeps the sampled position
    errors (~1e-5 m on ~1 m coordinates) accurate; Radau's dense output is only
    3rd order and costs ~1e-6 relative in e_max unless rtol <= 1e-11. The eps
    boundary layer makes ARC on the square mildly stiff (DOP853 still fine, slower).
    """
    p = dict(DEFAULTS, **INITIAL[trajectory])
    p.update(params or {})
    p["_nominal"] = nominal(p)
    if controller == "pid" and not all(k in p for k in ("Kp", "Ki", "Kd")):
        raise ValueError("PID needs Kp, Ki, Kd in params")
    na = 3 if gamma == "eq50" else 1
    y0 = np.concatenate([[p["x0"], p["y0"], p["theta0"], p["vx0"], p["vy0"], p["omega0"]],
                         np.full(na, p["alpha0"]), np.zeros(3)])
    N = int(round(T / dt))
    t = np.arange(N + 1) * dt
    edges = [0.0] + breakpoints(trajectory, t[-1]) + [t[-1]]
    Y = np.empty((N + 1, y0.size))
    k0 = 0
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        last = i == len(edges) - 2
        k1 = N + 1 if last else int(np.searchsorted(t, b, side="left"))
        mid = 0.5 * (a + b)
        sgn = (np.sign(np.cos(mid)), np.sign(np.sin(mid))) if trajectory == "square" else None
        t_seg = t[k0:k1] if last else np.append(t[k0:k1], b)  # b itself gives the restart state
        with np.errstate(over="ignore"):  # Radau's numerical Jacobian on constant states
            sol = solve_ivp(rhs, (a, b), y0, method=method, rtol=rtol, atol=atol, t_eval=t_seg,
                            args=(trajectory, controller, p, gamma, sgn, law))
        if not sol.success:
            raise RuntimeError(sol.message)
        Y[k0:k1] = sol.y.T[:k1 - k0]
        y0 = sol.y[:, -1]
        k0 = k1
    q, qd, alpha, z = Y[:, :3], Y[:, 3:6], Y[:, 6:6 + na], Y[:, 6 + na:]
    U = np.array([control(tk, q[k], qd[k], alpha[k], z[k], trajectory, controller, p, gamma, law=law)[0]
                  for k, tk in enumerate(t)])
    xd = np.array([desired(trajectory, tk)[0] for tk in t])
    e = q[:, :2] - xd
    e_x_rms = math.sqrt(_trapz(e[:, 0] ** 2, dt) / T)
    e_y_rms = math.sqrt(_trapz(e[:, 1] ** 2, dt) / T)
    ks = math.ceil(p["t_s"] / dt - 1e-6)
    en2 = np.sum(e ** 2, axis=1)
    out = dict(
        e_x_rms=e_x_rms, e_y_rms=e_y_rms, e_rms=math.hypot(e_x_rms, e_y_rms),
        e_ss_rms=math.sqrt(_trapz(en2[ks:], dt) / ((N - ks) * dt)) if ks < N else math.nan,
        e_max=float(np.sqrt(en2[ks:].max())) if ks <= N else math.nan,
        alpha_max=float(alpha.max()), U_peak=float(np.abs(U).max()),
        t=t, q=q, q_dot=qd, alpha=alpha, U=U,
    )
    for i, name in enumerate("ABC"):
        out[f"U_{name}_rms"] = math.sqrt(_trapz(U[:, i] ** 2, dt) / T)
    return out

