"""Theorem 1 as numbers: rho_c (eqs. 20-21), an empirical alpha (eq. 23), kappa_1..3, R, d(r),
xi_1, xi_2 and T(d_bar, r) (eqs. 47-49), checked against a rollout.

Readings (the README section "What Theorem 1 guarantees, measured" says why):

* The plant in the form (8). The true robot obeys M(t) q_dd = (1 + dT1) tau - C_true q_d + f with
  M(t) = diag(m(t), m(t), I), C_true = (1 + dT2) T2 J^T J and f = (fx, fy, ftheta), where tau is
  the controller's generalised force. Divided by (1 + dT1) it is eq. (8) with
  M = M(t) / (1 + dT1), C q_d + G = (C_true q_d - f) / (1 + dT1): a motor-gain error dT1 is an
  inertia uncertainty, dT2 and f enter C_tilde and G_tilde only.
* D = M_bar M^-1 - I (the printed M_bar^-1 M^-1 - I is dimensionally wrong), so P D = P_tilde.
* The uncertainty set Sigma: the mass m + dm sin s for every phase s (a grid of 4 n + 1 phases
  that contains the extremes s = pi/2, 3 pi/2), with the plant's own dT1, dT2, f.
* rho_c (eq. 21) is the minimum of lambda_min(H + H^T) / 2 over Sigma and over the states
  (theta on a grid at (x0, y0), t = 0, and every state of the rollout).
* alpha (Assumption 4, eq. 51 so k = 1): EMPIRICAL, the maximum along the rollout of the left
  side of eq. (23) (max over Sigma and the true delta(t)) divided by Gamma_tilde = (||q_d|| + 1)^2.
  It is valid for the simulated trajectory only, not a proof for all states.
* Eq. (47) writes ||Upsilon|| where ||psi|| is meant: V_dot <= -kappa_1 ||psi||^2 +
  kappa_2 ||psi|| + kappa_3 with ||psi||^2 = ||Upsilon||^2 + ||alpha_tilde - alpha||^2.
* T(d_bar, r): eq. (49) as printed is inconsistent with (48) (see ``ultimate_time``); the
  version used is derived from the same Lyapunov argument and is sharper than Corless-Leitmann's.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import control, sim, xla
from .systems import omni
from . import trajectory as traj
from .params import Params

N_PHASE = 64   # the mass phase grid has 4 N_PHASE + 1 points on [0, 2 pi]
N_THETA = 64   # heading grid for rho_c at t = 0
N_SIGMA = 4    # the phase grid of Sigma along the rollout has 4 N_SIGMA + 1 points


# --- the uncertain plant in the form (8) ---

def _damping_force(q, q_dot, L, T2):
    """C q_dot with C = T2 J^T J of eq. (7), from the matrix (independent of the closed loop's
    closed form). q, q_dot (3,). Returns (3,)."""
    return omni.damping_matrix(q[2], L, T2) @ q_dot


def effective_plant(p: Params, t, q, q_dot, mass):
    """The true plant as eq. (8): (diag of M (3,), C q_dot + G (3,)) for true mass ``mass`` [kg].

    The motor-gain error dT1 is folded into M, C and G (dividing by 1 + dT1); see module doc.
    """
    g = 1.0 + p.dT1
    m_diag = jnp.stack([mass, mass, jnp.broadcast_to(p.I, jnp.shape(mass))]) / g
    h = _damping_force(q, q_dot, p.L, (1.0 + p.dT2) * p.T2) - jnp.stack([p.fx, p.fy, p.ftheta])
    return m_diag, h / g


def _mbar(p):
    return jnp.stack([p.m, p.m, p.I])


def h_matrix(p: Params, con, q, t, mass):
    """H of eq. (20): Omega A P D M_bar A^T (A A^T)^-1 Omega^-1, with D = M_bar M^-1 - I.

    Args: con a trajectory.Constraint; q (3,); t scalar [s]; mass the true mass [kg].
    Returns: (m, m) array (m = number of constraints), dimensionless.
    """
    A = con.A(q, t, p)
    k = A.shape[0]
    Om, Om_inv = p.Omega * jnp.eye(k, dtype=A.dtype), jnp.eye(k, dtype=A.dtype) / p.Omega
    m_diag, _ = effective_plant(p, t, q, jnp.zeros(3, A.dtype), mass)
    Mbar = jnp.diag(_mbar(p))
    P = jnp.diag(1.0 / _mbar(p))
    D = Mbar @ jnp.diag(1.0 / m_diag) - jnp.eye(3, dtype=A.dtype)
    AAT_inv = jnp.linalg.solve(A @ A.T, jnp.eye(k, dtype=A.dtype))
    return Om @ A @ P @ D @ Mbar @ A.T @ AAT_inv @ Om_inv


def sym_lambda_min(S):
    """Smallest eigenvalue of a symmetric matrix; closed form for 1x1 and 2x2 (cheap under vmap)."""
    k = S.shape[-1]
    if k == 1:
        return S[0, 0]
    if k == 2:
        mid, half = 0.5 * (S[0, 0] + S[1, 1]), 0.5 * (S[0, 0] - S[1, 1])
        return mid - jnp.sqrt(half * half + S[0, 1] * S[1, 0])
    return jnp.linalg.eigvalsh(S)[0]


def h_lambda_min(p, con, q, t, mass):
    """(1/2) lambda_min(H + H^T) of eq. (21) at one state and one mass."""
    H = h_matrix(p, con, q, t, mass)
    return sym_lambda_min(0.5 * (H + H.T))


def sigma_masses(p: Params, n: int):
    """Masses of the uncertainty set: m + dm sin s on 4 n + 1 phases s in [0, 2 pi] [kg]."""
    s = jnp.linspace(0.0, 2.0 * jnp.pi, 4 * n + 1)
    return p.m + p.dm * jnp.sin(s)


def _rho_c_grid(p, con, n_theta, n_phase):
    masses = sigma_masses(p, n_phase)
    thetas = jnp.linspace(0.0, 2.0 * jnp.pi, n_theta, endpoint=False)
    t0 = jnp.zeros((), masses.dtype)

    def at_theta(th):
        q = jnp.stack([p.x0, p.y0, th])
        return jnp.min(jax.vmap(lambda mm: h_lambda_min(p, con, q, t0, mm))(masses))

    return jnp.min(jax.vmap(at_theta)(thetas))


_rho_c_jit = xla.jit(_rho_c_grid, static_argnums=(1, 2, 3))


def rho_c(p: Params, trajectory="circle", n_theta: int = N_THETA, n_phase: int = N_PHASE) -> float:
    """rho_c of eq. (21) on the grid (theta x mass phase at (x0, y0), t = 0). Returns a float."""
    return float(_rho_c_jit(_as_arrays(p), traj.get(trajectory), n_theta, n_phase))


# --- Assumption 4: the left side of eq. (23) ---

def tau12(p: Params, con, t, q, q_dot):
    """tau1 + tau2 (eqs. 15, 22) of the controller at (t, q, q_dot), from the one ARC law.

    control.arc gives tau1 + tau2 + tau3 (eq. 25); at alpha = 0 the gain Gamma = alpha Gamma_tilde
    is 0, so sigma = Upsilon Gamma = 0 and tau3 = -W mu(sigma) Gamma (26-28) vanishes exactly.
    This module therefore needs no copy of the law. Returns (3,).
    """
    zero_alpha = jnp.zeros((1,), dtype=jnp.result_type(q_dot))
    tau, _, _ = control.arc(p, con, "eq51", t, q, q_dot, zero_alpha)
    return tau


def eq23_vector(p: Params, con, t, q, q_dot, mass):
    """Omega A [P_tilde (-C q_dot - G + tau1 + tau2) - P (C_tilde q_dot + G_tilde)] of eq. (23).

    Its norm divided by (1 + rho_c) is the left side of (23) for true mass ``mass``; tau1, tau2
    are the controller's (eqs. 15, 22) at (t, q, q_dot). Returns (m,).
    """
    A = con.A(q, t, p)
    mbar = _mbar(p)
    h_bar = _damping_force(q, q_dot, p.L, p.T2)  # C_bar q_dot + G_bar (G_bar = 0)
    m_diag, h = effective_plant(p, t, q, q_dot, mass)
    P_tilde = 1.0 / m_diag - 1.0 / mbar
    inner = P_tilde * (-h + tau12(p, con, t, q, q_dot)) - (h - h_bar) / mbar
    return p.Omega * (A @ inner)


def upsilon_dot(p: Params, con, t, q, q_dot, alpha, gamma="eq51"):
    """(Upsilon, Upsilon_dot, alpha_dot, tau) on the true closed loop (the simulator's plant).

    tau and alpha_dot from control.arc (eqs. 25, 29); the true plant (eqs. 5-7) driven by the
    wheel voltages U = (T1 J^T)^-1 tau (the omni system); Upsilon_dot = d/dt (A q_dot - c) along
    (q_dot, q_ddot) by one jvp. All (k,) arrays.
    """
    tau, alpha_dot, _ = control.arc(p, con, gamma, t, q, q_dot, alpha)
    U = omni.to_inputs(p, q, tau)
    q_dd = jnp.stack(omni.acceleration(p, t, q, q_dot, omni.force(p, q, U)))

    def ups_fn(qq, vv, tt):
        return con.A(qq, tt, p) @ vv - con.c(qq, tt, p)

    ups, ups_d = jax.jvp(ups_fn, (q, q_dot, t), (q_dot, q_dd, jnp.ones_like(t)))
    return ups, ups_d, alpha_dot, tau


def _pointwise(p, con, n_sigma, t, q, q_dot, alpha):
    """Everything the bounds need at one recorded state."""
    masses = jnp.concatenate([sigma_masses(p, n_sigma), omni.true_mass(p, t)[None]])
    x_norm = jax.vmap(lambda mm: jnp.linalg.norm(eq23_vector(p, con, t, q, q_dot, mm)))(masses)
    lam = jax.vmap(lambda mm: h_lambda_min(p, con, q, t, mm))(masses[:-1])
    ups, ups_d, alpha_dot, _ = upsilon_dot(p, con, t, q, q_dot, alpha)
    gt = control.gamma_tilde(q_dot, "eq51")[0]
    return dict(x_max=jnp.max(x_norm), x_true=x_norm[-1], lam_min=jnp.min(lam), gt=gt,
                ups_norm=jnp.linalg.norm(ups), ups_omega_upsd=p.Omega * jnp.dot(ups, ups_d),
                alpha=alpha[0], alpha_dot=alpha_dot[0])


def _as_arrays(p):
    return Params(*(jnp.asarray(v, dtype=jnp.result_type(float)) for v in p))


def _evaluate_impl(cfg, p, n_sigma, n_theta, n_phase):
    metrics, rec = sim.rollout(cfg, p)
    con = cfg.constraint
    pts = jax.vmap(lambda t, q, v, a: _pointwise(p, con, n_sigma, t, q, v, a))(
        rec.t, rec.q, rec.q_dot, rec.alpha)
    pts["t"] = rec.t
    pts["diverged"] = metrics["diverged"]
    pts["e_max"] = metrics["e_max"]
    pts["rho_c_grid"] = _rho_c_grid(p, con, n_theta, n_phase)
    return pts


_evaluate = xla.jit(_evaluate_impl, static_argnums=(0, 2, 3, 4))


# --- Theorem 1: the constants of eqs. (47)-(49) ---

def theorem1_constants(p: Params, rho_c: float, alpha: float, r: float) -> dict:
    """kappa_1..3 (eq. 47), R, d(r) (eq. 48), xi_1, xi_2, underline d, from Python floats.

    Reading of (47): ||psi|| where the paper prints ||Upsilon||. d(r) = sqrt(xi2/xi1) max(r, R);
    underline d = sqrt(xi2/xi1) R is the smallest ultimate bound T(d_bar, r) is defined above.
    """
    g = 1.0 + rho_c
    if not g > 0:
        raise ValueError(f"Assumption 3 fails (rho_c = {rho_c:.6g} <= -1): Theorem 1 gives no bound")
    k1 = min(2.0 * p.k_c, 2.0 * p.k_b * g / p.k_a)
    k2 = 2.0 * p.k_b * g * abs(alpha) / p.k_a
    k3 = g * p.eps / 2.0
    R = (k2 + math.sqrt(k2 * k2 + 4.0 * k1 * k3)) / (2.0 * k1)
    # Omega = Omega I: lambda_min(Omega) = lambda_max(Omega) = Omega
    xi1, xi2 = min(p.Omega, g / p.k_a), max(p.Omega, g / p.k_a)
    ratio = math.sqrt(xi2 / xi1)
    return dict(kappa_1=k1, kappa_2=k2, kappa_3=k3, R=R, xi_1=xi1, xi_2=xi2,
                d_r=ratio * max(r, R), d_underline=ratio * R)


def ultimate_time(c: dict, r: float, d_bar: float, form: str = "derived") -> float:
    """T(d_bar, r) of eq. (49) [s] for the constants ``c`` of theorem1_constants.

    With R_bar = d_bar sqrt(xi1/xi2) and gamma = kappa1 R_bar^2 - kappa2 R_bar - kappa3 (> 0
    iff d_bar > underline d), V_dot <= -gamma while V > xi1 d_bar^2, and {V <= xi1 d_bar^2} is
    invariant and inside ||psi|| <= d_bar. Forms:
      'derived': max(0, (xi2 r^2 - xi1 d_bar^2) / gamma) (time to enter that level set);
      'corless_leitmann': 0 if r <= R_bar else (xi2 r^2 - xi1 R_bar^2) / gamma (refs. [28, 29]:
        time to enter the ball R_bar, then d(R_bar) = d_bar); equals (49)'s second branch;
      'as_printed': 0 if r <= d_bar sqrt(xi2/xi1) (the printed first branch, d read as d_bar)
        else the Corless-Leitmann value. Not a valid bound: the first branch claims T = 0 where
        d(r) = sqrt(xi2/xi1) r may exceed d_bar.
    Raises ValueError if d_bar <= underline d (gamma <= 0: T undefined).
    """
    k1, k2, k3, xi1, xi2 = c["kappa_1"], c["kappa_2"], c["kappa_3"], c["xi_1"], c["xi_2"]
    Rb = d_bar * math.sqrt(xi1 / xi2)
    gamma = k1 * Rb * Rb - k2 * Rb - k3
    if not (d_bar > c["d_underline"] and gamma > 0):
        raise ValueError(
            f"d_bar = {d_bar:.6g} must exceed underline-d = sqrt(xi2/xi1) R = {c['d_underline']:.6g}: "
            "below it Theorem 1 (ii) gives no ultimate time T(d_bar, r)")
    if form == "derived":
        return max(0.0, (xi2 * r * r - xi1 * d_bar * d_bar) / gamma)
    if form == "corless_leitmann":
        return 0.0 if r <= Rb else (xi2 * r * r - xi1 * Rb * Rb) / gamma
    if form == "as_printed":
        return 0.0 if r <= d_bar * math.sqrt(xi2 / xi1) else (xi2 * r * r - xi1 * Rb * Rb) / gamma
    raise ValueError(f"unknown form {form!r}")


def lyapunov_bound(c: dict, psi_norm):
    """The right side of (47): -kappa1 ||psi||^2 + kappa2 ||psi|| + kappa3."""
    return -c["kappa_1"] * psi_norm ** 2 + c["kappa_2"] * psi_norm + c["kappa_3"]


# --- the whole certificate ---

def compute_bounds(p: Params, trajectory="circle", T: float = 20.0, dt: float | None = None,
                   d_bar: float | None = None, check: bool = False,
                   n_sigma: int = N_SIGMA, n_theta: int = N_THETA, n_phase: int = N_PHASE) -> dict:
    """Theorem 1 for the gains and uncertainty in ``p``, from one ARC rollout of length T.

    Args:
      p: Params (Python floats). trajectory: name or Constraint. T, dt: rollout [s] (dt None:
        the trajectory's default step, params.default_dt, resolved by sim.Config).
      d_bar: ultimate bound for T(d_bar, r); default 2 R. A d_bar <= underline d raises
        ValueError (explained); the default 2 R below it gives T = None with a note instead.
      check: also compare the rollout's ||psi(t)|| with d(r) and T(d_bar, r).
    Returns: a JSON-ready dict (floats, bools, strings, None).
    Raises: ValueError for a bad T, dt, d_bar or t_s >= T (before any compute).
    """
    cfg = sim.Config(trajectory=trajectory, controller="arc", gamma="eq51", T=T, dt=dt, record_every=1)
    if d_bar is not None and not (math.isfinite(d_bar) and d_bar > 0):
        raise ValueError(f"d_bar must be a positive number, got {d_bar}")
    sim.check_run(cfg, p)
    pts = jax.device_get(_evaluate(cfg, _as_arrays(p), n_sigma, n_theta, n_phase))
    pts = {k: np.asarray(v, dtype=float) if k != "diverged" else bool(v) for k, v in pts.items()}
    pts["t_s"] = float(p.t_s)
    rc = float(min(pts["rho_c_grid"], np.min(pts["lam_min"])))
    a3 = rc > -1.0
    out = {
        "trajectory": cfg.constraint.name, "T": cfg.n_steps * cfg.step, "dt": cfg.step,
        "params": {k: float(getattr(p, k)) for k in ("m", "dm", "dT1", "dT2", "fx", "fy", "ftheta",
                                                    "Omega", "k_c", "eps", "k_a", "k_b", "lam", "alpha0")},
        "diverged": pts["diverged"],
        "assumption_3": {"rho_c": rc, "rho_c_grid_t0": float(pts["rho_c_grid"]),
                         "rho_c_along_rollout": float(np.min(pts["lam_min"])), "holds": a3},
    }
    if not a3:
        out["theorem_1"] = None
        out["note"] = "Assumption 3 fails (rho_c <= -1): Theorem 1 gives no bound"
        return out
    g = 1.0 + rc
    ratio_max = pts["x_max"] / (g * pts["gt"])
    i_max = int(np.argmax(ratio_max))
    alpha = float(ratio_max[i_max])
    out["assumption_4"] = {
        "alpha": alpha, "empirical": True,
        "alpha_at_true_delta": float(np.max(pts["x_true"] / (g * pts["gt"]))),
        "t_of_max": float(pts["t"][i_max]),
        "Gamma_tilde": "(||q_dot|| + 1)^2 (eq. 51)",
        "note": "smallest alpha with lhs(23) <= alpha Gamma_tilde at every step of this rollout "
                "(max over Sigma); it holds for this trajectory only, not for all states",
    }
    psi = np.sqrt(pts["ups_norm"] ** 2 + (pts["alpha"] - alpha) ** 2)
    r = float(psi[0])
    c = theorem1_constants(p, rc, alpha, r)
    default_dbar = d_bar is None
    d_bar_v = 2.0 * c["R"] if default_dbar else float(d_bar)
    th = dict(c, r=r, Upsilon0=float(pts["ups_norm"][0]), alpha_tilde0=float(pts["alpha"][0]),
              d_bar=d_bar_v, d_bar_default="2 R" if default_dbar else None)
    try:
        th["T_d_bar_r"] = ultimate_time(c, r, d_bar_v, "derived")
        th["T_corless_leitmann"] = ultimate_time(c, r, d_bar_v, "corless_leitmann")
        th["T_as_printed"] = ultimate_time(c, r, d_bar_v, "as_printed")
    except ValueError as err:
        if not default_dbar:
            raise
        th["T_d_bar_r"] = th["T_corless_leitmann"] = th["T_as_printed"] = None
        th["T_note"] = f"the default d_bar = 2 R is not above underline-d: {err}"
    th["readings"] = {
        "psi": "psi = (Upsilon, alpha_tilde - alpha) with the empirical alpha",
        "eq47": "||psi|| where (47) prints ||Upsilon||",
        "eq49": "T_d_bar_r = max(0, (xi2 r^2 - xi1 d_bar^2) / (kappa1 Rb^2 - kappa2 Rb - kappa3)), "
                "Rb = d_bar sqrt(xi1/xi2); (49) as printed has T = 0 for r <= d sqrt(xi2/xi1), "
                "which contradicts (48)",
        "D": "D = M_bar M^-1 - I; dT1 folded into M (input-gain error), dT2 and f into C_tilde, G_tilde",
    }
    out["theorem_1"] = th
    if _is_servo(cfg.constraint) and p.lam > 0:
        # Upsilon = e_dot + lam e, so d/dt ||e|| <= -lam ||e|| + ||psi||: ultimately ||e|| <= d/lam
        th["e_ultimate_bound"] = c["d_underline"] / p.lam
    if check:
        out["check"] = _check(pts, psi, alpha, rc, c, p, d_bar_v, th, out["T"])
    return out


def _is_servo(con):
    """True for constraints built by trajectory.path_constraint (Upsilon = e_dot + lam e)."""
    return getattr(con.A, "__qualname__", "").startswith("path_constraint.")


def _uub_status(T_bound, t, psi, d_bar, horizon):
    """Does ||psi(t)|| <= d_bar hold for t >= T_bound on the recorded grid?"""
    if T_bound is None:
        return "untested (T(d_bar, r) undefined)"
    if T_bound > horizon:
        return f"untested: T(d_bar, r) = {T_bound:.4g} s is beyond the simulated {horizon:.4g} s"
    bad = np.nonzero((t >= T_bound) & (psi > d_bar))[0]
    if len(bad) == 0:
        return "holds"
    return f"violated: ||psi({t[bad[0]]:.4g} s)|| = {psi[bad[0]]:.4g} > d_bar although t >= T = {T_bound:.4g} s"


def _ratio(a, b):
    return a / b if (a is not None and b) else None


def _check(pts, psi, alpha, rc, c, p, d_bar, th, horizon):
    """Compare the rollout with d(r), T(d_bar, r) and the Lyapunov inequality (47)."""
    t = pts["t"]
    r = float(psi[0])
    i = int(np.argmax(psi))
    max_psi = float(psi[i])
    # uniform boundedness from every recorded start time t0: max_{t >= t0} ||psi|| <= d(||psi(t0)||)
    ratio = math.sqrt(c["xi_2"] / c["xi_1"])
    tail_max = np.maximum.accumulate(psi[::-1])[::-1]
    d_all = ratio * np.maximum(psi, c["R"])
    above = np.nonzero(psi > d_bar)[0]
    if len(above) == 0:
        t_settle = 0.0
    elif above[-1] == len(psi) - 1:
        t_settle = None
    else:
        t_settle = float(t[above[-1] + 1])
    g = 1.0 + rc
    v_dot = 2.0 * pts["ups_omega_upsd"] + 2.0 * g / p.k_a * (pts["alpha"] - alpha) * pts["alpha_dot"]
    excess = v_dot - lyapunov_bound(c, psi)
    T_bound = th["T_d_bar_r"]
    res = {
        "horizon": horizon, "r": r, "max_psi": max_psi, "t_of_max_psi": float(t[i]),
        "d_r": c["d_r"], "ub_holds": bool(max_psi <= c["d_r"]),
        "ub_holds_from_every_t0": bool(np.all(tail_max <= d_all)),
        "d_bar": d_bar, "t_settle": t_settle, "T_d_bar_r": T_bound,
        "uub": _uub_status(T_bound, t, psi, d_bar, horizon),
        "uub_as_printed": _uub_status(th["T_as_printed"], t, psi, d_bar, horizon),
        "final_psi": float(psi[-1]),
        "lyapunov_47_max_excess": float(np.max(excess)),
        "lyapunov_47_holds": bool(np.max(excess) <= 1e-9 * max(1.0, float(np.max(np.abs(v_dot))))),
        "looseness": {
            "d_r_over_max_psi": _ratio(c["d_r"], max_psi),
            "T_over_t_settle": _ratio(T_bound, t_settle),
            "d_underline_over_final_psi": _ratio(c["d_underline"], float(psi[-1])),
        },
        "diverged": pts["diverged"],
    }
    if "e_ultimate_bound" in th:
        res["e_max_after_t_s"] = float(pts["e_max"])
        res["looseness"]["e_bound_over_e_max"] = _ratio(th["e_ultimate_bound"], float(pts["e_max"]))
    res["verdict"] = _verdict(res)
    return res


def _verdict(res):
    if res["diverged"]:
        return "the rollout diverged: the check says nothing"
    words = []
    if res["ub_holds"]:
        words.append(f"max ||psi|| = {res['max_psi']:.3g} <= d(r) = {res['d_r']:.3g} "
                     f"(bound {res['looseness']['d_r_over_max_psi']:.3g}x the measured peak)")
    else:
        words.append(f"VIOLATED: max ||psi|| = {res['max_psi']:.3g} > d(r) = {res['d_r']:.3g}")
    if res["t_settle"] is None:
        words.append(f"||psi|| is still above d_bar = {res['d_bar']:.3g} at the end of the run")
    else:
        words.append(f"||psi|| stays below d_bar = {res['d_bar']:.3g} from t = {res['t_settle']:.3g} s")
    words.append(f"ultimate bound: {res['uub']}")
    if res["uub_as_printed"].startswith("violated"):
        words.append(f"eq. (49) as printed is {res['uub_as_printed']}")
    loose = res["looseness"]
    if loose.get("T_over_t_settle"):
        words.append(f"T(d_bar, r) is {loose['T_over_t_settle']:.3g}x the measured settling time")
    if loose.get("e_bound_over_e_max"):
        words.append(f"the ultimate tracking-error bound underline-d / lam is {loose['e_bound_over_e_max']:.3g}x "
                     f"the measured e_max = {res['e_max_after_t_s']:.3g} m")
    if not res["lyapunov_47_holds"]:
        words.append("the Lyapunov inequality (47) FAILS at some recorded state")
    return "; ".join(words)
