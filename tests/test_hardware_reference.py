"""Issue 10 fidelity: ukjax on hardware limits against the independent reference
tests/reference_hw.py (NumPy/SciPy, no ukjax).

Part 1 checks the reference itself (no ukjax): U_max = inf and Tc = 0 is tests/reference.py's
rollout; its RK4 and solve_ivp agree under saturation where it does not chatter; sampled control
converges to continuous control as Tc -> 0 (first order); holding forces instead of voltages
changes the answer when the robot spins; the delay reads old states.

Part 2 compares ``ukjax.simulate(...).metrics`` with the reference: continuous saturation (at
start-up only, so no chattering), sampled control at Tc = 1 ms and 5 ms, delay 0 and 1,
U_max = 24 and 20 V, circle and square, ARC and PID, and spinning cases (omega0 = 2 rad/s) where
the held-force model is many tolerances away. Both sides start from their OWN defaults with the
same overrides. Tolerances: see TOL below (the issue's acceptance is 1%, e_max 5%); what was
measured is written beside each case.
"""
import functools
import math

import numpy as np
import pytest

from reference import reference_rollout
from reference_hw import continuous_rollout, sampled_rollout

PID = dict(Kp=121.6, Ki=785.8, Kd=24.32)
KEYS = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms",
        "U_peak", "U_peak_ss", "U_cmd_peak", "sat_frac", "alpha_max")
T_SHORT = 1.5
SPIN = dict(omega0=2.0, ftheta=20.52)  # ftheta = 3 T2 L^2 * 2 rad/s: the spin stays at 2 rad/s


def _rel(a, b, keys=KEYS):
    out = {}
    for k in keys:
        if b[k] == 0:
            out[k] = abs(a[k])
        else:
            out[k] = abs(a[k] - b[k]) / abs(b[k])
    return out


@functools.lru_cache(maxsize=None)
def _ref(traj, ctrl, items, T, dt, Tc=0.0, delay=0, U_max=math.inf, method="DOP853",
         hold="voltage"):
    params = dict(items)
    params.setdefault("t_s", 0.5)
    if ctrl == "pid":
        params = dict(PID, **params)
    if Tc:
        return sampled_rollout(traj, ctrl, params, T=T, dt=dt, control_period=Tc, delay=delay,
                               U_max=U_max, hold=hold, plant_method=method)
    return continuous_rollout(traj, ctrl, params, T=T, dt=dt, U_max=U_max, method=method)


# ------------------------------------------------------------------ part 1: the reference itself
@pytest.mark.parametrize("traj,ctrl", [("circle", "arc"), ("circle", "pid"),
                                       pytest.param("square", "arc", marks=pytest.mark.slow)])
def test_no_limit_continuous_is_reference_rollout(traj, ctrl):
    dt = 1e-3 if traj == "circle" else 2.5e-4
    ours = _ref(traj, ctrl, (), 1.0, dt)
    params = dict(t_s=0.5, **(PID if ctrl == "pid" else {}))
    ref = reference_rollout(traj, ctrl, params, T=1.0, dt=dt)
    for k in ("e_x_rms", "e_y_rms", "e_ss_rms", "e_max", "alpha_max"):
        assert ours[k] == pytest.approx(ref[k], rel=1e-9), k
    # the square's path acceleration at t = 0: reference.py takes sign(sin 0) = 0, reference_hw
    # the branch just after t = 0 (sign 0 -> +1, as ukjax); only the t = 0 voltage differs
    np.testing.assert_allclose(ours["U"][1:], ref["U"][1:], rtol=1e-8, atol=1e-8)
    if traj == "circle":
        np.testing.assert_allclose(ours["U"][0], ref["U"][0], rtol=1e-12)
    assert ours["sat_frac"] == 0 and ours["U_cmd_peak"] == ours["U_peak"]


SLOW = pytest.mark.slow  # short horizons still, but each case compiles anew: the fast set is a sample
CONT_CASES = [  # (traj, ctrl, dt, U_max): saturated from t = 0 to well before t_s = 0.5, then free
    ("circle", "arc", 1e-3, 40.0),
    pytest.param("circle", "pid", 1e-3, 80.0, marks=SLOW),
    pytest.param("square", "arc", 2.5e-4, 100.0, marks=SLOW),
    ("square", "pid", 2.5e-4, 150.0),
]


