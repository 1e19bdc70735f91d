"""Independent NumPy/SciPy references of the two shipped systems besides the omni robot.

Written from the systems' descriptions (ukjax/systems/diffdrive.py, carts.py docstrings), not
from their code: explicit matrices, NumPy's pseudo-inverse, and for the differential drive the
plant in its reduced coordinates (forward speed v and yaw rate w, x_dot = v cos theta,
y_dot = v sin theta), where the no-slip constraint holds by construction, in place of ukjax's
Udwadia-Kalaba constraint force in (X, Y, theta). The control is continuous (inside the ODE
right-hand side) and solve_ivp runs at tight tolerance; metrics by the trapezoidal rule on the
grid t_k = k dt, as ukjax's.

ARC's input-level form (k inputs, B the nominal input matrix):
    K = A M^-1 B,  tau1 = B K^+ (b + A M^-1 h),  W = B K^+ / Omega,
    tau = tau1 - k_c W ups - W Gamma sigma / max(|sigma|, eps),  sigma = Gamma ups,
    Gamma = alpha (|q_dot| + 1)^2,  alpha_dot = k_a (|q_dot| + 1)^2 |ups| - k_b alpha,
and the inputs u = B^+ tau.
"""
import math

import numpy as np
from scipy.integrate import solve_ivp

DIFFDRIVE = dict(m=20.0, dm=0.2, I=0.8, b=0.2, T1=1.5, T2=5.0, dT1=0.0, dT2=0.0,
                 Omega=1.4, k_c=8.0, eps=1e-3, k_a=2.0, k_b=0.1, alpha0=0.15,
                 x0=1.0, y0=0.5, theta0=0.0, vx0=0.3, vy0=0.0, omega0=0.6)
CARTS = dict(m1=1.0, m2=0.5, k=20.0, k3=50.0, c=0.5, dm=0.1, dk=0.0,
             Omega=1.4, k_c=8.0, eps=1e-3, k_a=2.0, k_b=0.1, lam=4.0, alpha0=0.15,
             x10=0.05, x20=-0.02, v10=0.0, v20=0.0)
UNI_V, UNI_W = 0.5, 1.0


def _arc(A, b, ups, Minv, B, h, qd, alpha, p):
    K = A @ Minv @ B
    Kp = np.linalg.pinv(K)
    BKp = B @ Kp
    gt = (math.sqrt(qd @ qd) + 1.0) ** 2
    Gam = alpha * gt
    sigma = Gam * ups
    tau = (BKp @ (b + A @ Minv @ h) - p["k_c"] * BKp @ ups / p["Omega"]
           - BKp @ sigma * Gam / max(math.sqrt(sigma @ sigma), p["eps"]) / p["Omega"])
    u = np.linalg.lstsq(B, tau, rcond=None)[0]
    return u, p["k_a"] * gt * math.sqrt(ups @ ups) - p["k_b"] * alpha


def diffdrive_control(q, qd, alpha, p):
    th = q[2]
    c, s = math.cos(th), math.sin(th)
    J = np.array([[c, s, p["b"]], [c, s, -p["b"]]])
    A = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    dA = np.array([[-s, c, 0.0], [-c, -s, 0.0], [0.0, 0.0, 0.0]]) * qd[2]
    ups = A @ qd - np.array([UNI_V, 0.0, UNI_W])
    b = -dA @ qd
    Minv = np.diag([1 / p["m"], 1 / p["m"], 1 / p["I"]])
    return _arc(A, b, ups, Minv, p["T1"] * J.T, p["T2"] * J.T @ J @ qd, qd, alpha, p)


def diffdrive_rhs(t, y, p):
    x, yy, th, v, w, alpha = y
    c, s = math.cos(th), math.sin(th)
    qd = np.array([v * c, v * s, w])
    u, alpha_dot = diffdrive_control(np.array([x, yy, th]), qd, alpha, p)
    T1, T2 = (1 + p["dT1"]) * p["T1"], (1 + p["dT2"]) * p["T2"]
    VR, VL = v + p["b"] * w, v - p["b"] * w
    FR, FL = T1 * u[0] - T2 * VR, T1 * u[1] - T2 * VL
    mt = p["m"] + p["dm"] * math.sin(t)
    return [v * c, v * s, w, (FR + FL) / mt, p["b"] * (FR - FL) / p["I"], alpha_dot]


