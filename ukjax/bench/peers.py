"""Peers of ukjax: the same closed loop written the way a user would write it without ukjax.

Circle trajectory (eq. 52), adaptive robust control (eqs. 15, 22, 25-29, 51) with the servo
constraint c = xd_dot - lam (x - x_d), the true plant m(t) = m + dm sin t, fixed-step classical
RK4 with the controller evaluated inside the right-hand side, float64, and the Table-2 metrics
on the step grid t_k = k h (trapezoidal rule, t = 0 and t = T included; e_max and e_ss_rms over
t >= t_s with k_s = ceil(t_s / h - 1e-6)). A rollout whose state is not finite or exceeds
MAX_STATE is flagged diverged and frozen, as in ukjax.

None of this imports ukjax: the equations are written out again from the model description
(docs/model.md, "The model and the paper"), so agreement with ukjax is a check of both.

  numpy_rollouts   NumPy vectorised over the batch, Python loop over the steps.
  numba_rollouts   numba njit(parallel=True), prange over rollouts, scalar RK4 inner loop,
                   metrics accumulated in the loop (numba is the optional `bench` extra).

Both fixed-step peers take sin/cos of theta once per evaluation and get J's other entries by the
angle-sum identities, as ukjax's robot.py does (about 1.4x faster than six trig calls, measured
on numba), so the comparison is not won by counting transcendental calls.
  scipy_rollout    scipy solve_ivp, one rollout at a time, on the NumPy peer's right-hand side
                   (an adaptive integrator on the same equations: the MATLAB ode45 user's way).

Parameters come as a dict {name: value or (B,) array} with the ukjax Params names.
"""
from __future__ import annotations

import math

import numpy as np

PHI = math.pi / 3
#: J(theta) from one sin/cos pair: sin(theta -+ phi) and cos(theta -+ phi) by the angle-sum identities
CPHI, SPHI = math.cos(PHI), math.sin(PHI)
MAX_STATE = 1e6
METRICS = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max",
           "U_A_rms", "U_B_rms", "U_C_rms", "alpha_max", "diverged", "objective")
#: the parameters the closed loop reads, in the column order of the numba kernel
COLUMNS = ("m", "dm", "I", "L", "T1", "T2", "dT1", "dT2", "fx", "fy", "ftheta",
           "Omega", "k_c", "eps", "k_a", "k_b", "lam", "alpha0", "t_s",
           "x0", "y0", "theta0", "vx0", "vy0", "omega0")
#: objective.py's references (the objective is part of what ukjax reports; written out here)
E_REF, ESS_REF, U_REF = 1e-3, 1e-4, 10.0


def n_steps(T: float, dt: float) -> int:
    return max(1, int(round(T / dt)))


def param_matrix(params: dict, B: int) -> np.ndarray:
    """(B, len(COLUMNS)) float64 matrix of the parameters (scalars broadcast)."""
    return np.stack([np.broadcast_to(np.asarray(params[k], dtype=np.float64), (B,)) for k in COLUMNS], axis=1).copy()


def _finish(ex2, ey2, u2, ess2, e_max, alpha_max, diverged, T, t_ss):
    ex, ey = np.sqrt(ex2 / T), np.sqrt(ey2 / T)
    u = np.sqrt(u2 / T)
    out = dict(e_x_rms=ex, e_y_rms=ey, e_rms=np.sqrt(ex ** 2 + ey ** 2),
               e_ss_rms=np.where(t_ss > 0, np.sqrt(ess2 / np.where(t_ss > 0, t_ss, 1.0)), 0.0),
               e_max=e_max, U_A_rms=u[..., 0], U_B_rms=u[..., 1], U_C_rms=u[..., 2],
               alpha_max=alpha_max, diverged=diverged)
    u_rms = np.sqrt((out["U_A_rms"] ** 2 + out["U_B_rms"] ** 2 + out["U_C_rms"] ** 2) / 3.0)
    out["objective"] = out["e_rms"] / E_REF + out["e_ss_rms"] / ESS_REF + u_rms / U_REF
    return out