@pytest.mark.parametrize("traj,ctrl,dt,U_max", CONT_CASES)
def test_continuous_saturation_at_startup_only(traj, ctrl, dt, U_max):
    """The continuous cases saturate (sat_frac > 0) on one interval from t = 0 that ends before
    t_s (no chattering), and the own RK4 at dt agrees with DOP853 (measured, T = 1.5 s: circle
    <= 2.9e-6, square ARC 1.2e-4 (U_B_rms, alpha_max), square PID 6e-8)."""
    r = _ref(traj, ctrl, (), T_SHORT, dt, U_max=U_max)
    sat = np.any(np.abs(r["U_cmd"]) > U_max, axis=1)
    assert r["sat_frac"] > 0.02 and sat[0]
    last = np.nonzero(sat)[0].max()
    assert sat[:last + 1].all() and r["t"][last] < 0.45  # one interval, ends before t_s
    assert r["U_peak"] == U_max and r["U_cmd_peak"] > 1.4 * U_max and r["U_peak_ss"] < U_max
    r4 = _ref(traj, ctrl, (), T_SHORT, dt, U_max=U_max, method="rk4")
    rel = _rel(r4, r)
    tol = 3e-4 if traj == "square" else 1e-5
    assert max(rel.values()) < tol, rel


@pytest.mark.parametrize("ctrl", ["arc", "pid"])
def test_sampled_converges_to_continuous(ctrl):
    """Without a limit, the sampled loop tends to continuous control as Tc -> 0, at first order
    (forward Euler of the law and the zero-order hold are both O(Tc))."""
    T, dt = 0.5, 2.5e-4
    cont = _ref("circle", ctrl, (("t_s", 0.25),), T, dt)
    keys = ("e_x_rms", "e_y_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms")
    diffs = []
    for Tc in (2e-3, 1e-3, 5e-4):
        s = _ref("circle", ctrl, (("t_s", 0.25),), T, dt, Tc=Tc)
        diffs.append(max(abs(s[k] - cont[k]) / cont[k] for k in ("e_x_rms", "e_y_rms", "e_ss_rms",
                                                                   "e_max")))
        # sampled U_rms is exact for the held values, continuous is grid trapezoid: also O(Tc)
        diffs[-1] = max(diffs[-1], max(abs(s[k] - cont[k]) / cont[k] for k in keys[4:]))
    assert diffs[-1] < 0.02
    for a, b in zip(diffs, diffs[1:]):
        assert 1.6 < a / b < 2.5, diffs


def test_held_forces_differ_from_held_voltages_when_spinning():
    """omega0 = 2 rad/s kept by ftheta: within a 5 ms hold the heading turns 0.01 rad, so the
    force of held voltages turns with it; holding the forces instead is a different model."""
    for items, Um, d, key, factor in [(tuple(SPIN.items()), math.inf, 0, "U_A_rms", 1.5),
                                      (tuple(dict(SPIN, eps=0.05).items()), 24.0, 1, "e_ss_rms",
                                       0.015)]:
        v = _ref("circle", "arc", items, T_SHORT, 1e-3, Tc=5e-3, delay=d, U_max=Um)
        f = _ref("circle", "arc", items, T_SHORT, 1e-3, Tc=5e-3, delay=d, U_max=Um, hold="force")
        assert abs(f[key] - v[key]) / v[key] > factor, (key, f[key], v[key])
        assert abs(v["q_dot"][-1, 2] - 2.0) < 0.5  # still spinning at T
    # without spin (PID holds the heading) the two holds nearly agree
    v = _ref("circle", "pid", (), T_SHORT, 1e-3, Tc=5e-3)
    f = _ref("circle", "pid", (), T_SHORT, 1e-3, Tc=5e-3, hold="force")
    assert max(_rel(f, v).values()) < 2e-3