def carts_control(t, q, qd, alpha, p):
    sd, sd_dot, sd_ddot = 0.2 * math.sin(t), 0.2 * math.cos(t), -0.2 * math.sin(t)
    A = np.array([[1.0, 1.0]])
    ups = A @ qd - (sd_dot - p["lam"] * (q[0] + q[1] - sd))
    b = np.array([sd_ddot - p["lam"] * (qd[0] + qd[1] - sd_dot)])
    d, dd = q[0] - q[1], qd[0] - qd[1]
    f = p["k"] * d + p["k3"] * d ** 3 + p["c"] * dd
    Minv = np.diag([1 / p["m1"], 1 / p["m2"]])
    return _arc(A, b, ups, Minv, np.array([[1.0], [0.0]]), np.array([f, -f]), qd, alpha, p)


def carts_rhs(t, y, p):
    q, qd, alpha = y[:2], y[2:4], y[4]
    u, alpha_dot = carts_control(t, q, qd, alpha, p)
    d, dd = q[0] - q[1], qd[0] - qd[1]
    f = (1 + p["dk"]) * (p["k"] * d + p["k3"] * d ** 3) + p["c"] * dd
    m1 = p["m1"] + p["dm"] * math.sin(t)
    return [qd[0], qd[1], (u[0] - f) / m1, f / p["m2"], alpha_dot]


def _trapz(f, dt):
    return dt * (np.sum(f) - 0.5 * (f[0] + f[-1]))


def rollout(system, params=None, T=2.0, dt=1e-3, rtol=1e-11, atol=1e-12):
    """(t, q, u, alpha, metrics) of the closed loop of ``system`` ('diffdrive' or 'carts')."""
    N = int(round(T / dt))
    t = np.arange(N + 1) * dt
    if system == "diffdrive":
        p = dict(DIFFDRIVE, **(params or {}))
        th = p["theta0"]
        v0 = math.cos(th) * p["vx0"] + math.sin(th) * p["vy0"]
        y0 = [p["x0"], p["y0"], th, v0, p["omega0"], p["alpha0"]]
        sol = solve_ivp(diffdrive_rhs, (0, T), y0, method="DOP853", rtol=rtol, atol=atol, t_eval=t, args=(p,))
        Y = sol.y.T
        q = Y[:, :3]
        qd = np.stack([Y[:, 3] * np.cos(Y[:, 2]), Y[:, 3] * np.sin(Y[:, 2]), Y[:, 4]], 1)
        u = np.array([diffdrive_control(q[k], qd[k], Y[k, 5], p)[0] for k in range(N + 1)])
        r = UNI_V / UNI_W
        ref = np.stack([1.0 + r * np.sin(UNI_W * t), 0.5 - r * (np.cos(UNI_W * t) - 1.0)], 1)
        e, names, alpha = q[:, :2] - ref, ("R", "L"), Y[:, 5]
    else:
        p = dict(CARTS, **(params or {}))
        y0 = [p["x10"], p["x20"], p["v10"], p["v20"], p["alpha0"]]
        sol = solve_ivp(carts_rhs, (0, T), y0, method="DOP853", rtol=rtol, atol=atol, t_eval=t, args=(p,))
        Y = sol.y.T
        q, qd, alpha = Y[:, :2], Y[:, 2:4], Y[:, 4]
        u = np.array([carts_control(t[k], q[k], qd[k], alpha[k], p)[0] for k in range(N + 1)])
        e, names = (q[:, 0] + q[:, 1] - 0.2 * np.sin(t))[:, None], ("F",)
    assert sol.success, sol.message
    m = {"e_rms": math.sqrt(sum(_trapz(e[:, i] ** 2, dt) for i in range(e.shape[1])) / T),
         "alpha_max": float(alpha.max()), "U_peak": float(np.abs(u).max())}
    for i, n in enumerate(names):
        m[f"U_{n}_rms"] = math.sqrt(_trapz(u[:, i] ** 2, dt) / T)
    return t, q, u, alpha, m