# --------------------------------------------------------------------------------------------
# NumPy, vectorised over the batch
# --------------------------------------------------------------------------------------------

def _np_rhs(P, t, x, y, th, vx, vy, w, al):
    """Closed-loop derivatives and wheel voltages for a batch (every argument (B,))."""
    st, ct = np.sin(t), np.cos(t)
    xd, yd = 0.5 * st + 1.0, 0.5 * ct + 0.5
    xdd, ydd = 0.5 * ct, -0.5 * st            # desired velocity
    xddd, yddd = -0.5 * st, -0.5 * ct         # desired acceleration
    m, I, L, T2, lam = P["m"], P["I"], P["L"], P["T2"], P["lam"]
    # servo constraint A = [I2 0], c = xd_dot - lam e, b = xd_ddot - lam (v - xd_dot)
    ups_x = vx - (xdd - lam * (x - xd))
    ups_y = vy - (ydd - lam * (y - yd))
    bx = xddd - lam * (vx - xdd)
    by = yddd - lam * (vy - ydd)
    # tau1 (eq. 15) with M_bar = diag(m, m, I), C_bar q_dot = 1.5 T2 diag(1, 1, 2 L^2) q_dot
    c15 = 1.5 * T2
    t1x, t1y = m * bx + c15 * vx, m * by + c15 * vy
    # Gamma (eq. 51), tau2 + tau3 = -M_bar A^T (A A^T)^-1 Omega^-1 (k_c ups + mu(sigma) Gamma)
    nq = np.sqrt(vx * vx + vy * vy + w * w)
    gt = (nq + 1.0) ** 2
    Gam = al * gt
    sx, sy = ups_x * Gam, ups_y * Gam
    ns = np.maximum(np.sqrt(sx * sx + sy * sy), P["eps"])
    k = m / P["Omega"]
    taux = t1x - k * (P["k_c"] * ups_x + sx / ns * Gam)
    tauy = t1y - k * (P["k_c"] * ups_y + sy / ns * Gam)
    taut = np.zeros_like(taux)
    al_dot = P["k_a"] * gt * np.sqrt(ups_x * ups_x + ups_y * ups_y) - P["k_b"] * al
    # U = (T1 J^T)^-1 tau = J (J^T J)^-1 tau / T1, J^T J = diag(3/2, 3/2, 3 L^2)
    s, c = np.sin(th), np.cos(th)
    sm, cm = s * CPHI - c * SPHI, c * CPHI + s * SPHI
    sp, cp = s * CPHI + c * SPHI, c * CPHI - s * SPHI
    gx, gy, gt_ = taux / 1.5, tauy / 1.5, taut / (3.0 * L * L)
    T1 = P["T1"]
    UA = (-s * gx + c * gy + L * gt_) / T1
    UB = (sm * gx - cm * gy + L * gt_) / T1
    UC = (sp * gx - cp * gy + L * gt_) / T1
    # true plant: M(t) q_ddot = (1 + dT1) T1 J^T U - (1 + dT2) T2 J^T J q_dot + f
    T1t, c15t = (1.0 + P["dT1"]) * T1, 1.5 * (1.0 + P["dT2"]) * T2
    Fx = T1t * (-s * UA + sm * UB + sp * UC) - c15t * vx + P["fx"]
    Fy = T1t * (c * UA - cm * UB - cp * UC) - c15t * vy + P["fy"]
    Ft = T1t * L * (UA + UB + UC) - c15t * 2.0 * L * L * w + P["ftheta"]
    mt = m + P["dm"] * st
    d = (vx, vy, w, Fx / mt, Fy / mt, Ft / I, al_dot)
    return d, (UA, UB, UC), (x - xd, y - yd)