def test_delay_reads_old_states():
    """With delay d the first d + 1 commands come from the initial state; the voltages of a
    delayed run at k equal the undelayed law fed the state at t_{k-d}."""
    a0 = _ref("circle", "pid", (), 0.1, 1e-3, Tc=5e-3, delay=0)
    a2 = _ref("circle", "pid", (), 0.1, 1e-3, Tc=5e-3, delay=2)
    np.testing.assert_array_equal(a2["U_cmd"][0], a0["U_cmd"][0])
    assert not np.allclose(a2["U_cmd"][3], a0["U_cmd"][3])
    from reference import control
    from reference_hw import make_params
    p = make_params("circle", dict(PID, t_s=0.05))
    z = np.zeros(3)
    for k in range(6):  # z from its own Euler law (measured errors at t_k, read d periods late)
        tk = k * 5e-3
        j = max(0, k - 2) * 5
        U, _, z_dot = control(tk, a2["q"][j], a2["q_dot"][j], np.zeros(1), z, "circle", "pid", p)
        np.testing.assert_allclose(a2["U_cmd"][k], U, rtol=1e-12)
        z = z + 5e-3 * z_dot


# ------------------------------------------------------------------ part 2: ukjax vs reference
def _ukjax():
    ukjax = pytest.importorskip("ukjax")
    return ukjax


@functools.lru_cache(maxsize=None)
def _ours(traj, ctrl, items, T, dt, Tc=0.0, delay=0, U_max=math.inf):
    ukjax = _ukjax()
    params = dict(items)
    params.setdefault("t_s", 0.5)
    if ctrl == "pid":
        params = dict(PID, **params)
    cfg = ukjax.Config(trajectory=traj, controller=ctrl, T=T, dt=dt, control_period=Tc,
                       delay=delay)
    return ukjax.simulate(cfg, ukjax.default_params(traj, U_max=U_max, **params)).metrics


def _compare(case, tol, tol_emax=None, tol_U=None):
    ours = _ours(*case)
    ref = _ref(*case)
    assert ours["diverged"] is False
    rel = _rel(ours, ref)
    limit = {k: tol for k in KEYS}
    if tol_emax is not None:
        limit["e_max"] = tol_emax
    if tol_U is not None:
        limit.update({k: tol_U for k in U_DRIVEN})
    bad = {k: (rel[k], ours[k], ref[k]) for k in KEYS if not rel[k] <= limit[k]}
    assert not bad, f"relative differences above tolerance (rel, ukjax, reference): {bad}"
    return ours, ref


@pytest.mark.parametrize("traj,ctrl,dt,U_max", CONT_CASES)
def test_continuous_saturation_matches_reference(traj, ctrl, dt, U_max):
    case = (traj, ctrl, (), T_SHORT, dt, 0.0, 0, U_max)
    ours, ref = _compare(case, TOL_CONT)
    assert ref["sat_frac"] > 0 and ours["chattering"] is False


SAMPLED_CASES = [  # (traj, ctrl, dt, Tc, delay, U_max)
    pytest.param("circle", "arc", 1e-3, 1e-3, 0, 24.0, marks=SLOW),
    ("circle", "arc", 1e-3, 5e-3, 1, 20.0),
    ("circle", "pid", 1e-3, 1e-3, 1, 24.0),
    pytest.param("circle", "pid", 1e-3, 5e-3, 0, 20.0, marks=SLOW),
    ("square", "arc", 2.5e-4, 1e-3, 1, 24.0),
    ("square", "pid", 2.5e-4, 5e-3, 0, 20.0),
    pytest.param("circle", "pid", 1e-3, 5e-3, 1, math.inf, marks=SLOW),  # never saturated
]


@pytest.mark.parametrize("traj,ctrl,dt,Tc,delay,U_max", SAMPLED_CASES)
def test_sampled_matches_reference(traj, ctrl, dt, Tc, delay, U_max):
    case = (traj, ctrl, (), T_SHORT, dt, Tc, delay, U_max)
    if (traj, ctrl, Tc, delay, U_max) in SENSITIVE:
        _compare(case, TOL_SENSITIVE[0], tol_U=TOL_SENSITIVE[1])
    else:
        _compare(case, TOL_SAMPLED)


SPIN_CASES = [  # (items, Tc, delay, U_max)
    pytest.param(tuple(SPIN.items()), 5e-3, 0, math.inf, marks=SLOW),
    (tuple(dict(SPIN, eps=0.05).items()), 5e-3, 1, 24.0),
]


