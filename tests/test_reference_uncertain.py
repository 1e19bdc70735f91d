"""ukjax against the independent solve_ivp reference (tests/reference.py) on the paths that the
nominal-plant tests leave unchecked: the uncertain plant (true T1 = T1 (1 + dT1), true T2 =
T2 (1 + dT2), constant external force (fx, fy, ftheta)) under ARC and PID, and the non-planar
unicycle constraint, which goes through the general UK law (A(theta), hand-derived b in the
reference, autodiff b in ukjax).

Both sides start from their OWN defaults (ukjax.default_params vs reference.DEFAULTS/INITIAL)
with the same overrides, so the default tables are checked too. Only the public API is used.

Tolerances are what fixed-step RK4 at the given dt achieves against solve_ivp (DOP853, rtol
1e-10), measured at T = 1.5 s, t_s = 0.5 s (largest relative difference over the ten metrics):
  circle ARC, uncertain, dt 1e-3:    1.4e-6 (U_A_rms; the error metrics <= 2.6e-7)  -> 1e-5
  circle PID, uncertain, dt 1e-3:    8.0e-10 (U_C_rms)                              -> 1e-8
  unicycle ARC, uncertain, dt 1e-3:  U_rms 1.0e-4 (U_C_rms), the rest <= 6.3e-7     -> 1e-3 / 1e-5
  unicycle ARC, uncertain, started off the constraint: U_rms 3.1e-5, rest <= 6.5e-9 -> 1e-3 / 1e-5
  (unicycle: alpha grows and sigma moves through the eps boundary layer of mu, where the loop
  is stiff and its gain has a kink; the voltages carry most of RK4's error there.)
Halving dt shrinks every one of these differences by ~16x (unicycle: 1.0e-4 -> 3.9e-6), RK4's
fourth order, so they are integration error, not a model difference; test_unicycle_converges
asserts that. For scale: a 10% change in any single one of dT1, dT2, fx, fy, ftheta moves some
metric by >= 6e-4 relative (circle) or >= 4e-3 (unicycle) (test_tolerances_detect_the_uncertainty),
i.e. by many tolerances.
"""
import functools
import math

import pytest

import ukjax
from reference import reference_rollout

KEYS = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max",
        "U_A_rms", "U_B_rms", "U_C_rms", "U_peak", "alpha_max")
U_KEYS = ("U_A_rms", "U_B_rms", "U_C_rms")
T = 1.5
UNCERTAIN = dict(dT1=0.1, dT2=-0.1, fx=2.0, fy=-1.0, ftheta=0.3, t_s=0.5)
PID_GAINS = dict(Kp=121.6, Ki=785.8, Kd=24.32)
OFF_CONSTRAINT = dict(vx0=0.6, vy0=0.05, omega0=0.8)  # unicycle: Upsilon(0) = (0.1, 0.05, -0.2)


def _both(traj, ctrl, overrides, dt):
    items = tuple(sorted(overrides.items()))
    return _ours(traj, ctrl, items, dt), _ref(traj, ctrl, items, dt)


@functools.lru_cache(maxsize=None)
def _ours(traj, ctrl, items, dt):
    return ukjax.simulate(ukjax.Config(trajectory=traj, controller=ctrl, T=T, dt=dt),
                          ukjax.default_params(traj, **dict(items))).metrics


@functools.lru_cache(maxsize=None)
def _ref(traj, ctrl, items, dt):
    return reference_rollout(traj, ctrl, dict(items), T=T, dt=dt)


def _rel(ours, ref):
    return {k: abs(ours[k] - ref[k]) / abs(ref[k]) for k in KEYS}


def _check(ours, ref, tol, tol_U=None):
    assert ours["diverged"] is False
    for k in KEYS:
        assert math.isfinite(ref[k]) and ref[k] > 0, k
    rel = _rel(ours, ref)
    bad = {k: v for k, v in rel.items() if v > (tol_U if tol_U and k in U_KEYS else tol)}
    assert not bad, f"relative differences above tolerance: {bad}"


def test_circle_arc_uncertain_plant():
    ours, ref = _both("circle", "arc", UNCERTAIN, 1e-3)
    _check(ours, ref, 1e-5)
    assert ref["alpha_max"] > 0.2  # the adaptation is active (alpha0 = 0.15)


def test_circle_pid_uncertain_plant():
    ours, ref = _both("circle", "pid", dict(UNCERTAIN, **PID_GAINS), 1e-3)
    _check(ours, ref, 1e-8)


@pytest.mark.parametrize("start", ["on", "off"])
def test_unicycle_arc_general_law(start):
    overrides = dict(UNCERTAIN, **(OFF_CONSTRAINT if start == "off" else {}))
    ours, ref = _both("unicycle", "arc", overrides, 1e-3)
    _check(ours, ref, 1e-5, tol_U=1e-3)
    assert ref["alpha_max"] > 0.3


def test_unicycle_converges_to_the_reference():
    """The unicycle's voltage difference is RK4 error: at dt/2 it shrinks >= 8x (measured 26x)."""
    rel = {dt: _rel(*_both("unicycle", "arc", UNCERTAIN, dt)) for dt in (1e-3, 5e-4)}
    for k in U_KEYS:
        assert rel[5e-4][k] < rel[1e-3][k] / 8 or rel[5e-4][k] < 1e-7, (k, rel)


def test_unicycle_nominal_plant_starts_on_and_stays_near_its_path():
    """Exact T1, T2, no force: only the mass varies, so the unicycle stays within ~1e-5 m of its
    ideal path (the errors are measured against trajectory.unicycle_path)."""
    ours, ref = _both("unicycle", "arc", dict(t_s=0.5), 1e-3)
    _check(ours, ref, 1e-5)
    assert ref["e_max"] < 1e-4


def test_tolerances_detect_the_uncertainty():
    """Sensitivity: the reference with dT1 10% off (0.11 vs 0.1) differs from the exact one by far
    more than the tolerances above, so a plant that mishandled dT1 would fail them (the same holds
    for dT2, fx, fy, ftheta: >= 6e-4 relative on the circle, measured)."""
    for traj, ctrl, extra, tol in [("circle", "arc", {}, 1e-5), ("circle", "pid", PID_GAINS, 1e-8),
                                   ("unicycle", "arc", {}, 1e-5)]:
        base = dict(UNCERTAIN, **extra)
        r0 = _ref(traj, ctrl, tuple(sorted(base.items())), 1e-3)
        r1 = _ref(traj, ctrl, tuple(sorted(dict(base, dT1=0.11).items())), 1e-3)
        assert max(_rel(r1, r0).values()) > 100 * tol, (traj, ctrl)