def numpy_rollouts(params: dict, B: int, T: float = 20.0, dt: float = 1e-3) -> dict:
    """B rollouts vectorised over the batch (NumPy arrays of shape (B,)), Python loop over steps.

    Returns {metric: (B,) array} with the keys METRICS.
    """
    N = n_steps(T, dt)
    h = T / N
    P = {k: np.broadcast_to(np.asarray(params[k], dtype=np.float64), (B,)) for k in COLUMNS}
    y = [P[k].copy() for k in ("x0", "y0", "theta0", "vx0", "vy0", "omega0", "alpha0")]
    ks = np.ceil(P["t_s"] / h - 1e-6)
    z = np.zeros(B)
    ex2, ey2, ess2, e_max = z.copy(), z.copy(), z.copy(), z.copy()
    u2 = np.zeros((B, 3))
    alpha_max = y[6].copy()
    diverged = np.zeros(B, bool)

    def accumulate(k, U, e, last):
        nonlocal e_max
        w = 0.5 * h if (k == 0 or last) else h
        in_ss = k >= ks
        w_ss = np.where(in_ss, np.where((k == ks) | last, 0.5 * h, h), 0.0)
        e2 = e[0] ** 2 + e[1] ** 2
        ex2[:] += w * e[0] ** 2
        ey2[:] += w * e[1] ** 2
        for i in range(3):
            u2[:, i] += w * U[i] ** 2
        ess2[:] += w_ss * e2
        e_max = np.where(in_ss, np.maximum(e_max, np.sqrt(e2)), e_max)

    for k in range(N):
        t = k * h
        k1, U, e = _np_rhs(P, t, *y)
        accumulate(k, U, e, False)
        np.maximum(alpha_max, y[6], out=alpha_max)
        k2 = _np_rhs(P, t + 0.5 * h, *[a + 0.5 * h * b for a, b in zip(y, k1)])[0]
        k3 = _np_rhs(P, t + 0.5 * h, *[a + 0.5 * h * b for a, b in zip(y, k2)])[0]
        k4 = _np_rhs(P, t + h, *[a + h * b for a, b in zip(y, k3)])[0]
        y_new = [a + (b1 + 2.0 * b2 + 2.0 * b3 + b4) * (h / 6.0) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]
        with np.errstate(invalid="ignore"):
            bad = np.zeros(B, bool)
            for a in y_new:
                bad |= ~np.isfinite(a) | (np.abs(a) > MAX_STATE)
        diverged |= bad
        y = [np.where(diverged, a, b) for a, b in zip(y, y_new)]
    _, U, e = _np_rhs(P, N * h, *y)
    accumulate(N, U, e, True)
    np.maximum(alpha_max, y[6], out=alpha_max)
    return _finish(ex2, ey2, u2, ess2, e_max, alpha_max, diverged, N * h, (N - ks) * h)


# --------------------------------------------------------------------------------------------
# numba, prange over rollouts
# --------------------------------------------------------------------------------------------

_NUMBA = {}