@pytest.mark.parametrize("items,Tc,delay,U_max", SPIN_CASES)
def test_spinning_robot_holds_voltages(items, Tc, delay, U_max):
    """The robot spins at 2 rad/s: ukjax matches the held-voltage reference, and the held-force
    reference is beyond even the issue's 1% acceptance (measured: 0.68 in U_A_rms for default eps,
    0.048 in U_cmd_peak and 0.024 in e_ss_rms for eps = 0.05), i.e. >= 1e4 tolerances away."""
    case = ("circle", "arc", items, T_SHORT, 1e-3, Tc, delay, U_max)
    ours, ref = _compare(case, TOL_SAMPLED)
    forces = _ref(*case, hold="force")
    rel_f = _rel(ours, forces)
    assert max(rel_f.values()) > 0.02, rel_f


# Tolerances (relative, every metric in KEYS). Measured at T = 1.5 s, t_s = 0.5 s (largest
# relative difference over KEYS, ukjax vs reference_hw):
#   continuous, saturated at start-up (RK4 at dt vs DOP853): circle ARC 2.9e-6 (U_C_rms; errors
#     1.8e-7), circle PID 3.0e-6, square ARC 3.2e-6 (errors 8.8e-9), square PID 5.7e-8  -> 3e-5
#   sampled (RK4 inside the holds vs DOP853 piecewise; the plant alone is smooth): every case
#     <= 2.5e-12, except the spinning eps = 0.05 case, 3.3e-7 (U_C_rms)                  -> 1e-6
#   the sensitive case below: errors 2.4e-6, voltages 2.4e-3                       -> 1e-5 / 1e-2
# The acceptance is 1% (e_max 5%); these are 300x to 1e4x tighter.
TOL_CONT = 3e-5
TOL_SAMPLED = 1e-6
#: Sampled ARC at Tc = 1 ms against 24 V: the boundary layer's loop gain Gamma^2 / (eps Omega)
#: times Tc is above 2, so the sampled loop limit-cycles against the limit (sat_frac 0.97), and
#: from t ~ 0.9 s the held voltages depend on round-off: the reference's own RK4 plant against its
#: DOP853 plant differs by 2.7e-3 in U_A_rms and 2.1e-3 in sat_frac (3 holds of 1500), ukjax vs
#: either by <= 3.2e-3, while the error metrics agree to 3.3e-6. The issue's 1% then.
SENSITIVE = {("circle", "arc", 1e-3, 0, 24.0)}
TOL_SENSITIVE = (1e-5, 1e-2)  # errors, U-driven metrics
U_DRIVEN = ("U_A_rms", "U_B_rms", "U_C_rms", "sat_frac")


# ------------------------------------------------------------------------ full horizons (slow)
# T = 20 s, t_s = 2 s, the acceptance (1%, e_max 5%). Measured (ukjax vs reference_hw):
#   continuous: circle ARC 5.1e-7, circle PID 6.8e-7, square PID 9.5e-9; square ARC e_max 1.5%
#     (errors 2.7e-4): RK4 at 2.5e-4 on the square's corners, as without a limit (params.py
#     DEFAULT_DT: e_max within 1.4% over 20 s);
#   sampled: square ARC 2.9e-13, circle PID unsaturated 2.3e-13; the permanently saturated ones
#     are sensitive to round-off over 20 s: circle ARC Tc 5 ms, d 1, 20 V: e_ss_rms 0.83% (the
#     reference's RK4 plant vs its DOP853 plant: 0.30%; ukjax vs that RK4 reference: 0.53%);
#     square PID 5 ms 20 V: U_cmd_peak 0.29% (reference RK4 vs DOP853 0.24%); circle PID 1 ms d 1
#     24 V: U_A_rms 7.3e-4 (0.45%); circle ARC 1 ms 24 V: sat_frac 0.3%, errors 6.7e-4;
#     circle PID 5 ms 20 V: 6.6e-5.
@pytest.mark.slow
@pytest.mark.parametrize("traj,ctrl,dt,U_max", CONT_CASES)
def test_continuous_saturation_full_horizon(traj, ctrl, dt, U_max):
    case = (traj, ctrl, (("t_s", 2.0),), 20.0, dt, 0.0, 0, U_max)
    _compare(case, 1e-2, 5e-2)


@pytest.mark.slow
@pytest.mark.parametrize("traj,ctrl,dt,Tc,delay,U_max", SAMPLED_CASES)
def test_sampled_full_horizon(traj, ctrl, dt, Tc, delay, U_max):
    case = (traj, ctrl, (("t_s", 2.0),), 20.0, dt, Tc, delay, U_max)
    _compare(case, 1e-2, 5e-2)