def _build_numba():
    """Compile lazily so that importing this module does not need numba."""
    import numba

    @numba.njit(inline="always", fastmath=False)
    def rhs(m, dm, I, L, T1, T2, dT1, dT2, fx, fy, ft, Om, k_c, eps, k_a, k_b, lam,
            t, x, y, th, vx, vy, w, al):
        st, ct = math.sin(t), math.cos(t)
        xd, yd = 0.5 * st + 1.0, 0.5 * ct + 0.5
        xdd, ydd = 0.5 * ct, -0.5 * st
        xddd, yddd = -0.5 * st, -0.5 * ct
        ups_x = vx - (xdd - lam * (x - xd))
        ups_y = vy - (ydd - lam * (y - yd))
        bx = xddd - lam * (vx - xdd)
        by = yddd - lam * (vy - ydd)
        c15 = 1.5 * T2
        t1x = m * bx + c15 * vx
        t1y = m * by + c15 * vy
        nq = math.sqrt(vx * vx + vy * vy + w * w)
        gt = (nq + 1.0) * (nq + 1.0)
        Gam = al * gt
        sx, sy = ups_x * Gam, ups_y * Gam
        ns = max(math.sqrt(sx * sx + sy * sy), eps)
        kk = m / Om
        taux = t1x - kk * (k_c * ups_x + sx / ns * Gam)
        tauy = t1y - kk * (k_c * ups_y + sy / ns * Gam)
        al_dot = k_a * gt * math.sqrt(ups_x * ups_x + ups_y * ups_y) - k_b * al
        s, c = math.sin(th), math.cos(th)
        sm, cm = s * CPHI - c * SPHI, c * CPHI + s * SPHI
        sp, cp = s * CPHI + c * SPHI, c * CPHI - s * SPHI
        gx, gy = taux / 1.5, tauy / 1.5   # tau_theta = 0 on a planar path constraint
        UA = (-s * gx + c * gy) / T1
        UB = (sm * gx - cm * gy) / T1
        UC = (sp * gx - cp * gy) / T1
        T1t = (1.0 + dT1) * T1
        c15t = 1.5 * (1.0 + dT2) * T2
        Fx = T1t * (-s * UA + sm * UB + sp * UC) - c15t * vx + fx
        Fy = T1t * (c * UA - cm * UB - cp * UC) - c15t * vy + fy
        Ft = T1t * L * (UA + UB + UC) - c15t * 2.0 * L * L * w + ft
        mt = m + dm * st
        return (vx, vy, w, Fx / mt, Fy / mt, Ft / I, al_dot, UA, UB, UC, x - xd, y - yd)

    def kernel_py(P, N, h, out):
        B = P.shape[0]
        for i in numba.prange(B):
            m, dm, I, L, T1, T2 = P[i, 0], P[i, 1], P[i, 2], P[i, 3], P[i, 4], P[i, 5]
            dT1, dT2, fx, fy, ft = P[i, 6], P[i, 7], P[i, 8], P[i, 9], P[i, 10]
            Om, k_c, eps, k_a, k_b, lam, al, t_s = (P[i, 11], P[i, 12], P[i, 13], P[i, 14],
                                                    P[i, 15], P[i, 16], P[i, 17], P[i, 18])
            x, y, th, vx, vy, w = P[i, 19], P[i, 20], P[i, 21], P[i, 22], P[i, 23], P[i, 24]
            ks = math.ceil(t_s / h - 1e-6)
            ex2 = ey2 = ua2 = ub2 = uc2 = ess2 = emax = 0.0
            amax = al
            div = False
            for k in range(N + 1):
                t = k * h
                d1 = rhs(m, dm, I, L, T1, T2, dT1, dT2, fx, fy, ft, Om, k_c, eps, k_a, k_b, lam,
                         t, x, y, th, vx, vy, w, al)
                last = k == N
                wt = 0.5 * h if (k == 0 or last) else h
                e2 = d1[10] * d1[10] + d1[11] * d1[11]
                ex2 += wt * d1[10] * d1[10]
                ey2 += wt * d1[11] * d1[11]
                ua2 += wt * d1[7] * d1[7]
                ub2 += wt * d1[8] * d1[8]
                uc2 += wt * d1[9] * d1[9]
                if k >= ks:
                    ess2 += (0.5 * h if (k == ks or last) else h) * e2
                    emax = max(emax, math.sqrt(e2))
                amax = max(amax, al)
                if last:
                    break
                hh = 0.5 * h
                d2 = rhs(m, dm, I, L, T1, T2, dT1, dT2, fx, fy, ft, Om, k_c, eps, k_a, k_b, lam,
                         t + hh, x + hh * d1[0], y + hh * d1[1], th + hh * d1[2], vx + hh * d1[3],
                         vy + hh * d1[4], w + hh * d1[5], al + hh * d1[6])
                d3 = rhs(m, dm, I, L, T1, T2, dT1, dT2, fx, fy, ft, Om, k_c, eps, k_a, k_b, lam,
                         t + hh, x + hh * d2[0], y + hh * d2[1], th + hh * d2[2], vx + hh * d2[3],
                         vy + hh * d2[4], w + hh * d2[5], al + hh * d2[6])
                d4 = rhs(m, dm, I, L, T1, T2, dT1, dT2, fx, fy, ft, Om, k_c, eps, k_a, k_b, lam,
                         t + h, x + h * d3[0], y + h * d3[1], th + h * d3[2], vx + h * d3[3],
                         vy + h * d3[4], w + h * d3[5], al + h * d3[6])
                g = h / 6.0
                nx = x + (d1[0] + 2.0 * d2[0] + 2.0 * d3[0] + d4[0]) * g
                ny = y + (d1[1] + 2.0 * d2[1] + 2.0 * d3[1] + d4[1]) * g
                nth = th + (d1[2] + 2.0 * d2[2] + 2.0 * d3[2] + d4[2]) * g
                nvx = vx + (d1[3] + 2.0 * d2[3] + 2.0 * d3[3] + d4[3]) * g
                nvy = vy + (d1[4] + 2.0 * d2[4] + 2.0 * d3[4] + d4[4]) * g
                nw = w + (d1[5] + 2.0 * d2[5] + 2.0 * d3[5] + d4[5]) * g
                nal = al + (d1[6] + 2.0 * d2[6] + 2.0 * d3[6] + d4[6]) * g
                big = max(abs(nx), abs(ny), abs(nth), abs(nvx), abs(nvy), abs(nw), abs(nal))
                # big != big: NaN; max() over NaN is order dependent, so test each value too
                ok = (big <= MAX_STATE) and math.isfinite(nx + ny + nth + nvx + nvy + nw + nal)
                if not div and ok:
                    x, y, th, vx, vy, w, al = nx, ny, nth, nvx, nvy, nw, nal
                else:
                    div = True
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = ex2, ey2, ua2, ub2
            out[i, 4], out[i, 5], out[i, 6], out[i, 7] = uc2, ess2, emax, amax
            out[i, 8] = 1.0 if div else 0.0
            out[i, 9] = ks

    kernel = numba.njit(parallel=True, fastmath=False)(kernel_py)
    _NUMBA["kernel"] = kernel
    # the same body without the thread pool: prange is range here (the scalar kernel, one core)
    _NUMBA["serial"] = numba.njit(fastmath=False)(kernel_py)
    return kernel


def numba_kernel(parallel: bool = True):
    """The compiled (on first call) numba kernel kernel(P (B, 25), N, h, out (B, 10)); parallel=False:
    the same loop on one core, without numba's thread pool (no per-call launch and join)."""
    if "kernel" not in _NUMBA:
        _build_numba()
    return _NUMBA["kernel" if parallel else "serial"]


def numba_rollouts(params: dict, B: int, T: float = 20.0, dt: float = 1e-3, parallel: bool = True) -> dict:
    """B rollouts with the numba prange kernel (all cores). Returns {metric: (B,) array}."""
    N = n_steps(T, dt)
    h = T / N
    P = param_matrix(params, B)
    out = np.zeros((B, 10))
    numba_kernel(parallel)(P, N, h, out)
    ks = out[:, 9]
    return _finish(out[:, 0], out[:, 1], out[:, 2:5], out[:, 5], out[:, 6], out[:, 7],
                   out[:, 8] > 0, N * h, (N - ks) * h)


# --------------------------------------------------------------------------------------------
# scipy solve_ivp, one rollout at a time
# --------------------------------------------------------------------------------------------

def scipy_rollout(params: dict, T: float = 20.0, dt: float = 1e-3, method: str = "LSODA",
                  rtol: float = 1e-10, atol: float = 1e-12) -> dict:
    """One rollout by solve_ivp on _np_rhs (B = 1), sampled on t_k = k dt; the same metrics.

    Args:
      params: {name: float} (scalars only: one rollout).
      method, rtol, atol: solve_ivp settings (default LSODA at rtol 1e-10, what MATLAB's
        ode15s/ode45 user would reach for to get 1e-6 agreement).
    """
    from scipy.integrate import solve_ivp
    P = {k: np.full(1, float(params[k])) for k in COLUMNS}
    N = n_steps(T, dt)
    h = T / N
    t = np.arange(N + 1) * h

    def f(tk, y):
        d, _, _ = _np_rhs(P, tk, *(y[i:i + 1] for i in range(7)))
        return np.concatenate(d)

    y0 = np.array([P[k][0] for k in ("x0", "y0", "theta0", "vx0", "vy0", "omega0", "alpha0")])
    sol = solve_ivp(f, (0.0, t[-1]), y0, method=method, rtol=rtol, atol=atol, t_eval=t)
    Y = sol.y.T
    if not sol.success or Y.shape[0] != N + 1:
        nan = np.full(1, np.nan)
        return {k: v[0] for k, v in _finish(nan, nan, np.full((1, 3), np.nan), nan, nan, nan, np.ones(1, bool),
                                             N * h, N * h).items()}
    _, U, e = _np_rhs({k: np.broadcast_to(v, (N + 1,)) for k, v in P.items()}, t, *Y.T)
    U, e = np.stack(U, axis=1), np.stack(e, axis=1)
    wts = np.full(N + 1, h)
    wts[[0, -1]] = 0.5 * h
    ks = math.ceil(P["t_s"][0] / h - 1e-6)
    e2 = np.sum(e ** 2, axis=1)
    wss = np.where(np.arange(N + 1) >= ks, wts, 0.0)
    if ks <= N:
        wss[ks] = 0.5 * h
    e_max = np.sqrt(e2[ks:].max()) if ks <= N else 0.0
    out = _finish(np.array([wts @ e[:, 0] ** 2]), np.array([wts @ e[:, 1] ** 2]), (wts @ U ** 2)[None],
                  np.array([wss @ e2]), np.array([e_max]), np.array([Y[:, 6].max()]), np.zeros(1, bool),
                  N * h, (N - ks) * h)
    return {k: v[0] for k, v in out.items()}


# --------------------------------------------------------------------------------------------
# the benchmark's parameter sets
# --------------------------------------------------------------------------------------------

#: the 4-D gain box of the sweep benchmark (log-uniform); eps >= 1e-3 keeps RK4 at dt 1 ms stable
SWEEP_BOX = {"k_a": (0.5, 8.0), "k_b": (0.01, 1.0), "k_c": (2.0, 16.0), "eps": (1e-3, 1e-2)}


def sweep_shape(B: int):
    """Grid shape (k_a, k_b, k_c, eps) with B points when B is a power of two >= 16, else None."""
    j = B.bit_length() - 1
    if B < 16 or B != 1 << j:
        return None
    return tuple(1 << (j // 4 + (1 if i < j % 4 else 0)) for i in range(4))


def sweep_values(B: int, seed: int = 0) -> dict:
    """B gain combinations in SWEEP_BOX: a log-spaced 4-D grid (sweep_shape) when B is a power of
    two >= 16, else log-uniform draws. Returns {name: (B,) float64 array} for k_a, k_b, k_c, eps.
    """
    shape = sweep_shape(B)
    names = tuple(SWEEP_BOX)
    if shape is not None:
        axes = [np.geomspace(*SWEEP_BOX[k], n) for k, n in zip(names, shape)]
        grid = np.meshgrid(*axes, indexing="ij")
        return {k: g.ravel() for k, g in zip(names, grid)}
    rng = np.random.default_rng(seed)
    return {k: np.exp(rng.uniform(np.log(lo), np.log(hi), B)) for k, (lo, hi) in SWEEP_BOX.items()}
